//! A bad configuration is refused at start, by the real service, with the field named.

use sar_system_tests::*;

fn run_camera_with(config: &str) -> (bool, String) {
    let ns = namespace();
    let path = std::env::temp_dir().join(format!("sar-config-{ns}.toml"));
    std::fs::write(&path, config).unwrap();
    let out = command("sar-camera", &ns)
        .arg("--config")
        .arg(&path)
        .args(["--count", "1"])
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn unknown_field_is_refused_with_file_line_and_field() {
    let (ok, err) = run_camera_with("[camera]\nwidth = 640\nframe_rate = 5\n");
    assert!(!ok);
    assert!(
        err.contains("camera.frame_rate") && err.contains("unknown field"),
        "{err}"
    );
    assert!(err.contains(".toml:3:"), "{err}");
}

#[test]
fn wrong_type_is_refused_with_the_field_named() {
    let (ok, err) = run_camera_with("[camera]\nfps = \"fast\"\n");
    assert!(!ok);
    assert!(err.contains("camera.fps") && err.contains(".toml:2:"), "{err}");
}

#[test]
fn the_shipped_configs_run_and_the_checker_agrees() {
    // The vehicle's uses the V4L2 camera (not here); the simulation's the test pattern.
    let (ok, err) =
        run_camera_with(&std::fs::read_to_string(repo_root().join("deploy/sim-sar.toml")).unwrap());
    assert!(ok, "{err}");
    for file in ["deploy/sar.toml", "deploy/sim-sar.toml"] {
        let out = command("sar", &namespace())
            .current_dir(repo_root())
            .args(["config", "check", file])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{file}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn the_simulation_config_differs_from_the_vehicles_only_where_it_says() {
    use sar_interfaces::config::SarConfig;
    let vehicle = SarConfig::load(&repo_root().join("deploy/sar.toml")).unwrap();
    let mut sim = SarConfig::load(&repo_root().join("deploy/sim-sar.toml")).unwrap();
    // The vehicle never starts by itself and looks through a real camera.
    assert!(!vehicle.planner.auto_start && sim.planner.auto_start);
    assert!(vehicle.planner.preflight_requires_detector);
    sim.planner.auto_start = vehicle.planner.auto_start;
    sim.planner.preflight_requires_detector = vehicle.planner.preflight_requires_detector;
    sim.camera.source = vehicle.camera.source;
    // QGroundControl's 1 Hz heartbeat on the vehicle, the simulated station's 4 Hz here.
    assert!(vehicle.failsafe.link_loss_s > 2.0 && sim.failsafe.link_loss_s < 1.0);
    sim.failsafe.link_loss_s = vehicle.failsafe.link_loss_s;
    // Both refuse to start while PX4's failsafe parameters disagree; only the simulation
    // writes them (the simulated PX4 boots with PX4's defaults), the vehicle's operator does.
    assert!(vehicle.planner.require_px4_failsafes && sim.planner.require_px4_failsafes);
    assert!(!vehicle.px4_bridge.set_failsafe_params && sim.px4_bridge.set_failsafe_params);
    sim.px4_bridge.set_failsafe_params = vehicle.px4_bridge.set_failsafe_params;
    // The ground station's router: on this machine for the simulation, over the radio
    // for the vehicle; a client of it either way, listening on nothing.
    assert_eq!(sim.telemetry.connect, ["tcp/127.0.0.1:7447"]);
    assert!(vehicle.telemetry.listen.is_empty() && sim.telemetry.listen.is_empty());
    sim.telemetry.connect = vehicle.telemetry.connect.clone();
    assert_eq!(sim, vehicle);
}

#[test]
fn a_missing_v4l_camera_is_reported_and_retried_until_stopped() {
    let ns = namespace();
    let path = std::env::temp_dir().join(format!("sar-config-{ns}.toml"));
    std::fs::write(
        &path,
        "[camera]\nsource = \"v4l\"\ndevice = \"/dev/video-not-here\"\n",
    )
    .unwrap();
    let mut c = command("sar-camera", &ns);
    c.arg("--config").arg(&path);
    let mut cam = Proc::spawn(c);
    let first = cam.wait_stderr(
        &["cannot open the camera", "/dev/video-not-here", "retrying"],
        std::time::Duration::from_secs(5),
    );
    assert!(first.is_some(), "no clear error for a missing device");
    assert!(
        cam.wait_stderr(&["cannot open the camera"], std::time::Duration::from_secs(5))
            .is_some(),
        "not retried"
    );
    cam.signal(libc::SIGTERM);
    let status = cam
        .wait_exit(std::time::Duration::from_secs(5))
        .expect("stops on SIGTERM while waiting");
    assert!(status.success());
}

#[test]
fn the_checker_refuses_a_config_whose_scenario_or_model_is_missing() {
    let ns = namespace();
    let dir = scratch(&ns);
    let check = |body: &str| {
        let path = dir.join("check.toml");
        std::fs::write(&path, body).unwrap();
        let out = command("sar", &ns)
            .current_dir(repo_root())
            .args(["config", "check"])
            .arg(&path)
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
        (out.status.success(), said)
    };
    let (ok, said) = check("[inference]\nmodel = \"models/no-such-model\"\n");
    assert!(
        !ok && said.contains("inference.model") && said.contains("no-such-model"),
        "{said}"
    );
    let (ok, said) = check("[mission]\nscenario = \"deploy/scenarios/nowhere.toml\"\n");
    assert!(
        !ok && said.contains("mission.scenario") && said.contains("nowhere.toml"),
        "{said}"
    );
    let (ok, said) = check("");
    assert!(
        ok && said.contains("OK") && said.contains("models/yolov8n-sar"),
        "{said}"
    );
}

#[test]
fn the_checker_refuses_values_that_switch_safety_off_naming_field_and_range() {
    let ns = namespace();
    let dir = scratch(&ns);
    let high = dir.join("high.toml");
    let paper = std::fs::read_to_string(repo_root().join("deploy/scenarios/paper.toml")).unwrap();
    std::fs::write(
        &high,
        paper
            .replacen("altitude_m = 40.0", "altitude_m = 500.0", 1)
            .replacen("rtl_altitude_m = 50.0", "rtl_altitude_m = 500.0", 1),
    )
    .unwrap();
    for (body, said_all) in [
        (
            "[failsafe]\nlink_loss_s = inf\n",
            &["failsafe.link_loss_s", "out of range (0.1 to 60)"][..],
        ),
        (
            "[px4_bridge]\nlink_timeout_s = inf\n",
            &["px4_bridge.link_timeout_s", "1.5 to 60"],
        ),
        (
            "[failsafe]\ngeofence_margin_m = 1e300\n",
            &["failsafe.geofence_margin_m", "0 to 50"],
        ),
        (
            &format!("[mission]\nscenario = \"{}\"\n", high.display()),
            &["flight.altitude_m", "500 m is above failsafe.ceiling_m (120 m)"],
        ),
    ] {
        let path = dir.join("check.toml");
        std::fs::write(&path, body).unwrap();
        let out = command("sar", &ns)
            .current_dir(repo_root())
            .args(["config", "check"])
            .arg(&path)
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!out.status.success(), "accepted: {body}");
        for s in said_all {
            assert!(said.contains(s), "{body}: {said}");
        }
    }
}
