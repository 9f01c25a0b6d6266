//! Whether the mission drives the vehicle, decided from one message: the bridge's
//! [`ControlState`] (who holds the vehicle) and the operator's pause and resume. One state,
//! one transition function, no timing windows.
//!
//! Invariant: the mission takes the vehicle back by itself only from a holder that was the
//! stack's own safety net (the failsafe, the bridge's watchdog) and only once that holder
//! released it, or when PX4 returns to offboard by itself. What a pilot, an operator or PX4
//! took only an operator's resume gives back (PX4's user takeover, kept apart from the
//! failsafe's action, as in PX4's failsafe framework).

use sar_interfaces::messages::{ControlHolder, ControlState, FlightMode};

/// How long PX4 may take to report offboard after the planner asked for it.
pub const OFFBOARD_GRACE_NS: u64 = 5_000_000_000;

#[derive(Debug, Clone, PartialEq)]
pub enum Control {
    /// The mission drives: launch, sweep, ROIs, return.
    Driving,
    /// Someone else holds the vehicle; when they let go, the mission takes it back only if
    /// `resume_on_release` (it was driving when the stack's safety net took over).
    Yielded {
        to: ControlHolder,
        resume_on_release: bool,
    },
    /// Taking the vehicle back: offboard is asked for (last at `asked_ns`) until PX4 is in
    /// it on the mission's stream. The holder then (whose `since_ns` is `over_ns`) is the
    /// one being taken over; a change of holder after it (a pilot's switch) pauses.
    Resuming { asked_ns: Option<u64>, over_ns: u64 },
    /// Waiting for an operator's resume; `hold` a Hold still to send (an operator's pause).
    Paused { why: String, hold: bool },
}

impl Control {
    /// The next state once the bridge says who holds the vehicle (`mode`: PX4's now), with
    /// a line for the log when it changed.
    pub fn next(&self, cs: &ControlState, mode: FlightMode) -> (Control, Option<String>) {
        use ControlHolder::*;
        let next = match (self, cs.holder) {
            // Only an operator's resume ends a pause.
            (Control::Paused { .. }, _) => self.clone(),
            (_, Planner) if mode == FlightMode::Offboard => Control::Driving,
            // The launch, or PX4 not switched yet; nobody else has it.
            (_, Planner | Nobody) => self.clone(),
            (_, Failsafe | Watchdog) if !cs.released => Control::Yielded {
                to: cs.holder,
                resume_on_release: match self {
                    Control::Driving | Control::Resuming { .. } => true,
                    Control::Yielded {
                        resume_on_release, ..
                    } => *resume_on_release,
                    Control::Paused { .. } => false,
                },
            },
            (
                Control::Yielded {
                    resume_on_release: true,
                    ..
                }
                | Control::Driving,
                Failsafe | Watchdog,
            ) => Control::Resuming {
                asked_ns: None,
                over_ns: cs.since_ns,
            },
            (Control::Resuming { .. }, Failsafe | Watchdog) => self.clone(),
            (Control::Resuming { over_ns, .. }, Operator | Pilot | Px4) if cs.since_ns <= *over_ns => {
                self.clone()
            }
            (Control::Yielded { to, .. }, Failsafe | Watchdog) => Control::Paused {
                why: format!("{to:?} had the vehicle before the stack's hold"),
                hold: false,
            },
            // PX4 streams on for a moment after it left offboard: if it was its own
            // offboard-loss fallback it returns by itself.
            (_, Operator | Pilot | Px4) if cs.probing => Control::Yielded {
                to: cs.holder,
                resume_on_release: false,
            },
            (_, Operator | Pilot | Px4) => Control::Paused {
                why: format!("{:?} has the vehicle: {}", cs.holder, cs.reason),
                hold: false,
            },
        };
        let note = (next != *self).then(|| match &next {
            Control::Driving => format!("driving (PX4 in offboard, the {:?} holds)", cs.holder),
            Control::Yielded {
                to,
                resume_on_release,
            } => format!(
                "{to:?} holds the vehicle: waiting{}",
                if *resume_on_release {
                    ", the mission goes on when it lets go"
                } else {
                    ""
                }
            ),
            Control::Resuming { .. } => format!("the {:?} let go: taking the mission back", cs.holder),
            Control::Paused { why, .. } => format!("paused: {why}; waiting for a resume"),
        });
        (next, note)
    }

    /// An operator's pause: a Hold goes out, and only a resume ends it.
    pub fn pause(&self) -> Option<Control> {
        (!matches!(self, Control::Paused { .. })).then(|| Control::Paused {
            why: "an operator paused".into(),
            hold: true,
        })
    }

    /// An operator's resume, over the holder `cs` names: the mission asks for offboard.
    pub fn resume(&self, cs: &ControlState) -> Result<Control, &'static str> {
        match self {
            Control::Paused { .. } => Ok(Control::Resuming {
                asked_ns: None,
                over_ns: cs.since_ns,
            }),
            _ => Err("not paused"),
        }
    }

    /// Whether the mission streams its setpoints (the bridge primes offboard with them
    /// while it is asked for).
    pub fn drives(&self) -> bool {
        matches!(self, Control::Driving | Control::Resuming { .. })
    }

    /// Whether offboard is to be asked for now.
    pub fn wants_offboard(&self, now_ns: u64) -> bool {
        matches!(self, Control::Resuming { asked_ns, .. }
            if asked_ns.is_none_or(|t| now_ns.saturating_sub(t) > OFFBOARD_GRACE_NS))
    }
}

#[cfg(test)]
mod tests {
    //! Timelines: each step is what the bridge says, and the decision is asserted.
    use super::*;
    use ControlHolder::*;
    use FlightMode::*;
    use sar_interfaces::messages::{FailsafeAction, static_str};

    fn held(holder: ControlHolder) -> ControlState {
        ControlState {
            holder,
            action: if holder == Failsafe {
                FailsafeAction::Hold
            } else {
                FailsafeAction::None
            },
            reason: static_str("switched to it"),
            ..Default::default()
        }
    }

    fn released(holder: ControlHolder) -> ControlState {
        ControlState {
            released: true,
            ..held(holder)
        }
    }

    fn probing(holder: ControlHolder) -> ControlState {
        ControlState {
            probing: true,
            ..held(holder)
        }
    }

    /// Runs a timeline from `Driving`; each step's state is returned.
    fn timeline(steps: &[(ControlState, FlightMode)]) -> Vec<Control> {
        let mut c = Control::Driving;
        steps
            .iter()
            .map(|(cs, mode)| {
                c = c.next(cs, *mode).0;
                c.clone()
            })
            .collect()
    }

    fn paused(c: &Control) -> bool {
        matches!(c, Control::Paused { .. })
    }

    #[test]
    fn a_pilot_during_a_failsafe_hold_keeps_the_vehicle_after_the_failsafe_lets_go() {
        let t = timeline(&[
            (held(Planner), Offboard),
            (held(Failsafe), Hold),
            (held(Pilot), ReturnToLaunch),
            // The failsafe's release is no release of the pilot's return.
            (held(Pilot), ReturnToLaunch),
            (held(Pilot), Land),
        ]);
        assert_eq!(t[0], Control::Driving);
        assert_eq!(
            t[1],
            Control::Yielded {
                to: Failsafe,
                resume_on_release: true
            }
        );
        assert!(t[2..].iter().all(paused), "{t:?}");
        assert!(t.iter().all(|c| !c.wants_offboard(0) || *c == Control::Driving));
    }

    #[test]
    fn a_failsafe_hold_released_gives_the_mission_back_and_a_watchdog_hold_too() {
        for holder in [Failsafe, Watchdog] {
            let t = timeline(&[
                (held(Planner), Offboard),
                (held(holder), Hold),
                (held(holder), Hold),
                (released(holder), Hold),
                (released(holder), Hold),
                (held(Planner), Hold),
                (held(Planner), Offboard),
            ]);
            assert!(matches!(t[1], Control::Yielded { to, resume_on_release: true } if to == holder));
            assert_eq!(
                t[3],
                Control::Resuming {
                    asked_ns: None,
                    over_ns: 0
                }
            );
            assert!(t[3].wants_offboard(0));
            assert_eq!(
                t[4],
                Control::Resuming {
                    asked_ns: None,
                    over_ns: 0
                }
            );
            // Accepted, PX4 not switched yet: still resuming; then driving.
            assert_eq!(
                t[5],
                Control::Resuming {
                    asked_ns: None,
                    over_ns: 0
                }
            );
            assert_eq!(t[6], Control::Driving);
        }
    }

    #[test]
    fn a_pilot_during_a_watchdog_hold_is_kept_too() {
        let t = timeline(&[
            (held(Planner), Offboard),
            (held(Watchdog), Hold),
            (held(Pilot), Position),
            (released(Watchdog), Position),
        ]);
        assert!(paused(&t[2]) && paused(&t[3]), "{t:?}");
    }

    #[test]
    fn px4s_own_return_and_land_are_never_undone() {
        for mode in [ReturnToLaunch, Land] {
            let t = timeline(&[(held(Planner), Offboard), (held(Px4), mode), (held(Px4), Land)]);
            assert!(paused(&t[1]) && paused(&t[2]), "{t:?}");
            assert!(!t[2].wants_offboard(u64::MAX));
        }
    }

    #[test]
    fn px4_back_in_offboard_from_its_fallback_is_driven_on_and_a_pilots_choice_pauses() {
        // The bridge restarted (or a dropout): PX4's offboard-loss Hold, the stream probing.
        let t = timeline(&[
            (held(Planner), Offboard),
            (probing(Px4), Hold),
            (held(Planner), Offboard),
        ]);
        assert!(matches!(
            t[1],
            Control::Yielded {
                to: Px4,
                resume_on_release: false
            }
        ));
        assert_eq!(t[2], Control::Driving);
        // The probe ended with PX4 still in Hold: the pilot's (or PX4's) choice.
        let t = timeline(&[
            (held(Planner), Offboard),
            (probing(Pilot), Hold),
            (held(Pilot), Hold),
        ]);
        assert!(paused(&t[2]), "{t:?}");
        // Once paused, PX4 in offboard again changes nothing: only a resume does.
        let t = timeline(&[
            (held(Planner), Offboard),
            (held(Pilot), Hold),
            (held(Planner), Offboard),
        ]);
        assert!(paused(&t[2]), "{t:?}");
    }

    #[test]
    fn a_restarted_planner_takes_back_the_stacks_hold_and_not_a_pilots() {
        // Its first state is what the bridge knows: it starts from Driving.
        let t = timeline(&[(held(Failsafe), Hold), (released(Failsafe), Hold)]);
        assert_eq!(
            t[1],
            Control::Resuming {
                asked_ns: None,
                over_ns: 0
            }
        );
        let t = timeline(&[(released(Failsafe), Hold)]);
        assert_eq!(
            t[0],
            Control::Resuming {
                asked_ns: None,
                over_ns: 0
            }
        );
        let t = timeline(&[(held(Pilot), Hold), (released(Failsafe), Hold)]);
        assert!(paused(&t[0]) && paused(&t[1]), "{t:?}");
        let t = timeline(&[(held(Planner), Offboard)]);
        assert_eq!(t[0], Control::Driving);
    }

    #[test]
    fn an_operators_pause_holds_until_the_resume_and_the_resume_asks_for_offboard_once_per_grace() {
        let c = Control::Driving.pause().unwrap();
        assert!(matches!(&c, Control::Paused { hold: true, .. }));
        assert!(c.pause().is_none(), "already paused");
        // The Hold goes out as the operator's: the bridge names the operator.
        let (c, _) = c.next(&held(Operator), Hold);
        assert!(paused(&c));
        let c = c.resume(&held(Operator)).unwrap();
        assert!(c.wants_offboard(0));
        // The operator's Hold it overrides stands; a pilot's switch after the resume pauses.
        assert!(matches!(
            c.next(&held(Operator), Hold).0,
            Control::Resuming { .. }
        ));
        let switched = ControlState {
            since_ns: 5,
            ..held(Pilot)
        };
        assert!(paused(&c.next(&switched, Position).0));
        let c = Control::Resuming {
            asked_ns: Some(10),
            over_ns: 0,
        };
        assert!(!c.wants_offboard(10 + OFFBOARD_GRACE_NS));
        assert!(c.wants_offboard(11 + OFFBOARD_GRACE_NS));
        assert_eq!(Control::Driving.resume(&held(Planner)), Err("not paused"));
    }

    #[test]
    fn a_dropout_the_failsafe_holds_through_ends_in_the_mission_and_a_longer_one_in_its_return() {
        // Shorter than the failsafe's timers: PX4's fallback, probed, back in offboard.
        let t = timeline(&[
            (held(Planner), Offboard),
            (probing(Px4), Hold),
            (held(Planner), Offboard),
        ]);
        assert_eq!(t[2], Control::Driving);
        // Longer: the failsafe holds (its Hold sent again when PX4 is heard), lets go.
        let t = timeline(&[
            (held(Planner), Offboard),
            (probing(Px4), Hold),
            (held(Failsafe), Hold),
            (released(Failsafe), Hold),
        ]);
        // PX4's Hold came first, from a link the stack lost: not known to be the stack's.
        assert!(paused(&t[3]), "{t:?}");
        let t = timeline(&[
            (held(Planner), Offboard),
            (held(Failsafe), Hold),
            (released(Failsafe), Hold),
        ]);
        assert_eq!(
            t[2],
            Control::Resuming {
                asked_ns: None,
                over_ns: 0
            }
        );
        // Longer than its return timer: the failsafe's return, never undone.
        let t = timeline(&[
            (held(Planner), Offboard),
            (held(Failsafe), Hold),
            (
                ControlState {
                    action: FailsafeAction::ReturnToLaunch,
                    ..held(Failsafe)
                },
                ReturnToLaunch,
            ),
            (held(Failsafe), Land),
        ]);
        assert!(
            t[1..]
                .iter()
                .all(|c| matches!(c, Control::Yielded { to: Failsafe, .. })),
            "{t:?}"
        );
    }
}
