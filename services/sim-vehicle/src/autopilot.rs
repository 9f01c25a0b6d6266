//! A PX4-like autopilot around the point-mass body: PX4's modes and their transitions,
//! arming checks, command acknowledgements, offboard rules, RTL, parameters, and the
//! telemetry PX4 streams to a companion, at PX4-like rates. Pure: driven by `handle`
//! (incoming MAVLink), `step` (sim time) and `telemetry` (what is due now).
//!
//! Invariants: everything sent is stamped with sim time; offboard is refused unless
//! setpoints arrived in the last 0.5 s and is left for Hold after COM_OF_LOSS_T without
//! them; the vehicle disarms after landing.

use crate::dynamics::{Battery, Body, Limits};
use mavlink::dialects::common::*;
use sar_interfaces::geo::LocalFrame;
use sar_interfaces::messages::{FlightMode, GeoPoint, Ned};
use sar_interfaces::scenario::Scenario;
use sar_mavlink::px4::{self, ParamValue, param_id, param_name};
use std::collections::BTreeMap;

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

/// A message rate schedule in sim time.
#[derive(Debug, Clone)]
struct Every {
    period: f64,
    next: f64,
}

impl Every {
    fn hz(rate: f64) -> Self {
        Self {
            period: 1.0 / rate,
            next: 0.0,
        }
    }
    fn due(&mut self, t: f64) -> bool {
        if t + 1e-9 >= self.next {
            self.next = (self.next + self.period).max(t);
            true
        } else {
            false
        }
    }
}

#[derive(Debug, Clone)]
struct Schedule {
    heartbeat: Every,
    attitude: Every,
    local: Every,
    global: Every,
    gps: Every,
    sys_status: Every,
    battery: Every,
    extended: Every,
    home: Every,
}

impl Default for Schedule {
    fn default() -> Self {
        Self {
            heartbeat: Every::hz(1.0),
            attitude: Every::hz(50.0),
            local: Every::hz(30.0),
            global: Every::hz(30.0),
            gps: Every::hz(5.0),
            sys_status: Every::hz(2.0),
            battery: Every::hz(1.0),
            extended: Every::hz(2.0),
            home: Every::hz(0.5),
        }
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
    params: BTreeMap<&'static str, ParamValue>,
    setpoint: Option<(f64, Ned, Option<f64>)>,
    /// Sim time of the last heartbeat from a ground station or companion.
    last_peer_heartbeat: Option<f64>,
    landed_since: Option<f64>,
    schedule: Schedule,
    /// Human-readable record of mode changes and refusals, drained by the caller for its log.
    pub events: Vec<String>,
}

/// PX4's defaults for the parameters the bridge checks (v1.14).
fn default_params() -> BTreeMap<&'static str, ParamValue> {
    BTreeMap::from([
        ("GF_ACTION", ParamValue::Int(2)),
        ("NAV_DLL_ACT", ParamValue::Int(0)),
        ("COM_DL_LOSS_T", ParamValue::Int(10)),
        ("BAT_LOW_THR", ParamValue::Float(0.15)),
        ("BAT_CRIT_THR", ParamValue::Float(0.07)),
        ("COM_OF_LOSS_T", ParamValue::Float(1.0)),
        ("MIS_TAKEOFF_ALT", ParamValue::Float(2.5)),
        ("RTL_RETURN_ALT", ParamValue::Float(60.0)),
        ("MPC_XY_CRUISE", ParamValue::Float(5.0)),
    ])
}

fn ack(command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result })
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
            params,
            setpoint: None,
            last_peer_heartbeat: None,
            landed_since: None,
            schedule: Schedule::default(),
            events: Vec::new(),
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
                if matches!(
                    hb.mavtype,
                    MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
                ) {
                    self.last_peer_heartbeat = Some(self.t);
                }
                vec![]
            }
            MavMessage::COMMAND_LONG(c) => vec![self.command(c)],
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
            MavMessage::PARAM_REQUEST_READ(r) => {
                let name = param_name(&r.param_id);
                let found = if r.param_index >= 0 {
                    self.params
                        .iter()
                        .nth(r.param_index as usize)
                        .map(|(k, v)| (*k, *v))
                } else {
                    self.params.get_key_value(name.as_str()).map(|(k, v)| (*k, *v))
                };
                found
                    .map(|(k, v)| vec![self.param_value(k, v)])
                    .unwrap_or_default()
            }
            MavMessage::PARAM_REQUEST_LIST(_) => {
                self.params.iter().map(|(k, v)| self.param_value(k, *v)).collect()
            }
            MavMessage::PARAM_SET(s) => {
                let name = param_name(&s.param_id);
                let Some((&key, current)) = self.params.get_key_value(name.as_str()) else {
                    return vec![];
                };
                let value = match current {
                    ParamValue::Int(_) => {
                        ParamValue::Int(ParamValue::from_wire(s.param_value, s.param_type).as_f64() as i32)
                    }
                    ParamValue::Float(_) => {
                        ParamValue::Float(ParamValue::from_wire(s.param_value, s.param_type).as_f64() as f32)
                    }
                };
                self.params.insert(key, value);
                self.events.push(format!("param {key} set to {value}"));
                vec![self.param_value(key, value)]
            }
            _ => vec![],
        }
    }

    fn param_value(&self, name: &str, v: ParamValue) -> MavMessage {
        let (param_value, param_type) = v.to_wire();
        let index = self.params.keys().position(|k| *k == name).unwrap_or(0);
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value,
            param_count: self.params.len() as u16,
            param_index: index as u16,
            param_id: param_id(name),
            param_type,
        })
    }

    fn command(&mut self, c: &COMMAND_LONG_DATA) -> MavMessage {
        use MavCmd::*;
        use MavResult::*;
        let refuse = |this: &mut Self, why: &str| {
            this.events.push(format!("refused {:?}: {why}", c.command));
            ack(c.command, MAV_RESULT_DENIED)
        };
        match c.command {
            MAV_CMD_COMPONENT_ARM_DISARM if c.param1 >= 0.5 => {
                if self.armed {
                    return ack(c.command, MAV_RESULT_ACCEPTED);
                }
                if !self.gps_ok {
                    return refuse(self, "arming check: no GPS fix");
                }
                if self.battery.percent < self.param_f("BAT_CRIT_THR") * 100.0 {
                    return refuse(self, "arming check: battery critical");
                }
                self.armed = true;
                self.landed_since = Some(self.t);
                self.events.push("armed".into());
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_COMPONENT_ARM_DISARM => {
                // 21196 is PX4's force-disarm magic number.
                if self.in_air() && c.param2 != 21196.0 {
                    return refuse(self, "disarm in flight");
                }
                self.disarm("commanded");
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_NAV_TAKEOFF => {
                if !self.armed {
                    return refuse(self, "takeoff while disarmed");
                }
                let amsl = c.param7 as f64;
                let above_home = if amsl.is_finite() {
                    amsl - self.home.alt_m
                } else {
                    self.param_f("MIS_TAKEOFF_ALT")
                };
                if above_home < 1.0 {
                    return refuse(self, "takeoff altitude below 1 m");
                }
                self.set_phase(Phase::Takeoff { down: -above_home }, "takeoff command");
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_DO_SET_MODE => {
                let main = c.param2 as u8;
                let sub = c.param3 as u8;
                match px4::decode_mode(px4::custom_mode(main, sub)) {
                    FlightMode::Offboard => {
                        if !self.setpoint_fresh(0.5) {
                            return refuse(self, "offboard without a setpoint stream");
                        }
                        self.set_phase(Phase::Offboard, "mode command");
                    }
                    FlightMode::Hold => self.hold_here("mode command"),
                    FlightMode::ReturnToLaunch => {
                        if !self.in_air() {
                            return refuse(self, "RTL on the ground");
                        }
                        self.set_phase(Phase::RtlClimb, "mode command");
                    }
                    FlightMode::Land => self.set_phase(Phase::Land, "mode command"),
                    other => {
                        self.events.push(format!("unsupported mode {other:?}"));
                        return ack(c.command, MAV_RESULT_UNSUPPORTED);
                    }
                }
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                if !self.in_air() {
                    return refuse(self, "RTL on the ground");
                }
                self.set_phase(Phase::RtlClimb, "RTL command");
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_NAV_LAND => {
                if self.in_air() {
                    self.set_phase(Phase::Land, "land command");
                }
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_REQUEST_MESSAGE | MAV_CMD_SET_MESSAGE_INTERVAL => ack(c.command, MAV_RESULT_ACCEPTED),
            _ => ack(c.command, MAV_RESULT_UNSUPPORTED),
        }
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
                Some((_, sp, yaw)) => (Some(sp), yaw),
                None => (None, None),
            },
            Phase::RtlClimb => (Some(Ned::new(p.north, p.east, p.down.min(self.rtl_down))), None),
            Phase::RtlReturn => (Some(Ned::new(0.0, 0.0, p.down)), None),
            Phase::Land => (Some(Ned::new(p.north, p.east, 1.0)), None),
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
            Phase::RtlReturn if p.north.hypot(p.east) < 0.5 => self.phase = Phase::Land,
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

    fn base_mode(&self) -> MavModeFlag {
        let mut m =
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if self.armed {
            m |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        if !matches!(self.phase, Phase::Idle) {
            m |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED | MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED;
        }
        m
    }

    fn landed_state(&self) -> MavLandedState {
        match self.phase {
            _ if !self.armed || self.body.on_ground() && !matches!(self.phase, Phase::Takeoff { .. }) => {
                MavLandedState::MAV_LANDED_STATE_ON_GROUND
            }
            Phase::Takeoff { .. } => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
            Phase::Land => MavLandedState::MAV_LANDED_STATE_LANDING,
            _ => MavLandedState::MAV_LANDED_STATE_IN_AIR,
        }
    }

    /// The telemetry due at the current sim time.
    pub fn telemetry(&mut self) -> Vec<MavMessage> {
        let t = self.t;
        let ms = (t * 1000.0) as u32;
        let mut out = Vec::new();
        let b = self.body;
        if self.schedule.heartbeat.due(t) {
            let (main, sub) = px4::encode_mode(self.mode());
            let status = if self.battery.percent < self.param_f("BAT_CRIT_THR") * 100.0 {
                MavState::MAV_STATE_CRITICAL
            } else if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            };
            out.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: px4::custom_mode(main, sub),
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                base_mode: self.base_mode(),
                system_status: status,
                mavlink_version: 3,
            }));
        }
        if self.schedule.attitude.due(t) {
            let q = b.attitude();
            out.push(MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: ms,
                q1: q.w as f32,
                q2: q.x as f32,
                q3: q.y as f32,
                q4: q.z as f32,
                ..Default::default()
            }));
        }
        if self.schedule.local.due(t) {
            out.push(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: ms,
                x: b.position.north as f32,
                y: b.position.east as f32,
                z: b.position.down as f32,
                vx: b.velocity.north as f32,
                vy: b.velocity.east as f32,
                vz: b.velocity.down as f32,
            }));
        }
        if self.schedule.global.due(t) && self.gps_ok {
            let g = self.frame.to_geo(&b.position);
            out.push(MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: ms,
                lat: (g.lat_deg * 1e7).round() as i32,
                lon: (g.lon_deg * 1e7).round() as i32,
                alt: (g.alt_m * 1e3).round() as i32,
                relative_alt: (-b.position.down * 1e3).round() as i32,
                vx: (b.velocity.north * 100.0).round() as i16,
                vy: (b.velocity.east * 100.0).round() as i16,
                vz: (b.velocity.down * 100.0).round() as i16,
                hdg: ((b.yaw_rad.to_degrees().rem_euclid(360.0)) * 100.0) as u16,
            }));
        }
        if self.schedule.gps.due(t) {
            let g = self.frame.to_geo(&b.position);
            out.push(MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                time_usec: (t * 1e6) as u64,
                lat: (g.lat_deg * 1e7).round() as i32,
                lon: (g.lon_deg * 1e7).round() as i32,
                alt: (g.alt_m * 1e3).round() as i32,
                eph: if self.gps_ok { 80 } else { u16::MAX },
                epv: if self.gps_ok { 120 } else { u16::MAX },
                vel: (b.velocity.north.hypot(b.velocity.east) * 100.0) as u16,
                cog: u16::MAX,
                fix_type: if self.gps_ok {
                    GpsFixType::GPS_FIX_TYPE_3D_FIX
                } else {
                    GpsFixType::GPS_FIX_TYPE_NO_FIX
                },
                satellites_visible: if self.gps_ok { 14 } else { 0 },
            }));
        }
        if self.schedule.sys_status.due(t) {
            out.push(MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                voltage_battery: (self.battery.voltage() * 1000.0) as u16,
                current_battery: if self.armed { 1500 } else { 50 },
                battery_remaining: self.battery.percent.round() as i8,
                load: 300,
                ..Default::default()
            }));
        }
        if self.schedule.battery.due(t) {
            let mut voltages = [u16::MAX; 10];
            for v in voltages.iter_mut().take(self.battery.cells() as usize) {
                *v = self.battery.cell_mv();
            }
            out.push(MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                voltages,
                current_battery: if self.armed { 1500 } else { 50 },
                battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                battery_remaining: self.battery.percent.round() as i8,
                temperature: i16::MAX,
                current_consumed: -1,
                energy_consumed: -1,
                id: 0,
            }));
        }
        if self.schedule.extended.due(t) {
            out.push(MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: self.landed_state(),
            }));
        }
        if self.schedule.home.due(t) {
            out.push(MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                latitude: (self.home.lat_deg * 1e7).round() as i32,
                longitude: (self.home.lon_deg * 1e7).round() as i32,
                altitude: (self.home.alt_m * 1e3).round() as i32,
                q: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            }));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::Message;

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
