//! The mission executive and re-router the planner process runs: arm, take off, sweep the
//! lawn-mower path, divert to ROIs as they are confirmed (SERVICE), come back to the
//! sweep where it was left, and return home at the end. Pure: fed vehicle states, ROI
//! snapshots and command results; time is the vehicle state's stamp.
//!
//! Invariants: every setpoint is inside the fence (ROIs outside are refused with a
//! reason); an ROI is serviced once; progress (sweep index, serviced ROIs) is all a
//! restarted planner needs to carry on where it stopped. The pilot and PX4 come first:
//! who holds the vehicle is the bridge's [`ControlState`] with every vehicle state, and
//! [`Control`] alone decides from it whether the mission drives, waits, takes the vehicle
//! back (from the stack's own hold, once released) or stays paused until an operator's
//! `Resume` (from anyone else).

use crate::control::Control;
use crate::coverage::{CoverageParams, lawn_mower};
use crate::fence::Fence;
use crate::route::Insertion;
use sar_interfaces::config::{FailsafePolicy, PlannerConfig};
use sar_interfaces::geo::Point2;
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
/// Places the ground added and not yet visited, at most: each is in every re-plan.
pub const MAX_OPERATOR_ROIS: usize = 16;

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
    insertion: Insertion,
    replan_us: f32,
    replans: u64,
    command_seq: u64,
    /// The command in flight: its sequence, kind, source and when it was sent (mission time).
    awaiting: Option<(u64, CommandKind, CommandSource, u64)>,
    retry_at_ns: u64,
    /// Whether the mission drives the vehicle (see [`Control`]).
    control: Control,
    /// The failsafe's action in force (for the pre-flight checks).
    failsafe_action: FailsafeAction,
    preflight_noted_ns: u64,
    /// An operator's `Start` (the mission starts only so unless `auto_start`).
    start_requested: bool,
    /// Mission time of the newest failsafe state and detections, for the pre-flight checks.
    failsafe_heard_ns: Option<u64>,
    detections_heard_ns: Option<u64>,
    /// How stale each watched input may be (`deploy/graph.toml`).
    deadlines: sar_interfaces::graph::Deadlines,
    /// Where the newest detections' frames came from.
    detections_origin: FrameOrigin,
    /// The bridge's newest link report (its check of PX4's failsafe parameters).
    link: Option<LinkReport>,
}

const RETRY_NS: u64 = 2_000_000_000;

mod operator;
mod preflight;
mod rois;
mod routing;
mod status;
#[cfg(test)]
mod tests;

impl Mission {
    /// The mission over `scenario`, judging its inputs' freshness by the deadlines the graph
    /// gives the planner under `policy` (the operator's failsafe policy, as loaded), from
    /// `progress` (a new mission's default, or what was saved).
    pub fn new(scenario: &Scenario, cfg: PlannerConfig, policy: &FailsafePolicy, progress: Progress) -> Self {
        let fence = Fence::with_clearance(scenario.fence(), cfg.fence_margin_m);
        let sweep = lawn_mower(
            &fence,
            &CoverageParams::of(scenario, cfg.fence_margin_m),
            [0.0, 0.0],
        )
        .waypoints;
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
            insertion: Insertion::default(),
            replan_us: 0.0,
            replans: 0,
            command_seq: 0,
            awaiting: None,
            retry_at_ns: 0,
            control: Control::Driving,
            failsafe_action: FailsafeAction::None,
            preflight_noted_ns: 0,
            start_requested: false,
            failsafe_heard_ns: None,
            detections_heard_ns: None,
            detections_origin: FrameOrigin::Unknown,
            link: None,
            deadlines: sar_interfaces::graph::graph().deadlines("planner", policy),
            cfg,
        }
    }

    pub fn sweep(&self) -> &[Point2] {
        &self.sweep
    }

    /// Whether saved progress fits this mission (restored state is input: a file that
    /// parses can still point past the sweep's end or outside the fence, where every
    /// setpoint would be refused and the vehicle would hover).
    pub fn check_progress(&self, p: &Progress) -> Result<(), String> {
        if p.sweep_index > self.sweep.len() {
            return Err(format!(
                "sweep_index {} is past the sweep's {} waypoints",
                p.sweep_index,
                self.sweep.len()
            ));
        }
        if let Some(at) = p.resume_at
            && !(at.iter().all(|c| c.is_finite()) && self.fence.contains(at))
        {
            return Err(format!(
                "resume_at ({:.1}, {:.1}) is outside the fence",
                at[0], at[1]
            ));
        }
        Ok(())
    }

    pub fn on_vehicle(&mut self, v: &VehicleState) {
        self.vehicle = Some(*v);
    }

    /// Takes the failsafe's state (its heartbeat, for the pre-flight checks). Whether it
    /// holds the vehicle the bridge says, with the vehicle state.
    pub fn on_failsafe(&mut self, fs: &FailsafeState, now_ns: u64) {
        self.failsafe_heard_ns = Some(now_ns);
        self.failsafe_action = fs.action;
    }

    pub fn on_detections(&mut self, origin: FrameOrigin, now_ns: u64) {
        self.detections_heard_ns = Some(now_ns);
        self.detections_origin = origin;
    }

    pub fn on_link(&mut self, report: &LinkReport) {
        self.link = Some(*report);
    }

    pub fn on_result(&mut self, r: &CommandResult) -> Vec<String> {
        let Some((seq, kind, source, _)) = self.awaiting else {
            return vec![];
        };
        if r.sequence != seq || r.source != source {
            return vec![];
        }
        self.awaiting = None;
        if r.outcome == CommandOutcome::Accepted {
            self.step = match kind {
                CommandKind::Arm => Step::Takeoff,
                CommandKind::Takeoff => Step::StartOffboard,
                CommandKind::StartOffboard => Step::Flying,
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
        self.command_as(kind, CommandSource::Planner, now)
    }

    /// A command sent for `source` (an operator's pause goes out as the operator's, so
    /// the bridge names the operator as the vehicle's holder).
    fn command_as(&mut self, kind: CommandKind, source: CommandSource, now: u64) -> VehicleCommand {
        self.command_seq += 1;
        self.awaiting = Some((self.command_seq, kind, source, now));
        VehicleCommand {
            stamp_ns: now,
            sequence: self.command_seq,
            kind,
            source,
            altitude_m: self.altitude as f32,
        }
    }

    /// One decision at the time of the latest vehicle state.
    pub fn step(&mut self) -> Output {
        let mut out = Output::default();
        let Some(v) = self.vehicle else { return out };
        let now = v.stamp_ns;
        let pos = [v.position_ned.north, v.position_ned.east];
        // A command nobody answers (a bridge that restarted, a lost result) is given up
        // after `command_timeout_s`, so the mission never waits forever.
        if let Some((seq, kind, _, sent)) = self.awaiting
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
        // A restarted planner finds the vehicle in the air: it carries on under whoever
        // the bridge says holds it (see `Control`).
        if matches!(self.step, Step::WaitReady)
            && v.armed
            && v.landed_state == LandedState::InAir
            && !self.progress.returning
        {
            out.notes.push(format!(
                "vehicle already flying in {:?}, held by the {:?}: carrying on from sweep waypoint {}",
                v.flight_mode, v.control.holder, self.progress.sweep_index
            ));
            self.step = Step::Flying;
            if v.control.holder == ControlHolder::Planner && v.flight_mode != FlightMode::Offboard {
                // The mission's own launch, cut short by the restart: it is ours.
                self.control = Control::Resuming {
                    asked_ns: None,
                    over_ns: v.control.since_ns,
                };
            }
        }
        if self.step == Step::Flying {
            let (next, note) = self.control.next(&v.control, v.flight_mode);
            self.control = next;
            out.notes.extend(note);
        }
        // Landed and disarmed mid-mission (the failsafe or the pilot brought it down):
        // the flight is over, and nothing here takes off again.
        if matches!(self.step, Step::Flying) && !v.armed && v.landed_state == LandedState::OnGround {
            self.step = Step::Done;
            out.notes.push(format!(
                "landed and disarmed while {}: mission ended",
                match &self.control {
                    Control::Paused { why, .. } => format!("paused ({why})"),
                    _ => format!("the {:?} had the vehicle", v.control.holder),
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

    /// Whether the planner drives the vehicle now; the commands its control state wants
    /// (an operator's Hold, offboard asked for again) go out first.
    fn in_control(&mut self, v: &VehicleState, now: u64, out: &mut Output) -> bool {
        let can_send = self.awaiting.is_none() && now >= self.retry_at_ns;
        if let Control::Paused { hold: true, why } = &self.control {
            if can_send {
                self.control = Control::Paused {
                    why: why.clone(),
                    hold: false,
                };
                out.command = Some(self.command_as(CommandKind::Hold, CommandSource::Operator, now));
            }
            return false;
        }
        let flying = v.armed && v.landed_state == LandedState::InAir;
        if self.control.wants_offboard(now) && can_send && flying {
            out.notes
                .push(format!("asking for offboard (vehicle in {:?})", v.flight_mode));
            out.command = Some(self.command(CommandKind::StartOffboard, now));
            if let Control::Resuming { asked_ns, .. } = &mut self.control {
                *asked_ns = Some(now);
            }
        }
        // Setpoints stream while resuming (the bridge primes offboard with them).
        self.control.drives()
    }

    /// How many times the pending ROIs were routed.
    pub fn replans(&self) -> u64 {
        self.replans
    }

    pub fn done(&self) -> bool {
        self.step == Step::Done
    }
}
