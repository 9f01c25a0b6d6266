//! The failsafe obeyed, and the bridge's own fail-closed holds behind it (no failsafe
//! heard, setpoints stale or outside the fence), sent as the watchdog's.

use super::*;
use sar_interfaces::topics;

impl Bridge {
    pub(super) fn watchdog_over(&mut self) {
        self.watchdog = None;
        self.arbiter.on_watchdog_over();
        self.reports.push(Report::Watchdog(None));
    }

    pub(super) fn failsafe_alive(&self, now_ns: u64) -> bool {
        self.deadlines
            .fresh(topics::FAILSAFE_STATE, self.failsafe_heard_ns, now_ns)
    }

    /// Obeys the failsafe: a new action cancels whatever was queued and is sent at once.
    /// Every state is also its heartbeat.
    pub fn on_failsafe(&mut self, fs: &FailsafeState, now_ns: u64) {
        self.failsafe_heard_ns = Some(now_ns);
        if self.watchdog.as_deref() == Some(FAILSAFE_SILENT) {
            self.watchdog_over();
        }
        // A warning is the failsafe's to tell; it does not touch the vehicle.
        let action = if fs.action.overrides_planner() {
            fs.action
        } else {
            FailsafeAction::None
        };
        self.arbiter.on_failsafe(action);
        self.sync_control();
        if action == self.failsafe_applied {
            return;
        }
        self.failsafe_applied = action;
        let kind = match action {
            FailsafeAction::None | FailsafeAction::Warn => return,
            FailsafeAction::Hold => CommandKind::Hold,
            FailsafeAction::ReturnToLaunch => CommandKind::ReturnToLaunch,
            FailsafeAction::Land => CommandKind::Land,
        };
        self.reports.push(Report::Failsafe(action));
        self.submit_override(kind, CommandSource::Failsafe, now_ns);
    }

    /// A command of the failsafe or the watchdog: whatever was queued is cancelled, the
    /// stream stops, it goes now.
    pub(super) fn submit_override(&mut self, kind: CommandKind, source: CommandSource, now_ns: u64) {
        for done in self.commands.clear(now_ns) {
            self.finish(done);
        }
        self.stop_offboard(now_ns);
        self.on_command(
            VehicleCommand {
                stamp_ns: now_ns,
                sequence: 0,
                kind,
                source,
                altitude_m: 0.0,
            },
            now_ns,
        );
    }

    /// The bridge's own fail-closed rules, a second line behind the failsafe. They guard
    /// the stack's own driving only: in any mode but offboard PX4 or a pilot flies (a
    /// return or landing under way is not replaced by a Hold).
    pub(super) fn watchdogs(&mut self, now_ns: u64) {
        let s = &self.vehicle.state;
        if !s.armed
            || s.flight_mode != FlightMode::Offboard
            || self.failsafe_applied.overrides_planner()
            || self.watchdog.is_some()
        {
            return;
        }
        let why = if !self.failsafe_alive(now_ns) {
            // Before the first state, count from the bridge's start.
            let since = self.failsafe_heard_ns.or(self.boot_ns).unwrap_or(now_ns);
            (!self.deadlines.fresh(topics::FAILSAFE_STATE, Some(since), now_ns)).then_some(FAILSAFE_SILENT)
        } else {
            None
        };
        let stale = matches!(self.offboard, Offboard::Active | Offboard::Requested)
            && !self
                .deadlines
                .fresh(topics::SETPOINT, Some(self.setpoint_ns), now_ns);
        let outside = self.fence_refused_ns.is_some_and(|t| t > self.setpoint_ns);
        let why = why.or(stale.then_some(if outside {
            SETPOINTS_OUTSIDE
        } else {
            SETPOINTS_STALE
        }));
        if let Some(why) = why {
            tracing::error!(t_s = now_ns as f64 / 1e9, "holding: {why}");
            self.watchdog = Some(why.to_string());
            self.reports.push(Report::Watchdog(Some(why.to_string())));
            self.submit_override(CommandKind::Hold, CommandSource::Watchdog, now_ns);
        }
    }
}
