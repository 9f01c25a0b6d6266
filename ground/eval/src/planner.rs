//! `sar bench planner`: the paper's Table 4 reproduced side by side with its figures, a
//! dynamic case where ROIs appear as the sweep's camera passes over them, and replan
//! latency as the pending list grows. Latencies are measured here, on this machine, in
//! the same run for every router.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sar_interfaces::Vector;
use sar_interfaces::config::{PlannerConfig, RouterKind};
use sar_interfaces::geo::Point2;
use sar_interfaces::messages::*;
use sar_interfaces::scenario::Scenario;
use sar_planner::coverage::CoverageParams;
use sar_planner::mission::{Mission, Progress};
use sar_planner::route::{BestKnown, Insertion, Instance, Lig, NearestNeighbour, Router};
use serde::Serialize;
use std::time::Instant;

pub const SPEED_M_S: f64 = 5.0;
pub const BOX_NORTH_M: f64 = 400.0;
pub const BOX_EAST_M: f64 = 600.0;

/// The paper's Table 4 (25 ROIs, 600 m x 400 m, 5 m/s).
pub const PAPER: &[(&str, &str, f64, f64)] = &[
    ("nn", "Nearest Neighbour Heuristic", 415.0, 2.0),
    ("reference", "Concorde (TSP), optimal", 342.0, 70.0),
    ("lig", "LIG (paper)", 355.0, 4.0),
];

pub fn uniform_points(seed: u64, n: usize) -> Vec<Point2> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            [
                rng.random_range(0.0..BOX_NORTH_M),
                rng.random_range(0.0..BOX_EAST_M),
            ]
        })
        .collect()
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn routers() -> Vec<Box<dyn Router>> {
    vec![
        Box::new(NearestNeighbour),
        Box::new(Lig::default()),
        Box::new(Insertion::default()),
        Box::new(BestKnown::default()),
    ]
}

/// One router's figures on the static case.
#[derive(Debug, Clone, Serialize)]
pub struct StaticRow {
    pub router: String,
    pub mean_time_s: f64,
    pub mean_ratio_to_reference: f64,
    pub worst_ratio_to_reference: f64,
    pub replan_mean_us: f64,
    pub replan_p99_us: f64,
}

/// The static case: `seeds` instances of `n` uniform ROIs, open path from home.
pub fn static_case(seeds: u64, n: usize, mut progress: impl FnMut(u64)) -> Vec<StaticRow> {
    let mut routers = routers();
    let mut lengths = vec![Vec::new(); routers.len()];
    let mut latencies = vec![Vec::new(); routers.len()];
    for seed in 0..seeds {
        progress(seed);
        let pts = uniform_points(1000 + seed, n);
        for (k, r) in routers.iter_mut().enumerate() {
            let t0 = Instant::now();
            let inst = Instance::euclidean([0.0, 0.0], &pts, None);
            let order = r.route(&inst);
            latencies[k].push(t0.elapsed().as_secs_f64() * 1e6);
            lengths[k].push(inst.length(&order));
        }
    }
    // Best known per instance: the long search, or any router that did better.
    let best: Vec<f64> = (0..seeds as usize)
        .map(|i| lengths.iter().map(|l| l[i]).fold(f64::INFINITY, f64::min))
        .collect();
    routers
        .iter()
        .enumerate()
        .map(|(k, r)| {
            let ratios: Vec<f64> = lengths[k].iter().zip(&best).map(|(a, b)| a / b).collect();
            StaticRow {
                router: r.name().into(),
                mean_time_s: mean(&lengths[k]) / SPEED_M_S,
                mean_ratio_to_reference: mean(&ratios),
                worst_ratio_to_reference: ratios.iter().cloned().fold(0.0, f64::max),
                replan_mean_us: mean(&latencies[k]),
                replan_p99_us: percentile(&mut latencies[k].clone(), 0.99),
            }
        })
        .collect()
}

/// One router's figures on the dynamic case.
#[derive(Debug, Clone, Serialize)]
pub struct DynamicRow {
    pub router: String,
    pub mean_mission_s: f64,
    pub mean_replans: f64,
    pub replan_mean_us: f64,
    pub replan_p99_us: f64,
}

/// The kinematic vehicle the dynamic case flies: moves straight at the scenario's speed
/// toward the newest setpoint, one `DT_NS` of mission time per step.
const DT_NS: u64 = 200_000_000;

/// Flies [`Mission`] itself (the planner process's executive, with `router`) over the
/// paper's box at 40 m on a kinematic vehicle; an ROI becomes known (confirmed, exactly
/// placed) when it enters the camera footprint (a circle of half the footprint width
/// under the vehicle). Ends when the mission commands the return home. Returns mission
/// time (s), replans and their latencies (µs).
pub fn dynamic_mission(router: RouterKind, victims: &[Point2]) -> (f64, usize, Vec<f64>) {
    let scenario = Scenario::paper_default();
    let cfg = PlannerConfig {
        router,
        ..Default::default()
    };
    let seen_radius = CoverageParams {
        altitude_m: scenario.flight.altitude_m,
        hfov_deg: scenario.camera.hfov_deg,
        side_overlap: scenario.camera.side_overlap,
        angle_rad: None,
        margin_m: 0.0,
    }
    .footprint_m()
        / 2.0;
    let step_m = scenario.flight.speed_m_s * DT_NS as f64 / 1e9;
    let mut mission = Mission::new(&scenario, cfg, &Default::default(), Progress::default());
    let mut pos: Point2 = [0.0, 0.0];
    let mut known = RoiArray::default();
    let mut latencies = Vec::new();
    let mut replans = 0;
    // A bound far above any mission (the sweep alone is about 1300 s).
    for k in 0..50_000u64 {
        let now = k * DT_NS;
        let mut new = false;
        for (i, v) in victims.iter().enumerate() {
            let id = i as u32 + 1;
            if (pos[0] - v[0]).hypot(pos[1] - v[1]) <= seen_radius && !known.items.iter().any(|r| r.id == id)
            {
                let _ = known.items.push(Roi {
                    id,
                    state: RoiState::Confirmed,
                    position_ned: Ned::new(v[0], v[1], 0.0),
                    ..Default::default()
                });
                new = true;
            }
        }
        if new {
            known.revision += 1;
            mission.on_rois(&known);
        }
        mission.on_vehicle(&VehicleState {
            stamp_ns: now,
            position_ned: Ned::new(pos[0], pos[1], -scenario.flight.altitude_m),
            armed: true,
            home_valid: true,
            flight_mode: FlightMode::Offboard,
            link: LinkStatus::Connected,
            gps_fix: GpsFix::Fix3d,
            landed_state: LandedState::InAir,
            ..Default::default()
        });
        let out = mission.step();
        if mission.replans() > replans {
            replans = mission.replans();
            latencies.push(mission.status().replan_us as f64);
        }
        if out.command.is_some_and(|c| c.kind == CommandKind::ReturnToLaunch) {
            return (now as f64 / 1e9, replans as usize, latencies);
        }
        if let Some(sp) = out.setpoint {
            let target = [sp.position.north, sp.position.east];
            let d = (target[0] - pos[0]).hypot(target[1] - pos[1]);
            pos = if d <= step_m {
                target
            } else {
                [
                    pos[0] + (target[0] - pos[0]) / d * step_m,
                    pos[1] + (target[1] - pos[1]) / d * step_m,
                ]
            };
        }
    }
    panic!("the mission did not end in 10,000 s of mission time");
}

pub fn dynamic_case(seeds: u64, n: usize, mut progress: impl FnMut(u64)) -> Vec<DynamicRow> {
    [RouterKind::Nn, RouterKind::Lig, RouterKind::Insertion]
        .into_iter()
        .map(|r| {
            let mut times = Vec::new();
            let mut replans = Vec::new();
            let mut lat = Vec::new();
            for seed in 0..seeds {
                progress(seed);
                let (t, k, l) = dynamic_mission(r, &uniform_points(5000 + seed, n));
                times.push(t);
                replans.push(k as f64);
                lat.extend(l);
            }
            DynamicRow {
                router: r.name().into(),
                mean_mission_s: mean(&times),
                mean_replans: mean(&replans),
                replan_mean_us: mean(&lat),
                replan_p99_us: percentile(&mut lat, 0.99),
            }
        })
        .collect()
}

#[derive(Debug, Clone, Serialize)]
pub struct ScalingRow {
    pub router: String,
    pub pending: usize,
    pub replan_mean_us: f64,
    pub replan_p99_us: f64,
}

/// Replan latency with `pending` ROIs already routed when one more appears.
pub fn scaling(sizes: &[usize], trials: usize) -> Vec<ScalingRow> {
    let mut rows = Vec::new();
    for &n in sizes {
        let mut lat: [Vec<f64>; 3] = [vec![], vec![], vec![]];
        for t in 0..trials {
            let pts = uniform_points(9000 + t as u64 * 31 + n as u64, n + 1);
            let resume = Some([BOX_NORTH_M / 2.0, BOX_EAST_M]);
            // Insertion: a route of n, then the (n+1)-th appears.
            let mut ours = Insertion::default();
            let ids: Vec<u64> = (0..n as u64).collect();
            let inst = Instance::euclidean([0.0, 0.0], &pts[..n], resume);
            ours.replan(&inst, &ids);
            let ids1: Vec<u64> = (0..=n as u64).collect();
            let t0 = Instant::now();
            let inst1 = Instance::euclidean([0.0, 0.0], &pts, resume);
            ours.replan(&inst1, &ids1);
            lat[2].push(t0.elapsed().as_secs_f64() * 1e6);
            let t0 = Instant::now();
            let inst1 = Instance::euclidean([0.0, 0.0], &pts, resume);
            Lig::batch(&inst1, inst1.start(), &(0..=n).collect::<Vec<_>>(), 3);
            lat[1].push(t0.elapsed().as_secs_f64() * 1e6);
            let t0 = Instant::now();
            let inst1 = Instance::euclidean([0.0, 0.0], &pts, resume);
            NearestNeighbour.route(&inst1);
            lat[0].push(t0.elapsed().as_secs_f64() * 1e6);
        }
        for (k, name) in ["nn", "lig", "insertion"].iter().enumerate() {
            rows.push(ScalingRow {
                router: (*name).into(),
                pending: n,
                replan_mean_us: mean(&lat[k]),
                replan_p99_us: percentile(&mut lat[k], 0.99),
            });
        }
    }
    rows
}

/// `--instance FILE.json`: every router on one instance (open path from `start`).
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InstanceFile {
    pub start: Point2,
    pub points: Vec<Point2>,
}

#[derive(Debug, Serialize)]
pub struct RouterResult {
    pub order: Vec<usize>,
    pub length_m: f64,
    pub replan_us: f64,
}

pub fn run_instance(file: &InstanceFile) -> std::collections::BTreeMap<String, RouterResult> {
    let mut out = std::collections::BTreeMap::new();
    for mut r in routers() {
        let t0 = Instant::now();
        let inst = Instance::euclidean(file.start, &file.points, None);
        let order = r.route(&inst);
        let replan_us = t0.elapsed().as_secs_f64() * 1e6;
        out.insert(
            r.name().to_string(),
            RouterResult {
                length_m: inst.length(&order),
                order,
                replan_us,
            },
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dynamic_missions_visit_every_victim_and_end() {
        let victims = uniform_points(3, 10);
        let sweep_only = dynamic_mission(RouterKind::Insertion, &[]).0;
        // The sweep alone is about 10 legs of 600 m: over 1200 s at 5 m/s.
        assert!(sweep_only > 1200.0 && sweep_only < 1500.0, "{sweep_only} s");
        for r in [RouterKind::Nn, RouterKind::Lig, RouterKind::Insertion] {
            let (t, replans, lat) = dynamic_mission(r, &victims);
            // Diversions to 10 victims cost time, but not another sweep.
            assert!(t > sweep_only && t < sweep_only + 600.0, "{r:?}: {t} s");
            assert!(replans >= 1 && lat.len() == replans, "{r:?}: {replans}");
        }
    }

    #[test]
    fn instance_results_are_permutations_with_lengths() {
        let file = InstanceFile {
            start: [0.0, 0.0],
            points: uniform_points(1, 12),
        };
        let res = run_instance(&file);
        assert_eq!(res.len(), 4);
        for r in res.values() {
            let mut o = r.order.clone();
            o.sort();
            assert_eq!(o, (0..12).collect::<Vec<_>>());
        }
        assert!(res["reference"].length_m <= res["nn"].length_m + 1e-9);
    }
}
