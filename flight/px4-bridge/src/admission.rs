//! Which autopilot the bridge listens to, and what it asks it to send.
//!
//! [`AutopilotLock`]: the bridge takes the first HEARTBEAT from the configured
//! (system, component) that says it is PX4, and from then on folds frames of that
//! autopilot only; every other system or component is counted and dropped (ground-station
//! heartbeats PX4 forwards excepted: they are the ground link). An autopilot that is not
//! PX4 is refused with that reason: its modes would be misread. Main locks the UDP link to
//! the locking frame's sender, so another host cannot speak for the autopilot either.
//!
//! [`StreamRequests`]: what the state needs, requested with MAV_CMD_SET_MESSAGE_INTERVAL
//! (as MAVSDK does) when it does not come by itself, again after an autopilot reboot, and
//! named when it never comes.

use mavlink::MavHeader;
use mavlink::Message;
use mavlink::dialects::common::{COMMAND_LONG_DATA, MavAutopilot, MavCmd, MavMessage, MavType};
use sar_interfaces::messages::REQUESTED_STREAMS;

/// What to do with one frame from the autopilot link.
#[derive(Debug, Clone, PartialEq)]
pub enum Admission {
    /// The locked autopilot's: fold it.
    Autopilot,
    /// This heartbeat took the lock: fold it, and hear its sender only from now on.
    Locked,
    /// A ground station's heartbeat (PX4 forwards them): the ground link, nothing else.
    Ground,
    /// Before the lock, or from another system or component: dropped.
    Dropped,
    /// The configured autopilot is not PX4: dropped, and why (reported once).
    NotPx4(String),
}

#[derive(Debug, Clone)]
pub struct AutopilotLock {
    system: u8,
    component: u8,
    locked: bool,
    /// Frames dropped since start: other systems or components, a non-PX4 autopilot.
    pub foreign_frames: u64,
    refused_reported: bool,
}

impl AutopilotLock {
    pub fn new(system: u8, component: u8) -> Self {
        Self {
            system,
            component,
            locked: false,
            foreign_frames: 0,
            refused_reported: false,
        }
    }

    pub fn is_locked(&self) -> bool {
        self.locked
    }

    pub fn admit(&mut self, header: &MavHeader, msg: &MavMessage) -> Admission {
        if let MavMessage::HEARTBEAT(hb) = msg
            && hb.mavtype == MavType::MAV_TYPE_GCS
        {
            return Admission::Ground;
        }
        let ours = header.system_id == self.system as u32 && header.component_id == self.component;
        if !ours {
            self.foreign_frames += 1;
            return Admission::Dropped;
        }
        match msg {
            MavMessage::HEARTBEAT(hb) if hb.autopilot != MavAutopilot::MAV_AUTOPILOT_PX4 => {
                self.foreign_frames += 1;
                if self.refused_reported {
                    return Admission::Dropped;
                }
                self.refused_reported = true;
                Admission::NotPx4(format!(
                    "system {} component {} is {:?}, not PX4: this bridge reads PX4's modes only, so it does not fly it",
                    self.system, self.component, hb.autopilot
                ))
            }
            MavMessage::HEARTBEAT(_) if !self.locked => {
                self.locked = true;
                Admission::Locked
            }
            _ if self.locked => Admission::Autopilot,
            // Until its first heartbeat says it is PX4, nothing of it is believed.
            _ => Admission::Dropped,
        }
    }
}

/// One stream the state needs and the rate it needs it at.
#[derive(Debug, Clone, Copy)]
struct Stream {
    id: u32,
    hz: f64,
    last_seen_ns: Option<u64>,
    requests: u32,
    next_request_ns: u64,
    wanted: bool,
}

/// Requests sent before a stream that never comes is reported missing.
const ATTEMPTS: u32 = 3;
/// How long a stream may be silent (beyond a few of its periods) before it is asked for.
const GRACE_NS: u64 = 3_000_000_000;

#[derive(Debug, Clone)]
pub struct StreamRequests {
    streams: Vec<Stream>,
    /// When the link (re)connected: streams are judged from then on.
    since_ns: Option<u64>,
    target_system: u8,
    target_component: u8,
}

impl StreamRequests {
    /// The streams of [`REQUESTED_STREAMS`] at the rates the bridge needs them (PX4's
    /// onboard-link rates); RC only when a mission switch is configured.
    pub fn new(target_system: u8, target_component: u8, want_rc: bool) -> Self {
        let rate = |name: &str| match name {
            "ATTITUDE_QUATERNION" => 50.0,
            "GLOBAL_POSITION_INT" => 50.0,
            "LOCAL_POSITION_NED" => 30.0,
            "GPS_RAW_INT" => 5.0,
            "SYS_STATUS" | "EXTENDED_SYS_STATE" | "RC_CHANNELS" => 2.0,
            _ => 1.0,
        };
        let streams = REQUESTED_STREAMS
            .iter()
            .map(|name| Stream {
                id: MavMessage::message_id_from_name(name).expect("a common-dialect message"),
                hz: rate(name),
                last_seen_ns: None,
                requests: 0,
                next_request_ns: 0,
                wanted: *name != "RC_CHANNELS" || want_rc,
            })
            .collect();
        Self {
            streams,
            since_ns: None,
            target_system,
            target_component,
        }
    }

    /// The link to the autopilot (re)connected at `now_ns` (a reboot forgets every rate).
    pub fn on_connected(&mut self, now_ns: u64) {
        self.since_ns = Some(now_ns);
        for s in &mut self.streams {
            s.requests = 0;
            s.next_request_ns = 0;
        }
    }

    /// A message of the locked autopilot arrived.
    pub fn on_message(&mut self, msg: &MavMessage, now_ns: u64) {
        let id = msg.message_id();
        if let Some(s) = self.streams.iter_mut().find(|s| s.id == id) {
            s.last_seen_ns = Some(now_ns);
            s.requests = 0;
        }
    }

    /// The requests to send now: each wanted stream silent for longer than a few of its
    /// periods (and the grace after connecting), at most every grace period, up to
    /// [`ATTEMPTS`] times until it comes.
    pub fn poll(&mut self, now_ns: u64) -> Vec<COMMAND_LONG_DATA> {
        let Some(since) = self.since_ns else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for s in self.streams.iter_mut().filter(|s| s.wanted) {
            let silent_since = s.last_seen_ns.unwrap_or(since).max(since);
            let allowed = GRACE_NS.max((3e9 / s.hz) as u64);
            if now_ns.saturating_sub(silent_since) < allowed || now_ns < s.next_request_ns {
                continue;
            }
            if s.requests >= ATTEMPTS {
                continue;
            }
            s.requests += 1;
            s.next_request_ns = now_ns + GRACE_NS;
            out.push(COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                param1: s.id as f32,
                param2: (1e6 / s.hz) as f32,
                target_system: self.target_system,
                target_component: self.target_component,
                confirmation: (s.requests - 1) as u8,
                ..Default::default()
            });
        }
        out
    }

    /// Bits over [`REQUESTED_STREAMS`] of the streams asked for [`ATTEMPTS`] times that
    /// still do not come.
    pub fn missing(&self) -> u32 {
        self.streams
            .iter()
            .enumerate()
            .filter(|(_, s)| s.wanted && s.requests >= ATTEMPTS)
            .fold(0, |bits, (i, _)| bits | 1 << i)
    }

    /// The names of the bits of [`Self::missing`].
    pub fn names(bits: u32) -> Vec<&'static str> {
        REQUESTED_STREAMS
            .iter()
            .enumerate()
            .filter(|(i, _)| bits & (1 << i) != 0)
            .map(|(_, n)| *n)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    const S: u64 = 1_000_000_000;

    fn header(system: u32, component: u8) -> MavHeader {
        MavHeader {
            system_id: system,
            component_id: component,
            sequence: 0,
        }
    }

    fn heartbeat(autopilot: MavAutopilot, mavtype: MavType) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            autopilot,
            mavtype,
            ..Default::default()
        })
    }

    fn home() -> MavMessage {
        MavMessage::HOME_POSITION(HOME_POSITION_DATA::default())
    }

    #[test]
    fn the_first_px4_heartbeat_locks_and_nobody_else_is_believed() {
        let mut lock = AutopilotLock::new(1, 1);
        let px4 = heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, MavType::MAV_TYPE_QUADROTOR);
        assert_eq!(
            lock.admit(&header(1, 1), &home()),
            Admission::Dropped,
            "not before its heartbeat"
        );
        assert_eq!(lock.admit(&header(1, 1), &px4), Admission::Locked);
        assert_eq!(lock.admit(&header(1, 1), &home()), Admission::Autopilot);
        assert_eq!(lock.admit(&header(1, 1), &px4), Admission::Autopilot);
        // Another system claiming to be an autopilot, or another component of ours.
        assert_eq!(lock.admit(&header(42, 1), &home()), Admission::Dropped);
        assert_eq!(lock.admit(&header(1, 100), &px4), Admission::Dropped);
        let gcs = heartbeat(MavAutopilot::MAV_AUTOPILOT_INVALID, MavType::MAV_TYPE_GCS);
        assert_eq!(lock.admit(&header(255, 190), &gcs), Admission::Ground);
        assert_eq!(
            lock.foreign_frames, 2,
            "its own frames before its heartbeat are not foreign"
        );
    }

    #[test]
    fn an_autopilot_that_is_not_px4_is_refused_with_the_reason_once() {
        let mut lock = AutopilotLock::new(1, 1);
        let apm = heartbeat(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_QUADROTOR,
        );
        match lock.admit(&header(1, 1), &apm) {
            Admission::NotPx4(why) => {
                assert!(why.contains("ARDUPILOTMEGA") && why.contains("not PX4"), "{why}")
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(lock.admit(&header(1, 1), &apm), Admission::Dropped);
        assert_eq!(lock.admit(&header(1, 1), &home()), Admission::Dropped);
        assert!(!lock.is_locked());
    }

    fn seen_all_but(r: &mut StreamRequests, but: &str, now: u64) {
        for name in REQUESTED_STREAMS.iter().filter(|n| **n != but) {
            let msg =
                MavMessage::default_message_from_id(MavMessage::message_id_from_name(name).unwrap()).unwrap();
            r.on_message(&msg, now);
        }
    }

    #[test]
    fn a_stream_that_does_not_come_is_requested_at_its_rate_then_named() {
        let mut r = StreamRequests::new(1, 1, false);
        assert!(
            r.poll(10 * S).is_empty(),
            "nothing is judged before the link connects"
        );
        r.on_connected(10 * S);
        seen_all_but(&mut r, "HOME_POSITION", 10 * S);
        assert!(r.poll(12 * S).is_empty(), "within the grace");
        let home_id = MavMessage::message_id_from_name("HOME_POSITION").unwrap() as f32;
        let mut sent = Vec::new();
        for t in (13..40).map(|k| k * S) {
            seen_all_but(&mut r, "HOME_POSITION", t);
            sent.extend(r.poll(t));
        }
        assert_eq!(sent.len(), ATTEMPTS as usize, "{sent:?}");
        assert!(
            sent.iter()
                .all(|c| c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                    && c.param1 == home_id
                    && c.param2 == 1e6)
        );
        assert_eq!(StreamRequests::names(r.missing()), vec!["HOME_POSITION"]);
        // It comes after all: no longer missing; RC is not wanted without a switch.
        r.on_message(&home(), 41 * S);
        assert_eq!(r.missing(), 0);
    }

    #[test]
    fn an_autopilot_that_streams_nothing_gets_every_stream_asked_for_and_again_after_a_reboot() {
        let mut r = StreamRequests::new(1, 1, true);
        r.on_connected(0);
        let first = r.poll(3 * S);
        assert_eq!(first.len(), REQUESTED_STREAMS.len());
        let attitude = first.iter().find(|c| c.param1 == 31.0).unwrap();
        assert_eq!(attitude.param2, 20_000.0, "50 Hz");
        assert!(r.poll(4 * S).is_empty(), "not again within the grace");
        seen_all_but(&mut r, "", 4 * S);
        r.on_connected(100 * S);
        assert!(r.poll(101 * S).is_empty());
        assert_eq!(
            r.poll(103 * S).len(),
            REQUESTED_STREAMS.len(),
            "a reboot forgot them"
        );
    }
}
