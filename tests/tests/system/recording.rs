//! Recording a simulated run to MCAP, checked by an independent reader (Python `mcap`,
//! with `jsonschema` on every JSON message), cut short, recovered, and killed mid-run.

use sar_system_tests::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// One recorded small mission, shared by the tests that only read it: the recording and
/// what `sar sim` printed.
fn recorded_run() -> &'static (PathBuf, String) {
    static RUN: OnceLock<(PathBuf, String)> = OnceLock::new();
    RUN.get_or_init(|| {
        let mut sim = SmallSim::new("synthetic");
        sim.record = true;
        let run = sim.run();
        assert!(run.success, "{}", run.stdout);
        let (path, closed) = run
            .recording()
            .unwrap_or_else(|| panic!("no recording line: {}", run.stdout));
        assert!(closed, "{}", run.stdout);
        (path, run.stdout)
    })
}

fn recorded() -> &'static PathBuf {
    &recorded_run().0
}

fn python_check(path: &Path) -> serde_json::Value {
    let out = std::process::Command::new("python3")
        .arg(repo_root().join("tests/peers/mcap_check.py"))
        .arg(path)
        .output()
        .expect("python3 with mcap and jsonschema (tools/setup.sh installs them)");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn info(path: &Path) -> serde_json::Value {
    let out = command("sar", &namespace())
        .args(["record", "info", "--json"])
        .arg(path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn total(counts: &serde_json::Value) -> u64 {
    counts
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum()
}

#[test]
fn the_mcap_package_reads_every_message_and_every_json_message_fits_its_schema() {
    let path = recorded();
    let py = python_check(path);
    let counts = &py["counts"];
    let ours = info(path);
    assert_eq!(ours["complete"], true, "{ours}");
    assert_eq!(total(counts), ours["messages"].as_u64().unwrap(), "{py}\n{ours}");
    assert_eq!(
        py["summary_messages"].as_u64(),
        Some(total(counts)),
        "the summary counts them all"
    );
    assert_eq!(py["invalid_count"], 0, "{py}");
    assert_eq!(py["format_version"], "1");
    // Every topic of the mission, and Foxglove's views beside them.
    for (topic, at_least) in [
        ("sar/vehicle/state/v2", 1000),
        ("sar/planner/status/v2", 100),
        ("sar/tracker/rois/v1", 10),
        ("sar/failsafe/state/v2", 100),
        ("sar/planner/setpoint/v1", 100),
        ("sar/camera/frames/v1", 50),
        ("foxglove/camera/image", 50),
        ("foxglove/vehicle/location", 1000),
        ("foxglove/log", 3),
        ("foxglove/map", 3),
    ] {
        let n = counts[topic].as_u64().unwrap_or(0);
        assert!(n >= at_least, "{topic}: {n} messages, {at_least} expected: {py}");
    }
    let schemas = &py["schemas"];
    assert_eq!(schemas["foxglove/camera/image"], "foxglove.CompressedImage");
    assert_eq!(schemas["foxglove/vehicle/location"], "foxglove.LocationFix");
    assert_eq!(schemas["foxglove/log"], "foxglove.Log");
    assert_eq!(schemas["foxglove/map"], "foxglove.SceneUpdate");
    assert_eq!(schemas["sar/tracker/rois/v1"], "sar::RoiArray.v1");
    assert_eq!(py["encodings"]["sar/tracker/rois/v1"], "json");
    assert_eq!(py["encodings"]["foxglove/camera/image"], "protobuf");
}

#[test]
fn a_recording_cut_at_a_random_byte_is_read_up_to_the_cut_and_recovered_whole() {
    let path = recorded();
    let bytes = std::fs::read(path).unwrap();
    let whole = info(path)["messages"].as_u64().unwrap();
    // A cut somewhere in the middle half, different in every run (printed to reproduce).
    let seed = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos() as usize;
    let cut = bytes.len() / 4 + seed % (bytes.len() / 2);
    eprintln!("cutting {} of {} bytes", cut, bytes.len());
    let dir = scratch(&namespace());
    let cut_path = dir.join("cut.mcap");
    std::fs::write(&cut_path, &bytes[..cut]).unwrap();
    let damaged = info(&cut_path);
    assert_eq!(damaged["complete"], false);
    assert!(damaged["damage"].is_string(), "{damaged}");
    let read = damaged["messages"].as_u64().unwrap();
    assert!(
        read > 0 && read < whole,
        "{read} of {whole} read before byte {cut}"
    );
    // Roughly in proportion: chunks close every flush_ms, so little is lost at the cut.
    assert!(
        read as f64 >= whole as f64 * (cut as f64 / bytes.len() as f64) * 0.5,
        "{read} of {whole} messages read before byte {cut} of {}",
        bytes.len()
    );
    let recovered = dir.join("recovered.mcap");
    let out = command("sar", &namespace())
        .args(["record", "recover"])
        .arg(&cut_path)
        .arg("-o")
        .arg(&recovered)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains(&format!("{read} messages recovered up to the damage")),
        "{stdout}"
    );
    let py = python_check(&recovered);
    assert_eq!(total(&py["counts"]), read, "{py}");
    assert_eq!(py["invalid_count"], 0, "{py}");
    assert_eq!(info(&recovered)["complete"], true);
}

#[test]
fn a_recorder_killed_mid_run_loses_at_most_flush_ms_and_a_new_file_begins() {
    let mut sim = SmallSim::new("synthetic");
    sim.record = true;
    sim.args = vec!["--kill".into(), "recorder@100".into()];
    let run = sim.run();
    assert!(run.success, "{}", run.stdout);
    let (last, closed) = run
        .recording()
        .unwrap_or_else(|| panic!("no recording line: {}", run.stdout));
    assert!(closed, "the restarted recorder closed its file: {}", run.stdout);
    // The killed one: the run folder beside the last whose file was never renamed.
    let runs = last.parent().unwrap().parent().unwrap();
    let killed: Vec<PathBuf> = std::fs::read_dir(runs)
        .unwrap()
        .map(|e| e.unwrap().path().join("run.mcap.tmp"))
        .filter(|p| p.exists())
        .collect();
    assert_eq!(killed.len(), 1, "{killed:?}");
    let k = info(&killed[0]);
    let last_ns = k["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["last_ns"].as_u64().unwrap())
        .max()
        .unwrap();
    // flush_ms = 500: everything up to half a second before the SIGKILL at 100 s is there.
    let killed_at = 100e9;
    assert!(
        last_ns as f64 >= killed_at - 0.5e9 - 0.02e9 && (last_ns as f64) < killed_at + 0.02e9,
        "last message at {:.3} s: {k}",
        last_ns as f64 / 1e9
    );
    // And the independent reader reads it as far as it goes.
    let py = python_check(&killed[0]);
    assert_eq!(total(&py["counts"]), k["messages"].as_u64().unwrap());
}

/// `sar replay` puts the recorded messages back on the bus, in order and whole: every ROI
/// snapshot of the run arrives again, the last one equal to the last recorded.
#[test]
fn a_replay_publishes_the_recorded_rois_again_in_order() {
    use sar_interfaces::ipc::Bus;
    use sar_interfaces::messages::RoiArray;
    use std::time::Duration;
    let path = recorded();
    let (messages, damage) = sar_recorder::read::messages(&std::fs::read(path).unwrap());
    assert!(damage.is_none());
    let recorded: Vec<RoiArray> = messages
        .iter()
        .filter(|m| m.channel.topic == sar_interfaces::topics::ROIS)
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .collect();
    assert!(recorded.len() >= 3);
    let ns = namespace();
    let bus = Bus::in_namespace("replay-test", &ns).unwrap();
    let rois = bus.subscriber::<RoiArray>().unwrap();
    let mut replay = command("sar", &ns);
    replay
        .args(["replay", "--speed", "20", "--only", "rois"])
        .arg(path);
    let mut replay = Proc::spawn(replay);
    let mut got = Vec::new();
    while got.len() < recorded.len() {
        match rois.recv_timeout(Duration::from_secs(30)).unwrap() {
            Some(s) => got.push(s.payload().clone()),
            None => break,
        }
    }
    let status = replay.wait_exit(Duration::from_secs(60));
    assert!(status.is_some_and(|s| s.success()), "sar replay failed");
    assert_eq!(got.len(), recorded.len(), "every ROI snapshot replayed");
    assert_eq!(got.last(), recorded.last());
    assert!(
        got.windows(2).all(|w| w[0].revision <= w[1].revision),
        "in recorded order"
    );
}

/// Runs `sar replay ARGS FILE`; its stdout and whether it succeeded.
fn replay(path: &Path, args: &[&str]) -> (String, bool) {
    let out = command("sar", &namespace())
        .arg("replay")
        .args(args)
        .arg(path)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    if !out.status.success() && !stdout.contains("compare:") {
        panic!(
            "sar replay failed: {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    (stdout, out.status.success())
}

fn digest_of(stdout: &str) -> String {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix("digest: "))
        .and_then(|l| l.split(' ').next())
        .unwrap_or_else(|| panic!("no digest: {stdout}"))
        .to_string()
}

/// One small mission with the NCNN detector on rendered frames, recorded with its raw
/// frames: shared by the test of what the detector found and the test that replays it
/// (a lock-step mission with a forward pass on every frame is the suite's dearest run).
fn detector_run() -> &'static SimRun {
    static RUN: OnceLock<SimRun> = OnceLock::new();
    RUN.get_or_init(|| {
        let mut sim = SmallSim::new("ncnn");
        sim.record = true;
        sim.config_edits = vec![("raw_frames = false".into(), "raw_frames = true".into())];
        let run = sim.run();
        assert!(run.success, "{}\n{}", run.stdout, run.stderr);
        run
    })
}

#[test]
fn sar_sim_finds_the_victims_with_the_real_detector_on_rendered_frames() {
    let stdout = &detector_run().stdout;
    // In lock-step the detector sees every frame (none skipped, whatever the load), so
    // the outcome is exact.
    assert!(
        stdout.contains(
            "victims found 3/3 (0 hidden under trees; ROIs 3, ghosts 0, duplicates 0), ROIs serviced 3"
        ),
        "{stdout}"
    );
    assert!(stdout.contains(" (0 skipped)"), "{stdout}");
    assert!(stdout.contains("detector (YOLOv8 on NCNN):"), "{stdout}");
    assert!(stdout.contains("result: OK"), "{stdout}");
}

/// The whole pipeline on an old flight: camera frames (raw) and the vehicle replayed, the
/// NCNN detector, tracker, planner and failsafe run live in lock-step: the same outputs as
/// recorded, message for message (a second, independent run of every live service).
#[test]
fn the_recorded_inputs_through_live_services_give_the_recorded_outputs() {
    let run = detector_run();
    let (path, closed) = run.recording().unwrap();
    assert!(closed);
    let (replayed, ok) = replay(&path, &["--inputs", "--compare"]);
    assert!(ok, "{replayed}");
    assert!(
        replayed.contains("compare: no difference from the recorded outputs (identical)"),
        "{replayed}"
    );
    assert!(
        replayed.contains("live: inference, tracker, planner, failsafe"),
        "{replayed}"
    );
    // Every frame the camera made went back through the detector, as recorded (raw).
    let frames: u64 = run
        .stdout
        .lines()
        .find_map(|l| l.strip_prefix("camera: "))
        .and_then(|l| l.split(' ').next()?.parse().ok())
        .unwrap();
    assert!(
        replayed.contains(&format!("({frames} frames, 0 of them from JPEG; 0 refused)")),
        "{frames} frames made: {replayed}"
    );
}

/// A new tracker judged on an old flight: with the recorded configuration nothing changes;
/// with the association gate made tight the comparison names what changed (an ROI lost,
/// the planner's route and modes) and exits with 1.
#[test]
fn compare_says_nothing_changed_until_the_trackers_gate_is_altered() {
    let path = recorded();
    let (same, ok) = replay(path, &["--only", "vehicle,inference", "--compare"]);
    assert!(ok && same.contains("(identical)"), "{same}");
    assert!(same.contains("live: tracker, planner, failsafe"), "{same}");
    let config = sar_recorder::read::scan_file(path).unwrap().metadata["config_toml"].clone();
    assert!(config.contains("gate = 9.21"), "{config}");
    let dir = scratch(&namespace());
    let tight = dir.join("tight-gate.toml");
    std::fs::write(&tight, config.replace("gate = 9.21", "gate = 0.0001")).unwrap();
    let (changed, ok) = replay(
        path,
        &[
            "--only",
            "vehicle,inference",
            "--compare",
            "--config",
            tight.to_str().unwrap(),
        ],
    );
    assert!(!ok, "differences exit with 1: {changed}");
    assert!(
        changed.contains("difference(s) from the recorded outputs:"),
        "{changed}"
    );
    assert!(
        changed.lines().any(|l| l.contains("ROI ") && l.contains(" lost")),
        "{changed}"
    );
    assert!(changed.contains("planner mode"), "{changed}");
    assert_ne!(digest_of(&same), digest_of(&changed));
}

/// What `sar sim` printed after `prefix` (a path up to the first ` (` or the line's end).
fn printed_path(stdout: &str, prefix: &str) -> PathBuf {
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix(prefix))
        .unwrap_or_else(|| panic!("no `{prefix}` line: {stdout}"));
    PathBuf::from(line.split(" (").next().unwrap())
}

/// `sar sim` writes `run.rrd` beside the recording, and Rerun's own Python SDK (the same
/// version) reads every entity the README names, with the archetypes they should be.
#[test]
fn the_run_as_a_rerun_file_holds_the_image_boxes_map_plots_and_events() {
    let (path, stdout) = recorded_run();
    let rrd = printed_path(stdout, "rerun: ");
    assert_eq!(rrd, path.with_file_name("run.rrd"), "{stdout}");
    let out = std::process::Command::new("python3")
        .arg(repo_root().join("tests/peers/rrd_check.py"))
        .arg(&rrd)
        .output()
        .expect("python3 with rerun-sdk (tools/setup.sh installs it)");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let py: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(py["rerun_version"], "0.36.3", "the SDK the Rust side writes with");
    assert!(
        py["timelines"]
            .as_array()
            .unwrap()
            .contains(&"mission_time".into()),
        "{py}"
    );
    let entities = &py["entities"];
    for e in sar_rerun::ENTITIES {
        assert!(entities[e]["rows"].as_u64().unwrap_or(0) > 0, "{e} missing: {py}");
    }
    for (entity, component, at_least) in [
        ("camera/image", "EncodedImage:blob", 50),
        ("camera/image/detections", "Boxes2D:half_sizes", 50),
        ("map/fence", "LineStrips2D:strips", 1),
        ("map/victims", "Points2D:positions", 1),
        ("map/track", "LineStrips2D:strips", 20),
        ("map/rois", "Points2D:labels", 3),
        ("map/rois/extent", "LineStrips2D:strips", 3),
        ("plots/altitude_m", "Scalars:scalars", 200),
        ("plots/battery_percent", "Scalars:scalars", 200),
        ("events", "TextLog:text", 5),
    ] {
        let e = &entities[entity];
        assert!(
            e["components"].as_array().unwrap().contains(&component.into()),
            "{entity} has no {component}: {e}"
        );
        assert!(e["rows"].as_u64().unwrap() >= at_least, "{entity}: {e}");
    }
    assert_eq!(entities["map/fence"]["static"], true);
}

/// `sar sim` draws `report.png`: a 1600x1000 PNG with the fence (red), the flown track
/// (blue) and found victims (green) in it; `sar report` says what it drew, as the summary.
#[test]
fn the_report_is_a_picture_of_the_mission_and_says_what_the_summary_says() {
    let (path, stdout) = recorded_run();
    let png_path = printed_path(stdout, "report: ");
    assert_eq!(png_path, path.with_file_name("report.png"));
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png_path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (1600, 1000));
    let bpp = info.color_type.samples();
    let count = |rgb: [u8; 3]| buf.chunks(bpp).filter(|p| p[..3] == rgb).count();
    assert!(count([255, 0, 0]) > 1000, "the fence");
    assert!(count([40, 110, 230]) > 1000, "the track");
    assert!(count([30, 170, 60]) > 100, "found victims");
    let dir = scratch(&namespace());
    let again = dir.join("again.png");
    let out = command("sar", &namespace())
        .arg("report")
        .arg(path)
        .arg("-o")
        .arg(&again)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let said = String::from_utf8_lossy(&out.stdout);
    let found = stdout
        .lines()
        .find_map(|l| l.trim().strip_prefix("sweep waypoints "))
        .and_then(|l| l.split("victims found ").nth(1))
        .and_then(|l| l.split(' ').next())
        .unwrap()
        .replace('/', " of ");
    assert!(
        said.contains(&format!("{found} victims found")),
        "{said} vs {found}"
    );
    assert_eq!(
        std::fs::read(&again).unwrap(),
        std::fs::read(&png_path).unwrap(),
        "the same picture"
    );
}

/// A disk that fills during the flight (a 1 MB tmpfs for the state and the recording: the
/// recorder pauses frames below `min_free_mb` at once, and the messages alone fill it)
/// costs the record, never the flight.
#[test]
fn a_full_disk_costs_the_recording_not_the_flight() {
    let port = free_tcp_port();
    let ground = python_ground(
        port,
        "sar1",
        &["--wait-key", "rois", "--until-quiet", "5", "--timeout", "600"],
    );
    let mut sim = SmallSim::new("synthetic");
    sim.record = true;
    sim.storage_mb = Some(1);
    sim.telemetry_port = Some(port);
    let run = sim.run();
    assert!(run.success, "{}\n{}", run.stdout, run.stderr);
    assert!(
        run.stdout.contains("victims found 3/3") && run.stdout.contains("result: OK"),
        "{}",
        run.stdout
    );
    // Said once on the bus (the summary reads the recorder's status) and in the log.
    assert!(
        run.stdout.contains("recording stopped early:") && run.stdout.contains("No space left on device"),
        "{}",
        run.stdout
    );
    assert_eq!(
        run.stderr.matches("recording stopped:").count(),
        1,
        "{}",
        run.stderr
    );
    // Nobody crash-looped on it: no service was restarted.
    assert!(!run.stderr.contains("restarting"), "{}", run.stderr);
    // The failsafe saw it and left the flight alone; the ground got it as an event.
    assert!(
        run.stderr
            .lines()
            .any(|l| l.contains("storage lost, flight unchanged") && l.contains("recorder")),
        "{}",
        run.stderr
    );
    let s = ground_summary(ground);
    let lost: Vec<&serde_json::Value> = s["events_live"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == "storage" && e["lost"] == true)
        .collect();
    assert!(
        lost.iter().any(|e| e["service"] == "recorder"
            && e["store"] == "recording"
            && e["reason"].as_str().unwrap().contains("No space left on device")),
        "{s}"
    );
    // Each service said it once.
    let mut services: Vec<&str> = lost.iter().map(|e| e["service"].as_str().unwrap()).collect();
    let n = services.len();
    services.sort();
    services.dedup();
    assert_eq!(services.len(), n, "{s}");
}
