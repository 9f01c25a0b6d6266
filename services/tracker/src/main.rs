//! `sar-tracker`: detections and vehicle states in, ROI snapshots out (on every change).
//! Confirmed ROIs are journalled before they are published, and a restarted tracker takes
//! back both its journal and the last snapshot on the topic, so no victim found is lost.

use clap::Parser;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder, ipc};
use sar_interfaces::config::{SarConfig, state_dir};
use sar_interfaces::ipc::Bus;
use sar_interfaces::messages::{Detections, PlannerStatus, RoiArray, VehicleState};
use sar_tracker::pipeline::Pipeline;
use sar_tracker::tracks::Track;
use std::path::PathBuf;
use std::time::Duration;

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
    let mut revision = 0;
    let journal: Vec<Track> = sar_interfaces::state::load_json(&journal_path).map_err(anyhow::Error::msg)?;
    let mut restored = journal.len();
    pipeline.restore(journal);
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

    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let _g1 = waitset
        .attach_notification(detections.listener())
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let _g2 = waitset
        .attach_notification(states.listener())
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let _g3 = waitset
        .attach_notification(planner.listener())
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut last_stamp = 0u64;
    let mut publish_needed = restored > 0;
    tracing::info!(hfov_deg = scenario.camera.hfov_deg, "tracking");
    while bus.wait(Duration::ZERO) {
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, Duration::from_millis(500))
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        detections.clear_wakeups();
        states.clear_wakeups();
        planner.clear_wakeups();
        // States first, so the pose history covers the detections that follow.
        while let Some(s) = states.try_recv()? {
            pipeline.on_vehicle_state(&s);
            last_stamp = s.stamp_ns;
        }
        while let Some(d) = detections.try_recv()? {
            if let Some(out) = pipeline.on_detections(&d) {
                for id in &out.confirmed {
                    tracing::info!(id, "ROI confirmed");
                }
                publish_needed |= out.changed();
            }
        }
        while let Some(p) = planner.try_recv()? {
            publish_needed |= pipeline.on_planner(&p);
        }
        if publish_needed {
            sar_interfaces::state::save_json(&journal_path, &pipeline.journal())
                .map_err(anyhow::Error::msg)?;
            revision += 1;
            let snapshot = pipeline.snapshot(last_stamp, revision);
            rois.publish(|m| m.clone_from(&snapshot))?;
            publish_needed = false;
        }
    }
    tracing::info!(
        frames = pipeline.frames,
        unlocated = pipeline.unlocated,
        "stopped"
    );
    Ok(())
}
