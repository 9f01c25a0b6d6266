//! Who may command what, written once: the bridge enforces it on every command it sends
//! to PX4; the telemetry checks ground commands with it before they reach the bus, so a
//! ground station hears the same refusal the bridge would give.
//!
//! Invariant: the failsafe (and the bridge's watchdog) outrank everyone. Nobody else
//! takes control (arm, take off, offboard, resume) while one of them holds the vehicle or
//! while no failsafe is running, and nobody replaces the failsafe's action by a milder one
//! (a Hold over its Land would stop a landing on a flat battery).

use crate::messages::{CommandKind, CommandSource, FailsafeAction};

/// What outranks an ordinary command now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Authority<'a> {
    /// The failsafe's action in force.
    pub failsafe: FailsafeAction,
    /// The bridge's own hold, and why.
    pub watchdog: Option<&'a str>,
    /// A failsafe is running (its state heard within `failsafe_heartbeat_s`).
    pub failsafe_alive: bool,
}

impl Authority<'_> {
    /// Nothing outranks anyone: no failsafe action, no watchdog, a live failsafe.
    pub const CLEAR: Authority<'static> = Authority {
        failsafe: FailsafeAction::None,
        watchdog: None,
        failsafe_alive: true,
    };

    /// Whether `source` may send `kind` now; `Err` says why not.
    pub fn permits(&self, source: CommandSource, kind: CommandKind) -> Result<(), String> {
        if matches!(source, CommandSource::Failsafe | CommandSource::Watchdog) {
            return Ok(());
        }
        let takes_control = matches!(
            kind,
            CommandKind::Arm | CommandKind::Takeoff | CommandKind::StartOffboard
        );
        if takes_control {
            if self.failsafe.overrides_planner() {
                return Err(format!("failsafe {:?} is in force", self.failsafe));
            }
            if let Some(w) = self.watchdog {
                return Err(format!("the bridge holds: {w}"));
            }
            if !self.failsafe_alive {
                return Err("no failsafe is running (no failsafe state heard)".into());
            }
        }
        match self.failsafe.forbids(kind) {
            Some(why) => Err(why),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use CommandKind::*;

    const ALL: [CommandKind; 7] = [Arm, Disarm, Takeoff, StartOffboard, Hold, ReturnToLaunch, Land];

    fn permitted(a: Authority, source: CommandSource) -> Vec<CommandKind> {
        ALL.into_iter()
            .filter(|k| a.permits(source, *k).is_ok())
            .collect()
    }

    #[test]
    fn the_failsafe_outranks_everyone_and_nobody_softens_its_action() {
        let under = |failsafe| Authority {
            failsafe,
            ..Authority::CLEAR
        };
        for source in [
            CommandSource::Planner,
            CommandSource::Operator,
            CommandSource::Ground,
        ] {
            assert_eq!(permitted(Authority::CLEAR, source), ALL.to_vec());
            assert_eq!(
                permitted(under(FailsafeAction::Hold), source),
                [Disarm, Hold, ReturnToLaunch, Land]
            );
            assert_eq!(
                permitted(under(FailsafeAction::ReturnToLaunch), source),
                [Disarm, ReturnToLaunch, Land]
            );
            assert_eq!(permitted(under(FailsafeAction::Land), source), [Disarm, Land]);
        }
        for source in [CommandSource::Failsafe, CommandSource::Watchdog] {
            assert_eq!(permitted(under(FailsafeAction::Land), source), ALL.to_vec());
        }
    }

    #[test]
    fn a_watchdog_hold_or_a_dead_failsafe_lets_nobody_take_control() {
        let held = Authority {
            watchdog: Some("the planner's setpoints stopped"),
            ..Authority::CLEAR
        };
        let err = held.permits(CommandSource::Planner, StartOffboard).unwrap_err();
        assert!(err.contains("setpoints stopped"), "{err}");
        assert_eq!(
            permitted(held, CommandSource::Operator),
            [Disarm, Hold, ReturnToLaunch, Land]
        );
        let dead = Authority {
            failsafe_alive: false,
            ..Authority::CLEAR
        };
        assert!(
            dead.permits(CommandSource::Planner, Arm)
                .unwrap_err()
                .contains("no failsafe")
        );
        assert!(dead.permits(CommandSource::Operator, Land).is_ok());
    }
}
