//! `[failsafe]`: the mission's safety policy (the paper's section 3.2, and the rules a real
//! flight adds). The failsafe service applies it; the bridge checks PX4's own failsafe
//! parameters against it and keeps its fail-closed watchdogs by it.

use super::section::{Section, section, within};

section! {
    /// `[failsafe]`: the mission's safety policy.
    pub struct FailsafePolicy {
        /// A predicted breach (position plus stopping distance along the velocity) that
        /// ends farther than this past the fence returns home, m: the tolerance for GNSS
        /// noise and the braking estimate (the planner keeps its own legs inside the fence).
        pub geofence_margin_m: f64 = 2.0,
        /// Altitude ceiling above home, m (the margin applies below it too).
        pub ceiling_m: f64 = 120.0,
        /// Braking the stopping distance assumes, m/s² (below PX4's MPC_ACC_HOR of 3).
        pub stopping_decel_m_s2: f64 = 2.0,
        /// Reaction time the stopping distance adds (flown at the current speed), s.
        pub stopping_reaction_s: f64 = 0.3,
        /// No ground-station heartbeat for this long: Hold, s. Ground heartbeats come at
        /// 4 Hz from the telemetry link; with a MAVLink GCS alone (QGroundControl, 1 Hz)
        /// use 2.5 or more.
        pub link_loss_s: f64 = 0.8,
        /// Still lost this long after the Hold began: return home, s (the paper's 10 s).
        pub link_rth_s: f64 = 10.0,
        /// The link counts as back after heartbeats this long without a gap (hysteresis:
        /// a flapping link does not make the commands oscillate), s.
        pub link_regain_s: f64 = 2.0,
        /// When the link comes back during the return home: `false` keeps flying home (as
        /// PX4 does), `true` gives the vehicle back to the mission.
        pub link_back_resumes: bool = false,
        /// Battery warning, %.
        pub battery_warn_percent: f64 = 20.0,
        /// Battery auto-land, % (latched: never cancelled by a reading that bounces back).
        pub battery_land_percent: f64 = 15.0,
        /// A battery reading must cross a threshold by this much to count back, %.
        pub battery_hysteresis_percent: f64 = 1.0,
        /// The energy-to-home rule (off: only the paper's two battery thresholds).
        pub energy_to_home: bool = true,
        /// Charge to arrive home with above `battery_land_percent`, %: return home as soon
        /// as the charge left would not bring the vehicle home (climbing, flying and
        /// landing) before the auto-land threshold plus this reserve (energy to home).
        pub home_reserve_percent: f64 = 5.0,
        /// Speed of the way home the energy estimate assumes, m/s.
        pub return_speed_m_s: f64 = 5.0,
        /// Descent rate of the landing the energy estimate assumes, m/s.
        pub descent_speed_m_s: f64 = 1.0,
        /// The consumption rate is measured over this window before the energy rule acts, s.
        pub energy_window_s: f64 = 30.0,
        /// No setpoint or planner status for this long while the planner should be flying:
        /// Hold, s.
        pub planner_stale_s: f64 = 1.0,
        /// Hovering in the air with the mission paused (nobody driving: a pause no one
        /// resumed, a pilot's Hold left alone) this long: return home, s. A vehicle nobody
        /// drives must not hover until its battery is flat.
        pub pause_rth_s: f64 = 120.0,
        /// The supervisor gave up on the planner (or it is stale), or the vehicle is
        /// unheard, this long: return home, s.
        pub process_loss_rth_s: f64 = 10.0,
        /// Armed and flying at the last state, no vehicle state for this long (the bridge
        /// died) or the bridge reports PX4's link lost: Hold, s. The planner is not blamed
        /// for the silence that follows (it steps on vehicle states).
        pub vehicle_stale_s: f64 = 1.0,
        /// No detections for this long while sweeping (or the camera, detector or tracker
        /// given up): Warn, s.
        pub perception_loss_s: f64 = 5.0,
        /// Perception lost this long: return home (the mission cannot find anyone), s.
        pub perception_rth_s: f64 = 30.0,
        /// No 3-D GNSS fix: Hold at once (PX4 keeps altitude); still none after this long:
        /// Land, s.
        pub gps_land_s: f64 = 10.0,
        /// The failsafe publishes its state at least this often (the bridge's heartbeat), Hz.
        pub publish_hz: f64 = 10.0,
        /// Armed with no failsafe state for this long, the bridge holds by itself, s.
        pub failsafe_heartbeat_s: f64 = 0.5,
        /// Streaming offboard with a newest setpoint older than this, the bridge holds, s.
        pub setpoint_stale_s: f64 = 1.5,
        /// Offboard setpoints may stop this long before PX4 leaves offboard, s.
        pub offboard_loss_s: f64 = 1.0,
        /// The manifest names of the services the rules watch.
        pub planner_service: String = "planner".to_string(),
        pub perception_services: Vec<String> = vec!["camera".into(), "inference".into(), "tracker".into()],
    }
}

impl Section for FailsafePolicy {
    fn validate(&self) -> Result<(), (String, String)> {
        // Physical ranges: a value outside one (an `inf` timer, a margin of 1e300) would
        // switch a rule off without saying so.
        for (name, v, lo, hi) in [
            ("geofence_margin_m", self.geofence_margin_m, 0.0, 50.0),
            ("ceiling_m", self.ceiling_m, 2.0, 1000.0),
            ("stopping_decel_m_s2", self.stopping_decel_m_s2, 0.1, 20.0),
            ("stopping_reaction_s", self.stopping_reaction_s, 0.0, 5.0),
            ("link_loss_s", self.link_loss_s, 0.1, 60.0),
            ("link_rth_s", self.link_rth_s, 0.1, 600.0),
            ("link_regain_s", self.link_regain_s, 0.1, 60.0),
            ("battery_warn_percent", self.battery_warn_percent, 0.0, 100.0),
            ("battery_land_percent", self.battery_land_percent, 0.0, 100.0),
            (
                "battery_hysteresis_percent",
                self.battery_hysteresis_percent,
                0.0,
                10.0,
            ),
            ("home_reserve_percent", self.home_reserve_percent, 0.0, 50.0),
            ("return_speed_m_s", self.return_speed_m_s, 0.5, 30.0),
            ("descent_speed_m_s", self.descent_speed_m_s, 0.1, 10.0),
            ("energy_window_s", self.energy_window_s, 1.0, 600.0),
            ("planner_stale_s", self.planner_stale_s, 0.1, 60.0),
            ("pause_rth_s", self.pause_rth_s, 1.0, 3600.0),
            ("process_loss_rth_s", self.process_loss_rth_s, 0.1, 600.0),
            ("vehicle_stale_s", self.vehicle_stale_s, 0.1, 60.0),
            ("perception_loss_s", self.perception_loss_s, 0.1, 600.0),
            ("perception_rth_s", self.perception_rth_s, 0.1, 3600.0),
            ("gps_land_s", self.gps_land_s, 0.1, 600.0),
            ("publish_hz", self.publish_hz, 1.0, 100.0),
            ("failsafe_heartbeat_s", self.failsafe_heartbeat_s, 0.05, 10.0),
            ("setpoint_stale_s", self.setpoint_stale_s, 0.1, 10.0),
            // PX4's COM_OF_LOSS_T is 0 to 60 s.
            ("offboard_loss_s", self.offboard_loss_s, 0.1, 60.0),
        ] {
            within(name, v, lo, hi)?;
        }
        if !(0.0 < self.battery_land_percent
            && self.battery_land_percent < self.battery_warn_percent
            && self.battery_warn_percent < 100.0)
        {
            return Err((
                "battery_land_percent".into(),
                "needs 0 < battery_land_percent < battery_warn_percent < 100".into(),
            ));
        }
        if self.perception_rth_s < self.perception_loss_s {
            return Err((
                "perception_rth_s".into(),
                "must not be shorter than perception_loss_s".into(),
            ));
        }
        if 1.0 / self.publish_hz >= self.failsafe_heartbeat_s {
            return Err((
                "publish_hz".into(),
                format!(
                    "publishing every {:.2} s would let the bridge's {} s failsafe heartbeat lapse",
                    1.0 / self.publish_hz,
                    self.failsafe_heartbeat_s
                ),
            ));
        }
        Ok(())
    }
}
