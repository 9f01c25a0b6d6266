//! A PX4-like autopilot around the point-mass body: PX4's modes and their transitions,
//! arming checks, command acknowledgements, offboard rules, RTL, parameters, the texts PX4
//! says, and the telemetry PX4 streams to a companion, at PX4-like rates. Pure: driven by
//! `handle` (incoming MAVLink), `step` (sim time) and `streams_due` (what is due now). This
//! file is the mode machine; COMMAND_LONG handling is in [`commands`], the parameter
//! server in [`params`], the streams and their rates in [`streams`].
//!
//! Invariants (each PX4's, read from its source): offboard is refused unless setpoints
//! arrived in the last 0.5 s, and flown by PX4's position controller (a far position-only
//! setpoint at MPC_XY_VEL_MAX); without setpoints for COM_OF_LOSS_T it takes
//! COM_OBL_RC_ACT's mode (default Position, not Hold); STATUSTEXT goes only to a link that
//! heard a ground station's heartbeat in the last 2.5 s, after the COMMAND_ACK it explains;
//! no GNSS message and no home before the receiver starts; home is set where it arms; the
//! vehicle disarms after landing; everything is stamped with the (drifting) boot clock.

mod commands;
mod params;
mod streams;

use crate::dynamics::{Battery, Body, Limits, OffboardTarget};
use mavlink::dialects::common::*;
use params::{Announcements, default_params};
use sar_interfaces::geo::LocalFrame;
use sar_interfaces::messages::{FlightMode, GeoPoint, Ned};
use sar_interfaces::scenario::{AutopilotClock, Scenario};
use sar_mavlink::px4::ParamValue;
use std::collections::BTreeMap;
use streams::Schedule;

/// What the autopilot is doing, finer than the mode it reports.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Idle,
    Takeoff {
        down: f64,
    },
    Hold {
        at: Ned,
    },
    /// Position mode with the sticks centred (PX4's default offboard-loss mode): it holds
    /// where it is until someone flies it.
    Position {
        at: Ned,
    },
    Offboard,
    /// RTL: climb to the return altitude, fly home, then land.
    RtlClimb,
    RtlReturn,
    Land,
}

fn mode_of(phase: Phase) -> FlightMode {
    match phase {
        Phase::Idle | Phase::Hold { .. } => FlightMode::Hold,
        Phase::Position { .. } => FlightMode::Position,
        Phase::Takeoff { .. } => FlightMode::Takeoff,
        Phase::Offboard => FlightMode::Offboard,
        Phase::RtlClimb | Phase::RtlReturn => FlightMode::ReturnToLaunch,
        Phase::Land => FlightMode::Land,
    }
}

/// How long a link counts a ground station's heartbeat (PX4 HEARTBEAT_TIMEOUT_US).
const GCS_HEARTBEAT_TIMEOUT_S: f64 = 2.5;
/// PX4's STATUSTEXT stream drops texts older than this.
const TEXT_STALE_S: f64 = 5.0;

pub struct Autopilot {
    /// Sim seconds since boot.
    pub t: f64,
    /// The autopilot's own local frame: its origin is where it booted.
    frame: LocalFrame,
    /// PX4's home, in the local frame; `None` before GNSS starts.
    home: Option<Ned>,
    /// The estimator's origin from where the vehicle booted: what PX4 calls its local
    /// frame (LOCAL_POSITION_NED, HOME_POSITION's x/y/z, offboard targets) is the body's
    /// position less this.
    origin: Ned,
    pub body: Body,
    limits: Limits,
    rtl_down: f64,
    pub armed: bool,
    phase: Phase,
    pub battery: Battery,
    /// The receiver has a fix (the scenario's GNSS loss clears it).
    pub gps_ok: bool,
    /// Sim time GNSS starts reporting, s after boot.
    gnss_start_s: f64,
    /// How far the estimate wanders at rest, m.
    gnss_wander_m: f64,
    /// Where the vehicle came to rest, and the wander then (`None` while armed).
    rest: Option<(Ned, [f64; 2])>,
    /// The wind, (north, east) m/s (PX4's controllers reject it after a transient).
    pub wind: [f64; 2],
    /// Offset of every offboard setpoint flown, (north, east) m.
    pub bias: [f64; 2],
    /// Where the landing under way touches down, (north, east) m.
    land_at: [f64; 2],
    params: BTreeMap<&'static str, ParamValue>,
    announcements: Announcements,
    setpoint: Option<(f64, OffboardTarget)>,
    /// Sim time of the last ground-station heartbeat on any link: PX4's data link.
    last_peer_heartbeat: Option<f64>,
    /// Sim time of the last ground-station heartbeat on the companion's link: PX4 sends
    /// its texts to that link only while it is fresh.
    companion_gcs_heartbeat: Option<f64>,
    /// What PX4 said and has not sent yet: (when, severity, text).
    texts: Vec<(f64, MavSeverity, String)>,
    landed_since: Option<f64>,
    schedule: Schedule,
    /// The boot clock every stamp is on.
    clock: AutopilotClock,
    /// Human-readable record of mode changes and refusals, drained by the caller for its log.
    pub events: Vec<String>,
    /// The pilot's radio, when one is bound: each channel's pulse width, µs.
    pub rc: Option<[u16; 18]>,
    /// PX4's offboard-loss action is a mode fallback: `user_intended_mode` stays offboard,
    /// and once setpoints come again the fallback clears and PX4 is back in offboard
    /// (failsafe.cpp `checkModeFallback`, cleared `WhenConditionClears`). Any mode change
    /// meanwhile (a command, the pilot) is a new intended mode and ends it.
    offboard_fallback: bool,
}

impl Autopilot {
    pub fn new(scenario: &Scenario) -> Self {
        let mut params = default_params();
        params.insert(
            "RTL_RETURN_ALT",
            ParamValue::Float(scenario.flight.rtl_altitude_m as f32),
        );
        for (name, value) in &scenario.autopilot.params {
            if let Some((&key, current)) = params.get_key_value(name.as_str()) {
                let v = current.with_value(*value);
                params.insert(key, v);
            }
        }
        let cruise = params.get("MPC_XY_CRUISE").map_or(5.0, |v| v.as_f64());
        Self {
            t: 0.0,
            frame: LocalFrame::new(scenario.autopilot.vehicle_home.unwrap_or(scenario.home)),
            home: None,
            origin: {
                let [n, e, d] = scenario.autopilot.estimator_origin_m;
                Ned::new(n, e, d)
            },
            body: Body::default(),
            limits: Limits::new(cruise),
            rtl_down: -scenario.flight.rtl_altitude_m,
            armed: false,
            phase: Phase::Idle,
            battery: Battery::new(&scenario.battery),
            gps_ok: true,
            gnss_start_s: scenario.autopilot.gnss_start_s,
            gnss_wander_m: scenario.autopilot.gnss_wander_m,
            rest: Some((Ned::default(), [0.0, 0.0])),
            wind: [0.0, 0.0],
            bias: [0.0, 0.0],
            land_at: [0.0, 0.0],
            params,
            announcements: Announcements::default(),
            setpoint: None,
            last_peer_heartbeat: None,
            companion_gcs_heartbeat: None,
            texts: Vec::new(),
            landed_since: None,
            schedule: Schedule::default(),
            clock: scenario.autopilot_clock,
            events: Vec::new(),
            rc: None,
            offboard_fallback: false,
        }
    }

    /// The scenario's `autopilot.params` this autopilot has no parameter of (a typo would
    /// otherwise leave PX4's default in place unnoticed).
    pub fn unknown_params(scenario: &Scenario) -> Vec<String> {
        let known = default_params();
        scenario
            .autopilot
            .params
            .keys()
            .filter(|n| !known.contains_key(n.as_str()))
            .cloned()
            .collect()
    }

    pub fn mode(&self) -> FlightMode {
        mode_of(self.phase)
    }

    fn param_f(&self, name: &str) -> f64 {
        self.params.get(name).map(|v| v.as_f64()).unwrap_or(0.0)
    }

    /// PX4 says something (mavlink_log): sent on the STATUSTEXT stream, after whatever
    /// this step answers.
    fn say(&mut self, severity: MavSeverity, text: impl Into<String>) {
        let text = text.into();
        self.events.push(format!("says {severity:?}: {text}"));
        self.texts.push((self.t, severity, text));
    }

    fn set_phase(&mut self, phase: Phase, why: &str) {
        self.offboard_fallback = false;
        if mode_of(phase) != mode_of(self.phase) {
            self.events
                .push(format!("mode {:?} -> {:?} ({why})", self.mode(), mode_of(phase)));
        }
        if phase == Phase::Land && self.phase != Phase::Land {
            // PX4 lands on the spot where the landing began, holding it against the wind.
            self.land_at = [self.body.position.north, self.body.position.east];
        }
        self.phase = phase;
    }

    fn hold_here(&mut self, why: &str) {
        let at = self.body.position;
        self.set_phase(Phase::Hold { at }, why);
    }

    fn in_air(&self) -> bool {
        self.armed && !self.body.on_ground()
    }

    fn setpoint_fresh(&self, within: f64) -> bool {
        self.setpoint.is_some_and(|(t, _)| self.t - t <= within)
    }

    /// GNSS reports (its messages, home): the receiver started and has a fix.
    fn gnss_reporting(&self) -> bool {
        self.gps_ok && self.t >= self.gnss_start_s
    }

    /// Handles one incoming message from the companion's link; returns the replies.
    pub fn handle(&mut self, msg: &MavMessage) -> Vec<MavMessage> {
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                // PX4 counts a ground station's heartbeat on any link as its data link,
                // and sends its texts to the links that heard one.
                if hb.mavtype == MavType::MAV_TYPE_GCS {
                    self.last_peer_heartbeat = Some(self.t);
                    self.companion_gcs_heartbeat = Some(self.t);
                }
                vec![]
            }
            MavMessage::COMMAND_LONG(c) => vec![self.command(c)],
            // A time-sync request: our boot clock now, their time echoed (PX4 Timesync).
            MavMessage::TIMESYNC(ts) if ts.tc1 == 0 => vec![MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: self.clock.boot_ns(self.t) as i64,
                ts1: ts.ts1,
            })],
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                if let Some(mut target) = offboard_target(sp) {
                    // PX4's local frame to where the body flies.
                    target.position = target.position.map(|p| p + self.origin);
                    self.setpoint = Some((self.t, target));
                }
                vec![]
            }
            other => self.handle_param(other).unwrap_or_default(),
        }
    }

    /// A pilot's mode switch (RC or QGroundControl): PX4 obeys it in the air.
    pub fn pilot_switch(&mut self, mode: sar_interfaces::scenario::PilotMode) {
        use sar_interfaces::scenario::PilotMode;
        if !self.in_air() {
            return;
        }
        match mode {
            PilotMode::Hold => self.hold_here("pilot switched to Hold"),
            PilotMode::ReturnToLaunch => self.set_phase(Phase::RtlClimb, "pilot switched to Return"),
            PilotMode::Land => self.set_phase(Phase::Land, "pilot switched to Land"),
        }
    }

    /// The ground station was heard over PX4's radio.
    pub fn on_ground_heartbeat(&mut self) {
        self.last_peer_heartbeat = Some(self.t);
    }

    fn disarm(&mut self, why: &str) {
        if self.armed {
            self.events.push(format!("disarmed ({why})"));
            if why == "landed" {
                self.say(MavSeverity::MAV_SEVERITY_INFO, "Disarmed by landing");
            }
        }
        self.armed = false;
        self.phase = Phase::Idle;
        self.offboard_fallback = false;
        self.landed_since = None;
    }

    /// PX4's offboard-loss failsafe: the mode COM_OBL_RC_ACT names.
    fn offboard_lost(&mut self) {
        let why = "offboard setpoints stopped (COM_OF_LOSS_T)";
        self.say(
            MavSeverity::MAV_SEVERITY_WARNING,
            "Failsafe activated: no offboard signal",
        );
        let at = self.body.position;
        match self.param_f("COM_OBL_RC_ACT") as i32 {
            3 => self.set_phase(Phase::RtlClimb, why),
            4 | 6 | 7 => self.set_phase(Phase::Land, why),
            5 => self.set_phase(Phase::Hold { at }, why),
            // Position (0), Altitude (1) and Manual (2) alike hold still with centred
            // sticks; the first is PX4's default.
            _ => self.set_phase(Phase::Position { at }, why),
        }
        self.offboard_fallback = true;
    }

    /// Advances sim time by `dt` seconds.
    pub fn step(&mut self, dt: f64) {
        self.t += dt;
        if self.armed {
            let v = self.body.velocity;
            self.battery.drain(dt, v.north.hypot(v.east));
        }
        if self.home.is_none() && self.gnss_reporting() {
            // The first fix: PX4 sets home where it stands (and again where it arms).
            self.home = Some(self.body.position);
        }
        // PX4's data-link loss: act after COM_DL_LOSS_T without a peer heartbeat.
        let dll_act = self.param_f("NAV_DLL_ACT") as i32;
        if dll_act != 0
            && self.in_air()
            && !matches!(self.phase, Phase::RtlClimb | Phase::RtlReturn | Phase::Land)
            && self
                .last_peer_heartbeat
                .is_some_and(|t| self.t - t > self.param_f("COM_DL_LOSS_T"))
        {
            self.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Failsafe activated: no connection to ground control station",
            );
            match dll_act {
                1 => self.hold_here("data link lost"),
                3 => self.set_phase(Phase::Land, "data link lost"),
                _ => self.set_phase(Phase::RtlClimb, "data link lost"),
            }
        }
        if self.phase == Phase::Offboard && !self.setpoint_fresh(self.param_f("COM_OF_LOSS_T")) {
            self.offboard_lost();
        } else if self.offboard_fallback && self.setpoint_fresh(self.param_f("COM_OF_LOSS_T")) {
            self.say(
                MavSeverity::MAV_SEVERITY_INFO,
                "Failsafe cleared: offboard signal regained",
            );
            self.set_phase(
                Phase::Offboard,
                "offboard signal regained: the intended mode again",
            );
        }
        self.body.wind = self.wind;
        if self.armed {
            match (self.phase, self.setpoint) {
                (Phase::Offboard, Some((_, sp))) => {
                    let mut sp = sp;
                    if let Some(p) = sp.position.as_mut() {
                        p.north += self.bias[0];
                        p.east += self.bias[1];
                    }
                    self.body.step_offboard(dt, &sp, &self.limits);
                }
                _ => {
                    let (target, yaw) = self.target();
                    self.body.step(dt, target, yaw, &self.limits);
                }
            }
            self.rest = None;
        } else {
            self.wander();
        }
        self.advance_phase();
    }

    /// At rest PX4's position estimate wanders with the GNSS solution: a slow drift within
    /// `gnss_wander_m` of where the vehicle stands (two swings an axis, of 23 to 61 s),
    /// starting from where it came to rest (boot, or the landing spot).
    fn wander(&mut self) {
        let offset = self.wander_offset(self.t);
        let (spot, at_rest) = *self.rest.get_or_insert((self.body.position, offset));
        self.body.position.north = spot.north + offset[0] - at_rest[0];
        self.body.position.east = spot.east + offset[1] - at_rest[1];
    }

    fn wander_offset(&self, t: f64) -> [f64; 2] {
        use std::f64::consts::TAU;
        let w = self.gnss_wander_m / 2.0 / std::f64::consts::SQRT_2;
        [
            w * ((TAU * t / 23.0).sin() + (TAU * t / 61.0 + 1.0).sin()),
            w * ((TAU * t / 29.0 + 2.0).sin() + (TAU * t / 53.0).sin()),
        ]
    }

    fn home_or_origin(&self) -> Ned {
        self.home.unwrap_or_default()
    }

    /// PX4's home on the Earth (where it booted, before GNSS sets one).
    fn home_geo(&self) -> GeoPoint {
        self.frame.to_geo(&self.home_or_origin())
    }

    fn target(&self) -> (Option<Ned>, Option<f64>) {
        let p = self.body.position;
        let home = self.home_or_origin();
        match self.phase {
            Phase::Idle | Phase::Offboard => (None, None),
            Phase::Takeoff { down } => (Some(Ned::new(p.north, p.east, down)), None),
            Phase::Hold { at } | Phase::Position { at } => (Some(at), None),
            Phase::RtlClimb => (Some(Ned::new(p.north, p.east, p.down.min(self.rtl_down))), None),
            Phase::RtlReturn => (Some(Ned::new(home.north, home.east, p.down)), None),
            Phase::Land => (Some(Ned::new(self.land_at[0], self.land_at[1], 1.0)), None),
        }
    }

    fn advance_phase(&mut self) {
        let p = self.body.position;
        let home = self.home_or_origin();
        match self.phase {
            Phase::Takeoff { down } if (p.down - down).abs() < 0.3 => self.set_phase(
                Phase::Hold {
                    at: Ned::new(p.north, p.east, down),
                },
                "takeoff complete",
            ),
            Phase::RtlClimb if p.down <= self.rtl_down + 0.5 => self.phase = Phase::RtlReturn,
            // PX4 lands once within its acceptance radius of home (NAV_ACC_RAD, 2 m).
            Phase::RtlReturn if (p.north - home.north).hypot(p.east - home.east) < 2.0 => {
                self.land_at = [home.north, home.east];
                self.phase = Phase::Land;
            }
            _ => {}
        }
        if self.armed && self.body.on_ground() && !matches!(self.phase, Phase::Takeoff { .. }) {
            let since = *self.landed_since.get_or_insert(self.t);
            // PX4 COM_DISARM_LAND: 2 s on the ground after landing; 10 s after arming.
            let limit = if matches!(self.phase, Phase::Land) {
                2.0
            } else {
                10.0
            };
            if self.t - since > limit {
                self.disarm("landed");
            }
        } else {
            self.landed_since = None;
        }
    }

    /// The texts PX4 sends now: only to a link that heard a ground station lately (PX4's
    /// STATUSTEXT stream checks `is_gcs_connected()`); stale ones are dropped unsent.
    fn due_texts(&mut self) -> Vec<MavMessage> {
        let t = self.t;
        let gcs_on_link = self
            .companion_gcs_heartbeat
            .is_some_and(|h| t - h <= GCS_HEARTBEAT_TIMEOUT_S);
        if !gcs_on_link {
            self.texts.retain(|(at, _, _)| t - at < TEXT_STALE_S);
            return vec![];
        }
        self.texts
            .drain(..)
            .filter(|(at, _, _)| t - at < TEXT_STALE_S)
            .map(|(_, severity, text)| {
                MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                    severity,
                    text: text.as_str().into(),
                })
            })
            .collect()
    }
}

/// An offboard setpoint as PX4's receiver reads it (`handle_message_set_position_target_
/// local_ned`): local NED only here; each part present unless its type-mask bits say
/// ignore; nothing at all (PX4: "invalid") is no setpoint.
fn offboard_target(sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Option<OffboardTarget> {
    use PositionTargetTypemask as M;
    if sp.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
        return None;
    }
    let m = sp.type_mask;
    let given = |bits: M| !m.intersects(bits);
    let position = given(
        M::POSITION_TARGET_TYPEMASK_X_IGNORE
            | M::POSITION_TARGET_TYPEMASK_Y_IGNORE
            | M::POSITION_TARGET_TYPEMASK_Z_IGNORE,
    )
    .then(|| Ned::new(sp.x as f64, sp.y as f64, sp.z as f64));
    let velocity = given(
        M::POSITION_TARGET_TYPEMASK_VX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_VY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
    )
    .then(|| Ned::new(sp.vx as f64, sp.vy as f64, sp.vz as f64));
    let acceleration = given(
        M::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE,
    )
    .then(|| Ned::new(sp.afx as f64, sp.afy as f64, sp.afz as f64));
    let finite =
        |n: &Option<Ned>| n.is_none_or(|n| n.north.is_finite() && n.east.is_finite() && n.down.is_finite());
    if !(finite(&position) && finite(&velocity) && finite(&acceleration)) {
        return None;
    }
    let yaw = given(M::POSITION_TARGET_TYPEMASK_YAW_IGNORE).then_some(sp.yaw as f64);
    (position.is_some() || velocity.is_some() || acceleration.is_some()).then_some(OffboardTarget {
        position,
        velocity,
        acceleration,
        yaw,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::Message;
    use sar_mavlink::px4::param_id;

    fn long(command: MavCmd, params: [f32; 7]) -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            param4: params[3],
            param5: params[4],
            param6: params[5],
            param7: params[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        })
    }

    fn result(replies: &[MavMessage]) -> MavResult {
        match replies {
            [MavMessage::COMMAND_ACK(a)] => a.result,
            other => panic!("{other:?}"),
        }
    }

    fn run(ap: &mut Autopilot, seconds: f64) {
        for _ in 0..(seconds / 0.01) as usize {
            ap.step(0.01);
        }
    }

    fn setpoint(ap: &mut Autopilot, p: Ned) {
        let mask = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE;
        ap.handle(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            SET_POSITION_TARGET_LOCAL_NED_DATA {
                x: p.north as f32,
                y: p.east as f32,
                z: p.down as f32,
                type_mask: mask,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                ..Default::default()
            },
        ));
    }

    #[test]
    fn arm_takeoff_offboard_rtl_land_disarm() {
        // No GNSS wander: the landing spot is checked to the metre.
        let mut scenario = Scenario::paper_default();
        scenario.autopilot.gnss_wander_m = 0.0;
        let mut ap = Autopilot::new(&scenario);
        let nan = f32::NAN;
        // GNSS first (PX4 arms with a global position only).
        run(&mut ap, 3.0);
        assert_eq!(
            result(&ap.handle(&long(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [nan, 0.0, 0.0, nan, nan, nan, 528.0]
            ))),
            MavResult::MAV_RESULT_DENIED,
            "takeoff refused while disarmed"
        );
        assert_eq!(
            result(&ap.handle(&long(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0., 0., 0., 0., 0., 0.]
            ))),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(
            result(&ap.handle(&long(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [nan, 0.0, 0.0, nan, nan, nan, 528.0]
            ))),
            MavResult::MAV_RESULT_ACCEPTED
        );
        run(&mut ap, 20.0);
        assert_eq!(ap.mode(), FlightMode::Hold);
        assert!(
            (ap.body.position.down + 40.0).abs() < 0.5,
            "{:?}",
            ap.body.position
        );

        let offboard = long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 6.0, 0.0, 0., 0., 0., 0.]);
        assert_eq!(
            result(&ap.handle(&offboard)),
            MavResult::MAV_RESULT_DENIED,
            "no setpoint stream yet"
        );
        let target = Ned::new(50.0, 30.0, -40.0);
        setpoint(&mut ap, target);
        assert_eq!(result(&ap.handle(&offboard)), MavResult::MAV_RESULT_ACCEPTED);
        for _ in 0..300 {
            setpoint(&mut ap, target);
            run(&mut ap, 0.1);
        }
        assert_eq!(ap.mode(), FlightMode::Offboard);
        assert!(
            ap.body.position.horizontal_distance(&target) < 0.5,
            "{:?}",
            ap.body.position
        );
        // Setpoints stop: after COM_OF_LOSS_T PX4 takes COM_OBL_RC_ACT's mode, by default
        // Position (hovering with nobody on the sticks), not Hold.
        run(&mut ap, 1.5);
        assert_eq!(ap.mode(), FlightMode::Position);

        assert_eq!(
            result(&ap.handle(&long(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]))),
            MavResult::MAV_RESULT_ACCEPTED
        );
        run(&mut ap, 60.0);
        assert!(!ap.armed, "disarmed after landing at home");
        assert!(ap.body.position.horizontal_distance(&Ned::default()) < 1.0);
        assert!(ap.body.on_ground());
    }

    /// PX4's local frame is its estimator's, whose origin is not home (its first fix, its
    /// height drifting before take-off): LOCAL_POSITION_NED and HOME_POSITION's x/y/z are
    /// in it, and an offboard point is flown to in it. A stack that took PX4's local frame
    /// for one about home flies off by the difference.
    #[test]
    fn px4s_local_frame_has_the_estimators_origin_not_home() {
        let mut scenario = Scenario::paper_default();
        scenario.autopilot.gnss_wander_m = 0.0;
        scenario.autopilot.estimator_origin_m = [25.0, -15.0, -1.5];
        let mut ap = Autopilot::new(&scenario);
        run(&mut ap, 3.0);
        ap.handle(&long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        ));
        let (mut local, mut home) = (None, None);
        for _ in 0..300 {
            run(&mut ap, 0.01);
            for m in ap.streams_due() {
                match m {
                    MavMessage::LOCAL_POSITION_NED(l) => local = Some((l.x, l.y, l.z)),
                    MavMessage::HOME_POSITION(h) => home = Some((h.x, h.y, h.z)),
                    _ => {}
                }
            }
        }
        assert_eq!(
            local,
            Some((-25.0, 15.0, 1.5)),
            "standing at home, seen from the origin"
        );
        assert_eq!(home, Some((-25.0, 15.0, 1.5)));
        setpoint(&mut ap, Ned::new(-25.0, 15.0, 1.0));
        assert_eq!(
            ap.setpoint.map(|(_, t)| t.position),
            Some(Some(Ned::new(0.0, 0.0, -0.5))),
            "half a metre above home, where the body flies"
        );
    }

    #[test]
    fn arming_checks_and_params() {
        let mut ap = Autopilot::new(&Scenario::paper_default());
        ap.gps_ok = false;
        assert_eq!(
            result(&ap.handle(&long(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0., 0., 0., 0., 0., 0.]
            ))),
            MavResult::MAV_RESULT_DENIED
        );
        let read = ap.handle(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: param_id("COM_DL_LOSS_T"),
        }));
        match &read[..] {
            [MavMessage::PARAM_VALUE(v)] => {
                assert_eq!(
                    ParamValue::from_wire(v.param_value, v.param_type),
                    ParamValue::Int(10)
                )
            }
            other => panic!("{other:?}"),
        }
        let set = ap.handle(&MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: ParamValue::Int(2).to_wire().0,
            target_system: 1,
            target_component: 1,
            param_id: param_id("NAV_DLL_ACT"),
            param_type: MavParamType::MAV_PARAM_TYPE_INT32,
        }));
        assert_eq!(set.len(), 1);
        assert_eq!(ap.param_f("NAV_DLL_ACT"), 2.0);
        assert_eq!(
            ap.handle(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA::default()))
                .len(),
            10
        );
        // A set of the wrong wire type is ignored, as PX4 does ("param types mismatch").
        let wrong = ap.handle(&MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 5.0,
            target_system: 1,
            target_component: 1,
            param_id: param_id("COM_OBL_RC_ACT"),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        assert!(wrong.is_empty());
        assert_eq!(ap.param_f("COM_OBL_RC_ACT"), 0.0);
    }

    #[test]
    fn streams_follow_sim_time() {
        let mut ap = Autopilot::new(&Scenario::paper_default());
        let mut counts = BTreeMap::new();
        for _ in 0..1000 {
            ap.step(0.01);
            for m in ap.streams_due() {
                *counts.entry(m.message_name()).or_insert(0) += 1;
            }
        }
        // 10 s of sim time.
        assert!((9..=11).contains(&counts["HEARTBEAT"]), "{counts:?}");
        assert!((490..=510).contains(&counts["ATTITUDE_QUATERNION"]), "{counts:?}");
        // GNSS (and so the position) only from gnss_start_s, 2 s.
        assert!((230..=250).contains(&counts["GLOBAL_POSITION_INT"]), "{counts:?}");
    }

    /// Ten seconds of a scenario's PX4 on the ground: what it sent, with sim times.
    fn boot(scenario: &Scenario, seconds: f64) -> (Autopilot, Vec<(f64, MavMessage)>) {
        let mut ap = Autopilot::new(scenario);
        let mut sent = Vec::new();
        for _ in 0..(seconds / 0.01) as usize {
            ap.step(0.01);
            sent.extend(ap.streams_due().into_iter().map(|m| (ap.t, m)));
        }
        (ap, sent)
    }

    #[test]
    fn gnss_home_and_position_come_after_the_first_states_and_home_is_set_where_it_arms() {
        let (mut ap, sent) = boot(&Scenario::paper_default(), 5.0);
        let first = |name: &str| {
            sent.iter()
                .find(|(_, m)| m.message_name() == name)
                .map(|(t, _)| *t)
                .unwrap_or(f64::INFINITY)
        };
        assert!(first("HEARTBEAT") < 0.1 && first("ATTITUDE_QUATERNION") < 0.1);
        for late in [
            "GPS_RAW_INT",
            "GLOBAL_POSITION_INT",
            "LOCAL_POSITION_NED",
            "HOME_POSITION",
        ] {
            assert!(first(late) >= 2.0, "{late} at {}", first(late));
        }
        // At rest the estimate wanders, within the scenario's 0.7 m.
        let at_rest = ap.body.position;
        assert!(at_rest.north.hypot(at_rest.east) <= 0.7 + 1e-9, "{at_rest:?}");
        run(&mut ap, 3.0);
        assert!(
            ap.body.position.horizontal_distance(&at_rest) > 0.01,
            "it wanders"
        );
        let arm = long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        );
        assert_eq!(result(&ap.handle(&arm)), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(ap.home, Some(ap.body.position), "home where it armed");
        // A vehicle on another field: PX4's home is there, not at the mission's.
        let mut far = Scenario::paper_default();
        far.autopilot.vehicle_home = Some(GeoPoint {
            lat_deg: 45.467,
            lon_deg: -73.758,
            alt_m: 30.0,
        });
        let (_, sent) = boot(&far, 4.0);
        let home = sent.iter().find_map(|(_, m)| match m {
            MavMessage::HOME_POSITION(h) => Some(h.clone()),
            _ => None,
        });
        let home = home.expect("a home");
        assert!((home.latitude as f64 * 1e-7 - 45.467).abs() < 1e-4, "{home:?}");
    }

    #[test]
    fn a_far_position_only_offboard_setpoint_is_flown_at_px4s_mpc_xy_vel_max_not_the_plans_speed() {
        let mut ap = airborne(&Scenario::paper_default());
        let target = Ned::new(300.0, 300.0, -40.0);
        let mut max_speed = 0.0f64;
        for _ in 0..200 {
            setpoint(&mut ap, target);
            run(&mut ap, 0.05);
            max_speed = max_speed.max(ap.body.velocity.north.hypot(ap.body.velocity.east));
        }
        assert_eq!(ap.mode(), FlightMode::Offboard);
        assert!(max_speed > 11.5 && max_speed <= 12.1, "{max_speed}");
        // The tilt limit, not MPC_ACC_HOR (3 m/s²), bounds the acceleration: faster than
        // 1.5 m/s after half a second.
        let mut ap = airborne(&Scenario::paper_default());
        for _ in 0..10 {
            setpoint(&mut ap, target);
            run(&mut ap, 0.05);
        }
        let v = ap.body.velocity;
        assert!(v.north.hypot(v.east) > 2.5, "{v:?}");
    }

    #[test]
    fn a_moving_setpoint_with_velocity_feed_forward_is_flown_at_its_speed() {
        let mut ap = airborne(&Scenario::paper_default());
        let start = ap.body.position;
        let mut speeds = Vec::new();
        for k in 0..600 {
            // A point moving east at 5 m/s (after a second at rest), velocity feed-forward.
            let t = (k as f64 * 0.05 - 1.0).max(0.0);
            let p = Ned::new(start.north, start.east + 5.0 * t, -40.0);
            let v = if k as f64 * 0.05 > 1.0 { 5.0 } else { 0.0 };
            ap.handle(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
                SET_POSITION_TARGET_LOCAL_NED_DATA {
                    x: p.north as f32,
                    y: p.east as f32,
                    z: p.down as f32,
                    vy: v as f32,
                    type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
                        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
                        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
                        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
                        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
                    coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                    ..Default::default()
                },
            ));
            run(&mut ap, 0.05);
            if k > 200 {
                speeds.push(ap.body.velocity.north.hypot(ap.body.velocity.east));
            }
        }
        let max = speeds.iter().copied().fold(0.0, f64::max);
        let min = speeds.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(max < 5.2 && min > 4.8, "{min}..{max}");
    }

    /// PX4's offboard loss is a mode fallback: the intended mode stays offboard, so when
    /// setpoints come again PX4 is back in offboard by itself; a pilot's switch or a
    /// command during the fallback is the new intended mode, and setpoints change nothing.
    #[test]
    fn px4_returns_to_offboard_from_its_offboard_loss_fallback_unless_someone_chose_a_mode() {
        let mut scenario = Scenario::paper_default();
        scenario.autopilot.params.insert("COM_OBL_RC_ACT".into(), 5.0);
        for meanwhile in ["nothing", "pilot", "hold command"] {
            let mut ap = airborne(&scenario);
            run(&mut ap, 1.1);
            assert_eq!(ap.mode(), FlightMode::Hold, "{meanwhile}");
            match meanwhile {
                "pilot" => ap.pilot_switch(sar_interfaces::scenario::PilotMode::Hold),
                "hold command" => {
                    let hold = long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 4.0, 3.0, 0., 0., 0., 0.]);
                    assert_eq!(result(&ap.handle(&hold)), MavResult::MAV_RESULT_ACCEPTED);
                }
                _ => {}
            }
            run(&mut ap, 3.0);
            let here = ap.body.position;
            setpoint(&mut ap, here);
            run(&mut ap, 0.1);
            let expected = if meanwhile == "nothing" {
                FlightMode::Offboard
            } else {
                FlightMode::Hold
            };
            assert_eq!(ap.mode(), expected, "{meanwhile}");
        }
    }

    #[test]
    fn offboard_loss_takes_the_mode_com_obl_rc_act_names() {
        for (value, mode) in [
            (0.0, FlightMode::Position),
            (5.0, FlightMode::Hold),
            (3.0, FlightMode::ReturnToLaunch),
            (4.0, FlightMode::Land),
        ] {
            let mut scenario = Scenario::paper_default();
            scenario.autopilot.params.insert("COM_OBL_RC_ACT".into(), value);
            let mut ap = airborne(&scenario);
            run(&mut ap, 1.1);
            assert_eq!(ap.mode(), mode, "COM_OBL_RC_ACT = {value}");
        }
    }

    #[test]
    fn px4s_texts_go_only_to_a_link_with_a_ground_station_and_after_the_ack_they_explain() {
        let mut ap = Autopilot::new(&Scenario::paper_default());
        run(&mut ap, 3.0);
        let takeoff = long(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [f32::NAN, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, 528.0],
        );
        // The companion heartbeats as an onboard controller only: nothing is said to it.
        ap.handle(&sar_mavlink::px4::peer_heartbeat(
            MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        ));
        assert_eq!(result(&ap.handle(&takeoff)), MavResult::MAV_RESULT_DENIED);
        ap.step(0.01);
        assert!(texts(&mut ap).is_empty(), "no ground station on the link");
        // With a ground station's heartbeat on the link, the refusal's reason follows its
        // COMMAND_ACK (the reply above came first; the text with the next telemetry).
        ap.handle(&sar_mavlink::px4::peer_heartbeat(MavType::MAV_TYPE_GCS));
        let replies = ap.handle(&takeoff);
        assert!(matches!(&replies[..], [MavMessage::COMMAND_ACK(_)]));
        ap.step(0.01);
        let said = texts(&mut ap);
        assert_eq!(said.len(), 2, "{said:?}");
        assert!(said.iter().all(|t| t.starts_with("Takeoff denied")), "{said:?}");
        // A ground station gone 2.5 s: silent again.
        run(&mut ap, 2.6);
        assert_eq!(result(&ap.handle(&takeoff)), MavResult::MAV_RESULT_DENIED);
        ap.step(0.01);
        assert!(texts(&mut ap).is_empty());
    }

    #[test]
    fn parameter_changes_from_the_ground_reach_the_companion_only_now_and_then() {
        let mut ap = Autopilot::new(&Scenario::paper_default());
        ap.step(0.01);
        ap.ground_param_set("NAV_DLL_ACT", 2.0);
        let mut announced = Vec::new();
        let mut grab = |ap: &mut Autopilot| {
            for m in ap.streams_due() {
                if let MavMessage::PARAM_VALUE(v) = m {
                    announced.push(sar_mavlink::px4::param_name(&v.param_id));
                }
            }
        };
        ap.step(0.01);
        grab(&mut ap);
        // Quick successive changes after that sweep are never announced.
        for (name, v) in [("GF_ACTION", 3.0), ("BAT_LOW_THR", 0.2)] {
            ap.step(0.2);
            ap.ground_param_set(name, v);
            ap.step(0.01);
            grab(&mut ap);
        }
        assert_eq!(announced, ["NAV_DLL_ACT"]);
        assert_eq!(ap.param_f("GF_ACTION"), 3.0, "PX4 has them all the same");
        // A read-back finds them.
        let read = ap.handle(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: param_id("BAT_LOW_THR"),
        }));
        assert!(matches!(&read[..], [MavMessage::PARAM_VALUE(v)] if (v.param_value - 0.2).abs() < 1e-6));
    }

    fn texts(ap: &mut Autopilot) -> Vec<String> {
        ap.streams_due()
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => {
                    Some(t.text.to_str().unwrap_or("").trim_end_matches('\0').to_string())
                }
                _ => None,
            })
            .collect()
    }

    /// Armed, at 40 m in Hold, offboard just entered on a setpoint where it is.
    fn airborne(scenario: &Scenario) -> Autopilot {
        let mut ap = Autopilot::new(scenario);
        run(&mut ap, 3.0);
        let nan = f32::NAN;
        let arm = long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        );
        assert_eq!(result(&ap.handle(&arm)), MavResult::MAV_RESULT_ACCEPTED);
        let takeoff = long(MavCmd::MAV_CMD_NAV_TAKEOFF, [nan, 0.0, 0.0, nan, nan, nan, 528.0]);
        assert_eq!(result(&ap.handle(&takeoff)), MavResult::MAV_RESULT_ACCEPTED);
        run(&mut ap, 25.0);
        let here = ap.body.position;
        setpoint(&mut ap, here);
        let offboard = long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 6.0, 0.0, 0., 0., 0., 0.]);
        assert_eq!(result(&ap.handle(&offboard)), MavResult::MAV_RESULT_ACCEPTED);
        ap
    }
}
