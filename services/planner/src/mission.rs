//! The mission executive and re-router the planner process runs: arm, take off, sweep the
//! lawn-mower path, divert to ROIs as they are confirmed (SERVICE), come back to the
//! sweep where it was left, and return home at the end. Pure: fed vehicle states, ROI
//! snapshots and command results; time is the vehicle state's stamp.
//!
//! Invariants: every setpoint is inside the fence (ROIs outside are refused with a
//! reason); an ROI is serviced once; progress (sweep index, serviced ROIs) is all a
//! restarted planner needs to carry on where it stopped. The pilot and PX4 come first:
//! when the vehicle leaves offboard by a change the planner did not ask for, it pauses
//! and never asks for offboard again until an operator's `Resume`; while the failsafe
//! overrides it, it only waits (and carries on if the failsafe lets go of a Hold).

use crate::coverage::{CoverageParams, lawn_mower};
use crate::fence::Fence;
use crate::route::{Instance, Lig, NearestNeighbour, Ours, Router};
use sar_interfaces::config::{PlannerConfig, RouterKind};
use sar_interfaces::geo::{Point2, closest_on_segment};
use sar_interfaces::messages::*;
use sar_interfaces::scenario::Scenario;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// What survives a restart.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    pub sweep_index: usize,
    pub serviced: BTreeSet<u32>,
    /// The sweep has been flown to its end.
    pub sweep_done: bool,
    /// Return home has been commanded.
    pub returning: bool,
    /// Where the sweep was left for ROIs; it resumes here, so no strip goes unseen.
    pub resume_at: Option<Point2>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    WaitReady,
    Arm,
    Takeoff,
    StartOffboard,
    Flying,
    Return,
    Done,
}

/// What the planner wants published after a step.
#[derive(Debug, Default)]
pub struct Output {
    pub setpoint: Option<Setpoint>,
    pub command: Option<VehicleCommand>,
    /// Things worth a log line.
    pub notes: Vec<String>,
}

/// ROIs added by the ground are numbered from here, far above the tracker's.
pub const OPERATOR_ROI_BASE: u32 = 1_000_000;

pub struct Mission {
    cfg: PlannerConfig,
    fence: Fence,
    /// The mission's home (the scenario's): PX4's must be near it.
    home: GeoPoint,
    sweep: Vec<Point2>,
    altitude: f64,
    speed: f32,
    rois: BTreeMap<u32, Point2>,
    refused: BTreeSet<u32>,
    /// ROIs the ground added so far (their ids from [`OPERATOR_ROI_BASE`]).
    operator_rois: u32,
    pub progress: Progress,
    step: Step,
    vehicle: Option<VehicleState>,
    /// Current service order (ROI ids); for LIG, the batch being flown.
    route: Vec<u32>,
    ours: Ours,
    replan_us: f32,
    replans: u64,
    command_seq: u64,
    /// The command in flight: its sequence, kind and when it was sent (mission time).
    awaiting: Option<(u64, CommandKind, u64)>,
    retry_at_ns: u64,
    /// Why the planner paused (PX4 or the pilot took control, or an operator said so).
    paused: Option<String>,
    /// The failsafe overrides the planner now.
    overridden: bool,
    /// The vehicle has been seen in offboard since offboard was last requested.
    offboard_seen: bool,
    /// A Hold to send for an operator's pause.
    pause_hold: bool,
    /// Offboard is to be asked for again (a failsafe override ended, or a resume), and
    /// when it was last asked for.
    resume_wanted: bool,
    offboard_asked_ns: Option<u64>,
    preflight_noted_ns: u64,
    /// An operator's `Start` (the mission starts only so unless `auto_start`).
    start_requested: bool,
    /// Mission time of the newest failsafe state and detections, for the pre-flight checks.
    failsafe_heard_ns: Option<u64>,
    detections_heard_ns: Option<u64>,
    /// Mission time the stack's own safety net last held the vehicle (a Hold sent with
    /// the failsafe's authority and accepted).
    stack_hold_ns: Option<u64>,
    /// Where the newest detections' frames came from.
    detections_origin: FrameOrigin,
    /// The bridge's newest link report (its check of PX4's failsafe parameters).
    link: Option<LinkReport>,
}

const RETRY_NS: u64 = 2_000_000_000;

/// A distance for a message: metres, or kilometres when far.
fn distance_words(m: f64) -> String {
    if m >= 10_000.0 {
        format!("{:.0} km", m / 1000.0)
    } else {
        format!("{m:.1} m")
    }
}
/// How long PX4 may take to report offboard after accepting it.
const OFFBOARD_GRACE_NS: u64 = 5_000_000_000;
/// A Hold that follows the stack's own hold within this long is that hold, not a pilot's.
const STACK_HOLD_GRACE_NS: u64 = 2_000_000_000;

impl Mission {
    pub fn new(scenario: &Scenario, cfg: PlannerConfig, progress: Progress) -> Self {
        let fence = Fence::with_clearance(scenario.fence(), cfg.fence_margin_m);
        let params = CoverageParams {
            altitude_m: scenario.flight.altitude_m,
            hfov_deg: scenario.camera.hfov_deg,
            side_overlap: scenario.camera.side_overlap,
            angle_rad: None,
            margin_m: cfg.fence_margin_m,
        };
        let sweep = lawn_mower(&fence, &params, [0.0, 0.0]).waypoints;
        let step = if progress.returning {
            Step::Return
        } else {
            Step::WaitReady
        };
        Self {
            fence,
            home: scenario.home,
            sweep,
            altitude: scenario.flight.altitude_m,
            speed: scenario.flight.speed_m_s as f32,
            rois: BTreeMap::new(),
            refused: BTreeSet::new(),
            operator_rois: 0,
            progress,
            step,
            vehicle: None,
            route: Vec::new(),
            ours: Ours::default(),
            replan_us: 0.0,
            replans: 0,
            command_seq: 0,
            awaiting: None,
            retry_at_ns: 0,
            paused: None,
            overridden: false,
            offboard_seen: false,
            pause_hold: false,
            resume_wanted: false,
            offboard_asked_ns: None,
            preflight_noted_ns: 0,
            start_requested: false,
            failsafe_heard_ns: None,
            detections_heard_ns: None,
            stack_hold_ns: None,
            detections_origin: FrameOrigin::Unknown,
            link: None,
            cfg,
        }
    }

    pub fn sweep(&self) -> &[Point2] {
        &self.sweep
    }

    pub fn on_vehicle(&mut self, v: &VehicleState) {
        self.vehicle = Some(*v);
    }

    /// Takes the failsafe's decision: while it overrides, the planner waits.
    pub fn on_failsafe(&mut self, fs: &FailsafeState, now_ns: u64) {
        self.failsafe_heard_ns = Some(now_ns);
        let overrides = fs.action.overrides_planner();
        if self.overridden && !overrides && self.step == Step::Flying {
            // Its action was no pilot's choice: take the mission back.
            self.resume_wanted = true;
        }
        if overrides {
            // The mode changes that follow are the failsafe's, even if it lets go again
            // before the next vehicle state shows them (a Hold of a few milliseconds).
            self.offboard_seen = false;
        }
        if fs.action == FailsafeAction::Hold {
            // The stack's own Hold, known from the failsafe's state (kept for a planner
            // that subscribes late) even when the bridge's result of it came too early.
            self.stack_hold_ns = Some(now_ns);
        }
        self.overridden = overrides;
    }

    pub fn on_detections(&mut self, origin: FrameOrigin, now_ns: u64) {
        self.detections_heard_ns = Some(now_ns);
        self.detections_origin = origin;
    }

    pub fn on_link(&mut self, report: &LinkReport) {
        self.link = Some(*report);
    }

    /// What the vehicle lacks to start a mission now: every failing pre-flight check, named.
    pub fn preflight(&self, now_ns: u64) -> Vec<String> {
        let mut failed = Vec::new();
        let Some(v) = self.vehicle else {
            return vec!["no vehicle state from the bridge".into()];
        };
        let fresh = |t: Option<u64>, limit_s: f64| {
            t.is_some_and(|t| now_ns.saturating_sub(t) as f64 <= limit_s * 1e9)
        };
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
        if !fresh(self.failsafe_heard_ns, 1.0) {
            failed.push("no failsafe state in the last second (is sar-failsafe running?)".into());
        } else if self.overridden {
            failed.push("a failsafe action is in force".into());
        }
        if self.cfg.preflight_requires_detector {
            if !fresh(self.detections_heard_ns, 2.0) {
                failed.push("no detections in the last 2 s (camera and detector running?)".into());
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
            MissionCommandKind::Resume => match self.paused.take() {
                Some(why) => {
                    self.retry_at_ns = 0;
                    self.resume_wanted = true;
                    self.offboard_asked_ns = None;
                    (true, format!("resuming (paused: {why})"))
                }
                None => (false, "resume ignored: not paused".to_string()),
            },
            MissionCommandKind::AddRoi => {
                let p = [c.target.north, c.target.east];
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
                } else {
                    self.operator_rois += 1;
                    let id = OPERATOR_ROI_BASE + self.operator_rois;
                    self.rois.insert(id, p);
                    (
                        true,
                        format!(
                            "ROI {id} added at ({:.1}, {:.1}) m: it is in the route",
                            p[0], p[1]
                        ),
                    )
                }
            }
            MissionCommandKind::Pause => {
                if self.step == Step::Flying && self.paused.is_none() {
                    self.paused = Some("an operator paused".into());
                    self.pause_hold = true;
                    (true, "paused by an operator: holding".to_string())
                } else {
                    (false, "pause ignored: not flying the mission".to_string())
                }
            }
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
    fn service_point(&self, p: Point2) -> Result<Point2, f64> {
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

    pub fn on_result(&mut self, r: &CommandResult) -> Vec<String> {
        if r.source == CommandSource::Failsafe
            && r.outcome == CommandOutcome::Accepted
            && r.kind == CommandKind::Hold
        {
            // The stack's own safety net held the vehicle (the bridge's watchdog, or the
            // failsafe), perhaps before this planner (restarted) took its first step: no
            // pilot's choice, so the mission takes it back once it lets go.
            self.stack_hold_ns = Some(r.stamp_ns);
            if self.step == Step::Flying {
                self.offboard_seen = false;
                self.resume_wanted = true;
            }
        }
        let Some((seq, kind, _)) = self.awaiting else {
            return vec![];
        };
        if r.sequence != seq || r.source != CommandSource::Planner {
            return vec![];
        }
        self.awaiting = None;
        if r.outcome == CommandOutcome::Accepted {
            self.step = match kind {
                CommandKind::Arm => Step::Takeoff,
                CommandKind::Takeoff => Step::StartOffboard,
                CommandKind::StartOffboard => {
                    self.offboard_seen = false;
                    Step::Flying
                }
                CommandKind::ReturnToLaunch => Step::Return,
                _ => self.step,
            };
            // Takeoff is accepted at once; offboard waits until the vehicle is up.
            vec![format!("{kind:?} accepted")]
        } else {
            let now = self.vehicle.map(|v| v.stamp_ns).unwrap_or(0);
            self.retry_at_ns = now + RETRY_NS;
            vec![format!(
                "{kind:?} {:?} (MAV_RESULT {}); retrying in 2 s",
                r.outcome, r.mav_result
            )]
        }
    }

    fn pending(&self) -> Vec<u32> {
        self.rois
            .keys()
            .copied()
            .filter(|id| !self.progress.serviced.contains(id))
            .collect()
    }

    fn command(&mut self, kind: CommandKind, now: u64) -> VehicleCommand {
        self.command_seq += 1;
        self.awaiting = Some((self.command_seq, kind, now));
        VehicleCommand {
            stamp_ns: now,
            sequence: self.command_seq,
            kind,
            source: CommandSource::Planner,
            altitude_m: self.altitude as f32,
        }
    }

    /// Where to fly now to reach `target` inside the fence: straight there when the way is
    /// clear, else the first bend of the fence's path (a reflex corner, at the fence's
    /// clearance) not already reached. A straight line to an ROI or back to the sweep
    /// would cut across a concave fence's notch.
    fn toward(&self, target: Point2) -> Point2 {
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

    fn setpoint(&self, target: Point2, purpose: SetpointPurpose, roi_id: u32, now: u64) -> Setpoint {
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
    fn point_on_leg(&self, pos: Point2) -> Option<Point2> {
        let i = self.progress.sweep_index;
        let (a, b) = (self.sweep.get(i.checked_sub(1)?)?, self.sweep.get(i)?);
        Some(closest_on_segment(pos, *a, *b))
    }

    /// Re-routes the pending ROIs from `pos`, ending at the sweep resume point.
    fn replan(&mut self, pos: Point2) {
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
            RouterKind::Ours => {
                let ids: Vec<u64> = pending.iter().map(|&i| i as u64).collect();
                self.ours.replan(&inst, &ids)
            }
        };
        self.replan_us = t0.elapsed().as_secs_f32() * 1e6;
        self.replans += 1;
        self.route = order.into_iter().map(|k| pending[k]).collect();
    }

    /// One decision at the time of the latest vehicle state.
    pub fn step(&mut self) -> Output {
        let mut out = Output::default();
        let Some(v) = self.vehicle else { return out };
        let now = v.stamp_ns;
        let pos = [v.position_ned.north, v.position_ned.east];
        // A command nobody answers (a bridge that restarted, a lost result) is given up
        // after `command_timeout_s`, so the mission never waits forever.
        if let Some((seq, kind, sent)) = self.awaiting
            && now.saturating_sub(sent) as f64 > self.cfg.command_timeout_s * 1e9
        {
            self.awaiting = None;
            self.retry_at_ns = now;
            out.notes.push(format!(
                "{kind:?} (sequence {seq}) got no result in {} s: given up, deciding again",
                self.cfg.command_timeout_s
            ));
        }
        let can_send = self.awaiting.is_none() && now >= self.retry_at_ns;
        // A restarted planner finds the vehicle already flying offboard: carry on. Flying
        // in another mode, it was not ours to take: pause until an operator resumes.
        if matches!(self.step, Step::WaitReady) && v.armed && v.landed_state == LandedState::InAir {
            // The stack's own Hold (the failsafe saw the old planner go silent before this
            // one's first step) is no pilot's choice either: carry on once it lets go.
            let stacks_hold = v.flight_mode == FlightMode::Hold && self.stack_held(now);
            if v.flight_mode == FlightMode::Offboard || stacks_hold {
                out.notes.push(format!(
                    "vehicle already flying {}: resuming at sweep waypoint {}",
                    if stacks_hold {
                        "in the stack's own Hold"
                    } else {
                        "offboard"
                    },
                    self.progress.sweep_index
                ));
                self.resume_wanted |= stacks_hold;
            } else if !self.progress.returning {
                self.paused = Some(format!("found the vehicle flying in {:?}", v.flight_mode));
                out.notes.push(format!(
                    "vehicle already flying in {:?}: paused, waiting for a resume",
                    v.flight_mode
                ));
            }
            if !self.progress.returning {
                self.step = Step::Flying;
                self.offboard_seen = v.flight_mode == FlightMode::Offboard || stacks_hold;
            }
        }
        // Landed and disarmed mid-mission (the failsafe or the pilot brought it down):
        // the flight is over, and nothing here takes off again.
        if matches!(self.step, Step::Flying) && !v.armed && v.landed_state == LandedState::OnGround {
            self.step = Step::Done;
            out.notes.push(format!(
                "landed and disarmed while {}: mission ended",
                if self.overridden {
                    "the failsafe had the vehicle".to_string()
                } else {
                    format!("paused ({})", self.paused.as_deref().unwrap_or(""))
                }
            ));
            return out;
        }
        match self.step {
            Step::WaitReady => {
                // A heartbeat (the mode), home and a 3D fix: the autopilot is fully heard.
                let ready = v.link == LinkStatus::Connected
                    && v.home_valid
                    && v.flight_mode != FlightMode::Unknown
                    && v.gps_fix.is_3d();
                // Auto-start (simulation) goes through the same pre-flight checks.
                let checks_pass = self.start_requested
                    || (self.cfg.auto_start && {
                        let failed = self.preflight(now);
                        if !failed.is_empty() && now >= self.preflight_noted_ns {
                            self.preflight_noted_ns = now + 10_000_000_000;
                            out.notes
                                .push(format!("auto-start waits for: {}", failed.join("; ")));
                        }
                        failed.is_empty()
                    });
                if ready && checks_pass && !self.progress.sweep_done {
                    self.step = if v.armed { Step::Takeoff } else { Step::Arm };
                }
            }
            Step::Arm if can_send => out.command = Some(self.command(CommandKind::Arm, now)),
            Step::Takeoff if can_send => out.command = Some(self.command(CommandKind::Takeoff, now)),
            Step::StartOffboard => {
                // Stream where to go first, and ask for offboard once at altitude.
                let first = self.sweep.get(self.progress.sweep_index).copied().unwrap_or(pos);
                out.setpoint = Some(self.setpoint(first, SetpointPurpose::Sweep, 0, now));
                let up =
                    (v.position_ned.down + self.altitude).abs() < 1.5 && v.flight_mode == FlightMode::Hold;
                if up && can_send {
                    out.command = Some(self.command(CommandKind::StartOffboard, now));
                }
            }
            Step::Flying => self.fly(&v, pos, now, &mut out),
            Step::Return if !v.armed && v.landed_state == LandedState::OnGround => {
                self.step = Step::Done;
                out.notes.push("landed at home: mission complete".into());
            }
            _ => {}
        }
        out
    }

    /// Whether the planner may drive the vehicle now; if not, what it does instead.
    /// Whether the stack itself (the failsafe, the bridge's watchdog) held the vehicle
    /// lately: a Hold that is no pilot's choice.
    fn stack_held(&self, now: u64) -> bool {
        self.stack_hold_ns
            .is_some_and(|t| now.saturating_sub(t) <= STACK_HOLD_GRACE_NS)
    }

    fn in_control(&mut self, v: &VehicleState, now: u64, out: &mut Output) -> bool {
        let can_send = self.awaiting.is_none() && now >= self.retry_at_ns;
        if self.pause_hold && can_send {
            self.pause_hold = false;
            out.command = Some(self.command(CommandKind::Hold, now));
            return false;
        }
        if self.overridden {
            // The failsafe has it; if it lets go of a Hold, offboard is asked for again
            // below (its Hold is no pilot's choice).
            self.offboard_seen = false;
            return false;
        }
        if self.paused.is_some() {
            return false;
        }
        if v.flight_mode == FlightMode::Offboard {
            self.offboard_seen = true;
            self.resume_wanted = false;
            return true;
        }
        if v.flight_mode == FlightMode::Unknown {
            // No mode heard (a bridge that restarted): no one changed anything.
            return true;
        }
        let stack_held = self.stack_held(now);
        if self.offboard_seen && (self.resume_wanted || (stack_held && v.flight_mode == FlightMode::Hold)) {
            self.resume_wanted = true;
            // The failsafe's override just ended: the mode it left is its own, not a
            // pilot's (the planner may have taken offboard back in between, restarting).
            self.offboard_seen = false;
        }
        if self.offboard_seen {
            // Left offboard by a change nobody here asked for: PX4's own failsafe, the
            // pilot's RC switch, QGroundControl. It is theirs now.
            let why = format!("PX4 switched to {:?}", v.flight_mode);
            out.notes.push(format!("paused: {why}; waiting for a resume"));
            self.paused = Some(why);
            self.offboard_seen = false;
            return false;
        }
        // Not in offboard yet: after a failsafe override that ended, or a resume, ask for
        // it (again only if PX4 has not switched within OFFBOARD_GRACE_NS).
        let asked_long_ago = self
            .offboard_asked_ns
            .is_none_or(|t| now.saturating_sub(t) > OFFBOARD_GRACE_NS);
        let flying = v.armed && v.landed_state == LandedState::InAir;
        if self.resume_wanted && can_send && asked_long_ago && flying {
            out.notes
                .push(format!("asking for offboard (vehicle in {:?})", v.flight_mode));
            out.command = Some(self.command(CommandKind::StartOffboard, now));
            self.offboard_asked_ns = Some(now);
        }
        // Setpoints stream meanwhile (the bridge primes offboard with them).
        true
    }

    fn fly(&mut self, v: &VehicleState, pos: Point2, now: u64, out: &mut Output) {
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
                if self.awaiting.is_none() && now >= self.retry_at_ns {
                    self.progress.returning = true;
                    out.command = Some(self.command(CommandKind::ReturnToLaunch, now));
                }
            }
        }
    }

    pub fn status(&self) -> PlannerStatus {
        let v = self.vehicle.unwrap_or_default();
        let mode = match self.step {
            Step::Flying if self.overridden => PlannerMode::Overridden,
            Step::Flying if self.paused.is_some() => PlannerMode::Paused,
            Step::WaitReady => PlannerMode::Idle,
            Step::Arm | Step::Takeoff | Step::StartOffboard => PlannerMode::Launch,
            Step::Flying if !self.route.is_empty() => PlannerMode::Service,
            Step::Flying => PlannerMode::Sweep,
            Step::Return => PlannerMode::Return,
            Step::Done => PlannerMode::Done,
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

    /// How many times the pending ROIs were routed.
    pub fn replans(&self) -> u64 {
        self.replans
    }

    pub fn done(&self) -> bool {
        self.step == Step::Done
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::Vector;

    /// The simulation's settings: starts by itself once the checks pass.
    fn auto() -> PlannerConfig {
        PlannerConfig {
            auto_start: true,
            preflight_requires_detector: false,
            require_px4_failsafes: false,
            ..Default::default()
        }
    }

    fn nominal() -> FailsafeState {
        FailsafeState::default()
    }

    fn vehicle(north: f64, east: f64, mode: FlightMode, t: u64) -> VehicleState {
        VehicleState {
            stamp_ns: t,
            position_ned: Ned::new(north, east, -40.0),
            armed: true,
            home_valid: true,
            home: Scenario::paper_default().home,
            clock_synced: true,
            battery_percent: 80.0,
            flight_mode: mode,
            link: LinkStatus::Connected,
            gps_fix: GpsFix::Fix3d,
            landed_state: LandedState::InAir,
            ..Default::default()
        }
    }

    fn rois(list: &[(u32, f64, f64)]) -> RoiArray {
        let mut a = RoiArray::default();
        for &(id, n, e) in list {
            a.items
                .push(Roi {
                    id,
                    state: RoiState::Confirmed,
                    position_ned: Ned::new(n, e, 0.0),
                    ..Default::default()
                })
                .unwrap();
        }
        a
    }

    /// Flies the mission kinematically: jump to each setpoint.
    fn fly(m: &mut Mission, steps: usize) -> Vec<Setpoint> {
        let mut sps = Vec::new();
        let mut pos = [0.0, 0.0];
        for t in 0..steps {
            m.on_vehicle(&vehicle(
                pos[0],
                pos[1],
                FlightMode::Offboard,
                t as u64 * 1_000_000,
            ));
            let out = m.step();
            if let Some(sp) = out.setpoint {
                pos = [sp.position.north, sp.position.east];
                sps.push(sp);
            }
        }
        sps
    }

    #[test]
    fn in_a_concave_fence_every_leg_to_an_roi_and_back_stays_inside_and_off_the_corner() {
        let mut s = Scenario::paper_default();
        // `sar bench mission`'s generated 7: the north-east quarter cut out. Flown straight,
        // the way from the east arm to a victim in the north arm crosses the notch.
        let ell = vec![
            [-20.0, -20.0],
            [219.0, -20.0],
            [219.0, 160.0],
            [99.5, 160.0],
            [99.5, 340.0],
            [-20.0, 340.0],
        ];
        s.geofence.polygon = Some(ell.clone());
        s.geofence.latlon = None;
        let mut m = Mission::new(&s, auto(), Progress::default());
        let mut sps = fly(&mut m, 300);
        // The vehicle is in the east arm by now; a victim appears in the north arm.
        assert!(m.on_rois(&rois(&[(1, 200.0, 40.0), (2, 60.0, 330.0)])).is_empty());
        let last = sps.last().unwrap().position;
        let mut pos = [last.north, last.east];
        for t in 300..3000u64 {
            m.on_vehicle(&vehicle(pos[0], pos[1], FlightMode::Offboard, t * 1_000_000));
            if let Some(sp) = m.step().setpoint {
                pos = [sp.position.north, sp.position.east];
                sps.push(sp);
            }
        }
        assert_eq!(m.progress.serviced, BTreeSet::from([1, 2]));
        assert!(m.progress.sweep_done);
        let poly = sar_interfaces::geo::Polygon::new(ell);
        let plain = Fence::new(poly.clone());
        let corner = [99.5, 160.0];
        for w in sps.windows(2) {
            let (a, b) = (
                [w[0].position.north, w[0].position.east],
                [w[1].position.north, w[1].position.east],
            );
            assert!(plain.visible(a, b), "{a:?} -> {b:?} leaves the fence");
            let d = sar_interfaces::geo::point_segment_distance(corner, a, b);
            assert!(
                d >= 1.99,
                "{a:?} -> {b:?} passes {d:.2} m from the notch's corner"
            );
        }
    }

    #[test]
    fn an_roi_just_outside_the_fence_is_flown_to_from_inside_it() {
        let s = Scenario::paper_default();
        let mut m = Mission::new(&s, auto(), Progress::default());
        // The fence's south edge is north = 0: a victim on it, placed a metre outside.
        let notes = m.on_rois(&rois(&[(1, -1.2, 300.0), (2, -6.0, 200.0)]));
        assert!(
            notes[0].contains("ROI 1") && notes[0].contains("flown to (2.0, 300.0)"),
            "{notes:?}"
        );
        assert!(
            notes[1].contains("refusing ROI 2") && notes[1].contains("outside the geofence by 6.0 m"),
            "{notes:?}"
        );
        let sps = fly(&mut m, 400);
        let service: Vec<&Setpoint> = sps
            .iter()
            .filter(|s| s.purpose == SetpointPurpose::ServiceRoi)
            .collect();
        assert!(service.iter().all(|s| s.roi_id == 1), "{service:?}");
        let p = service.first().expect("ROI 1 serviced").position;
        assert!(
            s.fence().contains([p.north, p.east]) && (p.north - 2.0).abs() < 1e-9,
            "{p:?}"
        );
    }

    #[test]
    fn sweeps_services_rois_and_resumes_the_sweep_then_returns() {
        let s = Scenario::paper_default();
        let mut m = Mission::new(&s, auto(), Progress::default());
        assert!(
            m.on_rois(&rois(&[(1, 100.0, 300.0), (2, 110.0, 320.0)]))
                .is_empty()
        );
        let notes = m.on_rois(&rois(&[(3, 500.0, 100.0)]));
        assert!(
            notes[0].contains("ROI 3") && notes[0].contains("outside the geofence"),
            "{notes:?}"
        );
        let sps = fly(&mut m, 400);
        let serviced: Vec<u32> = sps
            .iter()
            .filter(|s| s.purpose == SetpointPurpose::ServiceRoi)
            .map(|s| s.roi_id)
            .collect();
        assert!(serviced.contains(&1) && serviced.contains(&2) && !serviced.contains(&3));
        assert_eq!(m.progress.serviced, BTreeSet::from([1, 2]));
        assert!(m.progress.sweep_done, "the whole sweep was flown");
        for sp in &sps {
            assert!(m.fence.contains([sp.position.north, sp.position.east]), "{sp:?}");
        }
        assert!(m.progress.returning);
        // After servicing, the sweep resumed where it was left.
        let first_service = sps
            .iter()
            .position(|s| s.purpose == SetpointPurpose::ServiceRoi)
            .unwrap();
        // Left before the first waypoint (no leg flown yet), the sweep goes on there.
        let left_at = if first_service == 0 {
            let w = m.sweep[0];
            Ned::new(w[0], w[1], -40.0)
        } else {
            sps[first_service - 1].position
        };
        let back = sps[first_service..]
            .iter()
            .find(|s| s.purpose == SetpointPurpose::Sweep)
            .unwrap()
            .position;
        assert!(
            back.horizontal_distance(&left_at) < 10.0,
            "left the sweep at {left_at:?}, came back at {back:?}"
        );
    }

    #[test]
    fn the_sweep_is_resumed_on_its_leg_not_where_px4_drifted_past_the_fence() {
        let s = Scenario::paper_default();
        let mut m = Mission::new(&s, auto(), Progress::default());
        let corner = m.sweep[2];
        let mut t = 0u64;
        let mut pos = [0.0, 0.0];
        // Flown to the first leg's end; the east edge's short leg is next.
        while m.progress.sweep_index < 2 {
            t += 1;
            m.on_vehicle(&vehicle(pos[0], pos[1], FlightMode::Offboard, t * 1_000_000));
            let sp = m.step().setpoint.expect("sweeping");
            pos = [sp.position.north, sp.position.east];
        }
        // As a real PX4 flew it: on the leg along the east edge, 0.6 m outside the fence,
        // when a victim 12 m inside is confirmed.
        let drifted = [corner[0] - 0.9, s.fence().bounds().1[1] + 0.6];
        assert!(!s.fence().contains(drifted));
        assert!(
            m.on_rois(&rois(&[(4, corner[0] - 1.8, corner[1] - 11.7)]))
                .is_empty()
        );
        let mut sps = Vec::new();
        pos = drifted;
        for _ in 0..20 {
            t += 1;
            m.on_vehicle(&vehicle(pos[0], pos[1], FlightMode::Offboard, t * 1_000_000));
            let sp = m.step().setpoint.expect("flying");
            pos = [sp.position.north, sp.position.east];
            sps.push(sp);
        }
        assert!(m.progress.serviced.contains(&4));
        for sp in &sps {
            assert!(
                s.fence().contains([sp.position.north, sp.position.east]),
                "{sp:?}"
            );
        }
        let back = sps
            .iter()
            .skip_while(|sp| sp.purpose != SetpointPurpose::ServiceRoi)
            .find(|sp| sp.purpose == SetpointPurpose::Sweep)
            .expect("the sweep resumed")
            .position;
        // On the leg, level with where it was left.
        assert!(
            (back.east - corner[1]).abs() < 1e-9 && (back.north - drifted[0]).abs() < 1e-9,
            "{back:?}"
        );
    }

    #[test]
    fn a_command_without_a_result_is_given_up_and_sent_again() {
        let s = Scenario::paper_default();
        let cfg = PlannerConfig {
            command_timeout_s: 3.0,
            ..auto()
        };
        let mut m = Mission::new(&s, cfg, Progress::default());
        let on_ground = |t: u64| VehicleState {
            armed: false,
            flight_mode: FlightMode::Hold,
            landed_state: LandedState::OnGround,
            ..vehicle(0.0, 0.0, FlightMode::Hold, t)
        };
        const S: u64 = 1_000_000_000;
        m.on_vehicle(&on_ground(0));
        m.on_failsafe(&nominal(), 0);
        m.step();
        m.on_vehicle(&on_ground(S / 10));
        let first = m.step().command.expect("arm is sent");
        assert_eq!(first.kind, CommandKind::Arm);
        // No result: nothing else is sent while the command is in flight...
        for t in 1..=30 {
            m.on_vehicle(&on_ground(S / 10 + t * S / 10));
            assert!(m.step().command.is_none(), "sent again at {t}/10 s");
        }
        // ...and after the timeout it is given up and sent again with a new sequence.
        m.on_vehicle(&on_ground(S / 10 + 31 * S / 10));
        let out = m.step();
        assert!(
            out.notes.iter().any(|n| n.contains("no result")),
            "{:?}",
            out.notes
        );
        let again = out.command.expect("arm is sent again");
        assert_eq!(again.kind, CommandKind::Arm);
        assert!(again.sequence > first.sequence);
    }

    #[test]
    fn a_restarted_planner_carries_on_from_its_progress() {
        let s = Scenario::paper_default();
        let progress = Progress {
            sweep_index: 5,
            serviced: BTreeSet::from([1]),
            ..Default::default()
        };
        let mut m = Mission::new(&s, auto(), progress);
        m.on_rois(&rois(&[(1, 100.0, 300.0), (2, 50.0, 50.0)]));
        m.on_vehicle(&vehicle(0.0, 0.0, FlightMode::Offboard, 0));
        let out = m.step();
        assert!(
            out.notes.iter().any(|n| n.contains("resuming")),
            "{:?}",
            out.notes
        );
        let sp = out.setpoint.unwrap();
        assert_eq!(sp.roi_id, 2, "ROI 1 was serviced before the restart");
        assert_eq!(m.status().sweep_index, 5);
        assert_eq!(m.status().serviced_roi_ids.as_slice(), &[1]);
    }

    #[test]
    fn arms_takes_off_and_starts_offboard_in_order() {
        let s = Scenario::paper_default();
        let mut m = Mission::new(&s, auto(), Progress::default());
        let mut v = vehicle(0.0, 0.0, FlightMode::Hold, 0);
        v.armed = false;
        v.position_ned.down = 0.0;
        v.landed_state = LandedState::OnGround;
        m.on_vehicle(&v);
        assert!(m.step().command.is_none(), "no failsafe heard yet: no start");
        m.on_failsafe(&nominal(), 0);
        assert!(m.step().command.is_none(), "first step only notices readiness");
        let arm = m.step().command.unwrap();
        assert_eq!(arm.kind, CommandKind::Arm);
        assert!(m.step().command.is_none(), "waits for the result");
        let ok = |c: &VehicleCommand| CommandResult {
            sequence: c.sequence,
            kind: c.kind,
            source: CommandSource::Planner,
            outcome: CommandOutcome::Accepted,
            ..Default::default()
        };
        m.on_result(&ok(&arm));
        let takeoff = m.step().command.unwrap();
        assert_eq!((takeoff.kind, takeoff.altitude_m), (CommandKind::Takeoff, 40.0));
        m.on_result(&ok(&takeoff));
        assert!(m.step().command.is_none(), "not at altitude yet");
        m.on_vehicle(&vehicle(0.0, 0.0, FlightMode::Hold, 1));
        let out = m.step();
        assert_eq!(out.command.unwrap().kind, CommandKind::StartOffboard);
        assert!(out.setpoint.is_some(), "a setpoint streams before offboard");
    }

    /// A mission flying its sweep in offboard, at t = 1 s.
    fn flying_mission() -> Mission {
        let s = Scenario::paper_default();
        let mut m = Mission::new(&s, auto(), Progress::default());
        m.on_failsafe(&nominal(), 0);
        m.on_vehicle(&vehicle(10.0, 10.0, FlightMode::Offboard, 1_000_000_000));
        assert!(m.step().setpoint.is_some());
        assert_eq!(m.status().mode, PlannerMode::Sweep);
        m
    }

    /// Steps once a second from `from_s` for `n` seconds in `mode`; every command sent.
    fn commands_over(m: &mut Mission, from_s: u64, n: u64, mode: FlightMode) -> Vec<CommandKind> {
        (from_s..from_s + n)
            .filter_map(|t| {
                m.on_vehicle(&vehicle(10.0, 10.0, mode, t * 1_000_000_000));
                m.step().command.map(|c| c.kind)
            })
            .collect()
    }

    #[test]
    fn a_failsafe_hold_over_before_the_next_state_is_no_pilots_switch() {
        let mut m = flying_mission();
        let hold = FailsafeState {
            action: FailsafeAction::Hold,
            ..Default::default()
        };
        m.on_failsafe(&hold, 2_000_000_000);
        m.on_failsafe(&nominal(), 2_010_000_000);
        let kinds = commands_over(&mut m, 2, 3, FlightMode::Hold);
        assert!(m.status().mode != PlannerMode::Paused, "{:?}", m.status().mode);
        assert!(kinds.contains(&CommandKind::StartOffboard), "{kinds:?}");
    }

    /// The bridge's result of the failsafe's Hold, at 45 s.
    fn failsafe_hold_accepted() -> CommandResult {
        CommandResult {
            stamp_ns: 45_000_000_000,
            kind: CommandKind::Hold,
            source: CommandSource::Failsafe,
            outcome: CommandOutcome::Accepted,
            ..Default::default()
        }
    }

    #[test]
    fn a_restarted_planner_that_finds_the_stacks_hold_takes_the_mission_back() {
        let s = Scenario::paper_default();
        let mut m = Mission::new(&s, auto(), Progress::default());
        // The bridge held with the failsafe's authority before this planner's first step.
        m.on_result(&failsafe_hold_accepted());
        m.on_failsafe(&nominal(), 45_000_000_000);
        m.on_vehicle(&vehicle(10.0, 10.0, FlightMode::Offboard, 45_010_000_000));
        m.step();
        let kinds = commands_over(&mut m, 46, 3, FlightMode::Hold);
        assert!(m.status().mode != PlannerMode::Paused, "{:?}", m.status().mode);
        assert!(kinds.contains(&CommandKind::StartOffboard), "{kinds:?}");
    }

    #[test]
    fn a_restarted_planner_whose_first_state_is_already_the_stacks_hold_takes_the_mission_back() {
        // Slower to start than the failsafe's stale limit: the vehicle is in the failsafe's
        // Hold at this planner's first step (seen in CI); a pilot's Hold is not. The stack's
        // Hold is known from the bridge's result, or from the failsafe's own state.
        for (stacks, via_failsafe_state, expect_paused) in
            [(true, false, false), (true, true, false), (false, false, true)]
        {
            let s = Scenario::paper_default();
            let mut m = Mission::new(&s, auto(), Progress::default());
            if via_failsafe_state {
                m.on_failsafe(
                    &FailsafeState {
                        action: FailsafeAction::Hold,
                        reason: FailsafeReason::PlannerStale,
                        ..Default::default()
                    },
                    44_900_000_000,
                );
            } else if stacks {
                m.on_result(&failsafe_hold_accepted());
            }
            m.on_failsafe(&nominal(), 45_000_000_000);
            m.on_vehicle(&vehicle(10.0, 10.0, FlightMode::Hold, 45_010_000_000));
            let first = m.step();
            assert_eq!(
                first.notes.iter().any(|n| n.contains("resuming")),
                !expect_paused,
                "{:?}",
                first.notes
            );
            let mut kinds: Vec<CommandKind> = first.command.map(|c| c.kind).into_iter().collect();
            kinds.extend(commands_over(&mut m, 46, 3, FlightMode::Hold));
            assert_eq!(
                m.status().mode == PlannerMode::Paused,
                expect_paused,
                "{:?}",
                m.status().mode
            );
            assert_eq!(
                kinds.contains(&CommandKind::StartOffboard),
                !expect_paused,
                "{kinds:?}"
            );
        }
    }

    #[test]
    fn the_pilot_switching_mode_pauses_the_planner_until_a_resume() {
        let mut m = flying_mission();
        m.on_vehicle(&vehicle(10.0, 10.0, FlightMode::Position, 2_000_000_000));
        let out = m.step();
        assert!(
            out.notes
                .iter()
                .any(|n| n.contains("paused: PX4 switched to Position")),
            "{:?}",
            out.notes
        );
        assert!(out.setpoint.is_none() && out.command.is_none());
        assert_eq!(m.status().mode, PlannerMode::Paused);
        // A minute later it still has not asked for offboard (it used to after 6 s).
        assert_eq!(commands_over(&mut m, 3, 60, FlightMode::Position), vec![]);
        let r = m.on_mission_command(&MissionCommand {
            kind: MissionCommandKind::Resume,
            ..Default::default()
        });
        assert!(r.accepted && r.note.to_string().contains("resuming"), "{r:?}");
        assert_eq!(
            commands_over(&mut m, 63, 1, FlightMode::Position),
            vec![CommandKind::StartOffboard]
        );
    }

    #[test]
    fn px4s_own_return_home_is_not_undone() {
        let mut m = flying_mission();
        assert_eq!(commands_over(&mut m, 2, 120, FlightMode::ReturnToLaunch), vec![]);
        assert_eq!(m.status().mode, PlannerMode::Paused);
    }

    #[test]
    fn under_a_failsafe_hold_the_planner_waits_and_takes_over_when_it_ends() {
        let mut m = flying_mission();
        m.on_failsafe(
            &FailsafeState {
                action: FailsafeAction::Hold,
                ..Default::default()
            },
            2_000_000_000,
        );
        m.on_vehicle(&vehicle(10.0, 10.0, FlightMode::Hold, 2_000_000_000));
        let out = m.step();
        assert!(out.setpoint.is_none() && out.command.is_none());
        assert_eq!(m.status().mode, PlannerMode::Overridden);
        assert_eq!(commands_over(&mut m, 3, 20, FlightMode::Hold), vec![]);
        m.on_failsafe(&nominal(), 23_000_000_000);
        assert_eq!(
            commands_over(&mut m, 23, 1, FlightMode::Hold),
            vec![CommandKind::StartOffboard]
        );
        // Asked once; PX4 gets time to switch.
        assert_eq!(commands_over(&mut m, 24, 3, FlightMode::Hold), vec![]);
        assert_eq!(m.status().mode, PlannerMode::Sweep);
    }

    #[test]
    fn landed_by_the_failsafe_the_mission_ends() {
        let mut m = flying_mission();
        m.on_failsafe(
            &FailsafeState {
                action: FailsafeAction::Land,
                ..Default::default()
            },
            2_000_000_000,
        );
        let mut v = vehicle(10.0, 10.0, FlightMode::Land, 3_000_000_000);
        v.armed = false;
        v.landed_state = LandedState::OnGround;
        m.on_vehicle(&v);
        let out = m.step();
        assert!(
            out.notes.iter().any(|n| n.contains("mission ended")),
            "{:?}",
            out.notes
        );
        assert_eq!(m.status().mode, PlannerMode::Done);
    }

    #[test]
    fn a_launch_point_on_the_fence_edge_starts_and_a_px4_home_on_another_field_does_not() {
        let s = Scenario::paper_default();
        let m = |v: &VehicleState| {
            let mut m = Mission::new(&s, PlannerConfig::default(), Progress::default());
            m.on_vehicle(v);
            m.preflight(0)
        };
        let mut v = vehicle(0.0, 0.0, FlightMode::Hold, 0);
        v.armed = false;
        v.landed_state = LandedState::OnGround;
        v.position_ned.down = 0.0;
        // Home is the fence's corner; GNSS at rest puts the vehicle half a metre outside.
        v.position_ned.north = -0.5;
        v.position_ned.east = -0.4;
        let failed = m(&v);
        assert!(!failed.iter().any(|f| f.contains("geofence")), "{failed:?}");
        // Three metres outside is no launch point on the edge.
        v.position_ned.north = -3.0;
        let failed = m(&v);
        assert!(
            failed.iter().any(|f| f.contains("3.0 m outside the geofence")),
            "{failed:?}"
        );
        // PX4's home where SIH starts by default, 6,000 km from the mission's.
        v.position_ned.north = 0.0;
        v.home = GeoPoint {
            lat_deg: 45.467,
            lon_deg: -73.758,
            alt_m: 30.0,
        };
        let failed = m(&v);
        let home = failed
            .iter()
            .find(|f| f.contains("PX4's home"))
            .unwrap_or_else(|| panic!("{failed:?}"));
        assert!(
            home.contains("(45.467000, -73.758000)")
                && home.contains("(47.397742, 8.545594)")
                && home.contains(" km "),
            "{home}"
        );
        // A few metres off (placed by hand) is fine.
        v.home = GeoPoint {
            lat_deg: s.home.lat_deg + 3e-5,
            ..s.home
        };
        assert!(!m(&v).iter().any(|f| f.contains("PX4's home")));
    }

    #[test]
    fn without_auto_start_only_an_operator_starts_and_failing_checks_are_named() {
        let s = Scenario::paper_default();
        let mut m = Mission::new(&s, PlannerConfig::default(), Progress::default());
        let mut v = vehicle(0.0, 0.0, FlightMode::Hold, 0);
        v.armed = false;
        v.landed_state = LandedState::OnGround;
        v.position_ned.down = 0.0;
        v.gps_fix = GpsFix::Fix2d;
        v.battery_percent = 30.0;
        m.on_vehicle(&v);
        for _ in 0..10 {
            assert!(m.step().command.is_none(), "armed by itself");
        }
        let start = MissionCommand {
            kind: MissionCommandKind::Start,
            ..Default::default()
        };
        let r = m.on_mission_command(&start);
        assert!(!r.accepted);
        let notes = r.note.to_string();
        for failing in [
            "GNSS Fix2d",
            "battery 30 %",
            "no failsafe state",
            "no detections",
            "PX4's failsafe parameters not checked",
        ] {
            assert!(notes.contains(failing), "{failing} not named in: {notes}");
        }
        assert!(m.step().command.is_none(), "a refused start arms nothing");
        v.gps_fix = GpsFix::Fix3d;
        v.battery_percent = 90.0;
        m.on_vehicle(&v);
        m.on_failsafe(&nominal(), 0);
        m.on_detections(FrameOrigin::TestPattern, 0);
        m.on_link(&LinkReport {
            px4_params: Px4ParamCheck::Differs,
            px4_params_bad: 0b10,
            ..Default::default()
        });
        let notes = m.on_mission_command(&start).note.to_string();
        assert!(notes.contains("streams TestPattern frames"), "{notes}");
        assert!(notes.contains("differ from [failsafe]: NAV_DLL_ACT ("), "{notes}");
        assert!(!notes.contains("GNSS") && !notes.contains("battery"), "{notes}");
        m.on_detections(FrameOrigin::Camera, 0);
        m.on_link(&LinkReport {
            px4_params: Px4ParamCheck::Consistent,
            ..Default::default()
        });
        let r = m.on_mission_command(&start);
        assert!(r.accepted && r.note.to_string().contains("passed"), "{r:?}");
        m.step();
        assert_eq!(m.step().command.map(|c| c.kind), Some(CommandKind::Arm));
    }

    #[test]
    fn the_ground_adds_an_roi_inside_the_fence_and_one_outside_is_refused() {
        let s = Scenario::paper_default();
        let mut m = Mission::new(&s, auto(), Progress::default());
        let add = |m: &mut Mission, north: f64, east: f64| {
            m.on_mission_command(&MissionCommand {
                kind: MissionCommandKind::AddRoi,
                source: CommandSource::Ground,
                sequence: 7,
                target: Ned::new(north, east, 0.0),
                ..Default::default()
            })
        };
        let r = add(&mut m, 100.0, 100.0);
        assert!(r.accepted, "{r:?}");
        assert_eq!((r.sequence, r.source), (7, CommandSource::Ground));
        assert_eq!(
            r.note.to_string(),
            "ROI 1000001 added at (100.0, 100.0) m: it is in the route"
        );
        assert_eq!(m.status().pending_rois, 1);
        let r = add(&mut m, 5000.0, 100.0);
        assert!(!r.accepted);
        assert!(r.note.to_string().contains("outside the geofence"), "{r:?}");
        let r = add(&mut m, f64::NAN, 0.0);
        assert!(!r.accepted);
        assert_eq!(m.status().pending_rois, 1);
    }
}
