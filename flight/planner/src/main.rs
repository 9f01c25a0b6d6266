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
    let fresh = Mission::new(
        &scenario,
        config.planner.clone(),
        &config.failsafe,
        Progress::default(),
    );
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
    let mission = Mission::new(&scenario, config.planner.clone(), &config.failsafe, progress);
    tracing::info!(
        scenario = %scenario.name,
        waypoints = mission.sweep().len(),
        router = ?config.planner.router,
        "planning"
    );

    let bus = Bus::new("planner")?;
    let mut node = PlannerNode::open(&bus, mission, StateFile::new(state_path, &mission_id))?;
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

impl PlannerNode {
    /// The node on `bus` around `mission`, saving its progress to `state`.
    fn open(bus: &Bus, mission: Mission, state: StateFile) -> anyhow::Result<Self> {
        let wiring = Wiring {
            rois: bus.subscriber()?,
            results: bus.subscriber()?,
            failsafe: bus.subscriber()?,
            mission_commands: bus.subscriber()?,
            detections: bus.subscriber()?,
            links: bus.subscriber()?,
            setpoints: bus.publisher()?,
            status: bus.publisher()?,
            commands: bus.publisher()?,
            mission_results: bus.publisher()?,
            saved: mission.progress.clone(),
            last_status_ns: 0,
            state,
            storage: StorageWatch::new("planner", StorageKind::State),
            storage_out: bus.publisher()?,
        };
        Ok(Self {
            states: bus.subscriber()?,
            wiring,
            mission,
        })
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::config::PlannerConfig;
    use sar_interfaces::messages::{
        CommandKind, CommandOutcome, FlightMode, GpsFix, LandedState, LinkStatus, Ned, PlannerMode,
    };
    use sar_interfaces::node::{Mode, Rig};
    use sar_interfaces::scenario::Scenario;

    const STEP_NS: u64 = 100_000_000;

    /// What the test saw of one mission: the commands in order, every setpoint, the last
    /// status.
    struct Seen {
        commands: Vec<CommandKind>,
        setpoints: Vec<Setpoint>,
        status: PlannerStatus,
    }

    /// The paper mission's first 150 s through the node on a bus, against a PX4 stand-in
    /// that accepts every command at once (arms, climbs to the take-off altitude, enters
    /// offboard) and then flies to the newest setpoint at 5 m/s.
    fn fly(mode: Mode) -> Seen {
        let scenario = Scenario::paper_default();
        let config = PlannerConfig {
            auto_start: true,
            preflight_requires_detector: false,
            require_px4_failsafes: false,
            ..Default::default()
        };
        let rig = Rig::new("planner", mode).unwrap();
        let path =
            std::env::temp_dir().join(format!("sar-planner-node-{}-{mode:?}.json", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let mission = Mission::new(&scenario, config, &Default::default(), Progress::default());
        let mut node =
            PlannerNode::open(&rig.node_bus, mission, StateFile::new(path.clone(), "node-test")).unwrap();
        let states = rig.peer.publisher::<VehicleState>().unwrap();
        let failsafe = rig.peer.publisher::<FailsafeState>().unwrap();
        let results = rig.peer.publisher::<CommandResult>().unwrap();
        let commands = rig.peer.subscriber::<VehicleCommand>().unwrap();
        let setpoints = rig.peer.subscriber::<Setpoint>().unwrap();
        let statuses = rig.peer.subscriber::<PlannerStatus>().unwrap();
        let mut v = VehicleState {
            home_valid: true,
            home: scenario.home,
            clock_synced: true,
            battery_percent: 95.0,
            flight_mode: FlightMode::Hold,
            link: LinkStatus::Connected,
            gps_fix: GpsFix::Fix3d,
            landed_state: LandedState::OnGround,
            ..Default::default()
        };
        let mut seen = Seen {
            commands: Vec::new(),
            setpoints: Vec::new(),
            status: PlannerStatus::default(),
        };
        let mut target: Option<Ned> = None;
        for step in 1..=1500 {
            let now = step * STEP_NS;
            v.stamp_ns = now;
            failsafe
                .publish_copy(&FailsafeState {
                    stamp_ns: now,
                    ..Default::default()
                })
                .unwrap();
            states.publish_copy(&v).unwrap();
            assert_eq!(rig.turn(&mut node, now).unwrap(), Flow::Continue);
            while let Some(c) = commands.try_recv().unwrap() {
                seen.commands.push(c.kind);
                match c.kind {
                    CommandKind::Arm => v.armed = true,
                    CommandKind::Takeoff => {
                        v.position_ned.down = -f64::from(c.altitude_m);
                        v.landed_state = LandedState::InAir;
                    }
                    CommandKind::StartOffboard => v.flight_mode = FlightMode::Offboard,
                    _ => {}
                }
                results
                    .publish_copy(&CommandResult {
                        stamp_ns: now,
                        sequence: c.sequence,
                        kind: c.kind,
                        source: c.source,
                        outcome: CommandOutcome::Accepted,
                        ..Default::default()
                    })
                    .unwrap();
            }
            while let Some(sp) = setpoints.try_recv().unwrap() {
                target = Some(sp.position);
                seen.setpoints.push(*sp);
            }
            // In offboard it flies to the newest setpoint at the planned 5 m/s.
            if let Some(t) = target.filter(|_| v.flight_mode == FlightMode::Offboard) {
                let p = v.position_ned;
                let d = t - p;
                let dist = (d.north * d.north + d.east * d.east + d.down * d.down).sqrt();
                let k = if dist > 0.5 { 0.5 / dist } else { 1.0 };
                v.position_ned = p + Ned::new(d.north * k, d.east * k, d.down * k);
            }
            while let Some(s) = statuses.try_recv().unwrap() {
                seen.status = (*s).clone();
            }
        }
        assert!(path.exists(), "{mode:?}: the progress is saved");
        let _ = std::fs::remove_file(&path);
        seen
    }

    #[test]
    fn the_node_starts_and_sweeps_the_paper_fence_alike_in_both_modes() {
        let lockstep = fly(Mode::Lockstep);
        assert_eq!(
            lockstep.commands,
            [CommandKind::Arm, CommandKind::Takeoff, CommandKind::StartOffboard],
            "armed, took off and took offboard once each"
        );
        let s = &lockstep.status;
        assert_eq!(s.mode, PlannerMode::Sweep, "{s:?}");
        assert!(
            s.sweep_index >= 1 && s.sweep_total == 20,
            "{}/{}",
            s.sweep_index,
            s.sweep_total
        );
        let fence = Scenario::paper_default().fence();
        let outside: Vec<&Ned> = lockstep
            .setpoints
            .iter()
            .map(|sp| &sp.position)
            .filter(|p| !fence.contains([p.north, p.east]))
            .collect();
        assert!(outside.is_empty(), "setpoints outside the fence: {outside:?}");
        // Every state of a turn goes through the mission in order in either mode.
        let free = fly(Mode::Free);
        assert_eq!(free.commands, lockstep.commands);
        assert_eq!(free.setpoints, lockstep.setpoints);
    }
}
