//! `sar-planner`: wires the mission executive to the bus. Woken by vehicle states (the
//! bridge publishes them at up to 50 Hz); ROI snapshots and command results are drained
//! as they come. Progress is saved on every change so a restart carries on.

use clap::Parser;
use sar_interfaces::config::SarConfig;
use sar_interfaces::ipc::Bus;
use sar_interfaces::messages::{
    CommandResult, PlannerStatus, RoiArray, Setpoint, VehicleCommand, VehicleState,
};
use sar_interfaces::state::{self, Restored, mission_id, state_dir};
use sar_planner::mission::{Mission, Progress};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(name = "sar-planner", about = "Sweeps the fence and re-routes to ROIs")]
struct Args {
    /// Configuration file (default: $SAR_CONFIG, else built-in defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Forget saved progress and start a new mission.
    #[arg(long)]
    fresh: bool,
}

fn main() {
    sar_interfaces::logging::run_service("planner", || run(Args::parse()));
}

fn run(args: Args) -> anyhow::Result<()> {
    let config = SarConfig::load_or_default(args.config.as_deref())?;
    let scenario = config.scenario().map_err(anyhow::Error::msg)?;
    let state_path = config
        .planner
        .state_path
        .clone()
        .unwrap_or_else(|| state_dir().join("planner.json"));
    let mission_id = mission_id();
    let progress = if args.fresh {
        Progress::default()
    } else {
        match state::load::<Progress>(&state_path, &mission_id).map_err(anyhow::Error::msg)? {
            Restored::Resumed(p) => {
                tracing::info!(
                    mission = %mission_id,
                    sweep_index = p.sweep_index,
                    serviced = p.serviced.len(),
                    path = %state_path.display(),
                    "carrying on from saved progress"
                );
                p
            }
            // Already logged with the reason (damaged, another mission's).
            Restored::Fresh | Restored::Discarded(_) => Progress::default(),
        }
    };
    let mut mission = Mission::new(&scenario, config.planner.clone(), progress);
    tracing::info!(
        scenario = %scenario.name,
        waypoints = mission.sweep().len(),
        router = ?config.planner.router,
        "planning"
    );

    let bus = Bus::new("planner")?;
    let states = bus.subscriber::<VehicleState>()?;
    let rois = bus.subscriber::<RoiArray>()?;
    let results = bus.subscriber::<CommandResult>()?;
    let setpoints = bus.publisher::<Setpoint>()?;
    let status = bus.publisher::<PlannerStatus>()?;
    let commands = bus.publisher::<VehicleCommand>()?;
    let mut saved = mission.progress.clone();
    let mut last_status_ns = 0u64;
    while bus.wait(Duration::ZERO) {
        let Some(state) = states.recv_timeout(Duration::from_millis(200))? else {
            continue;
        };
        mission.on_vehicle(&state);
        while let Some(r) = rois.try_recv()? {
            for note in mission.on_rois(&r) {
                tracing::warn!("{note}");
            }
        }
        while let Some(r) = results.try_recv()? {
            for note in mission.on_result(&r) {
                tracing::info!("{note}");
            }
        }
        let out = mission.step();
        // Persist before announcing: whatever anyone has seen us report survives a kill.
        if mission.progress != saved {
            state::save(&state_path, &mission_id, &mission.progress).map_err(anyhow::Error::msg)?;
            saved = mission.progress.clone();
        }
        for note in &out.notes {
            tracing::info!("{note}");
        }
        if let Some(c) = out.command {
            tracing::info!(kind = ?c.kind, sequence = c.sequence, "command");
            commands.publish_copy(&c)?;
        }
        if let Some(sp) = out.setpoint {
            setpoints.publish_copy(&sp)?;
        }
        if state.stamp_ns >= last_status_ns + 200_000_000 || !out.notes.is_empty() {
            let s = mission.status();
            tracing::debug!(stamp_ns = s.stamp_ns, visited = s.visited_rois, mode = ?s.mode, "status");
            status.publish(|m| m.clone_from(&s))?;
            last_status_ns = state.stamp_ns;
        }
    }
    tracing::info!("stopped");
    Ok(())
}
