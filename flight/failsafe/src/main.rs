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

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::Vector;
    use sar_interfaces::geo::Polygon;
    use sar_interfaces::messages::{FailsafeReason, GroundLinkVia, GroundPeer, PlannerMode};
    use sar_interfaces::node::{Mode, Rig};

    const MS: u64 = 1_000_000;

    /// A sweep at 40 m with the planner alive and the Zenoh ground station beating at 4 Hz
    /// until 3 s, fed to the node on a bus in 50 ms turns: what it publishes, (time, action,
    /// reason) on every change.
    fn link_lost_at_3_s(mode: Mode) -> (Vec<(u64, FailsafeAction, FailsafeReason)>, usize) {
        let rig = Rig::new("failsafe", mode).unwrap();
        let fence = Polygon::new(vec![[0.0, 0.0], [200.0, 0.0], [200.0, 200.0], [0.0, 200.0]]);
        let mut node = FailsafeNode::new(&rig.node_bus, Failsafe::new(Default::default(), fence)).unwrap();
        let states = rig.peer.publisher::<VehicleState>().unwrap();
        let setpoints = rig.peer.publisher::<Setpoint>().unwrap();
        let statuses = rig.peer.publisher::<PlannerStatus>().unwrap();
        let ground = rig.peer.publisher::<GroundLink>().unwrap();
        let out = rig.peer.subscriber::<FailsafeState>().unwrap();
        let (mut changes, mut published) = (Vec::new(), 0);
        let mut last_heard = 0;
        for step in 1..=300u64 {
            let now = step * 50 * MS;
            if now <= 3_000 * MS && now.is_multiple_of(250 * MS) {
                last_heard = now;
            }
            let mut link = GroundLink {
                stamp_ns: now,
                via: GroundLinkVia::Zenoh,
                ..Default::default()
            };
            let _ = link.peers.push(GroundPeer {
                id: 7,
                last_heard_ns: last_heard,
            });
            ground.publish_copy(&link).unwrap();
            if now.is_multiple_of(200 * MS) {
                statuses
                    .publish_copy(&PlannerStatus {
                        mode: PlannerMode::Sweep,
                        ..Default::default()
                    })
                    .unwrap();
                setpoints.publish_copy(&Setpoint::default()).unwrap();
            }
            states
                .publish_copy(&VehicleState {
                    stamp_ns: now,
                    ..sar_failsafe::fixtures::flying(100.0, 100.0, 0.0)
                })
                .unwrap();
            assert_eq!(rig.turn(&mut node, now).unwrap(), Flow::Continue);
            while let Some(s) = out.try_recv().unwrap() {
                published += 1;
                if changes
                    .last()
                    .is_none_or(|&(_, a, r)| (a, r) != (s.action, s.reason))
                {
                    changes.push((s.stamp_ns, s.action, s.reason));
                }
            }
        }
        (changes, published)
    }

    #[test]
    fn the_node_holds_then_returns_on_a_lost_ground_link_alike_in_both_modes() {
        let (lockstep, published) = link_lost_at_3_s(Mode::Lockstep);
        let hz = sar_interfaces::config::FailsafePolicy::default().publish_hz;
        // 15 s of turns: a decision at publish_hz, and on each change.
        let beats = (15.0 * hz) as usize;
        assert!(
            (beats..=beats + 3).contains(&published),
            "{published} decisions published"
        );
        let [(_, none, _), (hold_ns, hold, why), (rtl_ns, rtl, why_rtl)] = lockstep[..] else {
            panic!("{lockstep:?}");
        };
        assert_eq!(
            (none, hold, rtl),
            (
                FailsafeAction::None,
                FailsafeAction::Hold,
                FailsafeAction::ReturnToLaunch
            )
        );
        assert_eq!(
            (why, why_rtl),
            (FailsafeReason::LinkLoss, FailsafeReason::LinkLoss)
        );
        assert!((3_000 * MS..=4_000 * MS).contains(&hold_ns), "{lockstep:?}");
        assert!(rtl_ns.abs_diff(hold_ns + 10_000 * MS) <= 60 * MS, "{lockstep:?}");
        // Every input is drained each turn in either mode: free-running decides the same.
        assert_eq!(link_lost_at_3_s(Mode::Free).0, lockstep);
    }
}
