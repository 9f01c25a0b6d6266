//! Routing while the mission drives: the pending ROIs re-planned from where the vehicle
//! is, the sweep left and resumed on its leg, every setpoint the first bend of the fence's
//! path to its target.

use super::*;
use crate::route::{Instance, Lig, NearestNeighbour, Router};
use sar_interfaces::config::RouterKind;
use sar_interfaces::geo::closest_on_segment;

impl Mission {
    /// Where to fly now to reach `target` inside the fence: straight there when the way is
    /// clear, else the first bend of the fence's path (a reflex corner, at the fence's
    /// clearance) not already reached. A straight line to an ROI or back to the sweep
    /// would cut across a concave fence's notch.
    pub(super) fn toward(&self, target: Point2) -> Point2 {
        const BEND_REACHED_M: f64 = 0.5;
        let Some(v) = self.vehicle.filter(|_| !self.fence.is_convex()) else {
            return target;
        };
        let pos = [v.position_ned.north, v.position_ned.east];
        self.fence
            .path(pos, target)
            .into_iter()
            .skip(1)
            .find(|p| (p[0] - pos[0]).hypot(p[1] - pos[1]) > BEND_REACHED_M)
            .unwrap_or(target)
    }

    pub(super) fn setpoint(
        &self,
        target: Point2,
        purpose: SetpointPurpose,
        roi_id: u32,
        now: u64,
    ) -> Setpoint {
        let p = self.toward(target);
        // Face the way we fly (a forward-pitched camera looks ahead); keep the heading
        // when already there.
        let yaw = self.vehicle.map(|v| {
            let (dn, de) = (p[0] - v.position_ned.north, p[1] - v.position_ned.east);
            if dn.hypot(de) > 1.0 { de.atan2(dn) } else { 0.0 }
        });
        Setpoint {
            stamp_ns: now,
            position: Ned::new(p[0], p[1], -self.altitude),
            yaw_rad: yaw.unwrap_or(0.0) as f32,
            speed_m_s: self.speed,
            purpose,
            roi_id,
        }
    }

    /// The point of the sweep leg being flown nearest to `pos`; none before the first
    /// waypoint (the way there is no leg: the route ends at that waypoint).
    pub(super) fn point_on_leg(&self, pos: Point2) -> Option<Point2> {
        let i = self.progress.sweep_index;
        let (a, b) = (self.sweep.get(i.checked_sub(1)?)?, self.sweep.get(i)?);
        Some(closest_on_segment(pos, *a, *b))
    }

    /// Re-routes the pending ROIs from `pos`, ending at the sweep resume point.
    pub(super) fn replan(&mut self, pos: Point2) {
        let pending = self.pending();
        let resume = self
            .progress
            .resume_at
            .or_else(|| self.sweep.get(self.progress.sweep_index).copied());
        let coords: Vec<Point2> = pending.iter().map(|id| self.rois[id]).collect();
        let t0 = std::time::Instant::now();
        let fence = &self.fence;
        let inst = if fence.is_convex() {
            Instance::euclidean(pos, &coords, resume)
        } else {
            Instance::new(pos, &coords, resume, &|a, b| fence.distance(a, b))
        };
        let order = match self.cfg.router {
            RouterKind::Nn => NearestNeighbour.route(&inst),
            RouterKind::Lig => Lig::batch(&inst, inst.start(), &(0..pending.len()).collect::<Vec<_>>(), 3),
            RouterKind::Insertion => {
                let ids: Vec<u64> = pending.iter().map(|&i| i as u64).collect();
                self.insertion.replan(&inst, &ids)
            }
        };
        self.replan_us = t0.elapsed().as_secs_f32() * 1e6;
        self.replans += 1;
        self.route = order.into_iter().map(|k| pending[k]).collect();
    }

    pub(super) fn fly(&mut self, v: &VehicleState, pos: Point2, now: u64, out: &mut Output) {
        if !self.in_control(v, now, out) {
            return;
        }
        let accept = self.cfg.acceptance_radius_m;
        let pending = self.pending();
        // Drop serviced ids from the route; replan when new ROIs are not in it.
        self.route.retain(|id| !self.progress.serviced.contains(id));
        let unplanned = pending.iter().any(|id| !self.route.contains(id));
        let replan = match self.cfg.router {
            RouterKind::Lig => self.route.is_empty() && !pending.is_empty(),
            _ => unplanned || (self.route.is_empty() && !pending.is_empty()),
        };
        if replan {
            if self.route.is_empty() && self.progress.resume_at.is_none() && !self.progress.sweep_done {
                // Leaving the sweep: come back to this point of the leg, not to the next
                // waypoint (Algorithm 1's LM[i]), or the rest of this leg would go unseen.
                // The leg's point, not the vehicle's: PX4 flies a metre or two off the
                // line, and by a leg's end near the fence that is outside it.
                self.progress.resume_at = self.point_on_leg(pos);
            }
            self.replan(pos);
        }
        if let Some(&id) = self.route.first() {
            let target = self.rois[&id];
            if (target[0] - pos[0]).hypot(target[1] - pos[1]) <= accept {
                self.progress.serviced.insert(id);
                self.route.remove(0);
                out.notes.push(format!("serviced ROI {id}"));
            }
            if let Some(&next) = self.route.first() {
                out.setpoint = Some(self.setpoint(self.rois[&next], SetpointPurpose::ServiceRoi, next, now));
                return;
            }
        }
        if !self.pending().is_empty() {
            // New ROIs will be routed next step (LIG: the next batch).
            out.setpoint = Some(self.setpoint(pos, SetpointPurpose::Hold, 0, now));
            return;
        }
        if let Some(r) = self.progress.resume_at {
            if (r[0] - pos[0]).hypot(r[1] - pos[1]) > accept {
                out.setpoint = Some(self.setpoint(r, SetpointPurpose::Sweep, 0, now));
                return;
            }
            self.progress.resume_at = None;
        }
        match self.sweep.get(self.progress.sweep_index).copied() {
            Some(w) => {
                if (w[0] - pos[0]).hypot(w[1] - pos[1]) <= accept {
                    self.progress.sweep_index += 1;
                }
                let w = self.sweep.get(self.progress.sweep_index).copied().unwrap_or(w);
                out.setpoint = Some(self.setpoint(w, SetpointPurpose::Sweep, 0, now));
            }
            None => {
                if !self.progress.sweep_done {
                    self.progress.sweep_done = true;
                    out.notes.push(format!(
                        "sweep complete, {} ROI(s) serviced; returning home",
                        self.progress.serviced.len()
                    ));
                }
                if self.awaiting.is_none() && now >= self.retry_at_ns && self.control == Control::Driving {
                    self.progress.returning = true;
                    out.command = Some(self.command(CommandKind::ReturnToLaunch, now));
                }
            }
        }
    }
}
