//! The tracker against its golden recording: made with the simulator's dynamics and the
//! synthetic detector (`make-tracker-recording` in the system tests), fed through the
//! tracker's pipeline as the process would, and compared with the exact output recorded
//! when the tracker last changed on purpose (`UPDATE_GOLDEN=1` rewrites it).

use sar_interfaces::config::TrackerConfig;
use sar_interfaces::messages::RoiState;
use sar_sim_world::score::{MATCH_RADIUS_M, score};
use sar_tracker::pipeline::Pipeline;
use sar_tracker::recording::{
    self, Entry, GOLDEN_EXPECTED as EXPECTED, GOLDEN_RECORDING as RECORDING, GoldenRoi, Header,
};
use std::path::PathBuf;

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn load() -> (Header, Vec<Entry>) {
    recording::read(&std::fs::read_to_string(repo_root().join(RECORDING)).unwrap()).unwrap()
}

#[test]
fn golden_recording_gives_every_victim_once_within_3_m_rms_and_no_ghost() {
    let (h, entries) = load();
    let mut p = Pipeline::new(
        TrackerConfig::default(),
        &sar_interfaces::config::InferenceConfig::default().person_classes,
        h.hfov_deg,
        h.mount_pitch_deg,
    );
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
            Entry::VehicleState(s) => {
                p.on_vehicle_state(s);
            }
            Entry::Detections(d) => {
                p.on_detections(d);
            }
        }
    }
    let rois = p.snapshot(0, 1);
    assert!(rois.items.iter().all(|r| r.state == RoiState::Confirmed));
    let s = score(&h.victims, rois.items.iter(), MATCH_RADIUS_M);
    for (i, m) in s.per_victim.iter().enumerate() {
        assert_eq!(
            m.len(),
            1,
            "victim {i} at {:?} has ROIs {m:?}",
            h.victims[i].position
        );
    }
    assert!(s.ghosts.is_empty(), "ghost ROIs {:?}: {:?}", s.ghosts, rois.items);
    let rms = s.rms_error_m().unwrap();
    assert!(rms <= 3.0, "localisation error {rms:.2} m RMS");
    eprintln!(
        "golden: {} ROIs, localisation {rms:.2} m RMS, {false_positives} false positives rejected",
        rois.items.len()
    );

    // The exact output, as recorded when the tracker was last changed on purpose
    // (UPDATE_GOLDEN=1 rewrites it).
    let got = GoldenRoi::of(&rois);
    let path = repo_root().join(EXPECTED);
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        std::fs::write(&path, serde_json::to_string_pretty(&got).unwrap()).unwrap();
    }
    let expected: Vec<GoldenRoi> = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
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
