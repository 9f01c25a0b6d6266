//! `sar-tracker`: detections and vehicle states in, ROI snapshots out (on every change).
//! Confirmed ROIs are journalled before they are published, and a restarted tracker takes
//! back both its journal and the last snapshot on the topic, so no victim found is lost.

use clap::Parser;
use sar_interfaces::config::SarConfig;
use sar_interfaces::ipc::{Bus, Publisher, Subscriber, Wakeable};
use sar_interfaces::messages::{
    Detections, MAX_ROIS, PlannerStatus, RoiArray, RoiState, StorageKind, StorageStatus, VehicleState,
};
use sar_interfaces::node::{Flow, Node, Turn, run as run_node};
use sar_interfaces::state::{StorageWatch, mission_id, state_dir};
use sar_tracker::journal::Journal;
use sar_tracker::pipeline::Pipeline;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// How often, in mission time, refined positions of already journalled ROIs are written.
const JOURNAL_REFINE_NS: u64 = 5_000_000_000;

#[derive(Parser)]
#[command(name = "sar-tracker", about = "Turns detections into geo-tagged ROIs")]
struct Args {
    /// Configuration file (default: $SAR_CONFIG, else built-in defaults).
    #[arg(long)]
    config: Option<PathBuf>,
}

fn main() {
    sar_interfaces::logging::run_service("tracker", || run(Args::parse()));
}

fn run(args: Args) -> anyhow::Result<()> {
    let config = SarConfig::load_or_default(args.config.as_deref())?;
    let scenario = config.scenario().map_err(anyhow::Error::msg)?;
    let journal_path = config
        .tracker
        .journal_path
        .clone()
        .unwrap_or_else(|| state_dir().join("tracker.json"));
    let pipeline = Pipeline::new(
        config.tracker.clone(),
        &config.inference.person_classes,
        scenario.camera.hfov_deg,
        scenario.camera.mount_pitch_deg,
    );

    let bus = Bus::new("tracker")?;
    let mut node = TrackerNode::open(&bus, pipeline, &journal_path)?;
    tracing::info!(hfov_deg = scenario.camera.hfov_deg, "tracking");
    run_node(&bus, &mut node)?;
    tracing::info!(
        frames = node.pipeline.frames,
        unlocated = node.pipeline.unlocated,
        "stopped"
    );
    Ok(())
}

/// The tracker's topics, journal and snapshot bookkeeping around its pipeline.
struct TrackerNode {
    detections: Subscriber<Detections>,
    states: Subscriber<VehicleState>,
    planner: Subscriber<PlannerStatus>,
    rois: Publisher<RoiArray>,
    storage_out: Publisher<StorageStatus>,
    storage: StorageWatch,
    journal: Journal,
    revision: u64,
    last_stamp: u64,
    publish_needed: bool,
    journalled_key: Vec<(u32, RoiState)>,
    journalled_ns: u64,
    pipeline: Pipeline,
}

impl TrackerNode {
    /// The node on `bus` around `pipeline`, with what its journal and the topic's last
    /// snapshot give back (a restart loses no confirmed ROI).
    fn open(bus: &Bus, mut pipeline: Pipeline, journal_path: &Path) -> anyhow::Result<Self> {
        let detections = bus.subscriber::<Detections>()?;
        let states = bus.subscriber::<VehicleState>()?;
        let planner = bus.subscriber::<PlannerStatus>()?;
        // The topic keeps its last snapshot: what we published before a crash comes back.
        let previous = bus.subscriber::<RoiArray>()?;
        let rois = bus.publisher::<RoiArray>()?;
        let storage_out = bus.publisher::<StorageStatus>()?;
        let storage = StorageWatch::new("tracker", StorageKind::State);
        let mut revision = 0;
        let (journal, mut restored) = Journal::open(journal_path, &mission_id(), &mut pipeline);
        if let Some(last) = previous.recv_timeout(Duration::from_millis(200))? {
            revision = last.revision;
            let from_topic = Pipeline::tracks_from_snapshot(&last);
            restored = restored.max(from_topic.len());
            pipeline.restore(from_topic);
        }
        drop(previous);
        if restored > 0 {
            tracing::info!(rois = pipeline.tracker.rois().count(), journal = %journal_path.display(), "restored ROIs");
        }
        Ok(Self {
            detections,
            states,
            planner,
            rois,
            storage_out,
            storage,
            journal,
            revision,
            last_stamp: 0,
            publish_needed: restored > 0,
            journalled_key: pipeline.journal_key(),
            journalled_ns: 0,
            pipeline,
        })
    }
}

impl Node for TrackerNode {
    type Error = anyhow::Error;

    fn name(&self) -> &'static str {
        "tracker"
    }

    fn wakers(&self) -> Vec<&dyn Wakeable> {
        vec![&self.detections, &self.states, &self.planner]
    }

    fn idle(&self) -> Duration {
        Duration::from_millis(500)
    }

    fn turn(&mut self, _turn: &Turn) -> anyhow::Result<Flow> {
        let pipeline = &mut self.pipeline;
        // States first, so the pose history covers the detections that follow, and again
        // before every frame: frames arriving as fast as they are taken (a recording fed
        // back, the detector catching up) would otherwise keep this loop on detections,
        // the poses that came meanwhile unread, until frames past MAX_WAITING are given up.
        let mut outcomes = Vec::new();
        let mut took_states = false;
        loop {
            while let Some(s) = self.states.try_recv()? {
                outcomes.extend(pipeline.on_vehicle_state(&s));
                self.last_stamp = s.stamp_ns;
                took_states = true;
            }
            let Some(d) = self.detections.try_recv()? else {
                break;
            };
            outcomes.extend(pipeline.on_detections(&d));
            // Per-frame progress, at debug: what a test feeding a recording waits on.
            tracing::debug!(
                frame = d.frame_sequence,
                waiting = pipeline.waiting(),
                "detections taken"
            );
        }
        for out in outcomes {
            for id in &out.confirmed {
                tracing::info!(id, "ROI confirmed");
            }
            for id in &out.refused {
                tracing::warn!(
                    id,
                    max = MAX_ROIS,
                    "ROI not confirmed: the snapshot holds no more ROIs"
                );
            }
            self.publish_needed |= out.changed();
        }
        while let Some(p) = self.planner.try_recv()? {
            self.publish_needed |= pipeline.on_planner(&p);
        }
        if self.publish_needed {
            // Journal (a synchronous, fsynced write) only when the set of ROIs or their
            // states change, and position refinements at most every JOURNAL_REFINE_NS:
            // an SD card should not be rewritten on every frame.
            let key = pipeline.journal_key();
            self.journal.reserve_ids(pipeline);
            if key != self.journalled_key || self.last_stamp >= self.journalled_ns + JOURNAL_REFINE_NS {
                self.journal.save(pipeline);
                self.journalled_key = key;
                self.journalled_ns = self.last_stamp;
            }
            if let Some(s) = self.storage.on(self.journal.failing(), self.last_stamp) {
                self.storage_out.publish_copy(&s)?;
            }
            self.revision += 1;
            let snapshot = pipeline.snapshot(self.last_stamp, self.revision);
            self.rois.publish(|m| m.clone_from(&snapshot))?;
            self.publish_needed = false;
        }
        if took_states {
            // At debug, after the snapshot: a test feeding a recording waits on the last
            // state's stamp here, then finds every outcome of it on the topic.
            tracing::debug!(
                state_ns = self.last_stamp,
                waiting = self.pipeline.waiting(),
                "states taken"
            );
        }
        Ok(Flow::Continue)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::config::{InferenceConfig, TrackerConfig};
    use sar_interfaces::node::{Mode, Rig};
    use sar_tracker::recording::{self, Entry, GOLDEN_EXPECTED, GOLDEN_RECORDING, GoldenRoi};

    fn repo_file(path: &str) -> String {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        std::fs::read_to_string(root.join(path)).unwrap()
    }

    /// The golden recording through the node on a bus, one recorded message a turn: the
    /// last snapshot it publishes is the golden output, in either mode.
    #[test]
    fn the_node_on_the_bus_gives_the_golden_output_in_both_modes() {
        let (h, entries) = recording::read(&repo_file(GOLDEN_RECORDING)).unwrap();
        let expected: Vec<GoldenRoi> = serde_json::from_str(&repo_file(GOLDEN_EXPECTED)).unwrap();
        for mode in Mode::BOTH {
            let rig = Rig::new("tracker", mode).unwrap();
            let journal =
                std::env::temp_dir().join(format!("sar-tracker-node-{}-{mode:?}.json", std::process::id()));
            let _ = std::fs::remove_file(&journal);
            let pipeline = Pipeline::new(
                TrackerConfig::default(),
                &InferenceConfig::default().person_classes,
                h.hfov_deg,
                h.mount_pitch_deg,
            );
            let mut node = TrackerNode::open(&rig.node_bus, pipeline, &journal).unwrap();
            let states = rig.peer.publisher::<VehicleState>().unwrap();
            let detections = rig.peer.publisher::<Detections>().unwrap();
            let rois = rig.peer.subscriber::<RoiArray>().unwrap();
            let (mut last, mut published, mut now) = (None, 0, 0);
            for e in &entries {
                // The mission clock: a state's stamp; detections arrive after their capture.
                match e {
                    Entry::VehicleState(s) => {
                        states.publish_copy(s).unwrap();
                        now = s.stamp_ns;
                    }
                    Entry::Detections(d) => {
                        detections.publish_copy(d).unwrap();
                        now = now.max(d.capture_time_ns);
                    }
                }
                assert_eq!(rig.turn(&mut node, now).unwrap(), Flow::Continue);
                while let Some(r) = rois.try_recv().unwrap() {
                    published += 1;
                    assert_eq!(
                        r.revision, published,
                        "{mode:?}: one snapshot a change, none lost"
                    );
                    last = Some(GoldenRoi::of(&r));
                }
            }
            assert_eq!(
                last.as_ref(),
                Some(&expected),
                "{mode:?}: the node's last snapshot"
            );
            let mut fresh = Pipeline::new(
                TrackerConfig::default(),
                &InferenceConfig::default().person_classes,
                h.hfov_deg,
                h.mount_pitch_deg,
            );
            let (_, restored) = Journal::open(&journal, &mission_id(), &mut fresh);
            assert_eq!(
                restored,
                expected.len(),
                "{mode:?}: every confirmed ROI is in the journal"
            );
            let _ = std::fs::remove_file(&journal);
        }
    }
}
