//! An operator's word (start, pause, resume, a place to look at): taken or refused, and
//! the answer the operator hears.

use super::*;

impl Mission {
    /// An operator's word: whether it was taken, and what was made of it (to log, and to
    /// answer whoever asked).
    pub fn on_mission_command(&mut self, c: &MissionCommand) -> MissionCommandResult {
        let now = self.vehicle.map(|v| v.stamp_ns).unwrap_or(0);
        let (accepted, note) = match c.kind {
            MissionCommandKind::Start if self.step == Step::WaitReady => {
                let failed = self.preflight(now);
                if failed.is_empty() {
                    self.start_requested = true;
                    (true, "mission start: pre-flight checks passed".to_string())
                } else {
                    (
                        false,
                        format!(
                            "mission start refused, pre-flight checks failed: {}",
                            failed.join("; ")
                        ),
                    )
                }
            }
            MissionCommandKind::Start => (
                false,
                format!("mission start ignored: already {:?}", self.status().mode),
            ),
            MissionCommandKind::Resume => match self
                .control
                .resume(&self.vehicle.map(|v| v.control).unwrap_or_default())
            {
                Ok(next) => {
                    let note = match &self.control {
                        Control::Paused { why, .. } => format!("resuming (paused: {why})"),
                        _ => "resuming".to_string(),
                    };
                    self.retry_at_ns = 0;
                    self.control = next;
                    (true, note)
                }
                Err(why) => (false, format!("resume ignored: {why}")),
            },
            MissionCommandKind::AddRoi => {
                let p = [c.target.north, c.target.east];
                let pending = self
                    .rois
                    .keys()
                    .filter(|id| **id > OPERATOR_ROI_BASE && !self.progress.serviced.contains(id))
                    .count();
                if !p.iter().all(|v| v.is_finite()) {
                    (false, "ROI not added: its position is not finite".to_string())
                } else if !self.fence.contains(p) {
                    (
                        false,
                        format!(
                            "ROI not added: ({:.1}, {:.1}) is outside the geofence by {:.1} m",
                            p[0],
                            p[1],
                            self.fence.polygon.distance_to_boundary(p)
                        ),
                    )
                } else if pending >= MAX_OPERATOR_ROIS {
                    (
                        false,
                        format!(
                            "ROI not added: {pending} places the ground added are still to be visited (at most {MAX_OPERATOR_ROIS})"
                        ),
                    )
                } else {
                    // The tracker's admission: a place at the fence is looked at from
                    // `fence_margin_m` inside it, never flown to on the fence itself.
                    let q = self.service_point(p).unwrap_or(p);
                    self.operator_rois += 1;
                    let id = OPERATOR_ROI_BASE + self.operator_rois;
                    self.rois.insert(id, q);
                    let note = if q == p {
                        format!(
                            "ROI {id} added at ({:.1}, {:.1}) m: it is in the route",
                            p[0], p[1]
                        )
                    } else {
                        format!(
                            "ROI {id} added at ({:.1}, {:.1}) m, close inside the geofence: flown to ({:.1}, {:.1}), {:.1} m inside it",
                            p[0], p[1], q[0], q[1], self.cfg.fence_margin_m
                        )
                    };
                    (true, note)
                }
            }
            MissionCommandKind::Pause => match self.control.pause() {
                Some(paused) if self.step == Step::Flying => {
                    self.control = paused;
                    (true, "paused by an operator: holding".to_string())
                }
                _ => (false, "pause ignored: not flying the mission".to_string()),
            },
        };
        MissionCommandResult {
            stamp_ns: now,
            sequence: c.sequence,
            kind: c.kind,
            source: c.source,
            accepted,
            note: static_str(&note),
        }
    }
}
