//! ROI intake: the tracker's confirmed ROIs become places to fly to, each at a service
//! point inside the fence (those too far outside are refused with a reason).

use super::*;

impl Mission {
    /// Takes a tracker snapshot: confirmed ROIs inside the fence become pending.
    pub fn on_rois(&mut self, rois: &RoiArray) -> Vec<String> {
        let mut notes = Vec::new();
        for r in rois.items.iter() {
            let p = [r.position_ned.north, r.position_ned.east];
            if r.state == RoiState::Tentative || self.rois.contains_key(&r.id) || self.refused.contains(&r.id)
            {
                continue;
            }
            let p = match self.service_point(p) {
                Ok(q) if q == p => p,
                Ok(q) => {
                    notes.push(format!(
                        "ROI {} at ({:.1}, {:.1}) is {} the geofence: flown to ({:.1}, {:.1}), {:.1} m inside it",
                        r.id,
                        p[0],
                        p[1],
                        if self.fence.contains(p) { "close inside" } else { "just outside" },
                        q[0],
                        q[1],
                        self.cfg.fence_margin_m
                    ));
                    q
                }
                Err(outside_m) => {
                    self.refused.insert(r.id);
                    notes.push(format!(
                        "refusing ROI {} at ({:.1}, {:.1}): outside the geofence by {outside_m:.1} m",
                        r.id, p[0], p[1]
                    ));
                    continue;
                }
            };
            if r.state == RoiState::Visited {
                self.progress.serviced.insert(r.id);
            }
            self.rois.insert(r.id, p);
        }
        notes
    }

    /// Where to fly for an ROI at `p`: `p` itself when it is at least `fence_margin_m`
    /// inside the fence, as the sweep keeps (closer, the failsafe's stopping prediction
    /// on the approach would reach past the fence); else the nearest boundary point moved
    /// `fence_margin_m` inside, for ROIs inside or up to `roi_fence_tolerance_m` outside.
    /// `Err`: refused, with how far outside the fence `p` is.
    pub(super) fn service_point(&self, p: Point2) -> Result<Point2, f64> {
        let inside = self.fence.contains(p);
        let off = self.fence.polygon.distance_to_boundary(p);
        let margin = self.cfg.fence_margin_m;
        if inside && off >= margin {
            return Ok(p);
        }
        if !inside && off > self.cfg.roi_fence_tolerance_m {
            return Err(off);
        }
        let q = self.fence.polygon.closest_boundary_point(p);
        let (dn, de) = if inside {
            (p[0] - q[0], p[1] - q[1])
        } else {
            (q[0] - p[0], q[1] - p[1])
        };
        let d = dn.hypot(de);
        let moved = (d > 1e-9).then(|| [q[0] + dn / d * margin, q[1] + de / d * margin]);
        match moved.filter(|m| self.fence.contains(*m)) {
            Some(m) => Ok(m),
            None if inside => Ok(p),
            None => Err(off),
        }
    }
}
