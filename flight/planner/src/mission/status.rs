//! The planner's status as published: mode, progress, the route ahead.

use super::*;

impl Mission {
    pub fn status(&self) -> PlannerStatus {
        let v = self.vehicle.unwrap_or_default();
        let mode = match (self.step, &self.control) {
            (
                Step::Flying,
                Control::Yielded {
                    to: ControlHolder::Failsafe | ControlHolder::Watchdog,
                    ..
                },
            ) => PlannerMode::Overridden,
            (Step::Flying, Control::Yielded { .. } | Control::Paused { .. }) => PlannerMode::Paused,
            (step, _) => match step {
                Step::WaitReady => PlannerMode::Idle,
                Step::Arm | Step::Takeoff | Step::StartOffboard => PlannerMode::Launch,
                Step::Flying if !self.route.is_empty() => PlannerMode::Service,
                Step::Flying => PlannerMode::Sweep,
                Step::Return => PlannerMode::Return,
                Step::Done => PlannerMode::Done,
            },
        };
        let mut status = PlannerStatus {
            stamp_ns: v.stamp_ns,
            mode,
            sweep_index: self.progress.sweep_index as u32,
            sweep_total: self.sweep.len() as u32,
            pending_rois: self.pending().len() as u32,
            visited_rois: self.progress.serviced.len() as u32,
            replan_us: self.replan_us,
            ..Default::default()
        };
        let upcoming: Vec<Point2> = self
            .route
            .iter()
            .map(|id| self.rois[id])
            .chain(self.sweep.iter().skip(self.progress.sweep_index).copied())
            .collect();
        if let Some(first) = upcoming.first() {
            status.target = Ned::new(first[0], first[1], -self.altitude);
        }
        status.target_roi_id = self.route.first().copied().unwrap_or(0);
        for p in upcoming.iter().take(MAX_ROUTE_POINTS) {
            let _ = sar_interfaces::Vector::push(
                &mut status.route,
                GroundPoint {
                    north: p[0] as f32,
                    east: p[1] as f32,
                },
            );
        }
        for id in self.progress.serviced.iter().take(MAX_ROIS) {
            let _ = sar_interfaces::Vector::push(&mut status.serviced_roi_ids, *id);
        }
        status
    }
}
