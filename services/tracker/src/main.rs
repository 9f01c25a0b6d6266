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
use std::path::PathBuf;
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
    let mut pipeline = Pipeline::new(
        config.tracker.clone(),
        &config.inference.person_classes,
        scenario.camera.hfov_deg,
        scenario.camera.mount_pitch_deg,
    );

    let bus = Bus::new("tracker")?;
    let detections = bus.subscriber::<Detections>()?;
    let states = bus.subscriber::<VehicleState>()?;
    let planner = bus.subscriber::<PlannerStatus>()?;
    // The topic keeps its last snapshot: what we published before a crash comes back.
    let previous = bus.subscriber::<RoiArray>()?;
    let rois = bus.publisher::<RoiArray>()?;
    let storage_out = bus.publisher::<StorageStatus>()?;
    let storage = StorageWatch::new("tracker", StorageKind::State);
    let mut revision = 0;
    let mission_id = mission_id();
    let (journal, mut restored) = Journal::open(&journal_path, &mission_id, &mut pipeline);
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

    let journalled_key = pipeline.journal_key();
    tracing::info!(hfov_deg = scenario.camera.hfov_deg, "tracking");
    let mut node = TrackerNode {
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
        journalled_key,
        journalled_ns: 0,
        pipeline,
    };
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
        // States first, so the pose history covers the detections that follow.
        let mut outcomes = Vec::new();
        while let Some(s) = self.states.try_recv()? {
            outcomes.extend(pipeline.on_vehicle_state(&s));
            self.last_stamp = s.stamp_ns;
        }
        while let Some(d) = self.detections.try_recv()? {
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
        Ok(Flow::Continue)
    }
}
