//! `sar-failsafe`: feeds the bus to the failsafe rules and publishes the decision on every
//! change and at `[failsafe] publish_hz` (the bridge holds by itself when it stops).

use clap::Parser;
use sar_failsafe::Failsafe;
use sar_interfaces::clock::Every;
use sar_interfaces::config::SarConfig;
use sar_interfaces::ipc::{Bus, Publisher, Subscriber, Wakeable};
use sar_interfaces::messages::{
    Detections, FailsafeAction, FailsafeState, GroundLink, PlannerStatus, Setpoint, StorageStatus,
    SupervisorHealth, VehicleState,
};
use sar_interfaces::node::{Flow, Node, Turn, run as run_node};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(name = "sar-failsafe", about = "Decides the vehicle's failsafe action")]
struct Args {
    /// Configuration file (default: $SAR_CONFIG, else built-in defaults).
    #[arg(long)]
    config: Option<PathBuf>,
}

fn main() {
    sar_interfaces::logging::run_service("failsafe", || run(Args::parse()));
}

fn run(args: Args) -> anyhow::Result<()> {
    let config = SarConfig::load_or_default(args.config.as_deref())?;
    let scenario = config.scenario().map_err(anyhow::Error::msg)?;
    let bus = Bus::new("failsafe")?;
    let mut node = FailsafeNode::new(&bus, Failsafe::new(config.failsafe.clone(), scenario.fence()))?;
    tracing::info!(scenario = %scenario.name, "watching");
    run_node(&bus, &mut node)?;
    tracing::info!("stopped");
    Ok(())
}

/// The failsafe's topics around its rules: every input drained each turn, the decision
/// published on every change and at `publish_hz`.
struct FailsafeNode {
    states: Subscriber<VehicleState>,
    setpoints: Subscriber<Setpoint>,
    statuses: Subscriber<PlannerStatus>,
    ground: Subscriber<GroundLink>,
    health: Subscriber<SupervisorHealth>,
    detections: Subscriber<Detections>,
    storage: Subscriber<StorageStatus>,
    out: Publisher<FailsafeState>,
    failsafe: Failsafe,
    heartbeat: Every,
    period: Duration,
    last: FailsafeState,
}

impl FailsafeNode {
    fn new(bus: &Bus, failsafe: Failsafe) -> anyhow::Result<Self> {
        let hz = failsafe.policy().publish_hz;
        Ok(Self {
            states: bus.subscriber()?,
            setpoints: bus.subscriber()?,
            statuses: bus.subscriber()?,
            ground: bus.subscriber()?,
            health: bus.subscriber()?,
            detections: bus.subscriber()?,
            storage: bus.subscriber()?,
            out: bus.publisher()?,
            failsafe,
            heartbeat: Every::hz(hz),
            period: Duration::from_secs_f64(1.0 / hz),
            last: FailsafeState::default(),
        })
    }
}

impl Node for FailsafeNode {
    type Error = anyhow::Error;

    fn name(&self) -> &'static str {
        "failsafe"
    }

    fn wakers(&self) -> Vec<&dyn Wakeable> {
        vec![&self.states]
    }

    fn idle(&self) -> Duration {
        self.period
    }

    fn turn(&mut self, turn: &Turn) -> anyhow::Result<Flow> {
        let now = turn.now_ns;
        let failsafe = &mut self.failsafe;
        while let Some(s) = self.states.try_recv()? {
            failsafe.on_vehicle(&s, now);
        }
        while self.setpoints.try_recv()?.is_some() {
            failsafe.on_setpoint(now);
        }
        while let Some(s) = self.statuses.try_recv()? {
            failsafe.on_planner_status(&s, now);
        }
        while let Some(g) = self.ground.try_recv()? {
            if let Some(t) = g.last_heard_ns() {
                failsafe.on_ground_heartbeat(t, g.via);
            }
        }
        while let Some(h) = self.health.try_recv()? {
            failsafe.on_health(&h);
        }
        while self.detections.try_recv()?.is_some() {
            failsafe.on_detections(now);
        }
        // Seen, never acted on: a lost state file or record costs what a restart or the
        // replay would have, not the flight (PX4 treats a failed log the same way).
        while let Some(s) = self.storage.try_recv()? {
            if s.lost {
                tracing::warn!(service = %s.service, kind = ?s.kind, "storage lost, flight unchanged: {}", s.reason);
            } else {
                tracing::info!(service = %s.service, kind = ?s.kind, "storage back");
            }
        }
        let state = failsafe.update(now);
        for t in failsafe.take_transitions() {
            let line = format!("{:?} -> {:?} ({:?}): {}", t.from, t.to, t.reason, t.detail);
            if t.to > FailsafeAction::Warn {
                tracing::error!(t_s = t.at_ns as f64 / 1e9, "failsafe {line}");
            } else {
                tracing::warn!(t_s = t.at_ns as f64 / 1e9, "failsafe {line}");
            }
        }
        let changed = state.action != self.last.action || state.reason != self.last.reason;
        if self.heartbeat.due(now) || changed {
            self.out.publish_copy(&state)?;
            self.last = state;
        }
        Ok(Flow::Continue)
    }
}
