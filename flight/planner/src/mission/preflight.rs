//! The pre-flight checks: what the vehicle lacks to start a mission, every failing check
//! named (an operator's start is refused with all of them).

use super::*;
use sar_interfaces::topics;

/// A distance for a message: metres, or kilometres when far.
fn distance_words(m: f64) -> String {
    if m >= 10_000.0 {
        format!("{:.0} km", m / 1000.0)
    } else {
        format!("{m:.1} m")
    }
}
/// A deadline for a message: "1.5 s".
fn seconds_words(ns: u64) -> String {
    format!("{} s", ns as f64 / 1e9)
}

impl Mission {
    /// What the vehicle lacks to start a mission now: every failing pre-flight check, named.
    pub fn preflight(&self, now_ns: u64) -> Vec<String> {
        let mut failed = Vec::new();
        let Some(v) = self.vehicle else {
            return vec!["no vehicle state from the bridge".into()];
        };
        let fresh = |topic: &str, heard: Option<u64>| self.deadlines.fresh(topic, heard, now_ns);
        let words = |topic: &str| seconds_words(self.deadlines.of(topic));
        if v.link != LinkStatus::Connected {
            failed.push(format!("autopilot link {:?}", v.link));
        }
        if !v.clock_synced {
            failed.push("autopilot clock not time-synced".into());
        }
        if !v.gps_fix.is_3d() {
            failed.push(format!("GNSS {:?}, a 3-D fix is needed", v.gps_fix));
        }
        // A NaN reading fails too.
        let charged = (v.battery_percent as f64).total_cmp(&self.cfg.preflight_min_battery_percent);
        if v.battery_percent.is_nan() || charged == std::cmp::Ordering::Less {
            failed.push(format!(
                "battery {:.0} %, {} % needed to start",
                v.battery_percent, self.cfg.preflight_min_battery_percent
            ));
        }
        if !v.home_valid {
            failed.push("home not set".into());
        } else {
            let off_m = sar_interfaces::geo::surface_distance_m(&self.home, &v.home);
            // A NaN home is refused too.
            if off_m.is_nan() || off_m > self.cfg.home_max_offset_m {
                failed.push(format!(
                    "PX4's home ({:.6}, {:.6}) is {} from the mission's home ({:.6}, {:.6}), more than \
                     planner.home_max_offset_m = {} m: the vehicle is not where the mission is",
                    v.home.lat_deg,
                    v.home.lon_deg,
                    distance_words(off_m),
                    self.home.lat_deg,
                    self.home.lon_deg,
                    self.cfg.home_max_offset_m
                ));
            }
            // A launch point on the fence's edge is a start, whichever side of the line
            // GNSS puts the vehicle at rest: up to fence_margin_m outside.
            let p = [v.position_ned.north, v.position_ned.east];
            let outside_m = if self.fence.contains(p) {
                0.0
            } else {
                self.fence.polygon.distance_to_boundary(p)
            };
            if outside_m.is_nan() || outside_m > self.cfg.fence_margin_m {
                failed.push(format!(
                    "the vehicle is {outside_m:.1} m outside the geofence (a start takes at most \
                     planner.fence_margin_m = {} m)",
                    self.cfg.fence_margin_m
                ));
            }
        }
        if self.sweep.is_empty() {
            failed.push("the fence holds no sweep".into());
        }
        if !fresh(topics::FAILSAFE_STATE, self.failsafe_heard_ns) {
            failed.push(format!(
                "no failsafe state in the last {} (is sar-failsafe running?)",
                words(topics::FAILSAFE_STATE)
            ));
        } else if self.failsafe_action.overrides_planner() {
            failed.push("a failsafe action is in force".into());
        }
        if self.cfg.preflight_requires_detector {
            if !fresh(topics::DETECTIONS, self.detections_heard_ns) {
                failed.push(format!(
                    "no detections in the last {} (camera and detector running?)",
                    words(topics::DETECTIONS)
                ));
            } else if !matches!(
                self.detections_origin,
                FrameOrigin::Camera | FrameOrigin::Rendered
            ) {
                failed.push(format!(
                    "the camera streams {:?} frames, not real ones (camera.source?)",
                    self.detections_origin
                ));
            }
        }
        if self.cfg.require_px4_failsafes {
            let params = self
                .link
                .map(|l| (l.px4_params, px4_param_names(l.px4_params_bad)));
            match params {
                None | Some((Px4ParamCheck::Checking, _)) => {
                    failed.push("PX4's failsafe parameters not checked yet".into())
                }
                Some((Px4ParamCheck::Consistent, _)) => {}
                Some((Px4ParamCheck::Differs, names)) => failed.push(format!(
                    "PX4 failsafe parameters differ from [failsafe]: {} (set them in QGroundControl, \
                     or px4_bridge.set_failsafe_params = true)",
                    names.join(", ")
                )),
                Some((Px4ParamCheck::NoAnswer, names)) => failed.push(format!(
                    "PX4 never answered for its failsafe parameters {}",
                    names.join(", ")
                )),
            }
        }
        failed
    }
}
