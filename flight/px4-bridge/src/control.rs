//! Who holds the vehicle, as the bridge alone can tell: it sends every command (and knows
//! who asked) and hears every mode PX4 reports. The answer, a [`ControlState`], goes out
//! with every vehicle state; the planner takes the vehicle back only on its holder's
//! release, never by guessing from modes and timing.
//!
//! Invariant: a mode change is the stack's only when a command the stack sent asked for
//! that mode (or it is PX4 carrying such a command on: a takeoff ending in Hold, a return
//! landing); any other change belongs to the pilot, or to PX4 when PX4 said it failed
//! safe or the stack's stream could not reach it.

use sar_interfaces::messages::{
    CommandKind, CommandOutcome, CommandResult, CommandSource, ControlHolder, ControlState, FailsafeAction,
    FlightMode, static_str,
};

/// A mode command is matched to the mode PX4 reports for this long after it was sent.
const COMMAND_MATCH_NS: u64 = 5_000_000_000;
/// A PX4 text saying it failed safe names PX4 as the author of a mode change this recent.
const PX4_TEXT_NS: u64 = 3_000_000_000;

fn holder_of(source: CommandSource) -> ControlHolder {
    match source {
        CommandSource::Planner => ControlHolder::Planner,
        CommandSource::Failsafe => ControlHolder::Failsafe,
        CommandSource::Watchdog => ControlHolder::Watchdog,
        CommandSource::Operator | CommandSource::Ground | CommandSource::Supervisor => {
            ControlHolder::Operator
        }
    }
}

/// The mode a command asks PX4 for; `None` for those that change no mode.
fn mode_asked(kind: CommandKind) -> Option<FlightMode> {
    match kind {
        CommandKind::Takeoff => Some(FlightMode::Takeoff),
        CommandKind::StartOffboard => Some(FlightMode::Offboard),
        CommandKind::Hold => Some(FlightMode::Hold),
        CommandKind::ReturnToLaunch => Some(FlightMode::ReturnToLaunch),
        CommandKind::Land => Some(FlightMode::Land),
        CommandKind::Arm | CommandKind::Disarm => None,
    }
}

/// PX4 going on with what it was told: a takeoff ends in Hold, a return lands.
fn carries_on(from: FlightMode, to: FlightMode) -> bool {
    matches!(
        (from, to),
        (FlightMode::Takeoff, FlightMode::Hold) | (FlightMode::ReturnToLaunch, FlightMode::Land)
    )
}

#[derive(Debug, Default)]
pub struct Arbiter {
    state: ControlState,
    /// Mode commands sent and not refused: who, the mode asked for, when sent.
    sent: Vec<(ControlHolder, FlightMode, u64)>,
    /// The mode PX4 last reported (`Unknown` before the first heartbeat).
    mode: FlightMode,
    /// When PX4 last said it failed safe ("Failsafe activated: ...").
    px4_failsafe_ns: Option<u64>,
}

impl Arbiter {
    pub fn state(&self) -> ControlState {
        self.state
    }

    fn hand_to(&mut self, holder: ControlHolder, reason: &str, now_ns: u64) {
        if self.state.holder != holder || self.state.released {
            tracing::info!(
                ?holder,
                "the vehicle is held by {holder:?}{}",
                if reason.is_empty() {
                    String::new()
                } else {
                    format!(": {reason}")
                }
            );
        }
        self.state = ControlState {
            holder,
            action: if holder == ControlHolder::Failsafe {
                self.state.action
            } else {
                FailsafeAction::None
            },
            released: false,
            probing: self.state.probing,
            since_ns: now_ns,
            reason: static_str(reason),
        };
    }

    /// A command handed to PX4 (a first attempt).
    pub fn on_sent(&mut self, source: CommandSource, kind: CommandKind, now_ns: u64) {
        if let Some(mode) = mode_asked(kind) {
            self.sent
                .retain(|(_, _, t)| now_ns.saturating_sub(*t) <= COMMAND_MATCH_NS);
            self.sent.push((holder_of(source), mode, now_ns));
        }
    }

    /// PX4's answer to a command: an accepted one hands the vehicle to whoever sent it.
    pub fn on_result(&mut self, r: &CommandResult, action: FailsafeAction) {
        let Some(mode) = mode_asked(r.kind) else {
            return;
        };
        let holder = holder_of(r.source);
        if r.outcome != CommandOutcome::Accepted {
            self.sent.retain(|(h, m, _)| !(*h == holder && *m == mode));
            return;
        }
        if holder == ControlHolder::Failsafe {
            self.state.action = action;
        }
        self.hand_to(holder, "", r.stamp_ns);
    }

    /// A text from PX4: one saying it failed safe names PX4 as the author of what follows.
    pub fn on_text(&mut self, text: &str, now_ns: u64) {
        if text.to_ascii_lowercase().contains("failsafe activated") {
            self.px4_failsafe_ns = Some(now_ns);
        }
    }

    /// The failsafe's action in force: when it ends, a vehicle the failsafe holds is
    /// released (it stays in its mode until the mission takes it).
    pub fn on_failsafe(&mut self, action: FailsafeAction) {
        if self.state.holder == ControlHolder::Failsafe {
            self.state.released = !action.overrides_planner();
            if !self.state.released {
                self.state.action = action;
            }
        }
    }

    /// The bridge's own hold ended.
    pub fn on_watchdog_over(&mut self) {
        if self.state.holder == ControlHolder::Watchdog {
            self.state.released = true;
        }
    }

    /// Whether the bridge streams on after PX4 left offboard unasked (see `ControlState`).
    pub fn set_probing(&mut self, probing: bool) {
        self.state.probing = probing;
    }

    /// The mode and arming PX4 reports now.
    pub fn on_mode(&mut self, mode: FlightMode, armed: bool, in_air: bool, now_ns: u64) {
        let from = std::mem::replace(&mut self.mode, mode);
        if !armed && !in_air {
            if self.state.holder != ControlHolder::Nobody {
                self.hand_to(ControlHolder::Nobody, "disarmed on the ground", now_ns);
            }
            self.sent.clear();
            return;
        }
        if from == mode {
            return;
        }
        let asked = self
            .sent
            .iter()
            .rposition(|(_, m, t)| *m == mode && now_ns.saturating_sub(*t) <= COMMAND_MATCH_NS);
        if let Some(i) = asked {
            // A restarted bridge's first command (the failsafe's Hold, sent before PX4's
            // first heartbeat) makes the mode it then hears that command's too.
            let (holder, _, _) = self.sent.remove(i);
            if self.state.holder != holder {
                self.hand_to(holder, "", now_ns);
            }
            return;
        }
        if from == FlightMode::Unknown {
            // The bridge (re)started with the vehicle armed: flying offboard, the stack's
            // stream carries on; in any other mode nobody here knows who chose it.
            let (holder, why) = if mode == FlightMode::Offboard {
                (ControlHolder::Planner, String::new())
            } else {
                (ControlHolder::Px4, format!("found flying in {mode:?}"))
            };
            self.hand_to(holder, &why, now_ns);
            return;
        }
        if carries_on(from, mode) {
            return;
        }
        if mode == FlightMode::Offboard && self.state.probing {
            // PX4's offboard-loss fallback ended on the stack's stream: it is back in the
            // mode the stack had it in.
            self.hand_to(
                ControlHolder::Planner,
                "PX4 back in offboard on the stack's stream",
                now_ns,
            );
            return;
        }
        let px4_said = self
            .px4_failsafe_ns
            .is_some_and(|t| now_ns.saturating_sub(t) <= PX4_TEXT_NS);
        if px4_said {
            self.hand_to(
                ControlHolder::Px4,
                &format!("PX4 failed safe to {mode:?}"),
                now_ns,
            );
        } else {
            self.hand_to(
                ControlHolder::Pilot,
                &format!("switched to {mode:?} by the pilot or a ground station"),
                now_ns,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn accepted(kind: CommandKind, source: CommandSource, t: u64) -> CommandResult {
        CommandResult {
            stamp_ns: t,
            kind,
            source,
            outcome: CommandOutcome::Accepted,
            ..Default::default()
        }
    }

    /// Sends `kind` from `source`, PX4 accepts it and reports `mode`.
    fn commanded(a: &mut Arbiter, kind: CommandKind, source: CommandSource, mode: FlightMode, t: u64) {
        a.on_sent(source, kind, t);
        a.on_result(&accepted(kind, source, t), FailsafeAction::Hold);
        a.on_mode(mode, true, true, t + S / 10);
    }

    fn flying_offboard() -> Arbiter {
        let mut a = Arbiter::default();
        a.on_mode(FlightMode::Hold, false, false, 0);
        commanded(
            &mut a,
            CommandKind::Takeoff,
            CommandSource::Planner,
            FlightMode::Takeoff,
            S,
        );
        a.on_mode(FlightMode::Hold, true, true, 10 * S);
        commanded(
            &mut a,
            CommandKind::StartOffboard,
            CommandSource::Planner,
            FlightMode::Offboard,
            11 * S,
        );
        a
    }

    #[test]
    fn the_launch_and_its_takeoff_hold_are_the_planners() {
        let a = flying_offboard();
        assert_eq!(a.state().holder, ControlHolder::Planner);
    }

    #[test]
    fn a_mode_change_nobody_in_the_stack_asked_for_is_the_pilots_or_px4s() {
        let mut a = flying_offboard();
        a.on_mode(FlightMode::ReturnToLaunch, true, true, 20 * S);
        assert_eq!(a.state().holder, ControlHolder::Pilot);
        let mut a = flying_offboard();
        a.on_text(
            "Failsafe activated: no connection to ground control station",
            20 * S,
        );
        a.on_mode(FlightMode::ReturnToLaunch, true, true, 20 * S + S / 2);
        assert_eq!(a.state().holder, ControlHolder::Px4);
        // PX4's return landing is still the pilot's choice.
        a.on_mode(FlightMode::Land, true, true, 60 * S);
        assert_eq!(a.state().holder, ControlHolder::Px4);
        a.on_mode(FlightMode::Hold, false, false, 90 * S);
        assert_eq!(a.state().holder, ControlHolder::Nobody);
    }

    /// Flying offboard, then the failsafe's Hold accepted and flown at 20 s.
    fn failsafe_holding() -> Arbiter {
        let mut a = flying_offboard();
        commanded(
            &mut a,
            CommandKind::Hold,
            CommandSource::Failsafe,
            FlightMode::Hold,
            20 * S,
        );
        a
    }

    #[test]
    fn the_failsafes_hold_is_released_when_it_lets_go_and_a_pilot_takes_it_over() {
        let mut a = failsafe_holding();
        assert_eq!(a.state().holder, ControlHolder::Failsafe);
        assert_eq!(a.state().action, FailsafeAction::Hold);
        assert!(!a.state().released);
        // The pilot switches during the Hold: his, and the failsafe's release is not.
        a.on_mode(FlightMode::ReturnToLaunch, true, true, 22 * S);
        a.on_failsafe(FailsafeAction::None);
        assert_eq!(a.state().holder, ControlHolder::Pilot);
        assert!(!a.state().released);
        let mut a = failsafe_holding();
        a.on_failsafe(FailsafeAction::None);
        assert_eq!(a.state().holder, ControlHolder::Failsafe);
        assert!(a.state().released);
    }

    #[test]
    fn a_mode_heard_before_its_command_was_acknowledged_is_still_the_commands() {
        let mut a = flying_offboard();
        a.on_sent(CommandSource::Watchdog, CommandKind::Hold, 20 * S);
        a.on_mode(FlightMode::Hold, true, true, 20 * S + 1);
        assert_eq!(a.state().holder, ControlHolder::Watchdog);
        a.on_watchdog_over();
        assert!(a.state().released);
    }

    #[test]
    fn a_restarted_bridge_knows_offboard_is_the_stacks_and_any_other_mode_is_not() {
        let mut a = Arbiter::default();
        a.on_mode(FlightMode::Offboard, true, true, S);
        assert_eq!(a.state().holder, ControlHolder::Planner);
        let mut a = Arbiter::default();
        a.on_mode(FlightMode::Hold, true, true, S);
        assert_eq!(a.state().holder, ControlHolder::Px4);
        // PX4 back in offboard on the probing stream: its fallback ended.
        a.set_probing(true);
        a.on_mode(FlightMode::Offboard, true, true, 2 * S);
        assert_eq!(a.state().holder, ControlHolder::Planner);
    }

    /// Seen on a real PX4: the restarted bridge took 0.9 s, the failsafe held for the
    /// unheard vehicle meanwhile, and the new bridge sent that Hold before PX4's first
    /// heartbeat. The Hold it then hears is the failsafe's, not a mode of unknown origin
    /// (which left the planner paused for good).
    #[test]
    fn a_restarted_bridges_first_command_owns_the_mode_it_then_hears() {
        let mut a = Arbiter::default();
        a.on_sent(CommandSource::Failsafe, CommandKind::Hold, S);
        a.on_mode(FlightMode::Hold, true, true, S + S / 2);
        assert_eq!(a.state().holder, ControlHolder::Failsafe);
        a.on_failsafe(FailsafeAction::None);
        assert!(a.state().released);
    }
}
