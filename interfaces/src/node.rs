//! One loop for every service: [`run`] owns the pacing (a lock-step turn, or a wake-up on
//! an input or a timeout when free-running), the acknowledgement of a turn and the stop on
//! SIGINT/SIGTERM; a [`Node`] says only what wakes it and what one turn does.
//!
//! Invariant: everything a turn publishes is out before the turn is acknowledged (the node
//! publishes inside [`Node::turn`], [`run`] acknowledges after it returns), and a node never
//! tells the modes apart by itself: what differs between them (which samples a turn may
//! take) is asked of the [`Turn`] it is given.

use crate::clock::{Pace, lockstep_from_env};
use crate::graph::graph;
use crate::ipc::{Bus, IpcError, Wakeable};
use crate::messages::LockstepStage;
use std::time::Duration;

/// One turn of a node: when, and under which rules.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Turn {
    /// The mission clock at this turn (in lock-step, the step's time).
    pub now_ns: u64,
    /// In lock-step, when the conductor issued this turn (the machine's monotonic clock);
    /// 0 free-running.
    pub issued_ns: u64,
    /// Whether the turn is a lock-step one: every input sample counts, none is skipped.
    pub lockstep: bool,
    /// The mission clock at the node's previous turn (0 before its first).
    pub previous_ns: u64,
}

impl Turn {
    /// A free-running turn at `now_ns` (tools and tests drive nodes with these).
    pub fn free(now_ns: u64) -> Self {
        Self {
            now_ns,
            issued_ns: 0,
            lockstep: false,
            previous_ns: 0,
        }
    }

    /// A lock-step turn at `now_ns`, issued at `issued_ns`.
    pub fn lockstep(now_ns: u64, issued_ns: u64) -> Self {
        Self {
            now_ns,
            issued_ns,
            lockstep: true,
            previous_ns: 0,
        }
    }

    /// The same turn, after one at `previous_ns`.
    pub fn after(self, previous_ns: u64) -> Self {
        Self { previous_ns, ..self }
    }

    /// Whether a sample published at `publish_ns` (monotonic) is this turn's to take. In
    /// lock-step a node of the same turn (the camera beside the detector) publishes while
    /// this one runs: only samples published before the turn was issued are certain to be
    /// there on every run, so only those are taken. Free-running, all are.
    pub fn may_take(&self, publish_ns: u64) -> bool {
        !self.lockstep || publish_ns < self.issued_ns
    }

    /// Whether a node that cannot keep up may skip to the newest sample: free-running only
    /// (a real detector behind its camera), never in lock-step (every frame, whatever the
    /// machine's speed).
    pub fn may_skip(&self) -> bool {
        !self.lockstep
    }

    /// When what a link delivers to this turn counts as received. In lock-step the peer
    /// sent it during its own turn, which began at the previous step's time: a link with
    /// no latency, so a time-sync round trip measures 0, not a whole step. Free-running,
    /// it arrived now.
    pub fn arrived_ns(&self) -> u64 {
        if self.lockstep {
            self.previous_ns
        } else {
            self.now_ns
        }
    }
}

/// Whether the node goes on after a turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    /// Its work is done (a frame count reached): the loop ends cleanly.
    Stop,
}

/// A service's logic as the runtime drives it.
pub trait Node {
    type Error: From<IpcError>;

    /// Its name in the graph (`deploy/graph.toml`): the graph gives its lock-step stage.
    fn name(&self) -> &'static str;

    /// Free-running, the inputs whose samples wake it (in lock-step the turn does).
    fn wakers(&self) -> Vec<&dyn Wakeable>;

    /// Free-running, the longest it sleeps with no input (its timers' period).
    fn idle(&self) -> Duration;

    /// Free-running, sleeps until there is work (a sample on a waker) or [`Node::idle`]
    /// passes; `false` on a stop signal. A node whose input is a socket, not the bus (the
    /// bridge, the simulated vehicle), waits on the socket instead and keeps what it read
    /// for its next turn. Never called in lock-step: the turn is the wake-up.
    fn wait(&mut self, bus: &Bus) -> Result<bool, Self::Error> {
        Ok(bus.wait_any(&self.wakers(), self.idle())?)
    }

    /// Free-running, the mission clock the node keeps itself, if it does: the simulated
    /// vehicle is the clock (it publishes it), so it cannot read it from the bus.
    fn own_clock_ns(&self) -> Option<u64> {
        None
    }

    /// One turn: drain the inputs, decide, publish.
    fn turn(&mut self, turn: &Turn) -> Result<Flow, Self::Error>;
}

/// The lock-step stage of the graph's node `name`, if it takes turns.
pub fn stage_of_node(name: &str) -> Option<LockstepStage> {
    graph().node(name).and_then(|n| n.stage)
}

/// Runs `node` on `bus` until a stop signal or [`Flow::Stop`]: in lock-step (`SAR_LOCKSTEP=1`)
/// one turn per tick of its stage, acknowledged after the turn; otherwise a turn each time
/// [`Node::wait`] returns (a sample on a waker, a datagram on its socket, or its idle period
/// passed), on the mission clock (or the node's own, [`Node::own_clock_ns`]).
pub fn run<N: Node>(bus: &Bus, node: &mut N) -> Result<(), N::Error> {
    let mut pace = match stage_of_node(node.name()) {
        Some(_) if node.own_clock_ns().is_some() && !lockstep_from_env() => Pace::monotonic(),
        Some(stage) => Pace::from_env(bus, stage)?,
        None => Pace::observer(bus)?,
    };
    let mut previous_ns = 0;
    loop {
        let now = if pace.is_lockstep() {
            pace.next(bus, &[], Duration::ZERO)?
        } else if node.wait(bus)? {
            Some(match node.own_clock_ns() {
                Some(ns) => ns,
                None => pace.now_ns()?,
            })
        } else {
            None
        };
        let Some(now_ns) = now else {
            break;
        };
        let turn = Turn {
            now_ns,
            issued_ns: pace.turn_issued_ns(),
            lockstep: pace.is_lockstep(),
            previous_ns,
        };
        let flow = node.turn(&turn)?;
        pace.done()?;
        previous_ns = now_ns;
        if flow == Flow::Stop {
            break;
        }
    }
    Ok(())
}

/// How a [`Rig`] drives its node: as [`run`] does in lock-step or free-running.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Lockstep,
    Free,
}

impl Mode {
    pub const BOTH: [Mode; 2] = [Mode::Lockstep, Mode::Free];
}

/// A node under test, driven by hand as [`run`] drives it: a namespace of its own, the
/// node's bus under its graph name (so the graph still refuses a port it does not give
/// the node), a peer bus that publishes the inputs and reads the outputs, and turns issued
/// in either [`Mode`].
///
/// Invariant: a turn takes everything the peer published before it (a lock-step turn is
/// issued after the publishing; a free-running one first waits as [`run`] does, which
/// returns at once on a waker's sample and otherwise after the node's idle period), so
/// what a test asserts never depends on the machine's speed.
pub struct Rig {
    /// The bus to build the node on (named as the node in the graph).
    pub node_bus: Bus,
    /// The test's own bus: inputs published here, outputs read here.
    pub peer: Bus,
    pub mode: Mode,
    /// A cell, so a node that borrows the rig's bus can still be turned by it.
    previous_ns: std::cell::Cell<u64>,
}

impl Rig {
    /// A rig for the graph's node `node` in a fresh namespace.
    pub fn new(node: &str, mode: Mode) -> Result<Self, IpcError> {
        use std::sync::atomic::{AtomicU32, Ordering};
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let ns = format!(
            "rig{}x{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        );
        Ok(Self {
            node_bus: Bus::in_namespace(node, &ns)?,
            peer: Bus::in_namespace("node-rig", &ns)?,
            mode,
            previous_ns: Default::default(),
        })
    }

    /// One turn of `node` at mission time `now_ns`, after whatever the peer published.
    pub fn turn<N: Node>(&self, node: &mut N, now_ns: u64) -> Result<Flow, N::Error> {
        let turn = match self.mode {
            Mode::Lockstep => Turn::lockstep(now_ns, crate::time::monotonic_ns()),
            Mode::Free => {
                if !node.wait(&self.node_bus)? {
                    return Ok(Flow::Stop);
                }
                Turn::free(now_ns)
            }
        }
        .after(self.previous_ns.replace(now_ns));
        node.turn(&turn)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lockstep_turn_takes_only_what_was_published_before_it_was_issued() {
        let t = Turn::lockstep(5_000, 1_000);
        assert!(t.may_take(999));
        assert!(!t.may_take(1_000));
        assert!(!t.may_skip());
        let f = Turn::free(5_000);
        assert!(f.may_take(u64::MAX) && f.may_skip());
    }

    #[test]
    fn a_link_delivers_to_a_lockstep_turn_at_the_previous_steps_time_and_free_at_once() {
        assert_eq!(Turn::lockstep(5_000, 1).after(4_000).arrived_ns(), 4_000);
        assert_eq!(Turn::free(5_000).after(4_000).arrived_ns(), 5_000);
    }

    #[test]
    fn the_graphs_turn_taking_nodes_have_stages_and_the_watchers_none() {
        assert_eq!(stage_of_node("failsafe"), Some(LockstepStage::Failsafe));
        assert_eq!(stage_of_node("telemetry"), None);
        assert_eq!(stage_of_node("no-such-node"), None);
    }
}
