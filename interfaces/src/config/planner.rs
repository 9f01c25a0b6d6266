//! `[planner]`: the planner service.

use super::section::{Section, section, within};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Which router services ROIs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RouterKind {
    /// Nearest neighbour.
    Nn,
    /// The paper's LIG (Algorithm 1).
    Lig,
    /// Incremental insertion plus local search (near-optimal); `ours` in configurations
    /// written before it had a name.
    #[default]
    #[serde(alias = "ours")]
    Insertion,
}

impl RouterKind {
    /// The name a configuration and the benchmarks' tables give it.
    pub fn name(self) -> &'static str {
        match self {
            RouterKind::Nn => "nn",
            RouterKind::Lig => "lig",
            RouterKind::Insertion => "insertion",
        }
    }
}

section! {
    /// `[planner]`: the planner service.
    pub struct PlannerConfig {
        /// `nn`, `lig` or `insertion`.
        pub router: RouterKind = RouterKind::Insertion,
        /// A waypoint or ROI counts as reached within this horizontal distance, m.
        pub acceptance_radius_m: f64 = 2.0,
        /// Sweep legs stop this far short of the fence, m.
        pub fence_margin_m: f64 = 2.0,
        /// An ROI at most this far outside the fence (a victim at the boundary, placed
        /// outside by a metre of localisation error) is flown to at the nearest point
        /// `fence_margin_m` inside it, where the camera still sees it; farther ones are
        /// refused. m; 0 refuses every ROI outside. (ROIs inside but closer to the fence
        /// than `fence_margin_m` are flown to at `fence_margin_m` inside too: the
        /// failsafe's stopping prediction on the approach would reach past the fence.)
        pub roi_fence_tolerance_m: f64 = 5.0,
        /// Arm, take off and start the sweep by itself once the vehicle is ready: for the
        /// simulation only. On the vehicle the mission starts on an operator's
        /// `sar mission start`, after the pre-flight checks pass.
        pub auto_start: bool = false,
        /// Charge the pre-flight check wants before a start, %.
        pub preflight_min_battery_percent: f64 = 50.0,
        /// The pre-flight check wants detections flowing (camera and detector up) on real
        /// frames: a camera still on its test pattern fails it.
        pub preflight_requires_detector: bool = true,
        /// The pre-flight check wants PX4's own failsafe parameters (`GF_ACTION`,
        /// `NAV_DLL_ACT`, …) consistent with `[failsafe]`, as the bridge read them: PX4
        /// is the backstop when the companion dies.
        pub require_px4_failsafes: bool = true,
        /// PX4's home may lie this far from the mission's (`[mission] scenario`'s `home`),
        /// m; farther, the start is refused with both named: the area is flown about
        /// PX4's home, so a vehicle on another field would fly the sweep there.
        pub home_max_offset_m: f64 = 10.0,
        /// A command to the vehicle with no result after this long is given up (and the
        /// mission logic decides again), s.
        pub command_timeout_s: f64 = 10.0,
        /// Where the planner keeps its progress (sweep index, serviced ROIs) across
        /// restarts; unset: `$SAR_STATE_DIR/planner.json`.
        pub state_path: Option<PathBuf> = None,
    }
}

impl Section for PlannerConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        within("acceptance_radius_m", self.acceptance_radius_m, 0.1, 50.0)?;
        within("command_timeout_s", self.command_timeout_s, 0.1, 120.0)?;
        within(
            "preflight_min_battery_percent",
            self.preflight_min_battery_percent,
            0.0,
            100.0,
        )?;
        if !(self.fence_margin_m >= 0.0 && self.fence_margin_m < 50.0) {
            return Err(("fence_margin_m".into(), "use 0 to 50 m".into()));
        }
        if !(self.roi_fence_tolerance_m >= 0.0 && self.roi_fence_tolerance_m <= 30.0) {
            return Err(("roi_fence_tolerance_m".into(), "use 0 to 30 m".into()));
        }
        within("home_max_offset_m", self.home_max_offset_m, 0.0, 1000.0)
    }
}
