//! A PX4-like autopilot around the point-mass body: PX4's modes and their transitions,
//! arming checks, command acknowledgements, offboard rules, RTL, parameters, and the
//! telemetry PX4 streams to a companion, at PX4-like rates. Pure: driven by `handle`
//! (incoming MAVLink), `step` (sim time) and `telemetry` (what is due now). This file is
//! the mode machine; COMMAND_LONG handling is in [`commands`], the parameter server in
//! [`params`], the telemetry encoding and its rates in [`telemetry`].
//!
//! Invariants: everything sent is stamped with sim time; offboard is refused unless
//! setpoints arrived in the last 0.5 s and is left for Hold after COM_OF_LOSS_T without
//! them; the vehicle disarms after landing.

mod commands;
mod params;
mod telemetry;

use crate::dynamics::{Battery, Body, Limits};
use mavlink::dialects::common::*;
use params::default_params;
use sar_interfaces::geo::LocalFrame;
use sar_interfaces::messages::{FlightMode, GeoPoint, Ned};
use sar_interfaces::scenario::{AutopilotClock, Scenario};
use sar_mavlink::px4::ParamValue;
use std::collections::BTreeMap;
use telemetry::Schedule;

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
    Offboard,
    /// RTL: climb to the return altitude, fly home, then land.
    RtlClimb,
    RtlReturn,
    Land,
}

fn mode_of(phase: Phase) -> FlightMode {
    match phase {
        Phase::Idle | Phase::Hold { .. } => FlightMode::Hold,
        Phase::Takeoff { .. } => FlightMode::Takeoff,
        Phase::Offboard => FlightMode::Offboard,
        Phase::RtlClimb | Phase::RtlReturn => FlightMode::ReturnToLaunch,
        Phase::Land => FlightMode::Land,
    }
}

pub struct Autopilot {
    /// Sim seconds since boot.
    pub t: f64,
    frame: LocalFrame,
    home: GeoPoint,
    pub body: Body,
    limits: Limits,
    rtl_down: f64,
    pub armed: bool,
    phase: Phase,
    pub battery: Battery,
    pub gps_ok: bool,
    /// Wind the position controller does not see, (north, east) m/s.
    pub wind: [f64; 2],
    /// Offset of every offboard setpoint flown, (north, east) m.
    pub bias: [f64; 2],
    /// Where the landing under way touches down, (north, east) m.
    land_at: [f64; 2],
    params: BTreeMap<&'static str, ParamValue>,
    setpoint: Option<(f64, Ned, Option<f64>)>,
    /// Sim time of the last heartbeat from a ground station or companion.
    last_peer_heartbeat: Option<f64>,
    landed_since: Option<f64>,
    schedule: Schedule,
    /// The boot clock every stamp is on.
    clock: AutopilotClock,
    /// Human-readable record of mode changes and refusals, drained by the caller for its log.
    pub events: Vec<String>,
    /// The pilot's radio, when one is bound: each channel's pulse width, µs.
    pub rc: Option<[u16; 18]>,
}

impl Autopilot {
    pub fn new(scenario: &Scenario) -> Self {
        let mut params = default_params();
        params.insert(
            "RTL_RETURN_ALT",
            ParamValue::Float(scenario.flight.rtl_altitude_m as f32),
        );
        params.insert(
            "MPC_XY_CRUISE",
            ParamValue::Float(scenario.flight.speed_m_s as f32),
        );
        Self {
            t: 0.0,
            frame: scenario.frame(),
            home: scenario.home,
            body: Body::default(),
            limits: Limits::new(scenario.flight.speed_m_s),
            rtl_down: -scenario.flight.rtl_altitude_m,
            armed: false,
            phase: Phase::Idle,
            battery: Battery::new(&scenario.battery),
            gps_ok: true,
            wind: [0.0, 0.0],
            bias: [0.0, 0.0],
            land_at: [0.0, 0.0],
            params,
            setpoint: None,
            last_peer_heartbeat: None,
            landed_since: None,
            schedule: Schedule::default(),
            clock: scenario.autopilot_clock,
            events: Vec::new(),
            rc: None,
        }
    }

    pub fn mode(&self) -> FlightMode {
        mode_of(self.phase)
    }

    fn param_f(&self, name: &str) -> f64 {
        self.params.get(name).map(|v| v.as_f64()).unwrap_or(0.0)
    }

    fn set_phase(&mut self, phase: Phase, why: &str) {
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
        self.setpoint.is_some_and(|(t, _, _)| self.t - t <= within)
    }

    /// Handles one incoming message; returns the replies.
    pub fn handle(&mut self, msg: &MavMessage) -> Vec<MavMessage> {
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                // PX4's data link is the ground station's; a companion is no GCS.
                if hb.mavtype == MavType::MAV_TYPE_GCS {
                    self.last_peer_heartbeat = Some(self.t);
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
                let ignore_pos = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE;
                if !sp.type_mask.intersects(ignore_pos)
                    && sp.coordinate_frame == MavFrame::MAV_FRAME_LOCAL_NED
                {
                    let yaw = (!sp
                        .type_mask
                        .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE))
                    .then_some(sp.yaw as f64);
                    self.setpoint = Some((self.t, Ned::new(sp.x as f64, sp.y as f64, sp.z as f64), yaw));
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
        }
        self.armed = false;
        self.phase = Phase::Idle;
        self.landed_since = None;
    }

    /// Advances sim time by `dt` seconds.
    pub fn step(&mut self, dt: f64) {
        self.t += dt;
        if self.armed {
            let v = self.body.velocity;
            self.battery.drain(dt, v.north.hypot(v.east));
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
            match dll_act {
                1 => self.hold_here("data link lost"),
                3 => self.set_phase(Phase::Land, "data link lost"),
                _ => self.set_phase(Phase::RtlClimb, "data link lost"),
            }
        }
        if self.phase == Phase::Offboard && !self.setpoint_fresh(self.param_f("COM_OF_LOSS_T")) {
            self.hold_here("offboard setpoints stopped (COM_OF_LOSS_T)");
        }
        let (target, yaw) = self.target();
        if self.armed {
            self.body.step(dt, target, yaw, &self.limits);
            if !self.body.on_ground() {
                self.body.position.north += self.wind[0] * dt;
                self.body.position.east += self.wind[1] * dt;
            }
        }
        self.advance_phase();
    }

    fn target(&self) -> (Option<Ned>, Option<f64>) {
        let p = self.body.position;
        match self.phase {
            Phase::Idle => (None, None),
            Phase::Takeoff { down } => (Some(Ned::new(p.north, p.east, down)), None),
            Phase::Hold { at } => (Some(at), None),
            Phase::Offboard => match self.setpoint {
                Some((_, sp, yaw)) => (
                    Some(Ned::new(sp.north + self.bias[0], sp.east + self.bias[1], sp.down)),
                    yaw,
                ),
                None => (None, None),
            },
            Phase::RtlClimb => (Some(Ned::new(p.north, p.east, p.down.min(self.rtl_down))), None),
            Phase::RtlReturn => (Some(Ned::new(0.0, 0.0, p.down)), None),
            Phase::Land => (Some(Ned::new(self.land_at[0], self.land_at[1], 1.0)), None),
        }
    }

    fn advance_phase(&mut self) {
        let p = self.body.position;
        match self.phase {
            Phase::Takeoff { down } if (p.down - down).abs() < 0.3 => self.set_phase(
                Phase::Hold {
                    at: Ned::new(p.north, p.east, down),
                },
                "takeoff complete",
            ),
            Phase::RtlClimb if p.down <= self.rtl_down + 0.5 => self.phase = Phase::RtlReturn,
            // PX4 lands once within its acceptance radius of home (NAV_ACC_RAD, 2 m).
            Phase::RtlReturn if p.north.hypot(p.east) < 2.0 => {
                self.land_at = [0.0, 0.0];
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
        let mut ap = Autopilot::new(&Scenario::paper_default());
        let nan = f32::NAN;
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
        // Setpoints stop: PX4 falls back to Hold after COM_OF_LOSS_T.
        run(&mut ap, 1.5);
        assert_eq!(ap.mode(), FlightMode::Hold);

        assert_eq!(
            result(&ap.handle(&long(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]))),
            MavResult::MAV_RESULT_ACCEPTED
        );
        run(&mut ap, 60.0);
        assert!(!ap.armed, "disarmed after landing at home");
        assert!(ap.body.position.horizontal_distance(&Ned::default()) < 1.0);
        assert!(ap.body.on_ground());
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
            9
        );
    }

    #[test]
    fn telemetry_rates_follow_sim_time() {
        let mut ap = Autopilot::new(&Scenario::paper_default());
        let mut counts = BTreeMap::new();
        for _ in 0..1000 {
            ap.step(0.01);
            for m in ap.telemetry() {
                *counts.entry(m.message_name()).or_insert(0) += 1;
            }
        }
        // 10 s of sim time.
        assert!((9..=11).contains(&counts["HEARTBEAT"]), "{counts:?}");
        assert!((490..=510).contains(&counts["ATTITUDE_QUATERNION"]), "{counts:?}");
        assert!((290..=310).contains(&counts["GLOBAL_POSITION_INT"]), "{counts:?}");
    }
}
