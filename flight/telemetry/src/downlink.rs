//! Downlink: which bus messages go to the ground, under which Zenoh key, how often, and
//! which are events a ground station must never miss (kept for late joiners' queries);
//! the ground stations heard, and the link's drops.

use crate::ground;
use crate::uplink::CommandReply;
use sar_interfaces::Vector;
use sar_interfaces::clock::Every;
use sar_interfaces::messages::*;
use sar_interfaces::rate::TokenBucket;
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
    pub(crate) prefix: String,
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
    /// A service can no longer keep its state or the recording on disk (`lost`), or can
    /// again: the flight goes on, but a restart or the replay would miss what it has.
    Storage {
        service: String,
        store: StorageKind,
        lost: bool,
        reason: String,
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

    /// A service's storage was lost or is back: an event (each is said once on the bus).
    pub fn on_storage(&mut self, s: &StorageStatus) -> Outgoing {
        let kind = EventKind::Storage {
            service: s.service.to_string(),
            store: s.kind,
            lost: s.lost,
            reason: s.reason.to_string(),
        };
        self.event(s.stamp_ns, kind)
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

/// Bytes a second the vehicle spends answering queries, on average and at once: a late
/// joiner's query of everything is a few kB; the radio carries about 7 kB/s, most of it the
/// live stream.
pub const QUERY_BYTES_HZ: f64 = 2_000.0;
pub const QUERY_BYTES_BURST: f64 = 64_000.0;

/// What answering queries may cost the radio: one query costs the vehicle hundreds of
/// times its own size, so whoever asks, the answers are bounded.
#[derive(Debug)]
pub struct QueryBudget(TokenBucket);

impl Default for QueryBudget {
    fn default() -> Self {
        Self(TokenBucket::new(QUERY_BYTES_HZ, QUERY_BYTES_BURST))
    }
}

impl QueryBudget {
    /// `Err(why)` when answering with `bytes` at `now_ns` would exceed the budget.
    pub fn admit(&mut self, bytes: usize, now_ns: u64) -> Result<(), String> {
        if self.0.take(now_ns, bytes as f64) {
            Ok(())
        } else {
            Err(format!(
                "rate limit: answers are limited to {QUERY_BYTES_HZ} B/s on the radio ({} queries refused, this one {bytes} B): ask again later, or subscribe",
                self.0.refused
            ))
        }
    }
}

/// A station silent this long is forgotten, ns.
pub const STATION_FORGET_NS: u64 = 60_000_000_000;
/// At most this many stations are remembered.
pub const STATIONS_KEPT: usize = 64;

/// The ground stations heard, for the bus's ground-link message.
#[derive(Debug, Default)]
pub struct GroundStations {
    heard: BTreeMap<String, u64>,
}

impl GroundStations {
    /// A heartbeat of `station` at mission time `now_ns`. Stations not heard for
    /// [`STATION_FORGET_NS`] are forgotten, and at most [`STATIONS_KEPT`] are kept (the
    /// longest silent go first): names a peer invents cost nothing lasting.
    pub fn heard(&mut self, station: &str, now_ns: u64) {
        self.heard.insert(station.to_owned(), now_ns);
        self.heard
            .retain(|_, t| now_ns.saturating_sub(*t) <= STATION_FORGET_NS);
        while self.heard.len() > STATIONS_KEPT {
            let oldest = self.heard.iter().min_by_key(|(_, t)| **t).map(|(n, _)| n.clone());
            if let Some(n) = oldest {
                self.heard.remove(&n);
            }
        }
    }

    /// How many stations are remembered.
    pub fn len(&self) -> usize {
        self.heard.len()
    }

    pub fn is_empty(&self) -> bool {
        self.heard.is_empty()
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
    fn a_lost_store_is_a_reliable_event_the_ground_reads_as_a_sentence() {
        let mut t = telemetry();
        let mut watch = sar_interfaces::state::StorageWatch::new("recorder", StorageKind::Recording);
        let lost = watch
            .on(Some("No space left on device (os error 28)"), 7_000_000_000)
            .unwrap();
        let out = t.on_storage(&lost);
        assert_eq!(
            (out.key.as_str(), out.delivery),
            ("sar/sar7/events/1", Delivery::Reliable)
        );
        let e: Event = serde_json::from_slice(&out.json).unwrap();
        assert!(
            matches!(&e.kind, EventKind::Storage { service, store: StorageKind::Recording, lost: true, reason }
                if service == "recorder" && reason.contains("No space left")),
            "{e:?}"
        );
        assert_eq!(
            ground::describe(&e),
            "    7.0 s  recorder cannot keep its recording on disk: No space left on device (os error 28)"
        );
        let back = t.on_storage(&watch.on(None, 8_000_000_000).unwrap());
        let e: Event = serde_json::from_slice(&back.json).unwrap();
        assert_eq!(
            ground::describe(&e),
            "    8.0 s  recorder keeps its recording on disk again"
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
    fn query_answers_are_bounded_whoever_asks() {
        let mut b = QueryBudget::default();
        // 50 queries a second for 10 s, each answered with 2,752 B.
        let admitted = (0..500u64)
            .filter(|i| b.admit(2752, i * 20_000_000).is_ok())
            .count();
        let bytes = admitted as f64 * 2752.0;
        assert!(
            bytes <= QUERY_BYTES_BURST + 10.0 * QUERY_BYTES_HZ,
            "{bytes} B answered"
        );
        assert!(
            admitted >= 20,
            "a late joiner's queries still get answers: {admitted}"
        );
        assert!(b.admit(2752, 10_000_000_000).unwrap_err().contains("rate limit"));
    }

    #[test]
    fn invented_station_names_are_forgotten_and_never_grow_without_bound() {
        let mut g = GroundStations::default();
        g.heard("operator", 0);
        // 20,000 names in 10 s.
        for i in 0..20_000u64 {
            g.heard(&format!("x{i}"), i * 500_000);
        }
        assert!(g.len() <= STATIONS_KEPT, "{} remembered", g.len());
        // Silent for longer than STATION_FORGET_NS: forgotten.
        g.heard("operator", 100_000_000_000);
        assert_eq!(g.len(), 1);
        assert_eq!(g.link(100_000_000_000).last_heard_ns(), Some(100_000_000_000));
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
