//! The mission clock, and how a service's loop is paced by it.
//!
//! One definition: on the vehicle the mission clock is the companion's `CLOCK_MONOTONIC`;
//! under simulation (`SAR_CLOCK=sim`) it is the simulator's time, read from
//! `sar/sim/clock/v2`. Everything that reaches a message or a decision takes its time from
//! here (or from a message stamped with it), never from `Instant::now()`.
//!
//! In lock-step (`SAR_LOCKSTEP=1`, set by `sar sim`) a service does nothing until the
//! conductor gives it its turn (a tick of its [`LockstepStage`]), then drains its inputs,
//! publishes, and acknowledges; the conductor starts the next stage only after that. So
//! every service sees exactly the inputs of a deterministic schedule, whatever the load.
//!
//! Invariant: a turn is acknowledged only after every output of it is published, and a
//! tick of a step already done is acknowledged again but never run twice.

use crate::ipc::{Bus, IpcError, Publisher, Subscriber, Wakeable};
use crate::messages::{LockstepAck, LockstepStage, SimClock};
use crate::time::monotonic_ns;
use std::time::Duration;

/// `sim` takes the mission clock from the simulator's clock topic.
pub const CLOCK_ENV: &str = "SAR_CLOCK";
/// `1` makes every lock-step participant wait for its turn.
pub const LOCKSTEP_ENV: &str = "SAR_LOCKSTEP";

/// Whether this process runs under the simulator's clock.
pub fn sim_clock_from_env() -> bool {
    std::env::var(CLOCK_ENV).is_ok_and(|v| v == "sim") || lockstep_from_env()
}

/// Whether this process runs in lock-step.
pub fn lockstep_from_env() -> bool {
    std::env::var(LOCKSTEP_ENV).is_ok_and(|v| v == "1")
}

// One `Pace` a process, for its life: the size of the variants does not matter.
#[allow(clippy::large_enum_variant)]
enum Mode {
    Monotonic,
    Sim {
        sub: Subscriber<SimClock>,
        now_ns: u64,
    },
    Lockstep {
        stage: LockstepStage,
        sub: Subscriber<SimClock>,
        ack: Publisher<LockstepAck>,
        now_ns: u64,
        /// When the conductor issued the current turn's tick (monotonic).
        issued_ns: u64,
        /// The step being run (its ack not yet sent).
        turn: Option<u64>,
        /// The last step acknowledged.
        done: Option<u64>,
    },
}

/// A service's clock and pacing: free-running on the mission clock, or in lock-step.
pub struct Pace {
    mode: Mode,
}

impl Pace {
    /// The pacing the environment asks for, for a service that runs at `stage`.
    pub fn from_env(bus: &Bus, stage: LockstepStage) -> Result<Self, IpcError> {
        if !lockstep_from_env() {
            return Self::observer(bus);
        }
        Ok(Self {
            mode: Mode::Lockstep {
                stage,
                sub: bus.subscriber::<SimClock>()?,
                ack: bus.publisher::<LockstepAck>()?,
                now_ns: 0,
                issued_ns: 0,
                turn: None,
                done: None,
            },
        })
    }

    /// For a process that takes no lock-step turn (telemetry to the ground, watching the
    /// bus): the simulator's clock under simulation, free-running (it only reads what the
    /// turns publish), else the monotonic clock.
    pub fn observer(bus: &Bus) -> Result<Self, IpcError> {
        let mode = if sim_clock_from_env() {
            Mode::Sim {
                sub: bus.subscriber::<SimClock>()?,
                now_ns: 0,
            }
        } else {
            Mode::Monotonic
        };
        Ok(Self { mode })
    }

    /// The companion's monotonic clock, whatever the environment (tools, tests).
    pub fn monotonic() -> Self {
        Self {
            mode: Mode::Monotonic,
        }
    }

    pub fn is_lockstep(&self) -> bool {
        matches!(self.mode, Mode::Lockstep { .. })
    }

    pub fn is_sim(&self) -> bool {
        !matches!(self.mode, Mode::Monotonic)
    }

    /// The mission clock now: in lock-step the time of the current turn; under a free
    /// simulation the newest simulator time received (0 before the first).
    pub fn now_ns(&mut self) -> Result<u64, IpcError> {
        match &mut self.mode {
            Mode::Monotonic => Ok(monotonic_ns()),
            Mode::Sim { sub, now_ns } => {
                while let Some(c) = sub.try_recv()? {
                    *now_ns = (*now_ns).max(c.now_ns);
                }
                Ok(*now_ns)
            }
            Mode::Lockstep { now_ns, .. } => Ok(*now_ns),
        }
    }

    /// Waits for the next time to work: in lock-step this stage's next turn; otherwise
    /// until one of `inputs` is published or `timeout` passes. Returns the mission time,
    /// or `None` once SIGINT/SIGTERM arrived.
    pub fn next(
        &mut self,
        bus: &Bus,
        inputs: &[&dyn Wakeable],
        timeout: Duration,
    ) -> Result<Option<u64>, IpcError> {
        if !self.is_lockstep() {
            if !bus.wait_any(inputs, timeout)? {
                return Ok(None);
            }
            return self.now_ns().map(Some);
        }
        loop {
            if let Some(now) = self.take_turn()? {
                return Ok(Some(now));
            }
            let Mode::Lockstep { sub, .. } = &self.mode else {
                unreachable!()
            };
            if !bus.wait_any(&[sub], Duration::from_millis(200))? {
                return Ok(None);
            }
        }
    }

    /// Drains the clock topic; the newest tick of this stage for a step not yet done
    /// becomes the turn; ticks of steps already done are acknowledged again (the
    /// conductor repeats a tick it has no answer to).
    fn take_turn(&mut self) -> Result<Option<u64>, IpcError> {
        let Mode::Lockstep {
            stage,
            sub,
            ack,
            now_ns,
            issued_ns,
            turn,
            done,
        } = &mut self.mode
        else {
            return Ok(None);
        };
        if turn.is_some() {
            return Ok(Some(*now_ns));
        }
        let mut reack = None;
        while let Some(c) = sub.try_recv()? {
            if c.stage != *stage {
                continue;
            }
            if done.is_some_and(|d| c.step <= d) {
                reack = Some(c.step);
            } else {
                *turn = Some(c.step);
                *now_ns = c.now_ns;
                *issued_ns = c.issued_ns;
            }
        }
        if turn.is_none()
            && let Some(step) = reack
        {
            ack.publish(|a| {
                *a = LockstepAck {
                    step,
                    stage: *stage,
                    pid: std::process::id(),
                }
            })?;
        }
        Ok(turn.map(|_| *now_ns))
    }

    /// In lock-step, when the conductor issued the current turn (the machine's monotonic
    /// clock): samples published before it are of earlier turns. 0 outside lock-step.
    pub fn turn_issued_ns(&self) -> u64 {
        match &self.mode {
            Mode::Lockstep { issued_ns, .. } => *issued_ns,
            _ => 0,
        }
    }

    /// Ends the current turn: everything it published is out, the conductor may go on.
    /// Does nothing outside lock-step or without a turn.
    pub fn done(&mut self) -> Result<(), IpcError> {
        if let Mode::Lockstep {
            stage,
            ack,
            turn,
            done,
            ..
        } = &mut self.mode
            && let Some(step) = turn.take()
        {
            ack.publish(|a| {
                *a = LockstepAck {
                    step,
                    stage: *stage,
                    pid: std::process::id(),
                }
            })?;
            *done = Some(step);
        }
        Ok(())
    }
}

/// A timer on the mission clock: due every `period_ns`, catching up without bursts
/// (a late tick does not make the next come early).
#[derive(Debug, Clone, Copy)]
pub struct Every {
    period_ns: u64,
    next_ns: u64,
}

impl Every {
    pub fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            next_ns: 0,
        }
    }

    pub fn hz(rate: f64) -> Self {
        Self::new((1e9 / rate) as u64)
    }

    /// Whether the timer is due at `now_ns`; if so it is re-armed for a period later.
    pub fn due(&mut self, now_ns: u64) -> bool {
        if now_ns < self.next_ns {
            return false;
        }
        // On time or a little late: keep the phase. A whole period or more late: restart
        // the phase from now rather than fire a burst to catch up.
        self.next_ns = if now_ns >= self.next_ns + self.period_ns {
            now_ns + self.period_ns
        } else {
            self.next_ns + self.period_ns
        };
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_timer_fires_once_per_period_and_never_bursts() {
        let mut t = Every::new(50);
        assert!(t.due(0));
        assert!(!t.due(49));
        assert!(t.due(50));
        // A little late keeps the phase.
        assert!(t.due(110));
        assert!(t.due(150));
        // Late by three periods: one tick now, then a full period to the next.
        assert!(t.due(400));
        assert!(!t.due(449));
        assert!(t.due(450));
    }
}
