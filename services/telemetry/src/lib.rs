//! The telemetry policy: which bus messages go to the ground, under which Zenoh key, how
//! often, and which are events a ground station must never miss.
//!
//! Keys are `sar/<vehicle_id>/…`: `state` (at most `state_hz`, newest wins), `detections`
//! (at most `detections_hz`), `rois` and `route` (on every change), `planner`, `failsafe`,
//! `link`, `health` (on change and at `status_hz`), `statustext` (PX4's words, every one),
//! and `events/<seq>`: ROIs confirmed
//! and failsafe transitions, numbered from 1, kept (the last `event_backlog`) so a station
//! that reconnects asks (`events/*?since=N`) for the ones after the last it has and gets
//! them in order.
//!
//! Commands come the other way as queries on `sar/<vehicle_id>/cmd/<name>` (`hold`,
//! `resume`, `return_home`, `land`): [`GroundCommand`] names them, the failsafe's priority
//! is checked first, and [`PendingCommands`] matches the planner's or the bridge's answer
//! to the query that asked, so every command is answered: accepted, refused with why, or
//! timed out.
//!
//! Invariant: pure (no Zenoh, no bus): messages in, what to send out; the newest of every
//! key is kept for late joiners' queries, the JSON the same serde types as the bus.

pub mod ground;
pub mod thumbs;

use sar_interfaces::Vector;
use sar_interfaces::clock::Every;
use sar_interfaces::messages::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};

/// How a key's samples travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Best effort, newest wins: a stale sample is dropped under congestion.
    Latest,
    /// Reliable, never dropped by Zenoh's congestion control, in order.
    Reliable,
}

/// One sample to put on Zenoh.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    pub key: String,
    /// JSON, or a JPEG when `jpeg` (a thumbnail).
    pub json: Vec<u8>,
    pub delivery: Delivery,
    pub jpeg: bool,
}

/// The keys of one vehicle.
#[derive(Debug, Clone)]
pub struct Keys {
    prefix: String,
}

impl Keys {
    pub fn new(vehicle_id: &str) -> Self {
        Self {
            prefix: format!("sar/{vehicle_id}"),
        }
    }

    pub fn of(&self, what: &str) -> String {
        format!("{}/{what}", self.prefix)
    }

    /// Event `seq`'s key: `sar/<vehicle_id>/events/<seq>`.
    pub fn event(&self, seq: u64) -> String {
        format!("{}/events/{seq}", self.prefix)
    }

    /// Every key of this vehicle (what a queryable answers for).
    pub fn all(&self) -> String {
        format!("{}/**", self.prefix)
    }
}

/// The ground stations' heartbeats: `sar/ground/<station>/heartbeat`.
pub const GROUND_HEARTBEATS: &str = "sar/ground/*/heartbeat";

/// The station name of a heartbeat key, if it is one.
pub fn station_of(key: &str) -> Option<&str> {
    let rest = key.strip_prefix("sar/ground/")?;
    let (station, tail) = rest.split_once('/')?;
    (tail == "heartbeat" && !station.is_empty()).then_some(station)
}

/// Something a ground station must not miss.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    RoiConfirmed {
        roi: Roi,
    },
    Failsafe {
        action: FailsafeAction,
        reason: FailsafeReason,
    },
    /// A ground station's command and how it ended.
    Command {
        #[serde(flatten)]
        reply: CommandReply,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// From 1, one more for every event of this vehicle.
    pub seq: u64,
    /// Mission-clock time it happened.
    pub at_ns: u64,
    #[serde(flatten)]
    pub kind: EventKind,
}

/// The forwarding state of one vehicle.
pub struct Telemetry {
    keys: Keys,
    state_every: Every,
    detections_every: Every,
    status_every: BTreeMap<&'static str, Every>,
    status_hz: f64,
    last_rois_revision: Option<u64>,
    confirmed: std::collections::BTreeSet<u32>,
    last_route: Option<Vec<GroundPoint>>,
    last_mode: Option<PlannerMode>,
    last_failsafe: Option<(FailsafeAction, FailsafeReason)>,
    last_link: Option<LinkStatus>,
    events: VecDeque<Event>,
    backlog: usize,
    next_seq: u64,
    /// The newest sample of every key, for late joiners' queries.
    latest: BTreeMap<String, (Vec<u8>, bool)>,
}

fn json<T: Serialize>(m: &T) -> Vec<u8> {
    serde_json::to_vec(m).expect("bus messages serialise")
}

impl Telemetry {
    pub fn new(vehicle_id: &str, cfg: &sar_interfaces::config::TelemetryConfig) -> Self {
        Self {
            keys: Keys::new(vehicle_id),
            state_every: Every::hz(cfg.state_hz),
            detections_every: Every::hz(cfg.detections_hz),
            status_every: BTreeMap::new(),
            status_hz: cfg.status_hz,
            last_rois_revision: None,
            confirmed: Default::default(),
            last_route: None,
            last_mode: None,
            last_failsafe: None,
            last_link: None,
            events: VecDeque::new(),
            backlog: cfg.event_backlog,
            next_seq: 1,
            latest: BTreeMap::new(),
        }
    }

    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    fn out(&mut self, what: &str, json: Vec<u8>, delivery: Delivery) -> Outgoing {
        let key = self.keys.of(what);
        self.latest.insert(key.clone(), (json.clone(), false));
        Outgoing {
            key,
            json,
            delivery,
            jpeg: false,
        }
    }

    fn event(&mut self, at_ns: u64, kind: EventKind) -> Outgoing {
        let e = Event {
            seq: self.next_seq,
            at_ns,
            kind,
        };
        self.next_seq += 1;
        // Each under its own key: a query's replies are consolidated per key, and a
        // station asks for a range of them.
        let out = Outgoing {
            key: self.keys.event(e.seq),
            json: json(&e),
            delivery: Delivery::Reliable,
            jpeg: false,
        };
        self.events.push_back(e);
        while self.events.len() > self.backlog {
            self.events.pop_front();
        }
        out
    }

    /// A status key: sent when `changed`, else at `status_hz`.
    fn status<T: Serialize>(
        &mut self,
        what: &'static str,
        m: &T,
        changed: bool,
        now_ns: u64,
    ) -> Option<Outgoing> {
        let hz = self.status_hz;
        let due = self
            .status_every
            .entry(what)
            .or_insert_with(|| Every::hz(hz))
            .due(now_ns);
        (changed || due).then(|| {
            let delivery = if changed {
                Delivery::Reliable
            } else {
                Delivery::Latest
            };
            self.out(what, json(m), delivery)
        })
    }

    pub fn on_state(&mut self, v: &VehicleState, now_ns: u64) -> Option<Outgoing> {
        self.state_every
            .due(now_ns)
            .then(|| self.out("state", json(v), Delivery::Latest))
    }

    pub fn on_detections(&mut self, d: &Detections, now_ns: u64) -> Option<Outgoing> {
        self.detections_every
            .due(now_ns)
            .then(|| self.out("detections", json(d), Delivery::Latest))
    }

    /// A new ROI list: the list when it changed, and an event per ROI newly confirmed.
    pub fn on_rois(&mut self, r: &RoiArray) -> Vec<Outgoing> {
        let mut out = Vec::new();
        if self.last_rois_revision == Some(r.revision) {
            return out;
        }
        self.last_rois_revision = Some(r.revision);
        out.push(self.out("rois", json(r), Delivery::Reliable));
        for roi in r.items.iter() {
            if roi.state != RoiState::Tentative && self.confirmed.insert(roi.id) {
                out.push(self.event(r.stamp_ns, EventKind::RoiConfirmed { roi: *roi }));
            }
        }
        out
    }

    /// The planner's status: its key on a mode change or at `status_hz`; the route when
    /// it changed.
    pub fn on_planner(&mut self, s: &PlannerStatus, now_ns: u64) -> Vec<Outgoing> {
        let mut out = Vec::new();
        let changed = self.last_mode != Some(s.mode);
        self.last_mode = Some(s.mode);
        out.extend(self.status("planner", s, changed, now_ns));
        let route: Vec<GroundPoint> = s.route.iter().copied().collect();
        if self.last_route.as_ref() != Some(&route) {
            out.push(self.out("route", json(&route), Delivery::Reliable));
            self.last_route = Some(route);
        }
        out
    }

    /// The failsafe's decision: an event and its key on every transition, its key at
    /// `status_hz` otherwise.
    pub fn on_failsafe(&mut self, f: &FailsafeState, now_ns: u64) -> Vec<Outgoing> {
        let mut out = Vec::new();
        let now = (f.action, f.reason);
        let changed = self.last_failsafe != Some(now);
        if changed && self.last_failsafe.is_some() {
            out.push(self.event(
                f.stamp_ns,
                EventKind::Failsafe {
                    action: f.action,
                    reason: f.reason,
                },
            ));
        }
        self.last_failsafe = Some(now);
        out.extend(self.status("failsafe", f, changed, now_ns));
        out
    }

    pub fn on_link(&mut self, l: &LinkReport, now_ns: u64) -> Option<Outgoing> {
        let changed = self.last_link != Some(l.status);
        self.last_link = Some(l.status);
        self.status("link", l, changed, now_ns)
    }

    /// What the autopilot said (STATUSTEXT: "Preflight Fail: ..."), every line, reliable.
    pub fn on_autopilot_text(&mut self, t: &AutopilotText) -> Outgoing {
        self.out("statustext", json(t), Delivery::Reliable)
    }

    pub fn on_health(&mut self, h: &SupervisorHealth, now_ns: u64) -> Option<Outgoing> {
        self.status("health", h, false, now_ns)
    }

    /// The mission's fixed facts (fence, home), once: kept for late joiners.
    pub fn on_mission(&mut self, m: &ground::MissionInfo) -> Outgoing {
        self.out("mission", json(m), Delivery::Reliable)
    }

    /// A confirmed ROI's thumbnail (JPEG): `thumb/<roi_id>`, kept for late joiners.
    pub fn on_thumbnail(&mut self, roi_id: u32, jpeg: Vec<u8>) -> Outgoing {
        let key = self.keys.of(&format!("thumb/{roi_id}"));
        self.latest.insert(key.clone(), (jpeg.clone(), true));
        Outgoing {
            key,
            json: jpeg,
            delivery: Delivery::Reliable,
            jpeg: true,
        }
    }

    /// A ground station's command ended: an event, so every station sees who commanded what.
    pub fn on_command_reply(&mut self, reply: &CommandReply, at_ns: u64) -> Outgoing {
        self.event(at_ns, EventKind::Command { reply: reply.clone() })
    }

    /// The newest sample sent under `key`, for a late joiner's query.
    pub fn latest(&self, key: &str) -> Option<&[u8]> {
        self.latest.get(key).map(|(b, _)| b.as_slice())
    }

    /// Every key with a newest sample, the sample, and whether it is a JPEG.
    pub fn all_latest(&self) -> impl Iterator<Item = (&str, &[u8], bool)> {
        self.latest
            .iter()
            .map(|(k, (v, jpeg))| (k.as_str(), v.as_slice(), *jpeg))
    }

    /// The events after `seq` still kept, oldest first (never in [`Telemetry::latest`]).
    pub fn events_after(&self, seq: u64) -> impl Iterator<Item = &Event> {
        self.events.iter().filter(move |e| e.seq > seq)
    }
}

/// The `since` of an events query (`sar/v1/events?since=12`), 0 without one.
pub fn since_of(parameters: &str) -> Result<u64, String> {
    for p in parameters.split([';', '&']).filter(|p| !p.is_empty()) {
        if let Some(v) = p.strip_prefix("since=") {
            return v.parse().map_err(|_| format!("since=`{v}`: not an event number"));
        }
    }
    Ok(0)
}

/// The ground stations heard, for the bus's ground-link message.
#[derive(Debug, Default)]
pub struct GroundStations {
    heard: BTreeMap<String, u64>,
}

impl GroundStations {
    /// A heartbeat of `station` at mission time `now_ns`.
    pub fn heard(&mut self, station: &str, now_ns: u64) {
        self.heard.insert(station.to_owned(), now_ns);
    }

    /// The bus's ground link: every station heard (the most recent first when there are
    /// more than fit), each with an id hashed from its name.
    pub fn link(&self, now_ns: u64) -> GroundLink {
        let mut g = GroundLink {
            stamp_ns: now_ns,
            via: GroundLinkVia::Zenoh,
            ..Default::default()
        };
        let mut by_age: Vec<(&String, &u64)> = self.heard.iter().collect();
        by_age.sort_by_key(|(_, t)| std::cmp::Reverse(**t));
        for (name, &t) in by_age.into_iter().take(MAX_GROUND_PEERS) {
            let _ = g.peers.push(GroundPeer {
                id: station_id(name),
                last_heard_ns: t,
            });
        }
        g
    }
}

/// FNV-1a, 32 bits: a station's id from its name (stable across runs and machines).
fn station_id(name: &str) -> u32 {
    name.bytes()
        .fold(0x811c_9dc5u32, |h, b| (h ^ b as u32).wrapping_mul(0x0100_0193))
}

/// Connection to the ground (a router, or peers) as seen from here: drops and reconnects.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct LinkCount {
    pub connected: bool,
    pub drops: u32,
    pub reconnects: u32,
    ever: bool,
}

impl LinkCount {
    /// Whether anyone is reachable now; returns the change, if any.
    pub fn observe(&mut self, connected: bool) -> Option<bool> {
        if connected == self.connected {
            return None;
        }
        if connected && self.ever {
            self.reconnects += 1;
        }
        if !connected {
            self.drops += 1;
        }
        self.ever |= connected;
        self.connected = connected;
        Some(connected)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::config::TelemetryConfig;

    fn telemetry() -> Telemetry {
        Telemetry::new("sar7", &TelemetryConfig::default())
    }

    fn rois(revision: u64, ids: &[(u32, RoiState)]) -> RoiArray {
        let mut r = RoiArray {
            revision,
            stamp_ns: revision * 1_000,
            ..Default::default()
        };
        for &(id, state) in ids {
            r.items
                .push(Roi {
                    id,
                    state,
                    ..Default::default()
                })
                .unwrap();
        }
        r
    }

    #[test]
    fn states_go_at_five_hz_newest_wins_and_are_kept_for_late_joiners() {
        let mut t = telemetry();
        let sent: Vec<Outgoing> = (0..50)
            .filter_map(|i| {
                let v = VehicleState {
                    stamp_ns: i * 20_000_000,
                    ..Default::default()
                };
                t.on_state(&v, v.stamp_ns)
            })
            .collect();
        // 50 states over 1 s at 50 Hz: 5 sent.
        assert_eq!(sent.len(), 5);
        assert!(
            sent.iter()
                .all(|o| o.key == "sar/sar7/state" && o.delivery == Delivery::Latest)
        );
        assert_eq!(t.latest("sar/sar7/state"), Some(sent[4].json.as_slice()));
    }

    #[test]
    fn a_confirmed_roi_is_one_numbered_event_and_a_repeat_snapshot_is_nothing() {
        let mut t = telemetry();
        let out = t.on_rois(&rois(1, &[(1, RoiState::Tentative)]));
        assert_eq!(out.len(), 1, "the list, no event for a tentative ROI");
        let out = t.on_rois(&rois(2, &[(1, RoiState::Confirmed), (2, RoiState::Tentative)]));
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].key, "sar/sar7/events/1");
        assert_eq!(out[1].delivery, Delivery::Reliable);
        let e: Event = serde_json::from_slice(&out[1].json).unwrap();
        assert_eq!(e.seq, 1);
        assert!(matches!(e.kind, EventKind::RoiConfirmed { roi } if roi.id == 1));
        assert!(
            t.on_rois(&rois(2, &[(1, RoiState::Confirmed)])).is_empty(),
            "same revision"
        );
        // Visited later is no new confirmation.
        let out = t.on_rois(&rois(3, &[(1, RoiState::Visited), (2, RoiState::Confirmed)]));
        let events: Vec<Event> = out
            .iter()
            .filter(|o| o.key.contains("/events/"))
            .map(|o| serde_json::from_slice(&o.json).unwrap())
            .collect();
        assert_eq!(events.len(), 1);
        assert!(matches!(events[0].kind, EventKind::RoiConfirmed { roi } if roi.id == 2));
        assert_eq!(events[0].seq, 2);
        assert_eq!(t.events_after(1).map(|e| e.seq).collect::<Vec<_>>(), [2]);
        assert_eq!(t.events_after(0).count(), 2);
    }

    #[test]
    fn failsafe_transitions_are_events_and_the_backlog_keeps_the_newest() {
        let cfg = TelemetryConfig {
            event_backlog: 2,
            ..Default::default()
        };
        let mut t = Telemetry::new("v", &cfg);
        let fs = |action, t_s: u64| FailsafeState {
            stamp_ns: t_s * 1_000_000_000,
            action,
            ..Default::default()
        };
        assert!(
            t.on_failsafe(&fs(FailsafeAction::None, 0), 0)
                .iter()
                .all(|o| !o.key.contains("/events/")),
            "the first state is no transition"
        );
        for (i, a) in [
            FailsafeAction::Hold,
            FailsafeAction::ReturnToLaunch,
            FailsafeAction::Land,
        ]
        .into_iter()
        .enumerate()
        {
            let out = t.on_failsafe(&fs(a, i as u64 + 1), (i as u64 + 1) * 1_000_000_000);
            assert!(out.iter().any(|o| o.key == "sar/v/failsafe"));
            assert!(out.iter().any(|o| o.key == format!("sar/v/events/{}", i + 1)));
        }
        let kept: Vec<u64> = t.events_after(0).map(|e| e.seq).collect();
        assert_eq!(kept, [2, 3], "the oldest dropped past the backlog");
        // Unchanged: only at status_hz, best effort.
        let out = t.on_failsafe(&fs(FailsafeAction::Land, 9), 9_000_000_000);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].delivery, Delivery::Latest);
        assert!(
            t.on_failsafe(&fs(FailsafeAction::Land, 9), 9_100_000_000)
                .is_empty()
        );
    }

    #[test]
    fn the_route_goes_only_when_it_changes() {
        let mut t = telemetry();
        let mut s = PlannerStatus::default();
        s.route
            .push(GroundPoint {
                north: 1.0,
                east: 2.0,
            })
            .unwrap();
        let keys = |o: Vec<Outgoing>| o.into_iter().map(|o| o.key).collect::<Vec<_>>();
        assert_eq!(keys(t.on_planner(&s, 0)), ["sar/sar7/planner", "sar/sar7/route"]);
        assert!(keys(t.on_planner(&s, 100)).is_empty());
        s.route
            .push(GroundPoint {
                north: 3.0,
                east: 4.0,
            })
            .unwrap();
        assert_eq!(keys(t.on_planner(&s, 200)), ["sar/sar7/route"]);
    }

    #[test]
    fn heartbeat_keys_name_their_station_and_queries_their_start() {
        assert_eq!(station_of("sar/ground/gcs1/heartbeat"), Some("gcs1"));
        assert_eq!(station_of("sar/ground//heartbeat"), None);
        assert_eq!(station_of("sar/sar1/state"), None);
        assert_eq!(since_of("since=12"), Ok(12));
        assert_eq!(since_of(""), Ok(0));
        assert!(since_of("since=x").unwrap_err().contains("`x`"));
        let mut g = GroundStations::default();
        g.heard("a", 5);
        g.heard("b", 9);
        let link = g.link(10);
        assert_eq!(link.via, GroundLinkVia::Zenoh);
        assert_eq!(link.last_heard_ns(), Some(9));
        assert_eq!(link.peers.len(), 2);
        assert_ne!(link.peers[0].id, link.peers[1].id);
    }

    #[test]
    fn drops_and_reconnects_are_counted_once_each() {
        let mut l = LinkCount::default();
        assert_eq!(l.observe(false), None, "not connected yet is no drop");
        assert_eq!(l.observe(true), Some(true));
        assert_eq!(l.observe(true), None);
        assert_eq!(l.observe(false), Some(false));
        assert_eq!(l.observe(true), Some(true));
        assert_eq!((l.drops, l.reconnects), (1, 1));
    }
}

/// What a ground station may ask of the vehicle: `sar/<vehicle_id>/cmd/<name>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GroundCommand {
    /// The planner pauses the mission and holds where it is.
    Hold,
    /// The planner takes the mission up again (after a Hold, or after the pilot or PX4
    /// took control).
    Resume,
    /// PX4 returns home and lands.
    ReturnHome,
    /// PX4 lands where it is.
    Land,
    /// The planner visits a place as an ROI: the query's payload is
    /// `{"north": m, "east": m}` about home, or `{"lat": deg, "lon": deg}`.
    AddRoi,
}

/// What a [`GroundCommand`] becomes on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusCommand {
    /// To the planner.
    Mission(MissionCommandKind),
    /// To the bridge (the autopilot).
    Vehicle(CommandKind),
}

impl GroundCommand {
    pub const ALL: [GroundCommand; 5] = [
        GroundCommand::Hold,
        GroundCommand::Resume,
        GroundCommand::ReturnHome,
        GroundCommand::Land,
        GroundCommand::AddRoi,
    ];

    pub fn name(self) -> &'static str {
        match self {
            GroundCommand::Hold => "hold",
            GroundCommand::Resume => "resume",
            GroundCommand::ReturnHome => "return_home",
            GroundCommand::Land => "land",
            GroundCommand::AddRoi => "add_roi",
        }
    }

    /// The command a query names: exactly `sar/<vehicle_id>/cmd/<name>`. A wildcard query
    /// (`sar/v1/**`, `cmd/*`) is never a command: nobody lands a vehicle by asking for
    /// everything.
    pub fn of_key(keys: &Keys, key: &str) -> Result<Self, String> {
        let name = key
            .strip_prefix(&keys.of("cmd/"))
            .ok_or_else(|| format!("`{key}` is no command of {}", keys.prefix))?;
        Self::ALL.into_iter().find(|c| c.name() == name).ok_or_else(|| {
            let names: Vec<&str> = Self::ALL.iter().map(|c| c.name()).collect();
            format!("no command `{name}`: the commands are {}", names.join(", "))
        })
    }

    pub fn on_bus(self) -> BusCommand {
        match self {
            GroundCommand::Hold => BusCommand::Mission(MissionCommandKind::Pause),
            GroundCommand::Resume => BusCommand::Mission(MissionCommandKind::Resume),
            GroundCommand::ReturnHome => BusCommand::Vehicle(CommandKind::ReturnToLaunch),
            GroundCommand::Land => BusCommand::Vehicle(CommandKind::Land),
            GroundCommand::AddRoi => BusCommand::Mission(MissionCommandKind::AddRoi),
        }
    }

    /// Why the failsafe's action in force does not let this command through: nothing
    /// milder than it, and no resume while it holds the vehicle.
    pub fn refused_by(self, failsafe: FailsafeAction) -> Option<String> {
        let as_vehicle_command = match self {
            GroundCommand::Hold => CommandKind::Hold,
            GroundCommand::Resume if failsafe.overrides_planner() => {
                return Some(format!("failsafe {failsafe:?} is in force"));
            }
            GroundCommand::Resume => return None,
            GroundCommand::ReturnHome => CommandKind::ReturnToLaunch,
            GroundCommand::Land => CommandKind::Land,
            // A place to look at later moves nothing now.
            GroundCommand::AddRoi => return None,
        };
        failsafe.forbids(as_vehicle_command)
    }
}

/// Where an `add_roi` query asks to look: `{"north": m, "east": m}` about home, or
/// `{"lat": deg, "lon": deg}` (converted about `home`).
pub fn roi_target(payload: &[u8], home: GeoPoint) -> Result<Ned, String> {
    #[derive(Deserialize)]
    #[serde(untagged, deny_unknown_fields)]
    enum Target {
        Local { north: f64, east: f64 },
        Geo { lat: f64, lon: f64 },
    }
    let t: Target = serde_json::from_slice(payload).map_err(|_| {
        format!(
            "add_roi wants {{\"north\": m, \"east\": m}} or {{\"lat\": deg, \"lon\": deg}}, not `{}`",
            String::from_utf8_lossy(&payload[..payload.len().min(80)])
        )
    })?;
    let ned = match t {
        Target::Local { north, east } => Ned::new(north, east, 0.0),
        Target::Geo { lat, lon } => {
            if !(lat.abs() <= 90.0 && lon.abs() <= 180.0) {
                return Err(format!("add_roi: ({lat}, {lon}) is no latitude and longitude"));
            }
            let mut p = sar_interfaces::geo::LocalFrame::new(home).to_ned(&GeoPoint {
                lat_deg: lat,
                lon_deg: lon,
                alt_m: home.alt_m,
            });
            p.down = 0.0;
            p
        }
    };
    if ned.north.is_finite() && ned.east.is_finite() {
        Ok(ned)
    } else {
        Err("add_roi: the position is not finite".into())
    }
}

/// How a ground station's command ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandOutcomeOnGround {
    Accepted,
    Refused,
    /// Nobody answered in time (the planner or the bridge is down).
    TimedOut,
}

/// The answer to a command query, as JSON.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CommandReply {
    pub command: GroundCommand,
    /// The station that asked, as it named itself (`?station=NAME`).
    pub station: String,
    /// The bus sequence it travelled with (0 if it never went out).
    pub sequence: u64,
    pub outcome: CommandOutcomeOnGround,
    /// Why, or what was made of it.
    pub reason: String,
}

#[derive(Debug, Clone)]
struct Pending {
    command: GroundCommand,
    station: String,
    deadline_ns: u64,
}

/// Commands sent to the bus, waiting for the planner's or the bridge's answer.
#[derive(Debug)]
pub struct PendingCommands {
    next_sequence: u64,
    pending: BTreeMap<u64, Pending>,
    timeout_ns: u64,
}

impl PendingCommands {
    pub fn new(timeout_s: f64) -> Self {
        Self {
            next_sequence: 1,
            pending: BTreeMap::new(),
            timeout_ns: (timeout_s * 1e9) as u64,
        }
    }

    /// Takes a command for the bus; its sequence (the answer names it).
    pub fn submit(&mut self, command: GroundCommand, station: &str, now_ns: u64) -> u64 {
        let sequence = self.next_sequence;
        self.next_sequence += 1;
        self.pending.insert(
            sequence,
            Pending {
                command,
                station: station.to_owned(),
                deadline_ns: now_ns + self.timeout_ns,
            },
        );
        sequence
    }

    fn finish(
        &mut self,
        sequence: u64,
        outcome: CommandOutcomeOnGround,
        reason: String,
    ) -> Option<CommandReply> {
        let p = self.pending.remove(&sequence)?;
        Some(CommandReply {
            command: p.command,
            station: p.station,
            sequence,
            outcome,
            reason,
        })
    }

    /// The bridge answered a vehicle command; the reply if it was one of ours.
    pub fn on_vehicle_result(&mut self, r: &CommandResult) -> Option<CommandReply> {
        if r.source != CommandSource::Ground {
            return None;
        }
        let (outcome, reason) = match r.outcome {
            CommandOutcome::Accepted => (
                CommandOutcomeOnGround::Accepted,
                "the autopilot accepted it".to_string(),
            ),
            CommandOutcome::TimedOut => (
                CommandOutcomeOnGround::TimedOut,
                "the autopilot did not answer".to_string(),
            ),
            CommandOutcome::Refused | CommandOutcome::Superseded if !r.reason.is_empty() => {
                (CommandOutcomeOnGround::Refused, r.reason.to_string())
            }
            CommandOutcome::Refused => (
                CommandOutcomeOnGround::Refused,
                format!("the autopilot refused it (MAV_RESULT {})", r.mav_result),
            ),
            CommandOutcome::Superseded => (
                CommandOutcomeOnGround::Refused,
                "replaced by a newer command".to_string(),
            ),
        };
        self.finish(r.sequence, outcome, reason)
    }

    /// The planner answered a mission command; the reply if it was one of ours.
    pub fn on_mission_result(&mut self, r: &MissionCommandResult) -> Option<CommandReply> {
        if r.source != CommandSource::Ground {
            return None;
        }
        let outcome = if r.accepted {
            CommandOutcomeOnGround::Accepted
        } else {
            CommandOutcomeOnGround::Refused
        };
        self.finish(r.sequence, outcome, r.note.to_string())
    }

    /// Commands nobody answered by their deadline.
    pub fn expired(&mut self, now_ns: u64) -> Vec<CommandReply> {
        let late: Vec<u64> = self
            .pending
            .iter()
            .filter(|(_, p)| now_ns >= p.deadline_ns)
            .map(|(s, _)| *s)
            .collect();
        late.into_iter()
            .filter_map(|s| {
                let who = match self.pending[&s].command.on_bus() {
                    BusCommand::Mission(_) => "the planner",
                    BusCommand::Vehicle(_) => "the bridge",
                };
                self.finish(
                    s,
                    CommandOutcomeOnGround::TimedOut,
                    format!("no answer from {who}"),
                )
            })
            .collect()
    }
}

/// A reply to a command refused before it went out (the failsafe's priority, a bad key).
pub fn refused_at_once(command: GroundCommand, station: &str, reason: String) -> CommandReply {
    CommandReply {
        command,
        station: station.to_owned(),
        sequence: 0,
        outcome: CommandOutcomeOnGround::Refused,
        reason,
    }
}

/// The `station` a command query names itself with (`station=NAME`), or "unnamed".
pub fn station_of_query(parameters: &str) -> String {
    parameters
        .split([';', '&'])
        .find_map(|p| p.strip_prefix("station="))
        .filter(|s| !s.is_empty())
        .map(|s| s.chars().take(64).collect())
        .unwrap_or_else(|| "unnamed".to_string())
}

/// What the vehicle makes of one command query (key, parameters, payload: all of them the
/// ground's bytes), before anything goes on the bus.
#[derive(Debug, Clone, PartialEq)]
pub enum CommandQuery {
    /// A wildcard query asks for everything: it is no command, and gets no answer.
    NotACommand,
    /// No such command: an error reply naming the commands there are.
    Unknown { station: String, why: String },
    /// Refused before it went out. `by_failsafe`: the failsafe's priority (also an event
    /// for every station), else a payload that is no place.
    Refused { reply: CommandReply, by_failsafe: bool },
    /// To the bus: the command and, for `add_roi`, where (NED about home, finite).
    Accepted {
        command: GroundCommand,
        station: String,
        target: Ned,
    },
}

/// Decodes a command query: the exact key first (no wildcard), then the failsafe's priority
/// over the command, then the payload of an `add_roi`.
pub fn decide_command(
    keys: &Keys,
    key: &str,
    parameters: &str,
    payload: &[u8],
    home: GeoPoint,
    failsafe: FailsafeAction,
) -> CommandQuery {
    if key.contains('*') {
        return CommandQuery::NotACommand;
    }
    let station = station_of_query(parameters);
    let command = match GroundCommand::of_key(keys, key) {
        Ok(c) => c,
        Err(why) => return CommandQuery::Unknown { station, why },
    };
    if let Some(why) = command.refused_by(failsafe) {
        return CommandQuery::Refused {
            reply: refused_at_once(command, &station, why),
            by_failsafe: true,
        };
    }
    let target = if command == GroundCommand::AddRoi {
        match roi_target(payload, home) {
            Ok(t) => t,
            Err(why) => {
                return CommandQuery::Refused {
                    reply: refused_at_once(command, &station, why),
                    by_failsafe: false,
                };
            }
        }
    } else {
        Ned::default()
    };
    CommandQuery::Accepted {
        command,
        station,
        target,
    }
}

#[cfg(test)]
mod command_tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    #[test]
    fn only_an_exact_command_key_is_a_command() {
        let k = Keys::new("sar1");
        assert_eq!(
            GroundCommand::of_key(&k, "sar/sar1/cmd/hold"),
            Ok(GroundCommand::Hold)
        );
        assert_eq!(
            GroundCommand::of_key(&k, "sar/sar1/cmd/return_home"),
            Ok(GroundCommand::ReturnHome)
        );
        for bad in [
            "sar/sar1/cmd/*",
            "sar/sar1/**",
            "sar/sar2/cmd/land",
            "sar/sar1/cmd/selfdestruct",
        ] {
            assert!(GroundCommand::of_key(&k, bad).is_err(), "{bad}");
        }
        assert!(
            GroundCommand::of_key(&k, "sar/sar1/cmd/fly")
                .unwrap_err()
                .contains("hold, resume, return_home, land")
        );
    }

    #[test]
    fn the_failsafe_keeps_priority_over_the_ground() {
        use GroundCommand::*;
        let allowed = |f: FailsafeAction| -> Vec<GroundCommand> {
            GroundCommand::ALL
                .into_iter()
                .filter(|c| c.refused_by(f).is_none())
                .collect()
        };
        assert_eq!(allowed(FailsafeAction::None), GroundCommand::ALL.to_vec());
        assert_eq!(allowed(FailsafeAction::Warn), GroundCommand::ALL.to_vec());
        assert_eq!(
            allowed(FailsafeAction::Hold),
            vec![Hold, ReturnHome, Land, AddRoi]
        );
        assert_eq!(
            allowed(FailsafeAction::ReturnToLaunch),
            vec![ReturnHome, Land, AddRoi]
        );
        assert_eq!(allowed(FailsafeAction::Land), vec![Land, AddRoi]);
        assert_eq!(
            Hold.refused_by(FailsafeAction::Land).unwrap(),
            "failsafe Land is in force"
        );
    }

    #[test]
    fn every_command_is_answered_once_by_its_own_result_or_by_the_timeout() {
        let mut p = PendingCommands::new(5.0);
        let hold = p.submit(GroundCommand::Hold, "gcs-a", 0);
        let land = p.submit(GroundCommand::Land, "gcs-b", S);
        let stale = p.submit(GroundCommand::ReturnHome, "gcs-a", S);
        // Someone else's results (the planner's own, the RC switch's) are not ours.
        let mut other = MissionCommandResult {
            sequence: hold,
            source: CommandSource::Operator,
            accepted: true,
            ..Default::default()
        };
        assert_eq!(p.on_mission_result(&other), None);
        other.source = CommandSource::Ground;
        other.note = static_str("paused by an operator: holding");
        let r = p.on_mission_result(&other).unwrap();
        assert_eq!(
            (r.command, r.station.as_str(), r.outcome),
            (GroundCommand::Hold, "gcs-a", CommandOutcomeOnGround::Accepted)
        );
        assert_eq!(r.reason, "paused by an operator: holding");
        assert_eq!(p.on_mission_result(&other), None, "answered once");
        let refused = p
            .on_vehicle_result(&CommandResult {
                sequence: land,
                kind: CommandKind::Land,
                source: CommandSource::Ground,
                outcome: CommandOutcome::Refused,
                reason: static_str("failsafe Land is in force"),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(refused.outcome, CommandOutcomeOnGround::Refused);
        assert_eq!(refused.reason, "failsafe Land is in force");
        assert!(p.expired(5 * S).is_empty());
        let late = p.expired(6 * S);
        assert_eq!(late.len(), 1);
        assert_eq!(
            (late[0].sequence, late[0].outcome),
            (stale, CommandOutcomeOnGround::TimedOut)
        );
        assert_eq!(late[0].reason, "no answer from the bridge");
    }

    #[test]
    fn an_roi_to_add_is_read_in_metres_or_degrees_and_anything_else_is_refused_with_the_form() {
        let home = GeoPoint {
            lat_deg: 47.0,
            lon_deg: 8.0,
            alt_m: 500.0,
        };
        assert_eq!(
            roi_target(br#"{"north": 12.5, "east": -3}"#, home),
            Ok(Ned::new(12.5, -3.0, 0.0))
        );
        let p = roi_target(br#"{"lat": 47.001, "lon": 8.0}"#, home).unwrap();
        assert!((p.north - 111.2).abs() < 0.5 && p.east.abs() < 0.01, "{p:?}");
        for bad in [
            &b"{}"[..],
            b"hold",
            br#"{"north": 1}"#,
            br#"{"lat": 95, "lon": 0}"#,
        ] {
            assert!(roi_target(bad, home).is_err(), "{}", String::from_utf8_lossy(bad));
        }
        assert!(roi_target(b"[1,2]", home).unwrap_err().contains("add_roi wants"));
        assert_eq!(GroundCommand::AddRoi.refused_by(FailsafeAction::Land), None);
    }

    #[test]
    fn a_command_query_is_decided_key_first_then_the_failsafe_then_its_payload() {
        let k = Keys::new("sar1");
        let home = GeoPoint::default();
        let decide = |key: &str, payload: &[u8], failsafe| {
            decide_command(&k, key, "station=g1", payload, home, failsafe)
        };
        assert_eq!(
            decide("sar/sar1/cmd/*", b"", FailsafeAction::None),
            CommandQuery::NotACommand
        );
        let CommandQuery::Unknown { station, why } = decide("sar/sar1/cmd/jump", b"", FailsafeAction::None)
        else {
            panic!("an unknown command is not refused as one");
        };
        assert_eq!(station, "g1");
        assert!(why.contains("no command `jump`"), "{why}");
        // The failsafe is asked before the payload is read: a Land in force refuses a hold
        // whatever it carries.
        let CommandQuery::Refused { reply, by_failsafe } =
            decide("sar/sar1/cmd/hold", b"\xff", FailsafeAction::Land)
        else {
            panic!("a hold under a Land went through");
        };
        assert!(by_failsafe);
        assert_eq!(
            (reply.command, reply.station.as_str()),
            (GroundCommand::Hold, "g1")
        );
        let CommandQuery::Refused { reply, by_failsafe } =
            decide("sar/sar1/cmd/add_roi", br#"{"north": "x"}"#, FailsafeAction::None)
        else {
            panic!("a bad place went through");
        };
        assert!(
            !by_failsafe && reply.reason.contains("add_roi wants"),
            "{}",
            reply.reason
        );
        assert_eq!(
            decide(
                "sar/sar1/cmd/add_roi",
                br#"{"north": 4, "east": 5}"#,
                FailsafeAction::Warn
            ),
            CommandQuery::Accepted {
                command: GroundCommand::AddRoi,
                station: "g1".into(),
                target: Ned::new(4.0, 5.0, 0.0),
            }
        );
        // Other commands carry no payload that matters.
        assert!(matches!(
            decide("sar/sar1/cmd/land", b"junk", FailsafeAction::None),
            CommandQuery::Accepted {
                command: GroundCommand::Land,
                ..
            }
        ));
    }

    #[test]
    fn the_station_is_named_by_the_query() {
        assert_eq!(station_of_query("station=ground-1"), "ground-1");
        assert_eq!(station_of_query("x=1;station=b"), "b");
        assert_eq!(station_of_query(""), "unnamed");
    }
}
