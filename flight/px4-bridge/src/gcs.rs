//! What a forwarded ground station may send to the autopilot.
//!
//! Invariant: with `gcs_control` off, only traffic that reads passes (heartbeats, time
//! sync, parameter, mission and log reads, message requests): nothing that arms, moves,
//! reconfigures or writes to the autopilot. With it on, everything passes and every
//! command or write is named for the log. Whatever passes is rate-limited
//! ([`RelayLimit`]): a ground station that floods must not saturate PX4's (serial) link.

use mavlink::Message;
use mavlink::dialects::common::{MavCmd, MavMessage};
use sar_interfaces::rate::TokenBucket;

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

/// Heartbeats a second relayed (a ground station sends 1).
pub const RELAY_HEARTBEAT_HZ: f64 = 2.0;
/// Other frames a second relayed, and the burst allowed (a parameter or mission download
/// is a burst of requests; a 57,600-baud radio carries about 200 small frames a second).
pub const RELAY_FRAMES_HZ: f64 = 100.0;
pub const RELAY_BURST: f64 = 200.0;

/// What the ground station's link relays to the autopilot: its heartbeats and its other
/// frames, each on its own budget.
#[derive(Debug, Clone)]
pub struct RelayLimit {
    heartbeats: TokenBucket,
    frames: TokenBucket,
    /// Frames dropped for the rate so far.
    pub dropped: u64,
}

impl Default for RelayLimit {
    fn default() -> Self {
        Self {
            heartbeats: TokenBucket::new(RELAY_HEARTBEAT_HZ, RELAY_HEARTBEAT_HZ),
            frames: TokenBucket::new(RELAY_FRAMES_HZ, RELAY_BURST),
            dropped: 0,
        }
    }
}

impl RelayLimit {
    /// Whether `msg`, arriving at `now_ns`, may be relayed; counts it if not.
    pub fn admit(&mut self, msg: &MavMessage, now_ns: u64) -> bool {
        let bucket = match msg {
            MavMessage::HEARTBEAT(_) => &mut self.heartbeats,
            _ => &mut self.frames,
        };
        let admitted = bucket.admit(now_ns);
        self.dropped += u64::from(!admitted);
        admitted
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

    #[test]
    fn a_flooding_ground_station_is_relayed_at_a_bounded_rate() {
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let read = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA::default());
        let mut limit = RelayLimit::default();
        // 33,000 heartbeats in 1.6 s (what a flood sent), and as many reads.
        let mut relayed = (0, 0);
        for i in 0..33_000u64 {
            let t = i * 1_600_000_000 / 33_000;
            relayed.0 += u32::from(limit.admit(&hb, t));
            relayed.1 += u32::from(limit.admit(&read, t));
        }
        assert!(relayed.0 <= 2 + 4, "{} heartbeats relayed", relayed.0);
        assert!(relayed.1 <= 200 + 160 + 1, "{} reads relayed", relayed.1);
        assert_eq!(limit.dropped, 66_000 - u64::from(relayed.0 + relayed.1));
        // A well-behaved station (1 Hz heartbeats, a burst of 150 reads) loses nothing.
        let mut limit = RelayLimit::default();
        for s in 0..10u64 {
            assert!(limit.admit(&hb, s * 1_000_000_000));
        }
        for _ in 0..150 {
            assert!(limit.admit(&read, 10_000_000_000));
        }
    }
}
