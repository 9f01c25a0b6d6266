//! The failsafe as a pure state machine: fed messages with the mission-clock time they were
//! taken at, it decides one [`FailsafeAction`] with the rule that chose it. Detection (is
//! the link lost? the battery low?) is each rule's own; selection is the same for all: the
//! most severe active rule wins (`None < Warn < Hold < ReturnToLaunch < Land`), as in
//! PX4's failsafe framework.
//!
//! Invariants: freshness is judged by when a message was taken here, never by the stamp a
//! possibly stale sender wrote; a ReturnToLaunch or Land a rule chose stays until the
//! vehicle is disarmed on the ground (only the link rule may give a return back, when
//! `link_back_resumes`); every rule has hysteresis, so a flapping input does not make the
//! action oscillate.

use sar_interfaces::config::FailsafePolicy;
use sar_interfaces::geo::Polygon;
use sar_interfaces::messages::{
    FailsafeAction, FailsafeReason, FailsafeState, FlightMode, GpsFix, GroundLinkVia, LandedState,
    LinkStatus, PlannerMode, PlannerStatus, ServiceRunState, SupervisorHealth, VehicleState,
};
use std::collections::VecDeque;

const S: f64 = 1e9;

/// A drain faster than this, % a second (100 % in under two minutes), is a fault, not
/// a consumption rate.
const MAX_DRAIN_PCT_S: f64 = 1.0;

fn secs(ns: u64) -> f64 {
    ns as f64 / S
}

fn elapsed_s(now: u64, since: u64) -> f64 {
    secs(now.saturating_sub(since))
}

/// One change of the decided action, for the log and the simulation's summary.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    pub at_ns: u64,
    pub from: FailsafeAction,
    pub to: FailsafeAction,
    pub reason: FailsafeReason,
    /// What the rule saw, in words ("no ground heartbeat for 0.85 s").
    pub detail: String,
}

/// What a rule asks for now.
type Demand = Option<(FailsafeAction, String)>;

/// The inputs as last taken.
#[derive(Debug, Default)]
struct Inputs {
    vehicle: Option<VehicleState>,
    /// When the newest vehicle state was taken (mission clock).
    vehicle_ns: Option<u64>,
    /// The newest ground heartbeat any publisher reported (mission clock)...
    ground_heard_ns: Option<u64>,
    /// ...and the newest that came through the bridge (MAVLink) and by Zenoh.
    ground_mavlink_ns: Option<u64>,
    ground_zenoh_ns: Option<u64>,
    planner_status_ns: Option<u64>,
    planner_mode: PlannerMode,
    setpoint_ns: Option<u64>,
    detections_ns: Option<u64>,
    health: Option<SupervisorHealth>,
}

impl Inputs {
    /// Armed: a rule that acted holds until the vehicle is disarmed (a vehicle landed by
    /// a failsafe is not given back before that).
    fn armed(&self) -> bool {
        self.vehicle.is_some_and(|v| v.armed)
    }

    /// Armed and off the ground: when a rule may start to act.
    fn airborne(&self) -> bool {
        self.vehicle
            .is_some_and(|v| v.armed && v.landed_state != LandedState::OnGround)
    }

    fn sweeping(&self) -> bool {
        self.airborne() && matches!(self.planner_mode, PlannerMode::Sweep | PlannerMode::Service)
    }

    fn service_state(&self, name: &str) -> Option<ServiceRunState> {
        self.health.as_ref()?.service(name).map(|s| s.state)
    }

    /// How long the ground has been silent, s, on the paths that could hear it: the
    /// MAVLink path only for as long as the bridge was still talking (a dead bridge is no
    /// lost ground station), Zenoh until now. `None` before any ground station was heard.
    fn ground_silence(&self, now: u64) -> Option<f64> {
        let bridge_talked_until = self.vehicle_ns.unwrap_or(now).min(now);
        let mavlink = self.ground_mavlink_ns.map(|g| elapsed_s(bridge_talked_until, g));
        let zenoh = self.ground_zenoh_ns.map(|g| elapsed_s(now, g));
        match (mavlink, zenoh) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Why the vehicle is unheard now, if it is: no state for `vehicle_stale_s`, or the
    /// bridge says PX4's link is lost.
    fn vehicle_unheard(&self, now: u64, p: &FailsafePolicy) -> Option<String> {
        let (v, at) = (self.vehicle?, self.vehicle_ns?);
        let silent = elapsed_s(now, at);
        if silent > p.vehicle_stale_s {
            Some(format!(
                "no vehicle state for {silent:.1} s (is sar-px4-bridge running?): PX4's \
                 offboard-loss action (COM_OBL_RC_ACT) has the vehicle"
            ))
        } else if v.link == LinkStatus::Lost {
            Some("the bridge lost the link to PX4: PX4's offboard-loss action has the vehicle".into())
        } else {
            None
        }
    }
}

/// The vehicle unheard while flying: Hold (what the bridge does when it comes back), and
/// return home if it stays so for `process_loss_rth_s`.
#[derive(Debug, Default)]
struct VehicleHeard {
    since: Option<u64>,
    returning: bool,
}

impl VehicleHeard {
    fn check(&mut self, now: u64, p: &FailsafePolicy, inputs: &Inputs) -> Demand {
        if !judged(self, |r| r.since.is_some(), inputs) {
            return None;
        }
        let Some(why) = inputs.vehicle_unheard(now, p) else {
            if !self.returning {
                self.since = None;
            }
            return self.returning.then(|| {
                (
                    FailsafeAction::ReturnToLaunch,
                    "the vehicle was unheard too long".into(),
                )
            });
        };
        let since = *self.since.get_or_insert(now);
        if elapsed_s(now, since) >= p.process_loss_rth_s {
            self.returning = true;
        }
        Some(if self.returning {
            (FailsafeAction::ReturnToLaunch, why)
        } else {
            (FailsafeAction::Hold, why)
        })
    }
}

/// Whether a rule is judged now: only while armed (disarmed, it starts over), and only in
/// the air unless it is already `acting` (a vehicle its action landed is not given back
/// before the disarm).
fn judged<R: Default>(rule: &mut R, acting: impl Fn(&R) -> bool, inputs: &Inputs) -> bool {
    if !inputs.armed() {
        *rule = R::default();
        return false;
    }
    inputs.airborne() || acting(rule)
}

#[derive(Debug, Default)]
struct Geofence {
    breached: Option<String>,
}

impl Geofence {
    fn check(&mut self, fence: &Polygon, p: &FailsafePolicy, inputs: &Inputs) -> Demand {
        if let Some(why) = &self.breached {
            return inputs
                .armed()
                .then(|| (FailsafeAction::ReturnToLaunch, why.clone()));
        }
        // Returning or landing, the vehicle is on its way out of harm (home may lie on the
        // fence itself): nothing to predict.
        let v = inputs.vehicle.filter(|v| {
            v.home_valid
                && inputs.airborne()
                && !matches!(v.flight_mode, FlightMode::ReturnToLaunch | FlightMode::Land)
        })?;
        let (pos, vel) = (v.position_ned, v.velocity_ned);
        let speed = vel.north.hypot(vel.east);
        let stop = speed * p.stopping_reaction_s + speed * speed / (2.0 * p.stopping_decel_m_s2);
        let ahead = if speed > 1e-3 {
            [
                pos.north + vel.north / speed * stop,
                pos.east + vel.east / speed * stop,
            ]
        } else {
            [pos.north, pos.east]
        };
        let outside_by = |q: [f64; 2]| {
            if fence.contains(q) {
                0.0
            } else {
                fence.distance_to_boundary(q)
            }
        };
        let climb = (-vel.down).max(0.0);
        let top = -pos.down + climb * p.stopping_reaction_s + climb * climb / (2.0 * p.stopping_decel_m_s2);
        let why = if outside_by(ahead) > p.geofence_margin_m {
            format!(
                "predicted stop ({:.1}, {:.1}) {:.1} m outside the fence at {speed:.1} m/s (now {:.1} m outside)",
                ahead[0],
                ahead[1],
                outside_by(ahead),
                outside_by([pos.north, pos.east])
            )
        } else if top > p.ceiling_m + p.geofence_margin_m {
            format!("predicted top {top:.1} m above the {:.0} m ceiling", p.ceiling_m)
        } else {
            return None;
        };
        self.breached = Some(why.clone());
        Some((FailsafeAction::ReturnToLaunch, why))
    }
}

/// Ground link: lost → Hold; still lost `link_rth_s` after the Hold began → return.
#[derive(Debug, Default)]
struct GroundLinkRule {
    lost_since: Option<u64>,
    /// Since when heartbeats have come without a gap during a loss.
    good_since: Option<u64>,
    returning: bool,
}

impl GroundLinkRule {
    fn check(&mut self, now: u64, p: &FailsafePolicy, inputs: &Inputs) -> Demand {
        // Before any ground station was heard there is no link to lose (as in PX4).
        let heard = inputs.ground_heard_ns?;
        let silence = inputs.ground_silence(now)?;
        let silent = silence > p.link_loss_s;
        if !judged(self, |r| r.lost_since.is_some(), inputs) {
            return None;
        }
        match (self.lost_since, silent) {
            (None, false) => return None,
            (None, true) => {
                self.lost_since = Some(now);
                self.good_since = None;
            }
            (Some(_), true) => self.good_since = None,
            (Some(_), false) => {
                let since = *self.good_since.get_or_insert(heard);
                if elapsed_s(now, since) >= p.link_regain_s && (!self.returning || p.link_back_resumes) {
                    *self = Self::default();
                    return None;
                }
            }
        }
        let lost_for = elapsed_s(now, self.lost_since.unwrap_or(now));
        if lost_for >= p.link_rth_s {
            self.returning = true;
        }
        if self.returning {
            Some((
                FailsafeAction::ReturnToLaunch,
                format!(
                    "ground link lost for {lost_for:.1} s (return after {} s)",
                    p.link_rth_s
                ),
            ))
        } else {
            Some((
                FailsafeAction::Hold,
                format!("no ground heartbeat for {silence:.2} s"),
            ))
        }
    }
}

#[derive(Debug, Default)]
struct Battery {
    warn: bool,
    land: bool,
}

impl Battery {
    fn check(&mut self, p: &FailsafePolicy, inputs: &Inputs) -> [Demand; 2] {
        // No voltage: no battery report yet (the state's 0 % is a default, not a reading).
        let Some(pct) = inputs
            .vehicle
            .filter(|v| v.battery_voltage > 0.0)
            .map(|v| v.battery_percent as f64)
            .filter(|b| b.is_finite() && *b >= 0.0)
        else {
            return [None, None];
        };
        if pct <= p.battery_land_percent && inputs.airborne() {
            self.land = true;
        }
        if pct <= p.battery_warn_percent {
            self.warn = true;
        } else if pct > p.battery_warn_percent + p.battery_hysteresis_percent {
            self.warn = false;
        }
        [
            self.land.then(|| {
                (
                    FailsafeAction::Land,
                    format!("battery {pct:.1} % (land at {} %)", p.battery_land_percent),
                )
            }),
            self.warn.then(|| {
                (
                    FailsafeAction::Warn,
                    format!("battery {pct:.1} % (warning at {} %)", p.battery_warn_percent),
                )
            }),
        ]
    }
}

/// Energy to get home: the consumption rate over the last `energy_window_s`, from the
/// one-second drops (readings are whole percent) leaving out any faster than
/// `MAX_DRAIN_PCT_S` (a cell fault's sudden loss is the low-battery rules' to handle, not
/// a rate to extrapolate), against the way home.
#[derive(Debug, Default)]
struct EnergyToHome {
    samples: VecDeque<(u64, f64)>,
    returning: Option<String>,
}

impl EnergyToHome {
    fn check(&mut self, now: u64, p: &FailsafePolicy, inputs: &Inputs) -> Demand {
        if let Some(why) = &self.returning {
            return inputs
                .armed()
                .then(|| (FailsafeAction::ReturnToLaunch, why.clone()));
        }
        if !p.energy_to_home {
            return None;
        }
        let v = inputs.vehicle.filter(|v| v.home_valid && inputs.airborne())?;
        let pct = v.battery_percent as f64;
        if !pct.is_finite() || pct < 0.0 {
            return None;
        }
        if self.samples.back().is_none_or(|&(t, _)| now >= t + 1_000_000_000) {
            self.samples.push_back((now, pct));
            let keep = p.energy_window_s.ceil() as usize + 1;
            while self.samples.len() > keep {
                self.samples.pop_front();
            }
        }
        let (t0, _) = *self.samples.front()?;
        if elapsed_s(now, t0) < p.energy_window_s {
            return None;
        }
        let (t_last, _) = *self.samples.back()?;
        let drained: f64 = self
            .samples
            .iter()
            .zip(self.samples.iter().skip(1))
            .map(|(a, b)| a.1 - b.1)
            .filter(|d| *d <= MAX_DRAIN_PCT_S * 1.5)
            .sum();
        let rate = (drained / elapsed_s(t_last, t0)).max(0.0);
        let home = v.position_ned.north.hypot(v.position_ned.east);
        let time_home = home / p.return_speed_m_s + (-v.position_ned.down).max(0.0) / p.descent_speed_m_s;
        let needed = rate * time_home + p.battery_land_percent + p.home_reserve_percent;
        if pct >= needed {
            return None;
        }
        let why = format!(
            "battery {pct:.1} %, {needed:.1} % needed to get home ({home:.0} m, {time_home:.0} s at {:.3} %/s) above the {} % auto-land with {} % reserve",
            rate, p.battery_land_percent, p.home_reserve_percent
        );
        // The planner already flies the way home this rule would order: taking the return
        // over (PX4's RTL climbs to its own altitude first) costs energy and the mission's
        // end, and gains nothing. Told, not latched: if the planner stops returning, the
        // rule returns; the critical-battery landing stays armed either way.
        if inputs.planner_mode == PlannerMode::Return {
            return Some((
                FailsafeAction::Warn,
                format!("{why}; the planner is already returning home"),
            ));
        }
        self.returning = Some(why.clone());
        Some((FailsafeAction::ReturnToLaunch, why))
    }
}

/// The planner: silent while it should fly, or given up by the supervisor.
#[derive(Debug, Default)]
struct PlannerAlive {
    since: Option<u64>,
    returning: bool,
}

impl PlannerAlive {
    fn check(&mut self, now: u64, p: &FailsafePolicy, inputs: &Inputs) -> [Demand; 2] {
        if !judged(self, |r| r.since.is_some(), inputs) {
            return [None, None];
        }
        let gave_up = matches!(
            inputs.service_state(&p.planner_service),
            Some(ServiceRunState::GaveUp | ServiceRunState::Finished)
        );
        // A planner steps on vehicle states: its silence counts only for as long as they
        // kept coming (a dead bridge starves it; the vehicle rule holds for that).
        let fed_until = inputs.vehicle_ns.unwrap_or(now).min(now);
        let heard = |t: Option<u64>| t.map(|t| elapsed_s(fed_until, t));
        let (status_age, setpoint_age) = (heard(inputs.planner_status_ns), heard(inputs.setpoint_ns));
        // A planner never heard is not flying the vehicle (an operator is): only one that
        // spoke and went quiet, or that the supervisor gave up on, counts.
        let stale = match status_age {
            None => false,
            Some(a) if a > p.planner_stale_s => true,
            _ => {
                matches!(inputs.planner_mode, PlannerMode::Sweep | PlannerMode::Service)
                    && setpoint_age.is_none_or(|a| a > p.planner_stale_s)
            }
        };
        if !gave_up && !stale {
            // Fresh again (a restarted planner): the hold is over, a return is not.
            if !self.returning {
                self.since = None;
            }
        } else {
            self.since.get_or_insert(now);
        }
        let Some(since) = self.since else {
            return [None, None];
        };
        if elapsed_s(now, since) >= p.process_loss_rth_s {
            self.returning = true;
        }
        let action = if self.returning {
            FailsafeAction::ReturnToLaunch
        } else {
            FailsafeAction::Hold
        };
        let age = |a: Option<f64>| a.map(|a| format!("{a:.2} s")).unwrap_or("never".into());
        if gave_up {
            [
                None,
                Some((
                    action,
                    format!("the supervisor gave up on the {}", p.planner_service),
                )),
            ]
        } else {
            [
                Some((
                    action,
                    format!(
                        "planner silent: status {}, setpoint {} ago",
                        age(status_age),
                        age(setpoint_age)
                    ),
                )),
                None,
            ]
        }
    }
}

/// Nobody driving: the mission paused (by an operator, by a pilot's Hold, by PX4) while
/// the vehicle hovers in Hold. A pause no one resumes ends in a return after
/// `pause_rth_s`, not in a flat battery; a pilot flying it (any other mode) is left alone.
#[derive(Debug, Default)]
struct Unattended {
    since: Option<u64>,
    returning: bool,
}

impl Unattended {
    fn check(&mut self, now: u64, p: &FailsafePolicy, inputs: &Inputs) -> Demand {
        if !judged(self, |r| r.returning, inputs) {
            return None;
        }
        let hovering = inputs.vehicle.is_some_and(|v| v.flight_mode == FlightMode::Hold);
        if !(self.returning || hovering && inputs.planner_mode == PlannerMode::Paused) {
            self.since = None;
            return None;
        }
        let since = *self.since.get_or_insert(now);
        let paused_for = elapsed_s(now, since);
        if paused_for >= p.pause_rth_s {
            self.returning = true;
        }
        self.returning.then(|| {
            (
                FailsafeAction::ReturnToLaunch,
                format!(
                    "hovering paused with nobody driving for {paused_for:.0} s (pause_rth_s = {} s)",
                    p.pause_rth_s
                ),
            )
        })
    }
}

/// Perception: the mission cannot find anyone without camera, detector and tracker.
#[derive(Debug, Default)]
struct Perception {
    since: Option<u64>,
    returning: bool,
}

impl Perception {
    fn check(&mut self, now: u64, p: &FailsafePolicy, inputs: &Inputs) -> Demand {
        if !judged(self, |r| r.since.is_some(), inputs) {
            return None;
        }
        let gone: Vec<&str> = p
            .perception_services
            .iter()
            .filter(|s| {
                matches!(
                    inputs.service_state(s),
                    Some(ServiceRunState::GaveUp | ServiceRunState::Finished)
                )
            })
            .map(|s| s.as_str())
            .collect();
        // Silence counts only once detections have flowed (a stack without a detector
        // is not a lost one) and only while sweeping.
        let silent = inputs
            .detections_ns
            .is_some_and(|t| inputs.sweeping() && elapsed_s(now, t) > p.perception_loss_s);
        if gone.is_empty() && !silent {
            if !self.returning {
                self.since = None;
            }
        } else {
            self.since.get_or_insert(now);
        }
        let since = self.since?;
        let lost_for = elapsed_s(now, since);
        if lost_for + p.perception_loss_s >= p.perception_rth_s && (silent || !gone.is_empty()) {
            self.returning = true;
        }
        let what = if gone.is_empty() {
            format!(
                "no detections for {:.1} s while sweeping",
                inputs.detections_ns.map(|t| elapsed_s(now, t)).unwrap_or(0.0)
            )
        } else {
            format!("the supervisor gave up on {}", gone.join(", "))
        };
        Some(if self.returning {
            (
                FailsafeAction::ReturnToLaunch,
                format!("{what}: the search is blind"),
            )
        } else {
            (FailsafeAction::Warn, what)
        })
    }
}

#[derive(Debug, Default)]
struct Gnss {
    lost_since: Option<u64>,
    good_since: Option<u64>,
    land: bool,
}

impl Gnss {
    fn check(&mut self, now: u64, p: &FailsafePolicy, inputs: &Inputs) -> Demand {
        let v = inputs.vehicle?;
        if !judged(self, |r| r.lost_since.is_some(), inputs) {
            return None;
        }
        // Not reported yet (a restarted bridge) is not lost: only a fix PX4 says is gone;
        // during a loss it changes nothing either way.
        let fix = match v.gps_fix {
            GpsFix::Unknown if self.lost_since.is_none() => return None,
            GpsFix::Unknown => None,
            f => Some(!f.is_lost()),
        };
        match (self.lost_since, fix) {
            (None, Some(true)) | (None, None) => return None,
            (None, Some(false)) => self.lost_since = Some(now),
            (Some(_), Some(false)) => self.good_since = None,
            (Some(_), Some(true)) => {
                let since = *self.good_since.get_or_insert(now);
                if elapsed_s(now, since) >= 1.0 && !self.land {
                    *self = Self::default();
                    return None;
                }
            }
            (Some(_), None) => {}
        }
        let lost_for = elapsed_s(now, self.lost_since.unwrap_or(now));
        if lost_for >= p.gps_land_s {
            self.land = true;
        }
        Some(if self.land {
            (
                FailsafeAction::Land,
                format!("no 3-D GNSS fix for {lost_for:.1} s"),
            )
        } else {
            (FailsafeAction::Hold, format!("no 3-D GNSS fix ({:?})", v.gps_fix))
        })
    }
}

/// The failsafe: every rule, and the decision they make together.
pub struct Failsafe {
    policy: FailsafePolicy,
    fence: Polygon,
    inputs: Inputs,
    geofence: Geofence,
    link: GroundLinkRule,
    battery: Battery,
    energy: EnergyToHome,
    planner: PlannerAlive,
    perception: Perception,
    gnss: Gnss,
    vehicle_heard: VehicleHeard,
    unattended: Unattended,
    state: FailsafeState,
    detail: String,
    transitions: Vec<Transition>,
}

impl Failsafe {
    /// The policy it applies.
    pub fn policy(&self) -> &FailsafePolicy {
        &self.policy
    }

    pub fn new(policy: FailsafePolicy, fence: Polygon) -> Self {
        Self {
            policy,
            fence,
            inputs: Inputs::default(),
            geofence: Geofence::default(),
            link: GroundLinkRule::default(),
            battery: Battery::default(),
            energy: EnergyToHome::default(),
            planner: PlannerAlive::default(),
            perception: Perception::default(),
            gnss: Gnss::default(),
            vehicle_heard: VehicleHeard::default(),
            unattended: Unattended::default(),
            state: FailsafeState::default(),
            detail: String::new(),
            transitions: Vec::new(),
        }
    }

    /// A vehicle state, taken at `now_ns`.
    pub fn on_vehicle(&mut self, v: &VehicleState, now_ns: u64) {
        self.inputs.vehicle = Some(*v);
        self.inputs.vehicle_ns = Some(now_ns);
    }

    /// A ground-link report (bridge or telemetry): the newest heartbeat over all counts.
    pub fn on_ground_heartbeat(&mut self, last_heard_ns: u64, via: GroundLinkVia) {
        let i = &mut self.inputs;
        i.ground_heard_ns = i.ground_heard_ns.max(Some(last_heard_ns));
        let path = match via {
            GroundLinkVia::Mavlink => &mut i.ground_mavlink_ns,
            GroundLinkVia::Zenoh => &mut i.ground_zenoh_ns,
        };
        *path = (*path).max(Some(last_heard_ns));
    }

    pub fn on_planner_status(&mut self, s: &PlannerStatus, now_ns: u64) {
        self.inputs.planner_status_ns = Some(now_ns);
        self.inputs.planner_mode = s.mode;
    }

    pub fn on_setpoint(&mut self, now_ns: u64) {
        self.inputs.setpoint_ns = Some(now_ns);
    }

    pub fn on_detections(&mut self, now_ns: u64) {
        self.inputs.detections_ns = Some(now_ns);
    }

    pub fn on_health(&mut self, h: &SupervisorHealth) {
        self.inputs.health = Some(h.clone());
    }

    /// The decision at `now_ns`; a change is also kept as a [`Transition`].
    pub fn update(&mut self, now_ns: u64) -> FailsafeState {
        let p = &self.policy;
        let inputs = &self.inputs;
        if !self.inputs.armed() {
            // A new flight starts from a clean slate (the battery rule keeps its own view).
            self.geofence = Geofence::default();
            self.energy = EnergyToHome::default();
        }
        let [planner_stale, process_loss] = self.planner.check(now_ns, p, inputs);
        let [land, warn] = self.battery.check(p, inputs);
        let demands = [
            (
                FailsafeReason::Geofence,
                self.geofence.check(&self.fence, p, inputs),
            ),
            (FailsafeReason::LinkLoss, self.link.check(now_ns, p, inputs)),
            (FailsafeReason::BatteryCritical, land),
            (FailsafeReason::BatteryLow, warn),
            (FailsafeReason::EnergyToHome, self.energy.check(now_ns, p, inputs)),
            (
                FailsafeReason::VehicleUnheard,
                self.vehicle_heard.check(now_ns, p, inputs),
            ),
            (FailsafeReason::PlannerStale, planner_stale),
            (FailsafeReason::ProcessLoss, process_loss),
            (
                FailsafeReason::PerceptionLoss,
                self.perception.check(now_ns, p, inputs),
            ),
            (FailsafeReason::GpsLoss, self.gnss.check(now_ns, p, inputs)),
            (
                FailsafeReason::Unattended,
                self.unattended.check(now_ns, p, inputs),
            ),
        ];
        let mut active = 0u32;
        let mut chosen = (FailsafeAction::None, FailsafeReason::None, String::new());
        for (reason, demand) in demands {
            if let Some((action, detail)) = demand {
                active |= reason.bit();
                // Ties go to the rule listed first.
                if action > chosen.0 {
                    chosen = (action, reason, detail);
                }
            }
        }
        let (action, reason, detail) = chosen;
        if action != self.state.action || reason != self.state.reason {
            self.transitions.push(Transition {
                at_ns: now_ns,
                from: self.state.action,
                to: action,
                reason,
                detail: detail.clone(),
            });
            if action != self.state.action {
                self.state.transitions += 1;
                self.state.since_ns = now_ns;
            }
        }
        self.detail = detail;
        self.state.stamp_ns = now_ns;
        self.state.action = action;
        self.state.reason = reason;
        self.state.active_rules = active;
        self.state
    }

    /// What the deciding rule saw, in words.
    pub fn detail(&self) -> &str {
        &self.detail
    }

    /// Changes since the last call.
    pub fn take_transitions(&mut self) -> Vec<Transition> {
        std::mem::take(&mut self.transitions)
    }
}

/// States the rules' tests and the node's share.
pub mod fixtures {
    use sar_interfaces::messages::{FlightMode, GpsFix, LandedState, Ned, VehicleState};

    /// A vehicle sweeping at 40 m, armed in offboard with a 3-D fix and 80 % battery, at
    /// (`north`, `east`) flying north at `v_north` m/s.
    pub fn flying(north: f64, east: f64, v_north: f64) -> VehicleState {
        VehicleState {
            position_ned: Ned::new(north, east, -40.0),
            velocity_ned: Ned::new(v_north, 0.0, 0.0),
            battery_percent: 80.0,
            battery_voltage: 15.8,
            armed: true,
            home_valid: true,
            flight_mode: FlightMode::Offboard,
            landed_state: LandedState::InAir,
            gps_fix: GpsFix::Fix3d,
            ..Default::default()
        }
    }
}

#[cfg(test)]
mod tests;
