//! The vehicle's own manifest (`deploy/launch.toml` with `deploy/sar.toml`) in real time,
//! as a user with a PX4 runs it: `sar up` on the monotonic clock (no lock-step, no
//! simulated clock), the simulated PX4 on a real UDP socket, the operator's PX4 parameter
//! settings from a ground station (which PX4 announces to the companion unreliably), then
//! `sar mission start`. Only what a SITL user must change is changed: the link on
//! loopback, the synthetic camera at 2 FPS, the recorder's folder, the ground router's
//! address.

use sar_interfaces::ipc::Bus;
use sar_interfaces::messages::{
    AutopilotText, Detections, FlightMode, LinkReport, PlannerMode, PlannerStatus, Px4ParamCheck,
    SupervisorHealth, VehicleState,
};
use sar_system_tests::*;
use std::time::{Duration, Instant};

/// The operator sets PX4's failsafe parameters from the ground station, quickly one after
/// another (the simulated PX4 announces only the first of such a burst to the companion);
/// PX4's clock runs 2 % fast.
const OPERATOR_PARAMS: &str = r#"
[autopilot_clock]
drift_ppm = 20000.0
wander_ppm = 2000.0
[[fault]]
kind = "param_set"
at_s = 1.0
name = "GF_ACTION"
value = 3.0

[[fault]]
kind = "param_set"
at_s = 1.2
name = "NAV_DLL_ACT"
value = 2.0

[[fault]]
kind = "param_set"
at_s = 1.4
name = "BAT_LOW_THR"
value = 0.2

[[fault]]
kind = "param_set"
at_s = 1.6
name = "BAT_CRIT_THR"
value = 0.15

[[fault]]
kind = "param_set"
at_s = 1.8
name = "COM_OBL_RC_ACT"
value = 5.0
"#;

#[test]
fn the_vehicle_manifest_flies_in_real_time_with_every_service_up_and_the_flight_recorded() {
    let ns = namespace();
    let dir = scratch(&ns);
    let port = free_udp_port();
    let scenario = dir.join("scenario.toml");
    let small = std::fs::read_to_string(repo_root().join("tests/fixtures/small.toml")).unwrap();
    std::fs::write(&scenario, format!("{small}\n{OPERATOR_PARAMS}")).unwrap();

    // deploy/sar.toml with a SITL user's changes only.
    let config = dir.join("sar.toml");
    std::fs::copy(repo_root().join("deploy/sar.toml"), &config).unwrap();
    for (from, to) in [
        ("source = \"v4l\"", "source = \"synthetic\"".to_string()),
        ("fps = 10.0", "fps = 2.0".to_string()),
        (
            "link = \"udp:127.0.0.1:14540->127.0.0.1:14580\"",
            format!("link = \"udpin:127.0.0.1:{port}\""),
        ),
        (
            "scenario = \"deploy/scenarios/paper.toml\"",
            format!("scenario = \"{}\"", scenario.display()),
        ),
        (
            "dir = \"recordings/runs\"",
            format!("dir = \"{}\"", dir.join("recordings").display()),
        ),
        (
            "connect = [\"tcp/192.168.10.1:7447\"]",
            format!("connect = [\"tcp/127.0.0.1:{}\"]", free_udp_port()),
        ),
    ] {
        edit_config(&config, from, &to);
    }
    let manifest = dir.join("launch.toml");
    let launch = std::fs::read_to_string(repo_root().join("deploy/launch.toml")).unwrap();
    assert!(launch.contains("\"deploy/sar.toml\""));
    std::fs::write(
        &manifest,
        launch.replace("\"deploy/sar.toml\"", &format!("\"{}\"", config.display())),
    )
    .unwrap();

    let bus = Bus::in_namespace("vehicle-test", &ns).unwrap();
    let links = bus.subscriber::<LinkReport>().unwrap();
    let states = bus.subscriber::<VehicleState>().unwrap();
    let statuses = bus.subscriber::<PlannerStatus>().unwrap();
    let detections = bus.subscriber::<Detections>().unwrap();
    let health = bus.subscriber::<SupervisorHealth>().unwrap();
    let texts = bus.subscriber::<AutopilotText>().unwrap();

    let mut vehicle = command("sar-sim-vehicle", &ns);
    vehicle.arg("--scenario").arg(&scenario).args([
        "--bind",
        "127.0.0.1:0",
        "--peer",
        &format!("127.0.0.1:{port}"),
    ]);
    let _vehicle = Proc::spawn(vehicle);
    let mut up = command("sar", &ns);
    up.args(["up", "--manifest"])
        .arg(&manifest)
        .env("SAR_STATE_DIR", dir.join("state"));
    let mut up = Proc::spawn(up);

    // Ready when the bridge is synced and has read back the operator's parameters (PX4
    // announced only the first of them), the vehicle has a 3-D fix and home, and the
    // detector sees rendered frames.
    let link = wait_for(&links, Duration::from_secs(60), |l| {
        l.clock_synced && l.px4_params == Px4ParamCheck::Consistent
    });
    assert!(
        link.is_some(),
        "the bridge never synced or never found PX4's parameters consistent"
    );
    assert!(
        wait_for(&states, Duration::from_secs(30), |s| s.gps_fix.is_3d()
            && s.home_valid)
        .is_some()
    );
    assert!(wait_for(&detections, Duration::from_secs(60), |_| true).is_some());
    let start = command("sar", &ns)
        .args(["mission", "start", "--wait", "20"])
        .output()
        .unwrap();
    assert!(
        start.status.success(),
        "{}{}",
        String::from_utf8_lossy(&start.stdout),
        String::from_utf8_lossy(&start.stderr)
    );

    // Fly until the sweep is two legs in, watching the cruise speed.
    let deadline = Instant::now() + Duration::from_secs(240);
    let (mut max_speed, mut swept, mut offboard) = (0.0f64, false, false);
    // The drift the bridge measures, from every report once synced: it fits the last 1.5 s
    // (SIH's clock wanders within seconds), so one report may be off by a few ms over that
    // when this machine stalls a process; the median is the measurement.
    let mut drifts = Vec::new();
    let mut last_link = None;
    let mut take_links = |drifts: &mut Vec<f64>| {
        while let Some(l) = links.try_recv().unwrap() {
            if l.clock_synced {
                drifts.push(f64::from(l.clock_drift_ppm));
            }
            last_link = Some(*l);
        }
    };
    while Instant::now() < deadline && !swept {
        take_links(&mut drifts);
        if let Some(s) = states.recv_timeout(Duration::from_millis(100)).unwrap() {
            offboard |= s.flight_mode == FlightMode::Offboard;
            if s.flight_mode == FlightMode::Offboard {
                max_speed = max_speed.max(s.velocity_ned.north.hypot(s.velocity_ned.east));
            }
        }
        while let Some(p) = statuses.try_recv().unwrap() {
            swept |= p.mode == PlannerMode::Sweep && p.sweep_index >= 2;
        }
    }
    assert!(offboard && swept, "the sweep never got two legs in");
    assert!(
        max_speed < 6.5,
        "PX4 flew the sweep at {max_speed:.1} m/s, not about the planned 5"
    );

    // The 2 % fast clock (its rate wandering by 2,000 ppm) held from the first sync on, and
    // PX4's texts reached the bus.
    take_links(&mut drifts);
    let last_link = last_link.expect("link reports");
    assert!(
        last_link.clock_synced && last_link.clock_resets == 0,
        "{last_link:?}"
    );
    drifts.sort_by(f64::total_cmp);
    let median = drifts[drifts.len() / 2];
    assert!(
        drifts.len() >= 10 && (median - 20_000.0).abs() < 5_000.0,
        "drift median {median:.0} ppm of {} reports: {drifts:?}",
        drifts.len()
    );
    assert!(
        wait_for(&texts, Duration::from_millis(1), |_| true).is_some(),
        "no STATUSTEXT from PX4 on the bus"
    );

    // Every service up the whole time: no restart, none given up.
    let mut newest = None;
    while let Some(h) = health.try_recv().unwrap() {
        newest = Some(h.clone());
    }
    let newest = newest.expect("the supervisor's health report");
    for s in newest.services.iter() {
        assert_eq!(s.restarts, 0, "{} restarted: {newest:?}", s.name);
    }

    up.signal(libc::SIGINT);
    assert!(
        up.wait_exit(Duration::from_secs(30)).is_some(),
        "sar up did not stop"
    );
    let recordings = dir.join("recordings");
    let mcap = walk(&recordings)
        .into_iter()
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .unwrap_or_else(|| panic!("no recording under {}", recordings.display()));
    let info = command("sar", &ns)
        .args(["record", "info", "--json"])
        .arg(&mcap)
        .output()
        .unwrap();
    assert!(info.status.success(), "{}", String::from_utf8_lossy(&info.stderr));
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(info["complete"], true, "{info}");
    let count = |topic: &str| {
        info["channels"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| c["topic"] == topic)
            .filter_map(|c| c["messages"].as_u64())
            .sum::<u64>()
    };
    for (topic, at_least) in [
        ("sar/vehicle/state/v2", 1000),
        ("sar/planner/setpoint/v1", 100),
        ("sar/planner/status/v2", 20),
        ("sar/inference/detections/v2", 20),
        ("sar/camera/frames/v1", 20),
        ("sar/failsafe/state/v2", 100),
    ] {
        assert!(count(topic) >= at_least, "{topic}: {} in {info}", count(topic));
    }
}

/// Every file under `dir`.
fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}
