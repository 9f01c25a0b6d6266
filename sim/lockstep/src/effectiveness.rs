//! `sar bench mission`: how well the stack finds and reaches victims, against two
//! references on the same scenario. One mission is the planner's executive (`Mission`, the
//! code the planner process runs), the tracker's `Pipeline` fed by the synthetic detector
//! (the scenario's victims seen from the true pose, with misses, pixel noise and false
//! positives; a victim mostly under a canopy is never seen), and the simulated vehicle's
//! point-mass dynamics, all stepped together in lock-step in this process: the outcome is
//! a function of the scenario and router alone, whatever the machine. The tracker sees
//! the vehicle as its estimator would: GNSS position off by a slowly wandering 1 m and
//! attitude by 0.5 degrees (2 in yaw), the errors `[tracker]` is configured for.
//!
//! References: the *oracle* flies the same sweep and router but knows every victim,
//! exactly, the moment it first enters the camera's footprint (its ratio is what detection
//! and tracking cost); the *omniscient bound* is the shortest tour from home through every
//! victim and back inside the fence, at cruise speed (a floor no searching vehicle reaches).

use nalgebra::{Quaternion as NaQuaternion, UnitQuaternion};
use rand::{Rng, SeedableRng};
use sar_failsafe::Failsafe;
use sar_interfaces::Vector;
use sar_interfaces::config::{FailsafePolicy, InferenceConfig, PlannerConfig, RouterKind, TrackerConfig};
use sar_interfaces::geo::Point2;
use sar_interfaces::messages::*;
use sar_interfaces::optics::{Camera, Pose, victim_box};
use sar_interfaces::scenario::{Scenario, Victim};
use sar_interfaces::stats::standard_normal;
use sar_planner::fence::Fence;
use sar_planner::mission::{Mission, Progress};
use sar_planner::route::{BestKnown, Instance, Router};
use sar_sim_vehicle::dynamics::{Body, Limits};
use sar_sim_world::detector::SyntheticDetector;
use sar_sim_world::render::{MIN_VISIBLE, World};
use sar_sim_world::score::{MATCH_RADIUS_M, score};
use sar_tracker::pipeline::Pipeline;
use serde::Serialize;

/// Simulated time per lock-step step; the camera runs at one frame a step (10 Hz, as
/// `deploy/sim-sar.toml`), detections arrive one step after their capture (the paper's
/// 48 ms on a Pi 5, rounded up to the step).
pub const STEP_NS: u64 = 100_000_000;

/// A generous bound on any mission here (the paper's sweep is about 1300 s).
const MAX_MISSION_S: f64 = 20_000.0;

/// A slowly wandering error (Ornstein-Uhlenbeck): standard deviation `sigma`, correlation
/// time `tau_s`, as a GNSS position or an attitude estimate drifts.
struct Wander {
    sigma: f64,
    tau_s: f64,
    value: f64,
}

impl Wander {
    fn new(sigma: f64, tau_s: f64, rng: &mut impl Rng) -> Self {
        Self {
            sigma,
            tau_s,
            value: sigma * standard_normal(rng),
        }
    }

    fn step(&mut self, dt: f64, rng: &mut impl Rng) -> f64 {
        self.value += -self.value * dt / self.tau_s
            + self.sigma * (2.0 * dt / self.tau_s).sqrt() * standard_normal(rng);
        self.value
    }
}

/// The vehicle state as the estimator reports it: position and attitude errors.
struct Estimator {
    rng: rand_chacha::ChaCha8Rng,
    north: Wander,
    east: Wander,
    down: Wander,
    roll: Wander,
    pitch: Wander,
    yaw: Wander,
}

impl Estimator {
    fn new(seed: u64) -> Self {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let (tilt, yaw) = (0.5f64.to_radians(), 2f64.to_radians());
        Self {
            north: Wander::new(1.0, 60.0, &mut rng),
            east: Wander::new(1.0, 60.0, &mut rng),
            down: Wander::new(0.5, 60.0, &mut rng),
            roll: Wander::new(tilt, 5.0, &mut rng),
            pitch: Wander::new(tilt, 5.0, &mut rng),
            yaw: Wander::new(yaw, 20.0, &mut rng),
            rng,
        }
    }

    fn sensed(&mut self, truth: &VehicleState, dt: f64) -> VehicleState {
        let r = &mut self.rng;
        let p = truth.position_ned;
        let q = truth.attitude;
        let attitude = UnitQuaternion::from_quaternion(NaQuaternion::new(q.w, q.x, q.y, q.z))
            * UnitQuaternion::from_euler_angles(
                self.roll.step(dt, r),
                self.pitch.step(dt, r),
                self.yaw.step(dt, r),
            );
        let a = attitude.quaternion();
        VehicleState {
            position_ned: Ned::new(
                p.north + self.north.step(dt, r),
                p.east + self.east.step(dt, r),
                p.down + self.down.step(dt, r),
            ),
            attitude: Quaternion {
                w: a.w,
                x: a.i,
                y: a.j,
                z: a.k,
            },
            ..*truth
        }
    }
}

/// Who knows where the victims are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Perception {
    /// The synthetic detector and the tracker, as in `sar sim --detector synthetic`.
    Stack,
    /// Every victim, exactly, once in the camera's footprint.
    Oracle,
}

/// One mission's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct MissionOutcome {
    pub router: String,
    pub perception: Perception,
    pub victims: usize,
    /// Victims not hidden under a canopy (the detector can see them).
    pub seeable: usize,
    /// Victims with an ROI within `MATCH_RADIUS_M`.
    pub found: usize,
    /// Of those, victims with more than one ROI (the tracker split them).
    pub duplicated: usize,
    /// Victims whose ROI the planner flew to.
    pub visited: usize,
    /// ROIs that are no victim's (false tracks).
    pub ghosts: usize,
    pub localisation_mean_m: Option<f64>,
    pub localisation_max_m: Option<f64>,
    /// From the start of the sweep to the return home being commanded, s.
    pub mission_s: f64,
    /// From a victim's first time in the camera's view to the vehicle over its ROI, s.
    pub wait_mean_s: Option<f64>,
    pub wait_max_s: Option<f64>,
    /// The failsafe's action that took the vehicle from the planner and so ended the
    /// mission early (`sar-failsafe`'s rules run on every step, as in the air), if any.
    pub failsafe: Option<String>,
}

/// Flies one mission of `scenario` with `router`.
pub fn fly(
    scenario: &Scenario,
    router: RouterKind,
    perception: Perception,
    detector_seed: u64,
) -> MissionOutcome {
    let victims = scenario.victims();
    let world = World::new(scenario);
    let seeable: Vec<Victim> = victims
        .iter()
        .filter(|v| world.visible_fraction(v) >= MIN_VISIBLE)
        .copied()
        .collect();
    let (width, height) = (640, 480);
    let cam = Camera::new(
        width,
        height,
        scenario.camera.hfov_deg,
        scenario.camera.mount_pitch_deg,
    );
    let mut detector = SyntheticDetector::new(
        width,
        height,
        scenario.camera.hfov_deg,
        scenario.camera.mount_pitch_deg,
        seeable.clone(),
        detector_seed,
    );
    let mut pipeline = Pipeline::new(
        TrackerConfig::default(),
        &InferenceConfig::default().person_classes,
        scenario.camera.hfov_deg,
        scenario.camera.mount_pitch_deg,
    );
    let cfg = PlannerConfig {
        router,
        ..Default::default()
    };
    let policy = FailsafePolicy::default();
    let mut mission = Mission::new(scenario, cfg, &policy, Progress::default());
    let limits = Limits::new(scenario.flight.speed_m_s);
    let altitude = scenario.flight.altitude_m;
    let mut body = Body::at(Ned::new(0.0, 0.0, -altitude));
    // What the oracle has told the planner, and the tracker's last snapshot.
    let mut known = RoiArray::default();
    let mut revision = 0u64;
    let mut first_in_view: Vec<Option<u64>> = vec![None; victims.len()];
    let mut visited_at: Vec<Option<u64>> = vec![None; victims.len()];
    let mut in_flight: Option<Detections> = None;
    let mut setpoint: Option<Setpoint> = None;
    let mut serviced_seen = 0usize;
    // Serviced ROIs already matched to a victim (the status lists every one, each time).
    let mut credited = std::collections::BTreeSet::new();
    let mut estimator = Estimator::new(detector_seed ^ 0xE57);
    let mut failsafe = Failsafe::new(policy, scenario.fence());
    let mut failsafe_action = None;
    let dt = STEP_NS as f64 / 1e9;
    let mut now = 0u64;
    let mission_ns = loop {
        let state = VehicleState {
            stamp_ns: now,
            position_ned: body.position,
            velocity_ned: body.velocity,
            attitude: body.attitude(),
            armed: true,
            home_valid: true,
            home: scenario.home,
            flight_mode: FlightMode::Offboard,
            link: LinkStatus::Connected,
            gps_fix: GpsFix::Fix3d,
            landed_state: LandedState::InAir,
            battery_percent: 100.0,
            ..Default::default()
        };
        let pose = Pose::from_state(&state);
        for (i, v) in victims.iter().enumerate() {
            if first_in_view[i].is_none() && victim_box(&cam, &pose, v).is_some() {
                first_in_view[i] = Some(now);
            }
        }
        let rois = match perception {
            Perception::Oracle => {
                let mut new = false;
                for (i, v) in victims.iter().enumerate() {
                    let id = i as u32 + 1;
                    if first_in_view[i].is_some() && !known.items.iter().any(|r| r.id == id) {
                        let _ = known.items.push(Roi {
                            id,
                            state: RoiState::Confirmed,
                            position_ned: Ned::new(v.position[0], v.position[1], 0.0),
                            first_seen_ns: now,
                            ..Default::default()
                        });
                        new = true;
                    }
                }
                new.then(|| {
                    known.revision += 1;
                    known.clone()
                })
            }
            Perception::Stack => {
                let mut changed = !pipeline
                    .on_vehicle_state(&estimator.sensed(&state, dt))
                    .is_empty();
                if let Some(d) = in_flight.take() {
                    changed |= pipeline.on_detections(&d).iter().any(|o| !o.confirmed.is_empty());
                }
                in_flight = Some(detector.detect(&pose, now / STEP_NS, now));
                changed.then(|| {
                    revision += 1;
                    pipeline.snapshot(now, revision)
                })
            }
        };
        if let Some(r) = rois {
            mission.on_rois(&r);
            known = r;
        }
        mission.on_vehicle(&state);
        let out = mission.step();
        let status = mission.status();
        if status.serviced_roi_ids.len() > serviced_seen {
            serviced_seen = status.serviced_roi_ids.len();
            if perception == Perception::Stack {
                pipeline.on_planner(&status);
            }
            for id in status.serviced_roi_ids.iter() {
                if credited.contains(id) {
                    continue;
                }
                let Some(roi) = known.items.iter().find(|r| r.id == *id) else {
                    continue;
                };
                credited.insert(*id);
                if let Some(i) = nearest_victim(&victims, roi) {
                    visited_at[i].get_or_insert(now);
                }
            }
        }
        if out.command.is_some_and(|c| c.kind == CommandKind::ReturnToLaunch) {
            break now;
        }
        if let Some(sp) = out.setpoint {
            setpoint = Some(sp);
            failsafe.on_setpoint(now);
        }
        // The ground link, camera and detector are up throughout: what the failsafe can
        // object to here is the route itself (the fence and its stopping prediction).
        failsafe.on_vehicle(&state, now);
        failsafe.on_ground_heartbeat(now, GroundLinkVia::Mavlink);
        failsafe.on_planner_status(&status, now);
        failsafe.on_detections(now);
        let decision = failsafe.update(now);
        if decision.action.overrides_planner() {
            failsafe_action = Some(format!(
                "{:?} at {:.0} s ({:?}: {})",
                decision.action,
                now as f64 / 1e9,
                decision.reason,
                failsafe.detail()
            ));
            break now;
        }
        body.step(
            dt,
            setpoint.map(|s| s.position),
            setpoint.map(|s| s.yaw_rad as f64),
            &limits,
        );
        now += STEP_NS;
        assert!(
            (now as f64 / 1e9) < MAX_MISSION_S,
            "the mission of {} did not end in {MAX_MISSION_S} s",
            scenario.name
        );
    };
    let final_rois = match perception {
        Perception::Stack => pipeline.snapshot(mission_ns, revision + 1),
        Perception::Oracle => known,
    };
    let confirmed: Vec<&Roi> = final_rois
        .items
        .iter()
        .filter(|r| r.state != RoiState::Tentative)
        .collect();
    let s = score(&victims, confirmed.iter().copied(), MATCH_RADIUS_M);
    let errors: Vec<f64> = s.error_m.iter().flatten().copied().collect();
    let waits: Vec<f64> = (0..victims.len())
        .filter_map(|i| Some((visited_at[i]? as f64 - first_in_view[i]? as f64) / 1e9))
        .collect();
    MissionOutcome {
        router: router.name().into(),
        perception,
        victims: victims.len(),
        seeable: seeable.len(),
        found: s.found() + s.duplicated(),
        duplicated: s.duplicated(),
        visited: visited_at.iter().filter(|v| v.is_some()).count(),
        ghosts: s.ghosts.len(),
        failsafe: failsafe_action,
        localisation_mean_m: mean(&errors),
        localisation_max_m: errors.iter().copied().reduce(f64::max),
        mission_s: mission_ns as f64 / 1e9,
        wait_mean_s: mean(&waits),
        wait_max_s: waits.iter().copied().reduce(f64::max),
    }
}

/// The victim an ROI belongs to: the nearest within the match radius.
fn nearest_victim(victims: &[Victim], roi: &Roi) -> Option<usize> {
    let p = [roi.position_ned.north, roi.position_ned.east];
    victims
        .iter()
        .enumerate()
        .map(|(i, v)| (i, (v.position[0] - p[0]).hypot(v.position[1] - p[1])))
        .filter(|(_, d)| *d <= MATCH_RADIUS_M)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

/// The shortest tour from home through every victim and back, inside the fence, at
/// cruise speed, s.
pub fn omniscient_bound_s(scenario: &Scenario) -> f64 {
    let fence = Fence::new(scenario.fence());
    let points: Vec<Point2> = scenario.victims().iter().map(|v| v.position).collect();
    let inst = Instance::new([0.0, 0.0], &points, Some([0.0, 0.0]), &|a, b| {
        fence.distance(a, b)
    });
    let order = BestKnown::default().route(&inst);
    inst.length(&order) / scenario.flight.speed_m_s
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Scenario `k` of the spread: a world seed of its own, 10 to 50 victims, a rectangle of
/// 300-700 m by 200-500 m or an L-shaped (concave) fence of the same bounds, the paper's
/// altitude, speed and camera. About a fifth of the victims lie partly under a tree (the
/// world puts them there), some of those hidden.
pub fn generated(k: u64) -> Scenario {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5EED_0000 + k);
    let mut s = Scenario::paper_default();
    s.seed = 10_000 + k;
    s.victims.count = rng.random_range(10..=50);
    s.victims.at.clear();
    let (n, e) = (
        rng.random_range(200.0..500.0f64).round(),
        rng.random_range(300.0..700.0f64).round(),
    );
    // Home in the south-west corner, as in the paper's scenario.
    let (n0, e0) = (-20.0, -20.0);
    let concave = k % 2 == 1;
    s.geofence.polygon = Some(if concave {
        // The north-east quarter cut out.
        vec![
            [n0, e0],
            [n0 + n, e0],
            [n0 + n, e0 + e / 2.0],
            [n0 + n / 2.0, e0 + e / 2.0],
            [n0 + n / 2.0, e0 + e],
            [n0, e0 + e],
        ]
    } else {
        vec![[n0, e0], [n0 + n, e0], [n0 + n, e0 + e], [n0, e0 + e]]
    });
    s.geofence.latlon = None;
    s.name = format!(
        "generated {k}: {} victims, {} {n:.0} m x {e:.0} m",
        s.victims.count,
        if concave { "L-shaped" } else { "rectangle" }
    );
    s
}

/// One scenario flown by each router with the stack and as the oracle, and the
/// omniscient bound.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioResult {
    pub scenario: String,
    pub victims: usize,
    pub runs: Vec<MissionOutcome>,
    /// The oracle of each run's router, in the same order.
    pub oracles: Vec<MissionOutcome>,
    pub omniscient_bound_s: f64,
}

impl ScenarioResult {
    /// Run `k`'s mission time against its router's oracle and against the bound.
    pub fn ratios(&self, k: usize) -> (f64, f64) {
        let t = self.runs[k].mission_s;
        (t / self.oracles[k].mission_s, t / self.omniscient_bound_s)
    }
}

pub fn evaluate(scenario: &Scenario, routers: &[RouterKind]) -> ScenarioResult {
    ScenarioResult {
        scenario: scenario.name.clone(),
        victims: scenario.victims().len(),
        runs: routers
            .iter()
            .map(|&r| fly(scenario, r, Perception::Stack, scenario.seed))
            .collect(),
        oracles: routers
            .iter()
            .map(|&r| fly(scenario, r, Perception::Oracle, 0))
            .collect(),
        omniscient_bound_s: omniscient_bound_s(scenario),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_mission_finds_and_visits_its_victims_close_to_the_oracle() {
        let mut s = generated(0);
        s.victims.count = 6;
        s.geofence.polygon = Some(vec![
            [-20.0, -20.0],
            [180.0, -20.0],
            [180.0, 230.0],
            [-20.0, 230.0],
        ]);
        let r = evaluate(&s, &[RouterKind::Insertion]);
        let (ours, oracle) = (&r.runs[0], &r.oracles[0]);
        assert_eq!(oracle.found, 6);
        assert_eq!(oracle.visited, 6);
        assert!(ours.found >= ours.seeable.saturating_sub(1), "{ours:?}");
        assert_eq!(ours.visited, ours.found, "{ours:?}");
        let (to_oracle, to_bound) = r.ratios(0);
        // A searching vehicle sweeps the whole area: far above the bound; detection delay
        // costs a little against the oracle.
        assert!(to_bound > 1.5, "{to_bound}");
        assert!(
            (0.9..1.2).contains(&to_oracle),
            "{to_oracle}: {ours:?} vs {:?}",
            oracle
        );
        assert!(ours.localisation_max_m.unwrap() < MATCH_RADIUS_M);
        // Lock-step: the same outcome every time.
        assert_eq!(
            serde_json::to_string(&fly(&s, RouterKind::Insertion, Perception::Stack, s.seed)).unwrap(),
            serde_json::to_string(ours).unwrap()
        );
    }

    #[test]
    fn generated_scenarios_are_valid_and_varied() {
        let all: Vec<Scenario> = (0..6).map(generated).collect();
        for s in &all {
            let text = toml::to_string(s).unwrap();
            Scenario::parse(&text).unwrap_or_else(|e| panic!("{}: {e}", s.name));
            assert!((10..=50).contains(&s.victims.count));
        }
        assert!(
            all.iter().any(|s| s.name.contains("L-shaped"))
                && all.iter().any(|s| s.name.contains("rectangle"))
        );
    }
}
