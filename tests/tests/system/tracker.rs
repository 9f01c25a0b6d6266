//! The tracker process surviving a SIGKILL mid-run, fed its golden recording over the bus
//! (the recording's own test is the tracker crate's `tests/golden.rs`).

use sar_interfaces::ipc::{Bus, Subscriber};
use sar_interfaces::messages::{Detections, RoiArray, VehicleState};
use sar_sim_world::score::{MATCH_RADIUS_M, score};
use sar_system_tests::*;
use sar_tracker::recording::{self, Entry, Header};
use std::time::Duration;

const RECORDING: &str = "recordings/tracker/sweep-40m.jsonl";

fn load() -> (Header, Vec<Entry>) {
    recording::read(&std::fs::read_to_string(repo_root().join(RECORDING)).unwrap()).unwrap()
}

/// The stamp of the last vehicle state in `entries`.
fn last_state_ns(entries: &[Entry]) -> Option<u64> {
    entries.iter().rev().find_map(|e| match e {
        Entry::VehicleState(s) => Some(s.stamp_ns),
        _ => None,
    })
}

/// Takes every snapshot queued on `rois`, keeping the newest in `latest`.
fn newest(rois: &Subscriber<RoiArray>, latest: &mut RoiArray) {
    while let Some(s) = rois.try_recv().unwrap() {
        *latest = s.payload().clone();
    }
}

/// Waits until the tracker has taken the state stamped `stamp` (the frames that waited for
/// it located, the snapshot of it published, the journal written, before the log line): a
/// readiness signal, not a wait of some seconds.
fn took_state(tracker: &Proc, stamp: u64) {
    let taken = format!("state_ns={stamp} ");
    assert!(
        tracker
            .saw_stderr(&["states taken", &taken], Duration::from_secs(30))
            .is_some(),
        "the tracker did not take the state at {stamp} ns"
    );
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
            // The kill comes once the tracker has taken every input published so far: the
            // states after the last frame are not paced by the frame waits, and a frame
            // located by one of them can confirm an ROI (journalled before the line).
            // Killed before that, what it journalled hung on the scheduler.
            if let Some(stamp) = last_state_ns(&entries[..half]) {
                took_state(&tracker, stamp);
            }
            newest(&rois, &mut latest);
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
            Entry::VehicleState(s) => states.publish_copy(s.as_ref()).unwrap(),
            Entry::Detections(d) => {
                detections.publish_copy(d).unwrap();
                // Paced by the tracker itself: the next input goes once this frame is
                // taken, so no queue overflows whatever the machine's load (and a frame
                // waits for its pose in the tracker, whatever order things arrive in).
                let handled = format!("frame={} ", d.frame_sequence);
                assert!(
                    tracker
                        .wait_stderr(&["detections taken", &handled], Duration::from_secs(10))
                        .is_some(),
                    "the tracker did not handle frame {}",
                    d.frame_sequence
                );
            }
        }
        newest(&rois, &mut latest);
    }
    // Every state taken (the frames that waited for them located, the snapshot of it
    // published before the log line): a readiness signal, not a wait of some seconds.
    took_state(&tracker, last_state_ns(&entries).unwrap());
    newest(&rois, &mut latest);
    let ids: Vec<u32> = latest.items.iter().map(|r| r.id).collect();
    for id in &confirmed_before_kill {
        assert!(
            ids.contains(id),
            "ROI {id} confirmed before the kill is gone: {ids:?}"
        );
    }
    let s = score(&h.victims, latest.items.iter(), MATCH_RADIUS_M);
    assert!(
        s.per_victim.iter().all(|m| m.len() == 1) && s.ghosts.is_empty(),
        "{s:?} from {:?}",
        latest.items
    );
    drop(tracker);
}
