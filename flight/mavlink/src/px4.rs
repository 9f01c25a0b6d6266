//! PX4's conventions on top of MAVLink: its custom flight modes, its bytewise parameter
//! encoding, and the failsafe parameters the mission cares about.
//!
//! Invariant: `decode_mode(encode_mode(m)) == m` for every mode we command, and the
//! numbers match PX4's `px4_custom_mode.h` (checked independently by the pymavlink test).

use mavlink::dialects::common::{
    HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavParamType, MavState, MavType,
};
use sar_interfaces::messages::FlightMode;

/// PX4 main modes (`PX4_CUSTOM_MAIN_MODE_*`).
pub mod main_mode {
    pub const MANUAL: u8 = 1;
    pub const ALTCTL: u8 = 2;
    pub const POSCTL: u8 = 3;
    pub const AUTO: u8 = 4;
    pub const ACRO: u8 = 5;
    pub const OFFBOARD: u8 = 6;
    pub const STABILIZED: u8 = 7;
}

/// PX4 AUTO sub modes (`PX4_CUSTOM_SUB_MODE_AUTO_*`).
pub mod auto_mode {
    pub const READY: u8 = 1;
    pub const TAKEOFF: u8 = 2;
    pub const LOITER: u8 = 3;
    pub const MISSION: u8 = 4;
    pub const RTL: u8 = 5;
    pub const LAND: u8 = 6;
}

/// The HEARTBEAT `custom_mode` for a (main, sub) pair: main in bits 16-23, sub in 24-31.
pub fn custom_mode(main: u8, sub: u8) -> u32 {
    ((main as u32) << 16) | ((sub as u32) << 24)
}

/// (main, sub) of the PX4 mode that implements `mode`.
pub fn encode_mode(mode: FlightMode) -> (u8, u8) {
    use auto_mode::*;
    use main_mode::*;
    match mode {
        FlightMode::Manual | FlightMode::Unknown => (MANUAL, 0),
        FlightMode::Altitude => (ALTCTL, 0),
        FlightMode::Position => (POSCTL, 0),
        FlightMode::Hold => (AUTO, LOITER),
        FlightMode::Mission => (AUTO, MISSION),
        FlightMode::ReturnToLaunch => (AUTO, RTL),
        FlightMode::Land => (AUTO, LAND),
        FlightMode::Takeoff => (AUTO, TAKEOFF),
        FlightMode::Offboard => (OFFBOARD, 0),
    }
}

/// The flight mode a HEARTBEAT's `custom_mode` stands for.
pub fn decode_mode(custom_mode: u32) -> FlightMode {
    use auto_mode::*;
    use main_mode::*;
    let main = ((custom_mode >> 16) & 0xFF) as u8;
    let sub = ((custom_mode >> 24) & 0xFF) as u8;
    match (main, sub) {
        (MANUAL | ACRO | STABILIZED, _) => FlightMode::Manual,
        (ALTCTL, _) => FlightMode::Altitude,
        (POSCTL, _) => FlightMode::Position,
        (OFFBOARD, _) => FlightMode::Offboard,
        (AUTO, LOITER | READY) => FlightMode::Hold,
        (AUTO, MISSION) => FlightMode::Mission,
        (AUTO, RTL) => FlightMode::ReturnToLaunch,
        (AUTO, LAND) => FlightMode::Land,
        (AUTO, TAKEOFF) => FlightMode::Takeoff,
        _ => FlightMode::Unknown,
    }
}

/// A parameter value as PX4 types it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamValue {
    Int(i32),
    Float(f32),
}

impl ParamValue {
    /// PX4 sends integers bytewise: the int's bits in the float field
    /// (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
    pub fn to_wire(self) -> (f32, MavParamType) {
        match self {
            ParamValue::Int(i) => (f32::from_bits(i as u32), MavParamType::MAV_PARAM_TYPE_INT32),
            ParamValue::Float(f) => (f, MavParamType::MAV_PARAM_TYPE_REAL32),
        }
    }

    pub fn from_wire(value: f32, ty: MavParamType) -> Self {
        match ty {
            MavParamType::MAV_PARAM_TYPE_REAL32 | MavParamType::MAV_PARAM_TYPE_REAL64 => {
                ParamValue::Float(value)
            }
            _ => ParamValue::Int(value.to_bits() as i32),
        }
    }

    pub fn as_f64(self) -> f64 {
        match self {
            ParamValue::Int(i) => i as f64,
            ParamValue::Float(f) => f as f64,
        }
    }

    /// `v` as a value of this one's type (an integer parameter stays an integer).
    pub fn with_value(self, v: f64) -> Self {
        match self {
            ParamValue::Int(_) => ParamValue::Int(v as i32),
            ParamValue::Float(_) => ParamValue::Float(v as f32),
        }
    }

    /// Whether `ty` on the wire is this parameter's type (PX4 ignores a PARAM_SET whose
    /// type is not the parameter's: "param types mismatch").
    pub fn wire_type_matches(self, ty: MavParamType) -> bool {
        matches!(
            (self, ty),
            (ParamValue::Int(_), MavParamType::MAV_PARAM_TYPE_INT32)
                | (ParamValue::Float(_), MavParamType::MAV_PARAM_TYPE_REAL32)
        )
    }
}

impl std::fmt::Display for ParamValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ParamValue::Int(i) => write!(f, "{i}"),
            ParamValue::Float(v) => write!(f, "{v}"),
        }
    }
}

/// The heartbeat of a MAVLink peer that is no autopilot, as `mavtype` (a ground
/// station's, a companion's): what the bridge, the simulated ground station and the tests
/// send.
pub fn peer_heartbeat(mavtype: MavType) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Parameter names are NUL-padded 16-byte fields.
pub fn param_id(name: &str) -> mavlink::types::CharArray<16> {
    name.into()
}

pub fn param_name(id: &mavlink::types::CharArray<16>) -> String {
    id.to_str().unwrap_or("").trim_end_matches('\0').to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_round_trip_and_match_px4_numbers() {
        for m in [
            FlightMode::Hold,
            FlightMode::Offboard,
            FlightMode::ReturnToLaunch,
            FlightMode::Land,
            FlightMode::Takeoff,
            FlightMode::Position,
            FlightMode::Mission,
        ] {
            let (main, sub) = encode_mode(m);
            assert_eq!(decode_mode(custom_mode(main, sub)), m);
        }
        // PX4 reports AUTO.LOITER as 0x03040000 and OFFBOARD as 0x00060000.
        assert_eq!(custom_mode(4, 3), 0x0304_0000);
        assert_eq!(decode_mode(0x0006_0000), FlightMode::Offboard);
        assert_eq!(decode_mode(0x0504_0000), FlightMode::ReturnToLaunch);
    }

    #[test]
    fn integer_params_travel_bytewise() {
        let (wire, ty) = ParamValue::Int(10).to_wire();
        assert_eq!(wire.to_bits(), 10);
        assert_eq!(ParamValue::from_wire(wire, ty), ParamValue::Int(10));
        let (wire, ty) = ParamValue::Float(0.15).to_wire();
        assert_eq!(ParamValue::from_wire(wire, ty), ParamValue::Float(0.15));
        assert_eq!(param_name(&param_id("GF_ACTION")), "GF_ACTION");
    }
}
