//! The MAVLink command protocol: one COMMAND_LONG in flight at a time, each waiting for
//! its COMMAND_ACK, resent (with `confirmation` counting up) after a timeout, and given
//! up after the retries. IN_PROGRESS extends the wait. Pure: time is passed in.
//!
//! Invariant: every submitted command ends in exactly one [`Finished`] report.

use mavlink::dialects::common::{COMMAND_ACK_DATA, COMMAND_LONG_DATA, MavCmd, MavResult};
use sar_interfaces::messages::{CommandOutcome, CommandResult, VehicleCommand};
use std::collections::VecDeque;

/// A command to send: the bus request it came from and the MAVLink it became.
#[derive(Debug, Clone)]
pub struct Outgoing {
    pub request: VehicleCommand,
    pub command: MavCmd,
    pub params: [f32; 7],
}

#[derive(Debug, Clone)]
struct InFlight {
    out: Outgoing,
    attempts: u8,
    deadline_ns: u64,
    /// When its first attempt went out.
    sent_ns: u64,
}

/// How a command ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Finished {
    pub result: CommandResult,
    pub command: MavCmd,
    /// When its first attempt went out; `None`: never sent.
    pub sent_ns: Option<u64>,
}

#[derive(Debug)]
pub struct CommandQueue {
    queue: VecDeque<Outgoing>,
    in_flight: Option<InFlight>,
    timeout_ns: u64,
    retries: u8,
    target_system: u8,
    target_component: u8,
}

impl CommandQueue {
    pub fn new(timeout_s: f64, retries: u32, target_system: u8, target_component: u8) -> Self {
        Self {
            queue: VecDeque::new(),
            in_flight: None,
            timeout_ns: (timeout_s * 1e9) as u64,
            retries: retries.min(20) as u8,
            target_system,
            target_component,
        }
    }

    pub fn submit(&mut self, out: Outgoing) {
        self.queue.push_back(out);
    }

    /// Drops every queued and in-flight command (a failsafe takes over); each is reported
    /// as superseded.
    pub fn clear(&mut self, now_ns: u64) -> Vec<Finished> {
        self.in_flight
            .take()
            .map(|f| (f.out, f.attempts, Some(f.sent_ns)))
            .into_iter()
            .chain(self.queue.drain(..).map(|o| (o, 0, None)))
            .map(|(out, attempts, sent)| {
                let mut done = finished(&out, CommandOutcome::Superseded, 255, attempts, now_ns);
                done.sent_ns = sent;
                done
            })
            .collect()
    }

    pub fn busy(&self) -> bool {
        self.in_flight.is_some() || !self.queue.is_empty()
    }

    /// What to send now (a first attempt or a retry) and what finished by timing out.
    pub fn poll(&mut self, now_ns: u64) -> (Option<COMMAND_LONG_DATA>, Option<Finished>) {
        if let Some(f) = &mut self.in_flight {
            if now_ns < f.deadline_ns {
                return (None, None);
            }
            if f.attempts > self.retries {
                let f = self.in_flight.take().unwrap();
                let mut done = finished(&f.out, CommandOutcome::TimedOut, 255, f.attempts, now_ns);
                done.sent_ns = Some(f.sent_ns);
                return (self.start_next(now_ns), Some(done));
            }
            f.attempts += 1;
            f.deadline_ns = now_ns + self.timeout_ns;
            let confirmation = f.attempts - 1;
            let out = f.out.clone();
            return (Some(self.long(&out, confirmation)), None);
        }
        (self.start_next(now_ns), None)
    }

    fn start_next(&mut self, now_ns: u64) -> Option<COMMAND_LONG_DATA> {
        let out = self.queue.pop_front()?;
        let msg = self.long(&out, 0);
        self.in_flight = Some(InFlight {
            out,
            attempts: 1,
            deadline_ns: now_ns + self.timeout_ns,
            sent_ns: now_ns,
        });
        Some(msg)
    }

    fn long(&self, out: &Outgoing, confirmation: u8) -> COMMAND_LONG_DATA {
        let p = out.params;
        COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command: out.command,
            target_system: self.target_system,
            target_component: self.target_component,
            confirmation,
        }
    }

    /// Handles an acknowledgement (from the locked autopilot: the caller checked the
    /// sender); returns the finished command when it answers the one in flight. The
    /// dialect as built carries no target in COMMAND_ACK, so the command id is the match:
    /// one command in flight at a time makes it unambiguous but for a late answer to an
    /// earlier attempt of the same command, which answers the same question.
    pub fn on_ack(&mut self, ack: &COMMAND_ACK_DATA, now_ns: u64) -> Option<Finished> {
        let f = self.in_flight.as_mut()?;
        if ack.command != f.out.command {
            return None;
        }
        let outcome = match ack.result {
            MavResult::MAV_RESULT_ACCEPTED => CommandOutcome::Accepted,
            MavResult::MAV_RESULT_IN_PROGRESS => {
                f.deadline_ns = now_ns + self.timeout_ns * 4;
                return None;
            }
            _ => CommandOutcome::Refused,
        };
        let f = self.in_flight.take().unwrap();
        let mut done = finished(&f.out, outcome, ack.result as u8, f.attempts, now_ns);
        done.sent_ns = Some(f.sent_ns);
        Some(done)
    }
}

fn finished(out: &Outgoing, outcome: CommandOutcome, mav_result: u8, attempts: u8, now_ns: u64) -> Finished {
    Finished {
        command: out.command,
        result: CommandResult {
            stamp_ns: now_ns,
            sequence: out.request.sequence,
            kind: out.request.kind,
            source: out.request.source,
            outcome,
            mav_result,
            attempts,
            reason: Default::default(),
        },
        sent_ns: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::messages::CommandKind;

    const MS: u64 = 1_000_000;

    fn arm(seq: u64) -> Outgoing {
        Outgoing {
            request: VehicleCommand {
                sequence: seq,
                kind: CommandKind::Arm,
                ..Default::default()
            },
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            params: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        }
    }

    fn ack(result: MavResult) -> COMMAND_ACK_DATA {
        COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result,
        }
    }

    #[test]
    fn accepted_on_first_ack() {
        let mut q = CommandQueue::new(0.5, 3, 1, 1);
        q.submit(arm(7));
        let (sent, _) = q.poll(0);
        let sent = sent.unwrap();
        assert_eq!((sent.target_system, sent.confirmation, sent.param1), (1, 0, 1.0));
        let done = q.on_ack(&ack(MavResult::MAV_RESULT_ACCEPTED), 10 * MS).unwrap();
        assert_eq!(done.result.outcome, CommandOutcome::Accepted);
        assert_eq!((done.result.sequence, done.result.attempts), (7, 1));
        assert!(!q.busy());
    }

    #[test]
    fn retries_with_rising_confirmation_then_times_out() {
        let mut q = CommandQueue::new(0.5, 2, 1, 1);
        q.submit(arm(1));
        assert_eq!(q.poll(0).0.unwrap().confirmation, 0);
        assert!(q.poll(400 * MS).0.is_none(), "not yet");
        assert_eq!(q.poll(500 * MS).0.unwrap().confirmation, 1);
        assert_eq!(q.poll(1000 * MS).0.unwrap().confirmation, 2);
        let (sent, done) = q.poll(1500 * MS);
        assert!(sent.is_none());
        let done = done.unwrap();
        assert_eq!(done.result.outcome, CommandOutcome::TimedOut);
        assert_eq!(done.result.attempts, 3);
    }

    #[test]
    fn a_refusal_is_reported_with_the_mavlink_result() {
        let mut q = CommandQueue::new(0.5, 3, 1, 1);
        q.submit(arm(1));
        q.submit(arm(2));
        q.poll(0);
        // An ack for another command is not ours.
        let other = COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_NAV_LAND,
            result: MavResult::MAV_RESULT_DENIED,
        };
        assert!(q.on_ack(&other, MS).is_none());
        assert!(q.on_ack(&ack(MavResult::MAV_RESULT_IN_PROGRESS), MS).is_none());
        let done = q.on_ack(&ack(MavResult::MAV_RESULT_DENIED), 2 * MS).unwrap();
        assert_eq!(done.result.outcome, CommandOutcome::Refused);
        assert_eq!(done.result.mav_result, MavResult::MAV_RESULT_DENIED as u8);
        // The next command goes out on the next poll.
        assert!(q.poll(3 * MS).0.is_some());
        let cleared = q.clear(4 * MS);
        assert_eq!(cleared.len(), 1);
        assert_eq!(cleared[0].result.outcome, CommandOutcome::Superseded);
    }
}
