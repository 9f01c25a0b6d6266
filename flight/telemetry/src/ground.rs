//! What a ground station knows of every vehicle it hears: the newest state, ROIs, route,
//! planner, failsafe and link of each, its track, its fence, its recent events, and how old
//! the newest sample is. Fed the samples under `sar/<vehicle_id>/…` as they come; `sar
//! ground watch` draws it, `--json` prints the samples.
//!
//! Invariant: a sample that does not parse is counted and dropped; it never removes what
//! was known of the vehicle.

use crate::{CommandReply, Event, EventKind};
use sar_interfaces::messages::*;
use std::collections::{BTreeMap, VecDeque};

/// The track keeps the last this many positions (about 8 min at 5 Hz).
const TRACK_POINTS: usize = 2400;
/// Events kept per vehicle for the screen.
const EVENTS_SHOWN: usize = 50;

/// The mission's fixed facts, sent once by the vehicle (`sar/<id>/mission`).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MissionInfo {
    /// The geofence, NED about home (north, east), m.
    pub fence: Vec<[f64; 2]>,
    pub home: GeoPoint,
    pub scenario: String,
}

#[derive(Debug, Clone, Default)]
pub struct VehicleView {
    pub state: Option<VehicleState>,
    pub rois: Vec<Roi>,
    pub route: Vec<GroundPoint>,
    pub planner: Option<PlannerStatus>,
    pub failsafe: Option<FailsafeState>,
    pub link: Option<LinkReport>,
    pub mission: Option<MissionInfo>,
    /// The autopilot's newest words (STATUSTEXT).
    pub autopilot_text: Option<AutopilotText>,
    /// Positions (north, east) in the order they came.
    pub track: VecDeque<[f64; 2]>,
    /// Newest last, as lines to show.
    pub events: VecDeque<String>,
    /// When (the station's clock, s) the newest sample came.
    pub last_heard_s: f64,
    pub samples: u64,
}

impl VehicleView {
    /// Seconds since the vehicle was last heard.
    pub fn age_s(&self, now_s: f64) -> f64 {
        (now_s - self.last_heard_s).max(0.0)
    }
}

/// Every vehicle heard.
#[derive(Debug, Default)]
pub struct GroundView {
    pub vehicles: BTreeMap<String, VehicleView>,
    /// Samples that did not parse (and why, the newest).
    pub malformed: u64,
    pub last_malformed: Option<String>,
}

/// The vehicle and the key under it of `sar/<vehicle>/<what>` (not the ground's own keys).
pub fn split_key(key: &str) -> Option<(&str, &str)> {
    let rest = key.strip_prefix("sar/")?;
    let (vehicle, what) = rest.split_once('/')?;
    (vehicle != "ground" && !vehicle.is_empty() && !what.is_empty()).then_some((vehicle, what))
}

/// One event as a line for the screen.
pub fn describe(e: &Event) -> String {
    let t = e.at_ns as f64 / 1e9;
    match &e.kind {
        EventKind::RoiConfirmed { roi } => format!(
            "{t:7.1} s  ROI {} confirmed at ({:.0}, {:.0}) m, {:.0} %",
            roi.id,
            roi.position_ned.north,
            roi.position_ned.east,
            roi.confidence * 100.0
        ),
        EventKind::Failsafe { action, reason } => format!("{t:7.1} s  failsafe {action:?} ({reason:?})"),
        EventKind::Storage {
            service,
            store,
            lost,
            reason,
        } => {
            let store = match store {
                StorageKind::State => "state",
                StorageKind::Recording => "recording",
            };
            if *lost {
                format!("{t:7.1} s  {service} cannot keep its {store} on disk: {reason}")
            } else {
                format!("{t:7.1} s  {service} keeps its {store} on disk again")
            }
        }
        EventKind::Command { reply } => describe_reply(reply, Some(t)),
    }
}

pub fn describe_reply(r: &CommandReply, at_s: Option<f64>) -> String {
    let t = at_s.map(|t| format!("{t:7.1} s  ")).unwrap_or_default();
    format!(
        "{t}{} from {}: {:?} ({})",
        r.command.name(),
        r.station,
        r.outcome,
        r.reason
    )
}

impl GroundView {
    /// Takes one sample received at `now_s` (the station's clock).
    pub fn on_sample(&mut self, key: &str, payload: &[u8], now_s: f64) {
        let Some((vehicle, what)) = split_key(key) else {
            return;
        };
        if what.starts_with("cmd/") || what.starts_with("thumb/") {
            return;
        }
        if let Err(why) = self.apply(vehicle, what, payload, now_s) {
            self.malformed += 1;
            self.last_malformed = Some(format!("{key}: {why}"));
            // Garbage is no vehicle: one never heard right is not shown.
            if self.vehicles.get(vehicle).is_some_and(|v| v.samples == 0) {
                self.vehicles.remove(vehicle);
            }
        }
    }

    fn apply(&mut self, vehicle: &str, what: &str, payload: &[u8], now_s: f64) -> Result<(), String> {
        fn parse<T: serde::de::DeserializeOwned>(p: &[u8]) -> Result<T, String> {
            serde_json::from_slice(p).map_err(|e| e.to_string())
        }
        let v = self.vehicles.entry(vehicle.to_owned()).or_default();
        match what {
            "state" => {
                let s: VehicleState = parse(payload)?;
                let p = [s.position_ned.north, s.position_ned.east];
                if v.track.back() != Some(&p) {
                    v.track.push_back(p);
                    while v.track.len() > TRACK_POINTS {
                        v.track.pop_front();
                    }
                }
                v.state = Some(s);
            }
            "rois" => v.rois = parse::<RoiArray>(payload)?.items.iter().copied().collect(),
            "route" => v.route = parse(payload)?,
            "planner" => v.planner = Some(parse(payload)?),
            "failsafe" => v.failsafe = Some(parse(payload)?),
            "link" => v.link = Some(parse(payload)?),
            "mission" => v.mission = Some(parse(payload)?),
            "statustext" => v.autopilot_text = Some(parse(payload)?),
            w if w.starts_with("events/") => {
                let e: Event = parse(payload)?;
                let line = describe(&e);
                if !v.events.contains(&line) {
                    v.events.push_back(line);
                    while v.events.len() > EVENTS_SHOWN {
                        v.events.pop_front();
                    }
                }
            }
            // Keys of a newer vehicle than this station: heard, not shown.
            _ => {}
        }
        v.last_heard_s = now_s;
        v.samples += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::Vector;

    fn json<T: serde::Serialize>(t: &T) -> Vec<u8> {
        serde_json::to_vec(t).unwrap()
    }

    #[test]
    fn samples_of_two_vehicles_fill_their_views_and_a_bad_one_is_counted_not_fatal() {
        let mut g = GroundView::default();
        let mut s = VehicleState::default();
        s.position_ned.north = 10.0;
        s.battery_percent = 80.0;
        g.on_sample("sar/a/state", &json(&s), 1.0);
        s.position_ned.north = 12.0;
        g.on_sample("sar/a/state", &json(&s), 2.0);
        g.on_sample("sar/b/state", &json(&VehicleState::default()), 2.5);
        let mut rois = RoiArray::default();
        rois.items
            .push(Roi {
                id: 4,
                state: RoiState::Confirmed,
                ..Default::default()
            })
            .unwrap();
        g.on_sample("sar/a/rois", &json(&rois), 3.0);
        g.on_sample("sar/a/state", b"{not json", 4.0);
        g.on_sample("sar/ground/x/heartbeat", b"{}", 4.0);
        let a = &g.vehicles["a"];
        assert_eq!(
            a.track.iter().copied().collect::<Vec<_>>(),
            vec![[10.0, 0.0], [12.0, 0.0]]
        );
        assert_eq!(a.rois[0].id, 4);
        assert_eq!(
            a.state.unwrap().battery_percent,
            80.0,
            "the bad sample changed nothing"
        );
        assert_eq!(a.age_s(5.0), 2.0);
        assert_eq!(g.vehicles.len(), 2, "the ground's own keys are no vehicle");
        assert_eq!(g.malformed, 1);
        assert!(g.last_malformed.as_deref().unwrap().starts_with("sar/a/state"));
        g.on_sample("sar/ghost/state", b"[]", 5.0);
        assert_eq!(g.malformed, 2);
        assert!(!g.vehicles.contains_key("ghost"), "garbage made a vehicle");
    }
}
