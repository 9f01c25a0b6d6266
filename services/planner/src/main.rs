//! `sar-planner`: wires the mission executive to the bus. Woken by vehicle states (the
//! bridge publishes them at up to 50 Hz); ROI snapshots and command results are drained
//! as they come. Progress is saved on every change so a restart carries on.

use clap::Parser;
use sar_interfaces::config::SarConfig;
use sar_interfaces::ipc::{Bus, Publisher, Subscriber, Wakeable};
use sar_interfaces::messages::{
    CommandResult, Detections, FailsafeState, LinkReport, MissionCommand, MissionCommandResult,
    PlannerStatus, RoiArray, Setpoint, StorageKind, StorageStatus, VehicleCommand, VehicleState,
};
use sar_interfaces::node::{Flow, Node, Turn, run as run_node};
use sar_interfaces::state::{self, Persistence, Restored, StateFile, StorageWatch, mission_id, state_dir};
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
    let fresh = Mission::new(&scenario, config.planner.clone(), Progress::default());
    let progress = if args.fresh {
        Progress::default()
    } else {
        match state::load_checked(&state_path, &mission_id, |p| fresh.check_progress(p)) {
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
    let mission = Mission::new(&scenario, config.planner.clone(), progress);
    tracing::info!(
        scenario = %scenario.name,
        waypoints = mission.sweep().len(),
        router = ?config.planner.router,
        "planning"
    );

    let bus = Bus::new("planner")?;
    let states = bus.subscriber::<VehicleState>()?;
    let wiring = Wiring {
        rois: bus.subscriber::<RoiArray>()?,
        results: bus.subscriber::<CommandResult>()?,
        failsafe: bus.subscriber::<FailsafeState>()?,
        mission_commands: bus.subscriber::<MissionCommand>()?,
        detections: bus.subscriber::<Detections>()?,
        links: bus.subscriber::<LinkReport>()?,
        setpoints: bus.publisher::<Setpoint>()?,
        status: bus.publisher::<PlannerStatus>()?,
        commands: bus.publisher::<VehicleCommand>()?,
        mission_results: bus.publisher::<MissionCommandResult>()?,
        saved: mission.progress.clone(),
        last_status_ns: 0,
        state: StateFile::new(state_path, &mission_id),
        storage: StorageWatch::new("planner", StorageKind::State),
        storage_out: bus.publisher::<StorageStatus>()?,
    };
    let mut node = PlannerNode {
        states,
        wiring,
        mission,
    };
    run_node(&bus, &mut node)?;
    tracing::info!("stopped");
    Ok(())
}

/// Woken by each vehicle state; every state of a turn goes through the mission in order.
struct PlannerNode {
    states: Subscriber<VehicleState>,
    wiring: Wiring,
    mission: Mission,
}

impl Node for PlannerNode {
    type Error = anyhow::Error;

    fn name(&self) -> &'static str {
        "planner"
    }

    fn wakers(&self) -> Vec<&dyn Wakeable> {
        vec![&self.states]
    }

    fn idle(&self) -> Duration {
        Duration::from_millis(200)
    }

    fn turn(&mut self, _turn: &Turn) -> anyhow::Result<Flow> {
        while let Some(s) = self.states.try_recv()? {
            let state = *s;
            drop(s);
            self.wiring.step(&mut self.mission, &state)?;
        }
        Ok(Flow::Continue)
    }
}

/// The planner's topics and saved-progress bookkeeping.
struct Wiring {
    rois: Subscriber<RoiArray>,
    results: Subscriber<CommandResult>,
    failsafe: Subscriber<FailsafeState>,
    mission_commands: Subscriber<MissionCommand>,
    detections: Subscriber<Detections>,
    links: Subscriber<LinkReport>,
    commands: Publisher<VehicleCommand>,
    setpoints: Publisher<Setpoint>,
    status: Publisher<PlannerStatus>,
    mission_results: Publisher<MissionCommandResult>,
    saved: Progress,
    last_status_ns: u64,
    state: StateFile,
    storage: StorageWatch,
    storage_out: Publisher<StorageStatus>,
}

impl Wiring {
    /// One vehicle state through the mission: inputs drained, a decision, progress saved,
    /// outputs published.
    fn step(&mut self, mission: &mut Mission, state: &VehicleState) -> anyhow::Result<()> {
        mission.on_vehicle(state);
        while let Some(r) = self.rois.try_recv()? {
            for note in mission.on_rois(&r) {
                tracing::warn!("{note}");
            }
        }
        while let Some(r) = self.results.try_recv()? {
            for note in mission.on_result(&r) {
                tracing::info!("{note}");
            }
        }
        while let Some(f) = self.failsafe.try_recv()? {
            mission.on_failsafe(&f, state.stamp_ns);
        }
        while let Some(d) = self.detections.try_recv()? {
            mission.on_detections(d.frame_origin, state.stamp_ns);
        }
        while let Some(l) = self.links.try_recv()? {
            mission.on_link(&l);
        }
        while let Some(c) = self.mission_commands.try_recv()? {
            tracing::info!(kind = ?c.kind, source = ?c.source, sequence = c.sequence, "mission command");
            let r = mission.on_mission_command(&c);
            if r.accepted {
                tracing::info!("{}", r.note);
            } else {
                tracing::warn!("{}", r.note);
            }
            self.mission_results.publish_copy(&r)?;
        }
        let out = mission.step();
        // Persist before announcing: whatever anyone has seen us report survives a kill.
        if mission.progress != self.saved {
            Persistence::log(self.state.save(&mission.progress), "progress");
            self.saved = mission.progress.clone();
            if let Some(s) = self.storage.on(self.state.failing(), state.stamp_ns) {
                self.storage_out.publish_copy(&s)?;
            }
        }
        for note in &out.notes {
            tracing::info!("{note}");
        }
        if let Some(c) = out.command {
            tracing::info!(kind = ?c.kind, sequence = c.sequence, "command");
            self.commands.publish_copy(&c)?;
        }
        if let Some(sp) = out.setpoint {
            self.setpoints.publish_copy(&sp)?;
        }
        if state.stamp_ns >= self.last_status_ns + 200_000_000 || !out.notes.is_empty() {
            let s = mission.status();
            tracing::debug!(stamp_ns = s.stamp_ns, visited = s.visited_rois, mode = ?s.mode, "status");
            self.status.publish(|m| m.clone_from(&s))?;
            self.last_status_ns = state.stamp_ns;
        }
        Ok(())
    }
}
