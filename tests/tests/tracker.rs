//! The tracker against its golden recording (made with the simulator's dynamics and the
//! synthetic detector: `make-tracker-recording`), and the tracker process surviving a
//! SIGKILL mid-run.

use sar_interfaces::config::TrackerConfig;
use sar_interfaces::ipc::Bus;
use sar_interfaces::messages::{Detections, RoiArray, RoiState, VehicleState};
use sar_system_tests::recording::{self, Entry, Header};
use sar_system_tests::*;
use sar_tracker::pipeline::Pipeline;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

const RECORDING: &str = "recordings/tracker/sweep-40m.jsonl";
const EXPECTED: &str = "recordings/tracker/sweep-40m.expected.json";

fn load() -> (Header, Vec<Entry>) {
    recording::read(&std::fs::read_to_string(repo_root().join(RECORDING)).unwrap()).unwrap()
}

#[derive(Debug, Serialize, Deserialize, PartialEq)]
struct ExpectedRoi {
    id: u32,
    north: f64,
    east: f64,
    hits: u32,
}

/// Each victim matched to the ROIs within `radius`: (victim index, ROI ids near it).
fn match_victims(h: &Header, rois: &RoiArray, radius: f64) -> Vec<Vec<u32>> {
    h.victims
        .iter()
        .map(|v| {
            rois.items
                .iter()
                .filter(|r| {
                    (r.position_ned.north - v.position[0]).hypot(r.position_ned.east - v.position[1]) < radius
                })
                .map(|r| r.id)
                .collect()
        })
        .collect()
}

#[test]
fn golden_recording_gives_every_victim_once_within_3_m_rms_and_no_ghost() {
    let (h, entries) = load();
    let mut p = Pipeline::new(TrackerConfig::default(), h.hfov_deg, h.mount_pitch_deg);
    let false_positives: usize = entries
        .iter()
        .filter_map(|e| match e {
            Entry::Detections(d) => Some(
                d.items
                    .iter()
                    .filter(|x| x.score < 0.6 && x.bbox.x2 - x.bbox.x1 == 14.0)
                    .count(),
            ),
            _ => None,
        })
        .sum();
    assert!(
        false_positives > 5,
        "the recording has one-frame false positives to reject ({false_positives})"
    );
    for e in &entries {
        match e {
            Entry::VehicleState(s) => p.on_vehicle_state(s),
            Entry::Detections(d) => {
                p.on_detections(d);
            }
        }
    }
    let rois = p.snapshot(0, 1);
    assert!(rois.items.iter().all(|r| r.state == RoiState::Confirmed));
    let matches = match_victims(&h, &rois, 8.0);
    for (i, m) in matches.iter().enumerate() {
        assert_eq!(
            m.len(),
            1,
            "victim {i} at {:?} has ROIs {m:?}",
            h.victims[i].position
        );
    }
    assert_eq!(rois.items.len(), h.victims.len(), "a ghost ROI: {:?}", rois.items);
    let sq: f64 = h
        .victims
        .iter()
        .zip(&matches)
        .map(|(v, m)| {
            let r = rois.items.iter().find(|r| r.id == m[0]).unwrap();
            (r.position_ned.north - v.position[0]).powi(2) + (r.position_ned.east - v.position[1]).powi(2)
        })
        .sum();
    let rms = (sq / h.victims.len() as f64).sqrt();
    assert!(rms <= 3.0, "localisation error {rms:.2} m RMS");
    eprintln!(
        "golden: {} ROIs, localisation {rms:.2} m RMS, {false_positives} false positives rejected",
        rois.items.len()
    );

    // The exact output, as recorded when the tracker was last changed on purpose
    // (UPDATE_GOLDEN=1 rewrites it).
    let got: Vec<ExpectedRoi> = rois
        .items
        .iter()
        .map(|r| ExpectedRoi {
            id: r.id,
            north: (r.position_ned.north * 100.0).round() / 100.0,
            east: (r.position_ned.east * 100.0).round() / 100.0,
            hits: r.hits,
        })
        .collect();
    let path = repo_root().join(EXPECTED);
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        std::fs::write(&path, serde_json::to_string_pretty(&got).unwrap()).unwrap();
    }
    let expected: Vec<ExpectedRoi> = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(
        got, expected,
        "tracker output changed (UPDATE_GOLDEN=1 to accept)"
    );
}

#[test]
fn a_truncated_recording_is_read_up_to_the_damage() {
    let text = std::fs::read_to_string(repo_root().join(RECORDING)).unwrap();
    let lines: Vec<&str> = text.lines().take(50).collect();
    let mut cut = lines.join("\n");
    cut.truncate(cut.len() - 40);
    let (_, entries) = recording::read(&cut).unwrap();
    assert_eq!(entries.len(), 48, "all but the damaged last line");
}

#[test]
fn a_sigkilled_tracker_loses_no_confirmed_roi() {
    let ns = namespace();
    let dir = scratch(&ns);
    let (h, entries) = load();
    let config = config_with_link(&dir, "udpin:127.0.0.1:1");
    set_scenario(&config, "tests/fixtures/tracker_world.toml");
    let bus = Bus::in_namespace("tracker-test", &ns).unwrap();
    let states = bus.publisher::<VehicleState>().unwrap();
    let detections = bus.publisher::<Detections>().unwrap();
    let rois = bus.subscriber::<RoiArray>().unwrap();
    let spawn = || {
        let mut c = command("sar-tracker", &ns);
        c.arg("--config")
            .arg(&config)
            .env("SAR_STATE_DIR", dir.join("state"))
            .env("RUST_LOG", "info,sar_tracker=debug");
        Proc::spawn(c)
    };
    let mut tracker = spawn();
    assert!(
        tracker
            .wait_stderr(&["tracking"], Duration::from_secs(10))
            .is_some()
    );
    let mut latest = RoiArray::default();
    let mut confirmed_before_kill: Vec<u32> = Vec::new();
    let half = entries.len() / 2;
    for (k, e) in entries.iter().enumerate() {
        if k == half {
            confirmed_before_kill = latest.items.iter().map(|r| r.id).collect();
            assert!(
                !confirmed_before_kill.is_empty(),
                "some ROIs confirmed by half-way"
            );
            tracker.signal(libc::SIGKILL);
            tracker.wait_exit(Duration::from_secs(5));
            tracker = spawn();
            assert!(
                tracker
                    .wait_stderr(&["restored ROIs"], Duration::from_secs(10))
                    .is_some()
            );
            assert!(
                tracker
                    .wait_stderr(&["tracking"], Duration::from_secs(10))
                    .is_some()
            );
        }
        match e {
            Entry::VehicleState(s) => states.publish_copy(s).unwrap(),
            Entry::Detections(d) => {
                detections.publish_copy(d).unwrap();
                // Paced by the tracker itself: the next input goes once this frame is
                // handled, so no queue overflows whatever the machine's load.
                let handled = format!("frame={}", d.frame_sequence);
                assert!(
                    tracker
                        .wait_stderr(&["detections handled", &handled], Duration::from_secs(10))
                        .is_some(),
                    "the tracker did not handle frame {}",
                    d.frame_sequence
                );
            }
        }
        while let Some(s) = rois.try_recv().unwrap() {
            latest = s.payload().clone();
        }
    }
    let end = Instant::now();
    while end.elapsed() < Duration::from_secs(1) {
        if let Some(s) = rois.recv_timeout(Duration::from_millis(100)).unwrap() {
            latest = s.payload().clone();
        }
    }
    let ids: Vec<u32> = latest.items.iter().map(|r| r.id).collect();
    for id in &confirmed_before_kill {
        assert!(
            ids.contains(id),
            "ROI {id} confirmed before the kill is gone: {ids:?}"
        );
    }
    let matches = match_victims(&h, &latest, 8.0);
    assert!(
        matches.iter().all(|m| m.len() == 1),
        "{matches:?} from {:?}",
        latest.items
    );
    drop(tracker);
}
