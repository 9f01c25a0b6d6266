//! The lock-step conductor: the simulation's clock, moved one step at a time, each step a
//! fixed sequence of turns (vehicle, bridge, camera with detector, tracker, planner,
//! failsafe, recorder: the graph's `turn`s).
//!
//! Invariant: a stage's turn starts only after the previous stage acknowledged its own,
//! and every participant publishes a turn's outputs before acknowledging it, so each
//! service sees exactly the inputs the schedule gives it, however slow or loaded the
//! machine is (how PX4 SITL's lockstep with its simulator works, with more stages). A
//! stage whose service the supervisor gave up on (or that ended) takes no more turns: the
//! simulation goes on without it, as the vehicle would.

use sar_interfaces::graph::graph;
use sar_interfaces::ipc::{Bus, Publisher, Subscriber};
use sar_interfaces::messages::{LockstepAck, LockstepStage, ServiceRunState, SimClock, SupervisorHealth};
use sar_interfaces::time::monotonic_ns;
use std::collections::{BTreeMap, HashSet};
use std::time::{Duration, Instant};

/// The order of a step's turns, from the graph (`deploy/graph.toml`); the stages of one
/// group run at once.
pub fn order() -> &'static [Vec<LockstepStage>] {
    graph().turns()
}

/// The stage a manifest service takes, by its binary (the graph's node of that binary).
pub fn stage_of(binary: &str) -> Option<LockstepStage> {
    graph().stage_of(binary)
}

/// How long a turn may go unanswered before the conductor gives up on the run: long
/// enough for a service the supervisor restarts (its backoff) and for the first turn,
/// when services are still starting (the detector loads its model).
const PATIENCE: Duration = Duration::from_secs(60);
/// An unanswered tick is published again this often (a service that was not subscribed
/// yet, or restarted, gets it then).
/// (The detector's turn alone takes about 0.1 s here, so less would repeat for nothing.)
const REPEAT: Duration = Duration::from_secs(1);

/// The supervised services' processes, by manifest name, from the supervisor's health
/// reports (what `sar sim --kill` signals).
#[derive(Debug, Default)]
pub struct RunningServices(BTreeMap<String, u32>);

impl RunningServices {
    pub fn take(&mut self, h: &SupervisorHealth) {
        for svc in h.services.iter() {
            if svc.pid > 0 {
                self.0.insert(svc.name.to_string(), svc.pid);
            } else {
                self.0.remove(&svc.name.to_string());
            }
        }
    }

    /// Its process, while it runs.
    pub fn pid(&self, service: &str) -> Option<u32> {
        self.0.get(service).copied()
    }
}

pub struct Conductor {
    clock: Publisher<SimClock>,
    acks: Subscriber<LockstepAck>,
    health: Subscriber<SupervisorHealth>,
    /// Manifest service name → its stage.
    stages: BTreeMap<String, LockstepStage>,
    /// Stages whose service is gone for good.
    pub gone: HashSet<LockstepStage>,
    pub running: RunningServices,
    /// Turns given, and ticks that had to be repeated.
    pub turns: u64,
    pub repeats: u64,
}

impl Conductor {
    /// `stages`: each manifest service's name and stage.
    pub fn new(bus: &Bus, stages: BTreeMap<String, LockstepStage>) -> anyhow::Result<Self> {
        Ok(Self {
            clock: bus.publisher::<SimClock>()?,
            acks: bus.subscriber::<LockstepAck>()?,
            health: bus.subscriber::<SupervisorHealth>()?,
            stages,
            gone: HashSet::new(),
            running: RunningServices::default(),
            turns: 0,
            repeats: 0,
        })
    }

    /// Gives `stages` their turns of `step` at simulated `now_ns`, all at once (they must
    /// not depend on each other's outputs of this step), and waits until every one is done.
    /// `Ok(false)` on a stop signal; an error naming a stage that never answers.
    pub fn turns(
        &mut self,
        bus: &Bus,
        step: u64,
        now_ns: u64,
        stages: &[LockstepStage],
    ) -> anyhow::Result<bool> {
        let start = Instant::now();
        let mut sent = start;
        self.take_health()?;
        let mut open: Vec<LockstepStage> = stages
            .iter()
            .copied()
            .filter(|s| !self.gone.contains(s))
            .collect();
        let issued_ns = monotonic_ns();
        let tick = |stage| SimClock {
            now_ns,
            step,
            stage,
            issued_ns,
        };
        for &stage in &open {
            self.clock.publish_copy(&tick(stage))?;
            self.turns += 1;
        }
        while !open.is_empty() {
            self.take_health()?;
            open.retain(|s| !self.gone.contains(s));
            while let Some(a) = self.acks.try_recv()? {
                if a.step == step {
                    open.retain(|s| *s != a.stage);
                }
            }
            if open.is_empty() {
                break;
            }
            if start.elapsed() > PATIENCE {
                anyhow::bail!(
                    "lock-step: {:?} did not finish step {step} (t = {:.2} s) in {} s; is its service running?",
                    open,
                    now_ns as f64 / 1e9,
                    PATIENCE.as_secs()
                );
            }
            if sent.elapsed() > REPEAT {
                for &stage in &open {
                    self.clock.publish_copy(&tick(stage))?;
                    self.repeats += 1;
                }
                sent = Instant::now();
            }
            if !bus.wait_any(&[&self.acks, &self.health], REPEAT)? {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Takes the supervisor's reports: who is gone, and the running processes.
    pub fn take_health(&mut self) -> anyhow::Result<()> {
        while let Some(h) = self.health.try_recv()? {
            self.running.take(&h);
            for svc in h.services.iter() {
                let name = svc.name.to_string();
                if let Some(&stage) = self.stages.get(&name)
                    && matches!(svc.state, ServiceRunState::GaveUp | ServiceRunState::Finished)
                    && self.gone.insert(stage)
                {
                    eprintln!(
                        "  lock-step: {name} is gone ({:?}); the simulation goes on without it",
                        svc.state
                    );
                }
            }
        }
        Ok(())
    }
}
