//! `sar bench planner`: the paper's Table 4 reproduced side by side with its figures, a
//! dynamic case where ROIs appear as the sweep's camera passes over them, and replan
//! latency as the pending list grows. Latencies are measured here, on this machine, in
//! the same run for every router.

use crate::coverage::{CoverageParams, lawn_mower};
use crate::fence::Fence;
use crate::route::{BestKnown, Instance, Lig, NearestNeighbour, Ours, Router};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sar_interfaces::geo::{Point2, Polygon};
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
        Box::new(Ours::default()),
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

fn dist(a: Point2, b: Point2) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Flies the sweep over the paper's box at 40 m; an ROI becomes known when it enters the
/// camera footprint (a circle of half the footprint width under the vehicle). The router
/// decides the visiting order of known ROIs, ending at the sweep resume point; LIG follows
/// Algorithm 1's batches. Returns mission time (s), replans and their latencies (µs).
pub fn dynamic_mission(router: &str, victims: &[Point2]) -> (f64, usize, Vec<f64>) {
    let fence = Fence::new(Polygon::new(vec![
        [0.0, 0.0],
        [0.0, BOX_EAST_M],
        [BOX_NORTH_M, BOX_EAST_M],
        [BOX_NORTH_M, 0.0],
    ]));
    let params = CoverageParams {
        altitude_m: 40.0,
        hfov_deg: 69.0,
        side_overlap: 0.2,
        angle_rad: None,
        margin_m: 0.0,
    };
    let sweep = lawn_mower(&fence, &params, [0.0, 0.0]).waypoints;
    let seen_radius = params.footprint_m() / 2.0;
    let mut ours = Ours::default();
    let mut pos: Point2 = [0.0, 0.0];
    let mut travelled = 0.0;
    let mut known = vec![false; victims.len()];
    let mut visited = vec![false; victims.len()];
    let mut next_sweep = 0usize;
    let mut plan: Vec<usize> = Vec::new(); // victim indices to fly, in order
    let mut latencies = Vec::new();
    let mut replans = 0usize;
    let step = 1.0;
    let mut guard = 0usize;
    loop {
        guard += 1;
        if guard > 2_000_000 {
            break;
        }
        // Detections under the footprint.
        let mut new = false;
        for (i, v) in victims.iter().enumerate() {
            if !known[i] && dist(pos, *v) <= seen_radius {
                known[i] = true;
                new = true;
            }
        }
        let pending: Vec<usize> = (0..victims.len()).filter(|&i| known[i] && !visited[i]).collect();
        let resume = sweep.get(next_sweep).copied();
        let replan_needed = match router {
            "lig" => plan.is_empty() && !pending.is_empty(),
            _ => new || (plan.is_empty() && !pending.is_empty()),
        };
        if replan_needed {
            let t0 = Instant::now();
            let coords: Vec<Point2> = pending.iter().map(|&i| victims[i]).collect();
            let inst = Instance::euclidean(pos, &coords, resume);
            let order: Vec<usize> = match router {
                "nn" => NearestNeighbour.route(&inst).into_iter().take(1).collect(),
                // Algorithm 1: the batch of K = 3 nearest to Q, in order; new detections
                // join S but the batch is flown before S is looked at again.
                "lig" => Lig::batch(&inst, inst.start(), &(0..pending.len()).collect::<Vec<_>>(), 3),
                "ours" => {
                    let ids: Vec<u64> = pending.iter().map(|&i| i as u64).collect();
                    ours.replan(&inst, &ids)
                }
                other => panic!("unknown router {other}"),
            };
            latencies.push(t0.elapsed().as_secs_f64() * 1e6);
            replans += 1;
            plan = order.into_iter().map(|k| pending[k]).collect();
        }
        let target = match plan.first() {
            Some(&v) => victims[v],
            None => match resume {
                Some(w) => w,
                None => break,
            },
        };
        let d = dist(pos, target);
        if d <= step {
            travelled += d;
            pos = target;
            match plan.first() {
                Some(&v) => {
                    visited[v] = true;
                    plan.remove(0);
                }
                None => next_sweep += 1,
            }
            if next_sweep >= sweep.len()
                && plan.is_empty()
                && (0..victims.len()).all(|i| !known[i] || visited[i])
            {
                break;
            }
        } else {
            pos = [
                pos[0] + (target[0] - pos[0]) / d * step,
                pos[1] + (target[1] - pos[1]) / d * step,
            ];
            travelled += step;
        }
    }
    (travelled / SPEED_M_S, replans, latencies)
}

pub fn dynamic_case(seeds: u64, n: usize, mut progress: impl FnMut(u64)) -> Vec<DynamicRow> {
    ["nn", "lig", "ours"]
        .iter()
        .map(|&r| {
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
                router: r.into(),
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
            // Ours: a route of n, then the (n+1)-th appears.
            let mut ours = Ours::default();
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
        for (k, name) in ["nn", "lig", "ours"].iter().enumerate() {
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
        for r in ["nn", "lig", "ours"] {
            let (t, replans, lat) = dynamic_mission(r, &victims);
            // The sweep alone is about 10 legs of 600 m: over 1200 s at 5 m/s.
            assert!(t > 1200.0 && t < 2500.0, "{r}: {t} s");
            assert!(replans >= 1 && lat.len() == replans);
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
