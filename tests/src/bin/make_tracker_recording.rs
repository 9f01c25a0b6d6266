//! Makes the tracker's golden recording: the simulator's point-mass multicopter flies the
//! planner's lawn-mower sweep over `tests/fixtures/tracker_world.toml` at 40 m; the
//! synthetic detector sees the victims from the true pose at 5 Hz (misses, noise, one-frame
//! false positives); the recorded vehicle states carry GNSS and attitude errors, as real
//! ones do. Deterministic: run it again and the file is the same.
//!
//! Usage: make-tracker-recording OUT.jsonl

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use sar_interfaces::messages::{GpsFix, LandedState, LinkStatus, Ned, Quaternion, VehicleState};
use sar_interfaces::scenario::Scenario;
use sar_planner::coverage::{CoverageParams, lawn_mower};
use sar_planner::fence::Fence;
use sar_sim_vehicle::dynamics::{Body, Limits};
use sar_sim_world::detector::SyntheticDetector;
use sar_tracker::projection::Pose;
use sar_tracker::recording::{Entry, Header};
use std::io::Write;

fn main() {
    let out = std::env::args()
        .nth(1)
        .expect("usage: make-tracker-recording OUT.jsonl");
    let root = sar_system_tests::repo_root();
    let scenario = Scenario::load(&root.join("tests/fixtures/tracker_world.toml")).unwrap();
    let fence = Fence::new(scenario.fence());
    let alt = scenario.flight.altitude_m;
    let params = CoverageParams {
        altitude_m: alt,
        hfov_deg: scenario.camera.hfov_deg,
        side_overlap: scenario.camera.side_overlap,
        angle_rad: None,
        margin_m: 2.0,
    };
    let sweep = lawn_mower(&fence, &params, [0.0, 0.0]).waypoints;
    let (w, h) = (640, 480);
    let mut detector = SyntheticDetector::new(
        w,
        h,
        scenario.camera.hfov_deg,
        scenario.camera.mount_pitch_deg,
        scenario.victims(),
        5,
    );
    let header = Header {
        scenario: scenario.name.clone(),
        victims: scenario.victims(),
        width: w,
        height: h,
        hfov_deg: scenario.camera.hfov_deg,
        mount_pitch_deg: scenario.camera.mount_pitch_deg,
    };
    let mut file = std::io::BufWriter::new(std::fs::File::create(&out).unwrap());
    writeln!(file, "{}", serde_json::to_string(&header).unwrap()).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
    let mut body = Body::at(Ned::new(0.0, 0.0, -alt));
    let lim = Limits::new(scenario.flight.speed_m_s);
    let dt = 0.01;
    let mut t = 0.0f64;
    let mut frame = 0u64;
    // A slowly wandering GNSS error (the kind that does not average out in one pass).
    let mut bias = [0.0f64; 2];
    let (mut states, mut dets) = (0, 0);
    for wp in &sweep {
        let target = Ned::new(wp[0], wp[1], -alt);
        while body.position.horizontal_distance(&target) > 0.5 {
            body.step(dt, Some(target), None, &lim);
            t += dt;
            let tick = (t * 100.0).round() as u64;
            let stamp = tick * 10_000_000;
            let truth = body.attitude();
            let q_true = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                truth.w, truth.x, truth.y, truth.z,
            ));
            if tick.is_multiple_of(10) {
                bias[0] = 0.995 * bias[0] + rng.random_range(-0.05..0.05);
                bias[1] = 0.995 * bias[1] + rng.random_range(-0.05..0.05);
                let err = UnitQuaternion::from_euler_angles(
                    rng.random_range(-0.5f64..0.5).to_radians(),
                    rng.random_range(-0.5f64..0.5).to_radians(),
                    rng.random_range(-1.0f64..1.0).to_radians(),
                );
                let q = err * q_true;
                let state = VehicleState {
                    stamp_ns: stamp,
                    position_ned: Ned::new(
                        body.position.north + bias[0],
                        body.position.east + bias[1],
                        body.position.down,
                    ),
                    velocity_ned: body.velocity,
                    attitude: Quaternion {
                        w: q.w,
                        x: q.i,
                        y: q.j,
                        z: q.k,
                    },
                    battery_percent: 90.0,
                    armed: true,
                    home_valid: true,
                    home: scenario.home,
                    position_geo: scenario.frame().to_geo(&body.position),
                    landed_state: LandedState::InAir,
                    gps_fix: GpsFix::Fix3d,
                    link: LinkStatus::Connected,
                    satellites: 14,
                    ..Default::default()
                };
                writeln!(
                    file,
                    "{}",
                    serde_json::to_string(&Entry::VehicleState(Box::new(state))).unwrap()
                )
                .unwrap();
                states += 1;
            }
            if tick % 20 == 7 {
                // The exposure is between two state samples: the tracker must interpolate.
                let pose = Pose {
                    position: Vector3::new(body.position.north, body.position.east, body.position.down),
                    attitude: q_true,
                };
                let d = detector.detect(&pose, frame, stamp);
                frame += 1;
                writeln!(
                    file,
                    "{}",
                    serde_json::to_string(&Entry::Detections(Box::new(d))).unwrap()
                )
                .unwrap();
                dets += 1;
            }
        }
    }
    file.flush().unwrap();
    eprintln!(
        "wrote {out}: {states} vehicle states, {dets} detection frames, {} victims, {t:.0} s",
        header.victims.len()
    );
}
