//! What a forwarded ground station may send to the autopilot.
//!
//! Invariant: with `gcs_control` off, only traffic that reads passes (heartbeats, time
//! sync, parameter, mission and log reads, message requests): nothing that arms, moves,
//! reconfigures or writes to the autopilot. With it on, everything passes and every
//! command or write is named for the log.

use mavlink::Message;
use mavlink::dialects::common::{MavCmd, MavMessage};

/// Commands that only ask the autopilot to send something (the superseded REQUEST_*
/// commands became REQUEST_MESSAGE, which QGroundControl and MAVSDK send).
fn reads(command: MavCmd) -> bool {
    matches!(command, MavCmd::MAV_CMD_REQUEST_MESSAGE)
}

/// How a ground-station frame is treated on its way to the autopilot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GroundFrame {
    /// Reads: forwarded.
    Read,
    /// Commands or writes, forwarded because `gcs_control` is on: name them in the log.
    Control(String),
    /// Commands or writes while `gcs_control` is off: dropped, and what it was.
    Refused(String),
}

/// What to do with `msg` from the ground station.
pub fn classify(msg: &MavMessage, control: bool) -> GroundFrame {
    let read = match msg {
        MavMessage::HEARTBEAT(_)
        | MavMessage::TIMESYNC(_)
        | MavMessage::SYSTEM_TIME(_)
        | MavMessage::PARAM_REQUEST_READ(_)
        | MavMessage::PARAM_REQUEST_LIST(_)
        | MavMessage::MISSION_REQUEST_LIST(_)
        | MavMessage::MISSION_REQUEST_INT(_)
        | MavMessage::MISSION_ACK(_)
        | MavMessage::LOG_REQUEST_LIST(_)
        | MavMessage::LOG_REQUEST_DATA(_)
        | MavMessage::LOG_REQUEST_END(_) => true,
        MavMessage::COMMAND_LONG(c) => reads(c.command),
        MavMessage::COMMAND_INT(c) => reads(c.command),
        _ => false,
    };
    if read {
        return GroundFrame::Read;
    }
    let what = match msg {
        MavMessage::COMMAND_LONG(c) => format!("COMMAND_LONG {:?}", c.command),
        MavMessage::COMMAND_INT(c) => format!("COMMAND_INT {:?}", c.command),
        m => m.message_name().to_string(),
    };
    if control {
        GroundFrame::Control(what)
    } else {
        GroundFrame::Refused(what)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    fn long(command: MavCmd) -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command,
            ..Default::default()
        })
    }

    #[test]
    fn a_read_only_ground_station_can_look_but_not_arm_move_or_write() {
        for m in [
            MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
            MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA::default()),
            long(MavCmd::MAV_CMD_REQUEST_MESSAGE),
        ] {
            assert_eq!(classify(&m, false), GroundFrame::Read, "{m:?}");
        }
        for (m, what) in [
            (
                long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
                "COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM",
            ),
            (
                long(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
                "COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL",
            ),
            (MavMessage::PARAM_SET(PARAM_SET_DATA::default()), "PARAM_SET"),
            (
                MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA::default()),
                "MANUAL_CONTROL",
            ),
            (
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA::default()),
                "SET_POSITION_TARGET_LOCAL_NED",
            ),
            (
                MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA::default()),
                "MISSION_ITEM_INT",
            ),
        ] {
            assert_eq!(classify(&m, false), GroundFrame::Refused(what.into()));
            assert_eq!(classify(&m, true), GroundFrame::Control(what.into()));
        }
    }
}
