//! What the services run live on a replay did differently from the recorded ones: ROIs
//! added, lost or moved by more than a tolerance, the route, the planner's modes, the
//! commands to the vehicle, the failsafe's transitions, and (with a live detector) the
//! detections of each frame.
//!
//! Invariant: pure and symmetric in what it looks at: a kind of output is compared only
//! when the replay ran the service that makes it, and identical outputs give no
//! difference whatever the tolerances.

use sar_interfaces::messages::FailsafeState;
use sar_interfaces::messages::{
    CommandKind, CommandSource, Detections, FailsafeAction, FailsafeReason, GroundPoint, PlannerMode,
    PlannerStatus, Roi, RoiArray, Setpoint, VehicleCommand,
};
use sar_interfaces::topics;
use std::collections::BTreeMap;

/// The outputs of the downstream services, in publication order.
#[derive(Debug, Default, Clone)]
pub struct Outputs {
    pub detections: Vec<Detections>,
    pub rois: Vec<RoiArray>,
    pub statuses: Vec<PlannerStatus>,
    pub setpoints: Vec<Setpoint>,
    pub commands: Vec<VehicleCommand>,
    pub failsafe: Vec<FailsafeState>,
}

impl Outputs {
    /// Takes one recorded message of an output topic (others are not outputs: ignored).
    pub fn take_json(&mut self, topic: &str, json: &[u8]) -> Result<(), String> {
        fn parse<T: serde::de::DeserializeOwned>(topic: &str, json: &[u8]) -> Result<T, String> {
            serde_json::from_slice(json).map_err(|e| format!("a recorded {topic} message: {e}"))
        }
        match topic {
            topics::DETECTIONS => self.detections.push(parse(topic, json)?),
            topics::ROIS => self.rois.push(parse(topic, json)?),
            topics::PLANNER_STATUS => self.statuses.push(parse(topic, json)?),
            topics::SETPOINT => self.setpoints.push(parse(topic, json)?),
            topics::VEHICLE_COMMAND => self.commands.push(parse(topic, json)?),
            topics::FAILSAFE_STATE => self.failsafe.push(parse(topic, json)?),
            _ => {}
        }
        Ok(())
    }
}

/// Which outputs were made live (and so are compared).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Compared {
    pub detections: bool,
    pub rois: bool,
    pub planner: bool,
    pub failsafe: bool,
}

/// How far apart two outputs may be and still be the same.
#[derive(Debug, Clone, Copy)]
pub struct Tolerance {
    /// An ROI, or a route point, further than this from its recorded place has moved, m.
    pub moved_m: f64,
    /// Transitions (modes, commands, failsafe) this much apart in time are the same, s.
    pub time_s: f64,
    /// A detection box corner this far from the recorded one, px, or a score this far.
    pub box_px: f32,
    pub score: f32,
}

impl Default for Tolerance {
    fn default() -> Self {
        Self {
            moved_m: 1.0,
            time_s: 0.5,
            box_px: 2.0,
            score: 0.05,
        }
    }
}

/// One way the replay differs from the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// Mission-clock time it shows at.
    pub at_ns: u64,
    pub what: String,
}

fn diff(at_ns: u64, what: String) -> Difference {
    Difference { at_ns, what }
}

/// Every difference of `live` from `recorded`, oldest first.
pub fn compare(recorded: &Outputs, live: &Outputs, which: Compared, tol: &Tolerance) -> Vec<Difference> {
    let mut out = Vec::new();
    if which.detections {
        out.extend(detections(&recorded.detections, &live.detections, tol));
    }
    if which.rois {
        out.extend(rois(&recorded.rois, &live.rois, tol));
    }
    if which.planner {
        out.extend(route(&recorded.statuses, &live.statuses, tol));
        out.extend(transitions(
            "planner mode",
            &modes(&recorded.statuses),
            &modes(&live.statuses),
            tol,
        ));
        out.extend(transitions(
            "command",
            &commands(&recorded.commands),
            &commands(&live.commands),
            tol,
        ));
        let visited = |s: &[PlannerStatus]| s.last().map(|s| (s.stamp_ns, s.visited_rois));
        if let (Some((_, r)), Some((t, l))) = (visited(&recorded.statuses), visited(&live.statuses))
            && r != l
        {
            out.push(diff(t, format!("ROIs serviced: recorded {r}, live {l}")));
        }
    }
    if which.failsafe {
        out.extend(transitions(
            "failsafe",
            &failsafe(&recorded.failsafe),
            &failsafe(&live.failsafe),
            tol,
        ));
    }
    out.sort_by_key(|d| d.at_ns);
    out
}

/// The first message that is not the very same in both (machine timings masked): its
/// topic, its index there, and its mission time; `None` when every compared output is.
pub fn first_mismatch(
    recorded: &Outputs,
    live: &Outputs,
    which: Compared,
) -> Option<(&'static str, usize, u64)> {
    use crate::digest::{masked_detections, masked_status};
    fn first<T: PartialEq>(
        topic: &'static str,
        a: &[T],
        b: &[T],
        stamp: impl Fn(&T) -> u64,
    ) -> Option<(&'static str, usize, u64)> {
        let i = (0..a.len().max(b.len())).find(|&i| a.get(i) != b.get(i))?;
        let t = a.get(i).or(b.get(i)).map(&stamp).unwrap_or(0);
        Some((topic, i, t))
    }
    let statuses = |s: &[PlannerStatus]| s.iter().map(masked_status).collect::<Vec<_>>();
    let detections = |d: &[Detections]| d.iter().map(masked_detections).collect::<Vec<_>>();
    let mut found = Vec::new();
    if which.detections {
        found.extend(first(
            topics::DETECTIONS,
            &detections(&recorded.detections),
            &detections(&live.detections),
            |d| d.capture_time_ns,
        ));
    }
    if which.rois {
        found.extend(first(topics::ROIS, &recorded.rois, &live.rois, |r| r.stamp_ns));
    }
    if which.planner {
        found.extend(first(
            topics::PLANNER_STATUS,
            &statuses(&recorded.statuses),
            &statuses(&live.statuses),
            |s| s.stamp_ns,
        ));
        found.extend(first(
            topics::SETPOINT,
            &recorded.setpoints,
            &live.setpoints,
            |s| s.stamp_ns,
        ));
        found.extend(first(
            topics::VEHICLE_COMMAND,
            &recorded.commands,
            &live.commands,
            |c| c.stamp_ns,
        ));
    }
    if which.failsafe {
        found.extend(first(
            topics::FAILSAFE_STATE,
            &recorded.failsafe,
            &live.failsafe,
            |f| f.stamp_ns,
        ));
    }
    found.into_iter().min_by_key(|(_, _, t)| *t)
}

fn distance(a: &Roi, b: &Roi) -> f64 {
    (a.position_ned.north - b.position_ned.north).hypot(a.position_ned.east - b.position_ned.east)
}

/// When each ROI id first appeared in a snapshot (was confirmed).
fn confirmed_at(snapshots: &[RoiArray]) -> BTreeMap<u32, u64> {
    let mut at = BTreeMap::new();
    for s in snapshots {
        for r in s.items.iter() {
            at.entry(r.id).or_insert(s.stamp_ns);
        }
    }
    at
}

/// The final ROI lists, matched closest pair first within the scoring's match radius:
/// ROIs added, lost, moved, or confirmed at another time.
fn rois(recorded: &[RoiArray], live: &[RoiArray], tol: &Tolerance) -> Vec<Difference> {
    let empty = RoiArray::default();
    let (r, l) = (recorded.last().unwrap_or(&empty), live.last().unwrap_or(&empty));
    let (r_at, l_at) = (confirmed_at(recorded), confirmed_at(live));
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, a) in r.items.iter().enumerate() {
        for (j, b) in l.items.iter().enumerate() {
            let d = distance(a, b);
            if d <= sar_sim_world::score::MATCH_RADIUS_M {
                pairs.push((d, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut r_used, mut l_used) = (vec![false; r.items.len()], vec![false; l.items.len()]);
    let mut out = Vec::new();
    for (d, i, j) in pairs {
        if r_used[i] || l_used[j] {
            continue;
        }
        r_used[i] = true;
        l_used[j] = true;
        let (a, b) = (&r.items[i], &l.items[j]);
        if let (Some(&ta), Some(&tb)) = (r_at.get(&a.id), l_at.get(&b.id))
            && (ta as f64 - tb as f64).abs() > tol.time_s * 1e9
        {
            out.push(diff(
                ta.min(tb),
                format!(
                    "ROI {} confirmed at {:.2} s, live ROI {} at {:.2} s",
                    a.id,
                    ta as f64 / 1e9,
                    b.id,
                    tb as f64 / 1e9
                ),
            ));
        }
        if d > tol.moved_m {
            out.push(diff(
                b.first_seen_ns,
                format!(
                    "ROI {} moved {d:.2} m: recorded ({:.1}, {:.1}), live ROI {} at ({:.1}, {:.1})",
                    a.id,
                    a.position_ned.north,
                    a.position_ned.east,
                    b.id,
                    b.position_ned.north,
                    b.position_ned.east
                ),
            ));
        }
    }
    let at = |x: &Roi| format!("({:.1}, {:.1})", x.position_ned.north, x.position_ned.east);
    for (a, _) in r.items.iter().zip(&r_used).filter(|(_, u)| !**u) {
        out.push(diff(a.first_seen_ns, format!("ROI {} at {} lost", a.id, at(a))));
    }
    for (b, _) in l.items.iter().zip(&l_used).filter(|(_, u)| !**u) {
        out.push(diff(b.first_seen_ns, format!("ROI {} at {} added", b.id, at(b))));
    }
    out
}

fn same_route(a: &[GroundPoint], b: &[GroundPoint], tol_m: f64) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(p, q)| ((p.north - q.north) as f64).hypot((p.east - q.east) as f64) <= tol_m)
}

/// The route each time it changed: (time, points).
fn route_changes(s: &[PlannerStatus], tol_m: f64) -> Vec<(u64, Vec<GroundPoint>)> {
    let mut out: Vec<(u64, Vec<GroundPoint>)> = Vec::new();
    for st in s {
        let r: Vec<GroundPoint> = st.route.iter().copied().collect();
        if out.last().is_none_or(|(_, last)| !same_route(last, &r, tol_m)) {
            out.push((st.stamp_ns, r));
        }
    }
    out
}

/// The first change of route that is not the same (points within `moved_m`, time within
/// `time_s`), and how many changes each run made.
fn route(recorded: &[PlannerStatus], live: &[PlannerStatus], tol: &Tolerance) -> Option<Difference> {
    let (r, l) = (
        route_changes(recorded, tol.moved_m),
        route_changes(live, tol.moved_m),
    );
    let first = r.iter().zip(&l).position(|((ta, a), (tb, b))| {
        !same_route(a, b, tol.moved_m) || (*ta as f64 - *tb as f64).abs() > tol.time_s * 1e9
    });
    let at = first.or((r.len() != l.len()).then(|| r.len().min(l.len())))?;
    let t = |c: Option<&(u64, Vec<GroundPoint>)>| {
        c.map(|(t, p)| format!("{} points at {:.1} s", p.len(), *t as f64 / 1e9))
            .unwrap_or_else(|| "none".into())
    };
    let at_ns = r.get(at).or(l.get(at)).map(|c| c.0).unwrap_or(0);
    Some(diff(
        at_ns,
        format!(
            "route differs from change {} on: recorded {}, live {} ({} route changes recorded, {} live)",
            at + 1,
            t(r.get(at)),
            t(l.get(at)),
            r.len(),
            l.len()
        ),
    ))
}

/// A named event at a time: a mode entered, a command sent, a failsafe transition.
type Event = (u64, String);

fn modes(s: &[PlannerStatus]) -> Vec<Event> {
    let mut out: Vec<Event> = Vec::new();
    let mut last: Option<PlannerMode> = None;
    for st in s {
        if last != Some(st.mode) {
            out.push((st.stamp_ns, format!("{:?}", st.mode)));
            last = Some(st.mode);
        }
    }
    out
}

fn commands(c: &[VehicleCommand]) -> Vec<Event> {
    c.iter()
        .map(|c| {
            let (k, s): (CommandKind, CommandSource) = (c.kind, c.source);
            (c.stamp_ns, format!("{k:?} ({s:?})"))
        })
        .collect()
}

fn failsafe(f: &[FailsafeState]) -> Vec<Event> {
    let mut out: Vec<Event> = Vec::new();
    let mut last: Option<(FailsafeAction, FailsafeReason)> = None;
    for st in f {
        if last != Some((st.action, st.reason)) {
            out.push((st.stamp_ns, format!("{:?} ({:?})", st.action, st.reason)));
            last = Some((st.action, st.reason));
        }
    }
    out
}

/// Events of one kind, paired in order: each pair that differs in what or (beyond
/// `time_s`) when, and each event only one side has.
fn transitions(kind: &str, recorded: &[Event], live: &[Event], tol: &Tolerance) -> Vec<Difference> {
    let s = |t: u64| t as f64 / 1e9;
    let mut out = Vec::new();
    for i in 0..recorded.len().max(live.len()) {
        match (recorded.get(i), live.get(i)) {
            (Some((ta, a)), Some((tb, b))) if a != b || (s(*ta) - s(*tb)).abs() > tol.time_s => {
                out.push(diff(
                    (*ta).min(*tb),
                    format!(
                        "{kind} {}: recorded {a} at {:.2} s, live {b} at {:.2} s",
                        i + 1,
                        s(*ta),
                        s(*tb)
                    ),
                ))
            }
            (Some((ta, a)), None) => out.push(diff(
                *ta,
                format!("{kind} {}: recorded {a} at {:.2} s, none live", i + 1, s(*ta)),
            )),
            (None, Some((tb, b))) => out.push(diff(
                *tb,
                format!("{kind} {}: live {b} at {:.2} s, none recorded", i + 1, s(*tb)),
            )),
            _ => {}
        }
        if out.len() >= 10 {
            // The first ones tell where it went apart; the rest follow from them.
            break;
        }
    }
    out
}

/// Frames whose detections differ (count, a box corner beyond `box_px`, a score beyond
/// `score`) or that only one side detected, as one difference.
fn detections(recorded: &[Detections], live: &[Detections], tol: &Tolerance) -> Option<Difference> {
    let by_frame = |d: &[Detections]| -> BTreeMap<u64, Detections> {
        d.iter().map(|d| (d.frame_sequence, d.clone())).collect()
    };
    let (r, l) = (by_frame(recorded), by_frame(live));
    let same = |a: &Detections, b: &Detections| {
        a.items.len() == b.items.len()
            && a.items.iter().zip(b.items.iter()).all(|(p, q)| {
                p.class_id == q.class_id
                    && (p.score - q.score).abs() <= tol.score
                    && [
                        (p.bbox.x1, q.bbox.x1),
                        (p.bbox.y1, q.bbox.y1),
                        (p.bbox.x2, q.bbox.x2),
                        (p.bbox.y2, q.bbox.y2),
                    ]
                    .iter()
                    .all(|(u, v)| (u - v).abs() <= tol.box_px)
            })
    };
    let mut differing = Vec::new();
    for (seq, a) in &r {
        match l.get(seq) {
            Some(b) if same(a, b) => {}
            _ => differing.push((*seq, a.capture_time_ns)),
        }
    }
    differing.extend(
        l.iter()
            .filter(|(s, _)| !r.contains_key(s))
            .map(|(s, d)| (*s, d.capture_time_ns)),
    );
    differing.sort();
    let (seq, t) = *differing.first()?;
    Some(diff(
        t,
        format!(
            "detections differ in {} of {} recorded frames (first: frame {seq}; {} frames live)",
            differing.len(),
            r.len(),
            l.len()
        ),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::Vector;
    use sar_interfaces::messages::{Ned, RoiState};

    fn roi(id: u32, n: f64, e: f64) -> Roi {
        Roi {
            id,
            state: RoiState::Confirmed,
            position_ned: Ned {
                north: n,
                east: e,
                down: 0.0,
            },
            first_seen_ns: id as u64 * 1_000_000_000,
            ..Default::default()
        }
    }

    fn snapshot(rois: &[Roi]) -> RoiArray {
        let mut a = RoiArray::default();
        for r in rois {
            a.items.push(*r).unwrap();
        }
        a
    }

    fn status(t_s: u64, mode: PlannerMode, route: &[(f32, f32)]) -> PlannerStatus {
        let mut s = PlannerStatus {
            stamp_ns: t_s * 1_000_000_000,
            mode,
            ..Default::default()
        };
        for &(north, east) in route {
            s.route.push(GroundPoint { north, east }).unwrap();
        }
        s
    }

    const ALL: Compared = Compared {
        detections: true,
        rois: true,
        planner: true,
        failsafe: true,
    };

    fn outputs() -> Outputs {
        Outputs {
            rois: vec![snapshot(&[roi(1, 10.0, 10.0), roi(2, 50.0, 0.0)])],
            statuses: vec![
                status(1, PlannerMode::Sweep, &[(0.0, 0.0), (100.0, 0.0)]),
                status(2, PlannerMode::Sweep, &[(0.0, 0.0), (100.0, 0.0)]),
                status(3, PlannerMode::Service, &[(50.0, 0.0), (100.0, 0.0)]),
            ],
            failsafe: vec![FailsafeState {
                stamp_ns: 1,
                ..Default::default()
            }],
            ..Default::default()
        }
    }

    #[test]
    fn the_same_outputs_differ_in_nothing_even_with_no_tolerance() {
        let zero = Tolerance {
            moved_m: 0.0,
            time_s: 0.0,
            box_px: 0.0,
            score: 0.0,
        };
        assert_eq!(compare(&outputs(), &outputs(), ALL, &zero), vec![]);
        assert_eq!(first_mismatch(&outputs(), &outputs(), ALL), None);
        let mut hits = outputs();
        hits.rois[0].items[0].hits += 1;
        assert_eq!(first_mismatch(&outputs(), &hits, ALL), Some((topics::ROIS, 0, 0)));
        assert!(
            compare(&outputs(), &hits, ALL, &zero).is_empty(),
            "no tolerance is about hits"
        );
    }

    #[test]
    fn rois_added_lost_and_moved_are_told_apart_within_the_tolerance() {
        let rec = outputs();
        let mut live = outputs();
        // ROI 1 a little off (within 1 m), ROI 2 moved 3 m, a new one far away, none lost.
        live.rois = vec![snapshot(&[
            roi(1, 10.5, 10.0),
            roi(2, 53.0, 0.0),
            roi(3, 200.0, 0.0),
        ])];
        live.rois[0].stamp_ns = rec.rois[0].stamp_ns;
        let d = compare(&rec, &live, ALL, &Tolerance::default());
        assert_eq!(d.len(), 2, "{d:?}");
        assert!(d[0].what.starts_with("ROI 2 moved 3.00 m"), "{d:?}");
        assert!(d[1].what.contains("ROI 3 at (200.0, 0.0) added"), "{d:?}");
        // Lost: the live tracker never made ROI 2.
        live.rois = vec![snapshot(&[roi(1, 10.0, 10.0)])];
        let d = compare(&rec, &live, ALL, &Tolerance::default());
        assert_eq!(d.len(), 1);
        assert!(d[0].what.contains("ROI 2 at (50.0, 0.0) lost"), "{d:?}");
        // Confirmed later: ROI 2 only in a second snapshot, 3 s on.
        let first = snapshot(&[roi(1, 10.0, 10.0)]);
        let mut second = snapshot(&[roi(1, 10.0, 10.0), roi(2, 50.0, 0.0)]);
        second.stamp_ns = 3_000_000_000;
        live.rois = vec![first, second];
        let d = compare(&rec, &live, ALL, &Tolerance::default());
        assert_eq!(d.len(), 1, "{d:?}");
        assert!(
            d[0].what
                .contains("ROI 2 confirmed at 0.00 s, live ROI 2 at 3.00 s"),
            "{d:?}"
        );
        // Not compared when the tracker was replayed, not run.
        let no_tracker = Compared { rois: false, ..ALL };
        assert!(compare(&rec, &live, no_tracker, &Tolerance::default()).is_empty());
    }

    #[test]
    fn a_different_route_and_a_late_mode_change_are_reported_where_they_start() {
        let rec = outputs();
        let mut live = outputs();
        live.statuses[2] = status(5, PlannerMode::Service, &[(60.0, 0.0), (100.0, 0.0)]);
        let d = compare(&rec, &live, ALL, &Tolerance::default());
        assert_eq!(d.len(), 2, "{d:?}");
        assert!(d[0].what.starts_with("route differs from change 2 on"), "{d:?}");
        assert!(
            d[1].what
                .contains("planner mode 2: recorded Service at 3.00 s, live Service at 5.00 s"),
            "{d:?}"
        );
    }

    #[test]
    fn a_failsafe_transition_only_one_side_made_is_named() {
        let rec = outputs();
        let mut live = outputs();
        live.failsafe.push(FailsafeState {
            stamp_ns: 7_000_000_000,
            action: FailsafeAction::Hold,
            reason: FailsafeReason::Geofence,
            ..Default::default()
        });
        let d = compare(&rec, &live, ALL, &Tolerance::default());
        assert_eq!(d.len(), 1, "{d:?}");
        assert!(
            d[0].what
                .contains("failsafe 2: live Hold (Geofence) at 7.00 s, none recorded"),
            "{d:?}"
        );
    }
}
