//! The offboard stream: the planner's setpoints taken (or refused: non-finite, outside the
//! fence), the point that moves toward them at the planner's speed in PX4's own time, and
//! the probe after PX4 left offboard by itself.

use super::*;

impl Bridge {
    /// Streams the hold point from here until PX4 says whose its mode is.
    pub(super) fn probe(&mut self, now_ns: u64) {
        self.hold_point = self.here();
        self.setpoint = None;
        self.reference = None;
        self.offboard = Offboard::Probing {
            until_ns: now_ns + PROBE_NS,
        };
    }

    /// Where the vehicle is, once any position of it was heard.
    pub(super) fn here(&self) -> Option<Ned> {
        self.vehicle
            .position_known()
            .then_some(self.vehicle.state.position_ned)
    }

    /// Home came or moved: the points the stream keeps (the hold point, the moving
    /// reference) were in the state's old frame and move with it, so PX4 is sent the same
    /// place in its own frame. (A bridge restarted in flight streams from PX4's local
    /// position before it hears home; on PX4 SITL home was 1.5 m below the estimator's
    /// origin, and a reference kept unmoved flew the vehicle 1.5 m low for the leg.)
    pub(super) fn on_frame_shift(&mut self, shift: Ned) {
        tracing::info!(
            north = shift.north,
            east = shift.east,
            down = shift.down,
            "home heard: the offboard stream's points move to the frame about home"
        );
        if let Some(p) = self.hold_point.as_mut() {
            *p = *p + shift;
        }
        if let Some(r) = self.reference.as_mut() {
            r.position = r.position + shift;
        }
    }

    /// Takes the planner's newest setpoint; one with a non-finite value is dropped (and
    /// counted): the stream keeps the previous one.
    pub fn on_setpoint(&mut self, sp: Setpoint, now_ns: u64) {
        let p = sp.position;
        if ![p.north, p.east, p.down].iter().all(|v| v.is_finite()) || sp.yaw_rad.is_infinite() {
            self.refused_setpoints += 1;
            tracing::warn!(?p, "setpoint with a non-finite value dropped");
        } else if let Some(f) = &self.fence
            && !f.contains([p.north, p.east])
        {
            self.refused_setpoints += 1;
            self.fence_refused_ns = Some(now_ns);
            tracing::warn!(
                ?p,
                "setpoint {:.1} m outside the geofence dropped",
                f.distance_to_boundary([p.north, p.east])
            );
        } else {
            self.setpoint = Some(sp);
            self.setpoint_ns = now_ns;
            if matches!(
                self.watchdog.as_deref(),
                Some(SETPOINTS_STALE | SETPOINTS_OUTSIDE)
            ) {
                // The planner speaks again; it asks for offboard itself when resumed.
                self.watchdog_over();
            }
        }
    }

    /// Ends the offboard stream; an offboard request still priming is answered as
    /// superseded, so whoever asked for it never waits for an answer that cannot come.
    pub(super) fn stop_offboard(&mut self, now_ns: u64) {
        if let Offboard::Priming { request, .. } = self.offboard {
            self.reports.push(Report::Command(CommandResult {
                stamp_ns: now_ns,
                sequence: request.sequence,
                kind: request.kind,
                source: request.source,
                outcome: CommandOutcome::Superseded,
                mav_result: 255,
                attempts: 0,
                reason: static_str("replaced before it was sent"),
            }));
        }
        self.offboard = Offboard::Off;
        self.reference = None;
    }

    /// The offboard stream's next message: the reference point moved on toward the
    /// planner's target (or the hold point) at the planner's speed, with its velocity and
    /// acceleration as feed-forward. The point starts from the vehicle, and starts again
    /// from it when the vehicle is found far from it (flown elsewhere meanwhile).
    pub(super) fn setpoint_message(&mut self, now_ns: u64) -> MavMessage {
        // The planner's setpoints are about home: until PX4 says where home is in its frame
        // they cannot be sent to it, and the stream holds where the vehicle is.
        let home_known = self.vehicle.state.home_valid;
        let (target, yaw, speed) = match (&self.setpoint, self.failsafe_applied.overrides_planner()) {
            (Some(sp), false) if home_known => (sp.position, sp.yaw_rad, sp.speed_m_s as f64),
            // The stream runs only once the vehicle's position is heard: the hold point is
            // taken from it then, never from a default.
            _ => (
                *self.hold_point.get_or_insert(self.vehicle.state.position_ned),
                f32::NAN,
                0.0,
            ),
        };
        let speed = if speed > 0.0 {
            speed
        } else {
            self.cfg.offboard_default_speed_m_s
        };
        let s = &self.vehicle.state;
        let (vehicle, v) = (s.position_ned, s.velocity_ned);
        let lead_max = self.cfg.offboard_max_lead_m;
        let far = |r: &Along| r.position.horizontal_distance(&vehicle) > 2.0 * lead_max;
        let boot = self.vehicle.autopilot_boot_ns;
        let mut r = match self.reference.filter(|r| !far(r)) {
            Some(r) => r,
            None => {
                self.reference_ns = now_ns;
                self.reference_boot_ns = boot;
                // Its speed along the way: the vehicle's, toward the target.
                let (dn, de) = (target.north - vehicle.north, target.east - vehicle.east);
                let d = dn.hypot(de);
                let along = if d > 1e-3 {
                    (v.north * dn + v.east * de) / d
                } else {
                    0.0
                };
                Along::new(vehicle, along)
            }
        };
        // The point moves at the planner's speed in the autopilot's own time, the time its
        // physics and its reported velocities are in (a SITL's clock ran at 45 to 99 % of
        // ours here); by the mission clock until the autopilot's stamps come.
        let dt = match (boot, self.reference_boot_ns) {
            (Some(b), Some(b0)) if b >= b0 => b - b0,
            _ => now_ns.saturating_sub(self.reference_ns),
        } as f64
            / 1e9;
        let dt = dt.min(0.25);
        self.reference_ns = now_ns;
        self.reference_boot_ns = boot;
        // Full speed while the vehicle keeps up (PX4 trails the point by a metre or so:
        // its loop and the telemetry's age), slower beyond half the lead limit, stopping
        // (at the acceleration limit) from the limit on.
        let lead = r.position.horizontal_distance(&vehicle);
        let pace = ((lead_max - lead) / (lead_max / 2.0)).clamp(0.0, 1.0);
        let limits = motion::Limits {
            speed_xy: speed,
            climb: 2.0,
            descend: 1.0,
            accel: self.cfg.offboard_accel_m_s2,
        };
        if dt > 0.0 {
            r.step(dt, target, &limits, pace);
        }
        self.reference = Some(r);
        let local = self.vehicle.to_px4_local(&r.position);
        let mut mask = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
        if yaw.is_nan() {
            mask |= PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE;
        }
        let boot = self.boot_ns.unwrap_or(now_ns);
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: (now_ns.saturating_sub(boot) / 1_000_000) as u32,
            x: local.north as f32,
            y: local.east as f32,
            z: local.down as f32,
            vx: r.velocity.north as f32,
            vy: r.velocity.east as f32,
            vz: r.velocity.down as f32,
            afx: r.acceleration.north as f32,
            afy: r.acceleration.east as f32,
            afz: r.acceleration.down as f32,
            yaw: if yaw.is_nan() { 0.0 } else { yaw },
            type_mask: mask,
            target_system: self.cfg.target_system,
            target_component: self.cfg.target_component,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        })
    }
}
