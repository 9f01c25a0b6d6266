//! Recording a simulated run to MCAP, checked by an independent reader (Python `mcap`,
//! with `jsonschema` on every JSON message), cut short, recovered, and killed mid-run.

use sar_system_tests::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// One recorded small mission, shared by the tests that only read it.
fn recorded() -> &'static PathBuf {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| {
        let mut sim = SmallSim::new("synthetic");
        sim.record = true;
        let run = sim.run();
        assert!(run.success, "{}", run.stdout);
        let (path, closed) = run
            .recording()
            .unwrap_or_else(|| panic!("no recording line: {}", run.stdout));
        assert!(closed, "{}", run.stdout);
        path
    })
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
        ("sar/vehicle/state/v1", 1000),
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
