//! The planner flying the simulated vehicle through the bridge: its progress survives a
//! SIGKILL, and `sar sim` (the README's main job) completes a whole mission.

use sar_interfaces::Vector;
use sar_interfaces::ipc::Bus;
use sar_interfaces::messages::*;
use sar_system_tests::*;
use std::time::Duration;

fn small_config(dir: &std::path::Path, port: u16) -> std::path::PathBuf {
    let config = config_with_link(dir, &format!("udpin:127.0.0.1:{port}"));
    set_scenario(&config, "tests/fixtures/small.toml");
    config
}

/// The simulator runs 10x faster than the wall clock here: the services take its clock
/// (as under `sar sim --realtime`), or time sync with it could never converge.
const SIM_CLOCK: (&str, &str) = ("SAR_CLOCK", "sim");

fn planner(ns: &str, config: &std::path::Path, state: &std::path::Path) -> Proc {
    let mut p = command("sar-planner", ns);
    p.arg("--config")
        .arg(config)
        .env("SAR_STATE_DIR", state)
        .env(SIM_CLOCK.0, SIM_CLOCK.1);
    Proc::spawn(p)
}

#[test]
fn a_sigkilled_planner_carries_on_with_its_sweep_and_serviced_rois() {
    let ns = namespace();
    let dir = scratch(&ns);
    let state = dir.join("state");
    let port = free_udp_port();
    let config = small_config(&dir, port);
    let bus = Bus::in_namespace("mission-test", &ns).unwrap();
    let statuses = bus.subscriber::<PlannerStatus>().unwrap();
    let roi_pub = bus.publisher::<RoiArray>().unwrap();

    let mut bridge = command("sar-px4-bridge", &ns);
    bridge.arg("--config").arg(&config).env(SIM_CLOCK.0, SIM_CLOCK.1);
    let _bridge = Proc::spawn(bridge);
    let _failsafe = failsafe_with(&ns, &config, &[SIM_CLOCK]);
    let mut sim = command("sar-sim-vehicle", &ns);
    sim.args([
        "--bind",
        "127.0.0.1:0",
        "--peer",
        &format!("127.0.0.1:{port}"),
        "--time-scale",
        "10",
    ])
    .arg("--scenario")
    .arg(repo_root().join("tests/fixtures/small.toml"));
    let _sim = Proc::spawn(sim);
    let first = planner(&ns, &config, &state);

    let sweeping = wait_for(&statuses, Duration::from_secs(60), |s| {
        s.mode == PlannerMode::Sweep && s.sweep_index >= 1
    })
    .expect("the planner took off and started the sweep");
    assert!(sweeping.sweep_total >= 4);
    // An ROI appears ahead, inside the fence; and one outside it, which must be refused.
    let mut rois = RoiArray {
        revision: 1,
        ..Default::default()
    };
    for (id, n, e) in [(7u32, 60.0, 100.0), (8, 300.0, 100.0)] {
        rois.items
            .push(Roi {
                id,
                state: RoiState::Confirmed,
                position_ned: Ned::new(n, e, 0.0),
                ..Default::default()
            })
            .unwrap();
    }
    roi_pub.publish_copy(&rois).unwrap();
    let serviced = wait_for(&statuses, Duration::from_secs(60), |s| {
        s.serviced_roi_ids.contains(&7)
    })
    .expect("ROI 7 serviced");
    assert!(!serviced.serviced_roi_ids.contains(&8));
    assert!(
        first
            .wait_stderr(
                &["refusing ROI 8", "outside the geofence"],
                Duration::from_secs(5)
            )
            .is_some()
    );

    first.signal(libc::SIGKILL);
    drop(first);
    let before = serviced.sweep_index;
    let second = planner(&ns, &config, &state);
    assert!(
        second
            .wait_stderr(&["carrying on from saved progress"], Duration::from_secs(10))
            .is_some()
    );
    assert!(
        second
            .wait_stderr(&["carrying on from sweep waypoint"], Duration::from_secs(10))
            .is_some()
    );
    // The tracker's snapshot is republished on change; here the test plays the tracker.
    roi_pub.publish_copy(&rois).unwrap();
    let after = wait_for(&statuses, Duration::from_secs(20), |s| {
        s.stamp_ns > serviced.stamp_ns && s.mode != PlannerMode::Idle
    })
    .expect("the restarted planner reports");
    assert!(
        after.sweep_index >= before,
        "sweep went back from {before} to {}",
        after.sweep_index
    );
    assert!(
        after.serviced_roi_ids.contains(&7),
        "ROI 7 forgotten: {after:?} (before: {serviced:?})"
    );
    let done = wait_for(&statuses, Duration::from_secs(120), |s| {
        s.mode == PlannerMode::Done
    })
    .expect("mission completes");
    assert_eq!(done.sweep_index, done.sweep_total);
    assert_eq!(done.serviced_roi_ids.as_slice(), &[7]);
}

/// Runs `sar sim` on the small scenario with `detector` (`synthetic`, or `ncnn` with the
/// synthetic camera and the inference service); its summary, the run having succeeded.
fn small_sim(detector: &str, time_scale: u32, extra: &[&str]) -> String {
    let mut sim = SmallSim::new(detector);
    sim.time_scale = time_scale;
    sim.args = extra.iter().map(|s| s.to_string()).collect();
    let run = sim.run();
    assert!(run.success, "{}\n{}", run.stdout, run.stderr);
    run.stdout
}

fn digest(stdout: &str) -> String {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix("digest: "))
        .and_then(|l| l.split_whitespace().next())
        .unwrap_or_else(|| panic!("no digest line: {stdout}"))
        .to_string()
}

#[test]
fn a_lockstep_mission_gives_the_same_digest_on_an_idle_and_on_a_loaded_machine() {
    let idle = small_sim("synthetic", 10, &[]);
    // Two busy processes, one a core, for the whole second run.
    let mut hogs: Vec<std::process::Child> = (0..2)
        .map(|_| {
            std::process::Command::new("sh")
                .args(["-c", "while :; do :; done"])
                .spawn()
                .unwrap()
        })
        .collect();
    let loaded = small_sim("synthetic", 10, &[]);
    for h in &mut hogs {
        let _ = h.kill();
        let _ = h.wait();
    }
    assert!(idle.contains("result: OK"), "{idle}");
    assert_eq!(digest(&idle), digest(&loaded), "idle:\n{idle}\nloaded:\n{loaded}");
    // Everything that reached the bus is the same, not only the digest's summary.
    let victims = |s: &str| {
        s.lines()
            .filter(|l| l.contains("first seen"))
            .map(str::to_string)
            .collect::<Vec<_>>()
    };
    assert_eq!(victims(&idle), victims(&loaded));
}

#[test]
fn a_realtime_mission_still_flies() {
    let stdout = small_sim("synthetic", 10, &["--realtime"]);
    assert!(stdout.contains("real time"), "{stdout}");
    // Against the wall clock on a shared machine: nothing exact, only what must hold.
    assert!(stdout.contains("ghosts 0, duplicates 0"), "{stdout}");
    assert!(stdout.contains("disarmed"), "{stdout}");
}

#[test]
fn sar_sim_completes_a_small_mission() {
    let run = SmallSim::new("synthetic").run();
    let stdout = &run.stdout;
    assert!(run.success, "{stdout}\n{}", run.stderr);
    assert!(
        stdout.contains(
            "victims found 3/3 (0 hidden under trees; ROIs 3, ghosts 0, duplicates 0), ROIs serviced 3"
        ),
        "{stdout}"
    );
    assert!(stdout.contains("result: OK"), "{stdout}");
    assert!(stdout.contains("disarmed"), "{stdout}");
    // The simulated PX4 flies offboard position setpoints as PX4 does (a far one at
    // 12 m/s): the sweep is at the planned 5 m/s because the bridge streams a point that
    // moves there at that speed.
    let (median, max) = run.sweep_speed();
    assert!(
        (median - 5.0).abs() < 0.25 && max < 6.0,
        "sweep at {median} m/s, max {max}"
    );
    // PX4 talks only to a link that hears a ground station: the bridge heartbeats for
    // the one the stack hears, so PX4's texts reach the bus.
    let (texts, quoted) = run.autopilot_texts();
    assert!(
        texts >= 1 && quoted.contains("Armed by external command"),
        "{stdout}"
    );
}

#[test]
fn a_drifting_autopilot_clock_is_held_without_a_reset_through_a_whole_mission() {
    // PX4 SITL's SIH clock ran about 1 % slow here, its rate moving with the load.
    let mut sim = SmallSim::new("synthetic");
    sim.scenario_extra = "[autopilot_clock]\ndrift_ppm = -10000.0\nwander_ppm = 2000.0\n".into();
    let run = sim.run();
    assert!(run.success, "{}\n{}", run.stdout, run.stderr);
    let (synced, drift, resets) = run.time_sync();
    assert!(synced, "{}", run.stdout);
    assert!((drift + 10_000.0).abs() < 2_500.0, "drift {drift} ppm");
    assert_eq!(resets, 0, "{}", run.stdout);
}

#[test]
fn a_px4_home_on_another_field_is_refused_with_both_homes_named() {
    // SIH's default place, 6,000 km from the scenario's home.
    let mut sim = SmallSim::new("synthetic");
    sim.scenario_extra =
        "[autopilot]\nvehicle_home = { lat_deg = 45.467, lon_deg = -73.758, alt_m = 30.0 }\n".into();
    sim.args = vec!["--max-sim-time".into(), "40".into()];
    let run = sim.run();
    assert!(!run.success, "{}", run.stdout);
    assert!(
        run.stderr.contains("PX4's home (45.4670")
            && run
                .stderr
                .contains("from the mission's home (47.397742, 8.545594)"),
        "{}",
        run.stderr
    );
    assert!(
        !run.flight_modes().iter().any(|(m, _)| m == "Takeoff"),
        "{}",
        run.stdout
    );
}

#[test]
fn a_damaged_or_old_progress_file_never_stops_the_planner() {
    let ns = namespace();
    let dir = scratch(&ns);
    let state = dir.join("state");
    std::fs::create_dir_all(&state).unwrap();
    let config = small_config(&dir, free_udp_port());
    let progress = state.join("planner.json");
    // A power cut mid-write on a file system without the rename guarantee: garbage.
    std::fs::write(&progress, b"{\"mission_id\":\"m1\",\"state\":{\"sweep_ind").unwrap();
    let p = planner(&ns, &config, &state);
    assert!(
        p.wait_stderr(&["damaged", "set aside"], Duration::from_secs(10))
            .is_some(),
        "the damaged file is reported"
    );
    assert!(
        p.wait_stderr(&["planning"], Duration::from_secs(10)).is_some(),
        "and the planner runs"
    );
    assert!(progress.with_extension("bad").exists());
    drop(p);
    // Yesterday's mission: a valid file of another mission id is not resumed.
    std::fs::write(
        &progress,
        r#"{"mission_id":"yesterday","state":{"sweep_index":7,"serviced":[1,2],"sweep_done":false,"returning":false,"resume_at":null}}"#,
    )
    .unwrap();
    let mut c = command("sar-planner", &ns);
    c.arg("--config")
        .arg(&config)
        .env("SAR_STATE_DIR", &state)
        .env("SAR_MISSION_ID", "today");
    let p = Proc::spawn(c);
    assert!(
        p.wait_stderr(&["yesterday", "not resumed"], Duration::from_secs(10))
            .is_some(),
        "another mission's progress is refused, and said"
    );
    assert!(p.wait_stderr(&["planning"], Duration::from_secs(10)).is_some());
}

#[test]
fn saved_progress_that_makes_no_sense_is_set_aside_and_a_folder_in_its_place_is_survived() {
    let ns = namespace();
    let dir = scratch(&ns);
    let state = dir.join("state");
    std::fs::create_dir_all(&state).unwrap();
    let config = small_config(&dir, free_udp_port());
    let progress = state.join("planner.json");
    // It parses, and would send the vehicle 6.8 km outside the fence.
    std::fs::write(
        &progress,
        r#"{"mission_id":"standalone","state":{"sweep_index":3,"serviced":[],"sweep_done":false,"returning":false,"resume_at":[6800.0,0.0]}}"#,
    )
    .unwrap();
    let p = planner(&ns, &config, &state);
    assert!(
        p.wait_stderr(
            &["makes no sense", "outside the fence", "set aside"],
            Duration::from_secs(10)
        )
        .is_some(),
        "nonsense progress is refused, and said"
    );
    assert!(p.wait_stderr(&["planning"], Duration::from_secs(10)).is_some());
    assert!(progress.with_extension("bad").exists() && !progress.exists());
    drop(p);
    // A folder where the file should be: said, and the planner runs from memory.
    std::fs::create_dir_all(&progress).unwrap();
    let p = planner(&ns, &config, &state);
    assert!(
        p.wait_stderr(
            &["cannot read saved state", "starting without it"],
            Duration::from_secs(10)
        )
        .is_some(),
        "the unreadable state is reported"
    );
    assert!(
        p.wait_stderr(&["planning"], Duration::from_secs(10)).is_some(),
        "and the planner runs"
    );
}

/// `sar bench mission` in lock-step: the paper's case and two generated scenarios, each
/// router against its perfect-perception oracle and the omniscient bound.
#[test]
fn the_mission_benchmark_compares_routers_with_the_oracle_and_the_bound() {
    let out = command("sar", &namespace())
        .current_dir(repo_root())
        .args([
            "bench",
            "mission",
            "--runs",
            "2",
            "--routers",
            "lig,insertion",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let paper = &v["paper"];
    assert_eq!(paper["victims"], 25);
    let bound = paper["omniscient_bound_s"].as_f64().unwrap();
    for (run, oracle) in paper["runs"]
        .as_array()
        .unwrap()
        .iter()
        .zip(paper["oracles"].as_array().unwrap())
    {
        assert_eq!(oracle["found"], oracle["victims"], "{oracle}");
        // The failsafe's rules ran on every step and never took the vehicle away.
        assert!(run["failsafe"].is_null() && oracle["failsafe"].is_null(), "{run}");
        assert_eq!(oracle["visited"], oracle["victims"], "{oracle}");
        let t = run["mission_s"].as_f64().unwrap();
        assert!(
            t > 2.0 * bound,
            "no searching vehicle comes near the bound: {t} vs {bound}"
        );
        assert!(run["found"].as_u64() <= run["seeable"].as_u64(), "{run}");
        assert!(run["localisation_mean_m"].as_f64().unwrap() < 3.0, "{run}");
        if run["router"] == "insertion" {
            let to_oracle = t / oracle["mission_s"].as_f64().unwrap();
            assert!(
                (to_oracle - 1.0).abs() <= 0.02,
                "ours is {to_oracle} of the oracle's mission time"
            );
            assert_eq!(run["visited"], run["found"], "{run}");
        }
    }
    let spread = v["spread"].as_array().unwrap();
    assert_eq!(spread.len(), 2);
    assert!(
        spread
            .iter()
            .all(|s| s["scenarios"] == 2 && s["found"].as_u64() > Some(15) && s["failsafe_ended"] == 0),
        "{spread:?}"
    );
}
