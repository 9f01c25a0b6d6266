//! The bridge as a pure state machine: fed MAVLink from the autopilot, commands,
//! setpoints and failsafe states from the bus, and the time; it answers with MAVLink to
//! send and reports to publish. `main.rs` only moves bytes and samples.
//!
//! Invariants: while a failsafe action is in force, no planner or operator command that
//! would take control back (arm, take off, offboard) is forwarded, and the offboard stream
//! stops driving the vehicle; offboard is only requested after setpoints have streamed
//! for `offboard_priming_s` (PX4 refuses otherwise). The offboard stream is never the
//! planner's target itself (PX4 would fly to it at MPC_XY_VEL_MAX): it is a point moving
//! there at the planner's speed, sent with its velocity and acceleration as feed-forward. The bridge fails
//! closed: flying offboard with no failsafe state for `failsafe_heartbeat_s`, or streaming
//! a setpoint older than `setpoint_stale_s`, it holds by itself; a setpoint outside the fence
//! is never sent; a failsafe command the autopilot refuses is escalated to Land.

use crate::autopilot::{Admission, AutopilotLock, StreamRequests};
use crate::commands::{CommandQueue, Finished, Outgoing};
use crate::params::{ParamCheck, ParamReport, policy_params};
use crate::rc::MissionSwitch;
use crate::telemetry::{LinkEvent, TelemetryTracker};
use mavlink::MavHeader;
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavType, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use sar_interfaces::Vector;
use sar_interfaces::clock::Every;
use sar_interfaces::config::{FailsafePolicy, Px4BridgeConfig};
use sar_interfaces::geo::Polygon;
use sar_interfaces::messages::{
    AutopilotText, CommandKind, CommandOutcome, CommandResult, CommandSource, FailsafeAction, FailsafeState,
    FlightMode, GroundLink, GroundLinkVia, GroundPeer, LinkStatus, MAX_GROUND_PEERS, Ned, Px4ParamCheck,
    Setpoint, VehicleCommand, static_str,
};
use sar_mavlink::motion::{self, Along};
use sar_mavlink::px4;
use sar_mavlink::timesync::TimeSync;
use std::collections::BTreeMap;

/// Something the bridge wants the rest of the stack (or the log) to know.
#[derive(Debug, Clone, PartialEq)]
pub enum Report {
    Command(CommandResult),
    Link(LinkEvent),
    Param(ParamReport),
    /// A failsafe action was handed to the autopilot.
    Failsafe(FailsafeAction),
    /// The bridge held the vehicle by itself, or let go again (`None`), and why.
    Watchdog(Option<String>),
    /// A failsafe command was refused or unanswered: the next severer one was sent.
    Escalated {
        from: CommandKind,
        to: CommandKind,
    },
    /// A ground station was heard: the ground-link report to publish.
    Ground(GroundLink),
    /// The pilot moved the mission switch up: ask the planner for a start.
    MissionSwitch,
    /// The autopilot said something (STATUSTEXT).
    Text(AutopilotText),
    /// The configured autopilot is not PX4: why it is not flown.
    NotPx4(String),
    /// The set of requested streams that never came changed (bits over
    /// `REQUESTED_STREAMS`).
    StreamsMissing(u32),
}

/// A STATUSTEXT this recent (and at least a warning) is the reason of a refusal...
const REASON_FRESH_NS: u64 = 3_000_000_000;
/// ...and a refusal without one waits this long for it: PX4's mavlink loop sends a
/// command's COMMAND_ACK before its streams, STATUSTEXT among them, so the reason comes
/// just after the refusal.
const REASON_WAIT_NS: u64 = 500_000_000;
/// The ground station's component id (MAV_COMP_ID_MISSIONPLANNER): the relayed heartbeat's.
pub const GROUND_RELAY_COMPONENT: u8 = 190;

const FAILSAFE_SILENT: &str = "no failsafe state heard (is sar-failsafe running?)";
const SETPOINTS_STALE: &str = "the planner's setpoints stopped";
const SETPOINTS_OUTSIDE: &str = "the planner's setpoints are outside the geofence";

#[derive(Debug, Clone, Copy, PartialEq)]
enum Offboard {
    Off,
    /// Streaming setpoints since `since_ns`, to ask for offboard afterwards.
    Priming {
        since_ns: u64,
        request: VehicleCommand,
    },
    /// The mode change was sent; streaming continues.
    Requested,
    Active,
    /// Just started, the autopilot's mode not heard yet: the planner's fresh setpoint, or
    /// else the vehicle's own position, streams meanwhile, so a bridge restarted in flight
    /// keeps PX4 in offboard, holding until the planner speaks (PX4 ignores setpoints in
    /// any other mode). The first heartbeat decides.
    Adopting,
}

pub struct Bridge {
    cfg: Px4BridgeConfig,
    pub telemetry: TelemetryTracker,
    commands: CommandQueue,
    params: ParamCheck,
    setpoint: Option<Setpoint>,
    /// Where to hold when offboard starts before the planner has said anything.
    hold_point: Option<Ned>,
    offboard: Offboard,
    failsafe_applied: FailsafeAction,
    policy: FailsafePolicy,
    fence: Option<Polygon>,
    /// When the failsafe was last heard (its heartbeat).
    failsafe_heard_ns: Option<u64>,
    /// The bridge's own hold, and why: the failsafe is silent or the setpoints are stale.
    watchdog: Option<String>,
    /// When the newest setpoint (or the offboard start) was taken.
    setpoint_ns: u64,
    /// Ground stations heard (MAVLink system id → newest heartbeat).
    ground: BTreeMap<u32, u64>,
    /// The newest ground heartbeat the stack heard by any path (MAVLink or Zenoh).
    ground_heard_ns: Option<u64>,
    next_ground_heartbeat_ns: u64,
    /// The point the offboard stream flies along, and when it was last moved: mission
    /// time, and the autopilot's boot time then (the point moves in the autopilot's time).
    reference: Option<Along>,
    reference_ns: u64,
    reference_boot_ns: Option<u64>,
    /// Refusals waiting for PX4's reason (a STATUSTEXT), with when they give up waiting.
    awaiting_reason: Vec<(u64, CommandResult)>,
    /// A failsafe command that went unanswered while the autopilot was silent.
    resend_when_heard: Option<CommandKind>,
    setpoint_period_ns: u64,
    next_setpoint_ns: u64,
    next_heartbeat_ns: u64,
    boot_ns: Option<u64>,
    reports: Vec<Report>,
    /// Planner setpoints dropped for a non-finite value or a position outside the fence.
    pub refused_setpoints: u64,
    /// When the newest setpoint refused for lying outside the fence came (the stream
    /// then stops for that, not for a silent planner: the hold says so).
    fence_refused_ns: Option<u64>,
    timesync_every: Every,
    mission_switch: MissionSwitch,
    /// Which autopilot is believed.
    pub autopilot: AutopilotLock,
    streams: StreamRequests,
    streams_missing: u32,
    /// The autopilot's last warning or worse, and when: a refusal's likely reason.
    last_warning: Option<(u64, String)>,
}

impl Bridge {
    pub fn new(cfg: Px4BridgeConfig, policy: &FailsafePolicy, fence: Option<Polygon>) -> Self {
        Self {
            telemetry: TelemetryTracker::new(
                cfg.target_system,
                cfg.target_component,
                cfg.link_timeout_s,
                (cfg.timesync_max_rtt_ms * 1e6) as u64,
            ),
            timesync_every: Every::hz(cfg.timesync_hz),
            commands: CommandQueue::new(
                cfg.command_timeout_s,
                cfg.command_retries,
                cfg.target_system,
                cfg.target_component,
            ),
            params: ParamCheck::new(
                policy_params(policy),
                cfg.set_failsafe_params,
                cfg.param_recheck_s,
                cfg.target_system,
                cfg.target_component,
            ),
            setpoint_period_ns: (1e9 / cfg.setpoint_rate_hz) as u64,
            mission_switch: MissionSwitch::new(cfg.mission_switch_channel, cfg.mission_switch_pwm),
            autopilot: AutopilotLock::new(cfg.target_system, cfg.target_component),
            streams: StreamRequests::new(
                cfg.target_system,
                cfg.target_component,
                cfg.mission_switch_channel != 0,
            ),
            streams_missing: 0,
            last_warning: None,
            cfg,
            setpoint: None,
            hold_point: None,
            offboard: Offboard::Adopting,
            failsafe_applied: FailsafeAction::None,
            policy: policy.clone(),
            fence,
            failsafe_heard_ns: None,
            watchdog: None,
            setpoint_ns: 0,
            ground: BTreeMap::new(),
            ground_heard_ns: None,
            next_ground_heartbeat_ns: 0,
            reference: None,
            reference_ns: 0,
            reference_boot_ns: None,
            awaiting_reason: Vec::new(),
            resend_when_heard: None,
            next_setpoint_ns: 0,
            next_heartbeat_ns: 0,
            boot_ns: None,
            reports: Vec::new(),
            refused_setpoints: 0,
            fence_refused_ns: None,
        }
    }

    /// Reports gathered since the last call.
    pub fn take_reports(&mut self) -> Vec<Report> {
        std::mem::take(&mut self.reports)
    }

    /// Where the check of PX4's failsafe parameters stands (for the link report).
    pub fn param_summary(&self) -> (Px4ParamCheck, u32) {
        self.params.summary()
    }

    pub fn offboard_streaming(&self) -> bool {
        !matches!(self.offboard, Offboard::Off | Offboard::Adopting)
    }

    /// Takes one frame from the autopilot link; says what was made of it (main locks a UDP
    /// link to the sender of the frame that took the lock).
    pub fn on_mavlink(&mut self, header: &MavHeader, msg: &MavMessage, now_ns: u64) -> Admission {
        let admission = self.autopilot.admit(header, msg);
        match &admission {
            Admission::Ground => {
                self.on_ground_message(header, msg, now_ns);
                return admission;
            }
            Admission::Dropped => return admission,
            Admission::NotPx4(why) => {
                self.reports.push(Report::NotPx4(why.clone()));
                return admission;
            }
            Admission::Autopilot | Admission::Locked => {}
        }
        if let Some(kind) = self.resend_when_heard.take()
            && (self.failsafe_applied.overrides_planner() || self.watchdog.is_some())
        {
            tracing::warn!("the autopilot is heard again: sending {kind:?} again");
            self.submit_failsafe(kind, now_ns);
        }
        self.streams.on_message(msg, now_ns);
        if let Some(e) = self
            .telemetry
            .apply(header.system_id, header.component_id, msg, now_ns)
        {
            if matches!(e, LinkEvent::Connected | LinkEvent::Recovered) {
                self.streams.on_connected(now_ns);
            }
            self.reports.push(Report::Link(e));
        }
        match msg {
            MavMessage::STATUSTEXT(t) => {
                // PX4 ends a text that has an event beside it with a tab; an empty one is
                // the end of a multi-part message.
                let text = t
                    .text
                    .to_str()
                    .unwrap_or("(not UTF-8)")
                    .trim_end_matches('\0')
                    .trim()
                    .to_string();
                if text.is_empty() {
                    return admission;
                }
                let severity = t.severity as u8;
                // MAV_SEVERITY_WARNING is 4; lower is worse.
                if severity <= 4 {
                    self.last_warning = Some((now_ns, text.clone()));
                    if !self.awaiting_reason.is_empty() {
                        let (_, mut r) = self.awaiting_reason.remove(0);
                        r.reason = static_str(&text);
                        self.reports.push(Report::Command(r));
                    }
                }
                self.reports.push(Report::Text(AutopilotText {
                    stamp_ns: now_ns,
                    severity,
                    text: static_str(&text),
                }));
            }
            MavMessage::COMMAND_ACK(ack) => {
                if let Some(done) = self.commands.on_ack(ack, now_ns) {
                    self.finish(done);
                }
            }
            MavMessage::PARAM_VALUE(v) => {
                if let Some(r) = self.params.on_value(v, now_ns) {
                    self.reports.push(Report::Param(r));
                }
            }
            MavMessage::RC_CHANNELS(rc) if self.mission_switch.on_rc(rc) => {
                self.reports.push(Report::MissionSwitch);
            }
            MavMessage::HEARTBEAT(_) => {
                // PX4 leaves offboard by itself (offboard loss, RC override): follow it.
                let s = &self.telemetry.state;
                let mode = s.flight_mode;
                if self.offboard == Offboard::Active && mode != FlightMode::Offboard {
                    tracing::warn!("autopilot left offboard for {mode:?}");
                    self.offboard = Offboard::Off;
                }
                if self.offboard == Offboard::Adopting {
                    self.offboard = if mode == FlightMode::Offboard && s.armed {
                        tracing::warn!(
                            "the autopilot is flying offboard: carrying on (holding until the planner speaks)"
                        );
                        self.hold_point.get_or_insert(s.position_ned);
                        // The planner has the stale-setpoint limit from now to speak.
                        self.setpoint_ns = self.setpoint_ns.max(now_ns);
                        self.reference = None;
                        Offboard::Active
                    } else {
                        Offboard::Off
                    };
                }
            }
            _ => {}
        }
        admission
    }

    /// A message from the ground station's side (on the GCS forward, or through PX4's
    /// forwarding): its heartbeats are the ground link.
    pub fn on_ground_message(&mut self, header: &MavHeader, msg: &MavMessage, now_ns: u64) {
        if let MavMessage::HEARTBEAT(hb) = msg
            && hb.mavtype == MavType::MAV_TYPE_GCS
        {
            self.on_ground_heartbeat(header.system_id, now_ns);
        }
    }

    fn on_ground_heartbeat(&mut self, system_id: u32, now_ns: u64) {
        if self.ground.len() >= MAX_GROUND_PEERS && !self.ground.contains_key(&system_id) {
            return;
        }
        self.ground.insert(system_id, now_ns);
        self.ground_heard_ns = self.ground_heard_ns.max(Some(now_ns));
        let mut report = GroundLink {
            stamp_ns: now_ns,
            via: GroundLinkVia::Mavlink,
            ..Default::default()
        };
        for (&id, &last_heard_ns) in &self.ground {
            let _ = report.peers.push(GroundPeer { id, last_heard_ns });
        }
        self.reports.push(Report::Ground(report));
    }

    /// A ground-link report from the bus (the telemetry's Zenoh ground stations, or our
    /// own): the stack hears the ground.
    pub fn on_ground_link(&mut self, g: &GroundLink) {
        self.ground_heard_ns = self.ground_heard_ns.max(g.last_heard_ns());
    }

    /// The heartbeat the bridge sends for the ground station while the stack hears one
    /// (`relay_ground_heartbeat`), once a second; to be sent from component
    /// [`GROUND_RELAY_COMPONENT`]. PX4 sends STATUSTEXT only to a link with a ground
    /// station's heartbeat; when the ground is lost the relay stops, so PX4's own
    /// data-link-loss failsafe still fires.
    pub fn ground_heartbeat(&mut self, now_ns: u64) -> Option<MavMessage> {
        let heard = self
            .ground_heard_ns
            .is_some_and(|t| now_ns.saturating_sub(t) as f64 <= self.policy.link_loss_s * 1e9);
        if !self.cfg.relay_ground_heartbeat || !heard || now_ns < self.next_ground_heartbeat_ns {
            return None;
        }
        self.next_ground_heartbeat_ns = now_ns + 1_000_000_000;
        Some(px4::peer_heartbeat(MavType::MAV_TYPE_GCS))
    }

    fn finish(&mut self, done: Finished) {
        let mut r = done.result;
        let mut wait_for_reason = false;
        if r.outcome == CommandOutcome::Refused && r.reason.is_empty() {
            match &self.last_warning {
                Some((at, why)) if r.stamp_ns.saturating_sub(*at) <= REASON_FRESH_NS => {
                    r.reason = static_str(why)
                }
                _ => wait_for_reason = true,
            }
        }
        // No answer while nothing at all comes from the autopilot is a dead link, not a
        // refusal: the command goes again when the autopilot is heard again.
        let link_down = r.outcome == CommandOutcome::TimedOut
            && self.telemetry.silence_ms(r.stamp_ns) as f64 >= self.cfg.command_timeout_s * 1e3;
        if r.source == CommandSource::Failsafe && link_down {
            tracing::warn!(
                "{:?} unanswered: the autopilot is silent; sent again when it is heard",
                r.kind
            );
            self.resend_when_heard = Some(r.kind);
        } else if r.source == CommandSource::Failsafe
            && matches!(r.kind, CommandKind::ReturnToLaunch | CommandKind::Hold)
            && matches!(r.outcome, CommandOutcome::Refused | CommandOutcome::TimedOut)
        {
            // The autopilot cannot return (no home, no position) or hold: land where it is.
            tracing::error!("{:?} {:?} by the autopilot: landing instead", r.kind, r.outcome);
            self.reports.push(Report::Escalated {
                from: r.kind,
                to: CommandKind::Land,
            });
            self.submit_failsafe(CommandKind::Land, r.stamp_ns);
        }
        if r.kind == CommandKind::StartOffboard && matches!(self.offboard, Offboard::Requested) {
            self.offboard = if r.outcome == CommandOutcome::Accepted {
                Offboard::Active
            } else {
                Offboard::Off
            };
        }
        if wait_for_reason {
            self.awaiting_reason.push((r.stamp_ns + REASON_WAIT_NS, r));
        } else {
            self.reports.push(Report::Command(r));
        }
    }

    /// Refusals whose reason did not come in time go out without one.
    fn flush_reasonless(&mut self, now_ns: u64) {
        while self
            .awaiting_reason
            .first()
            .is_some_and(|(until, _)| now_ns >= *until)
        {
            let (_, r) = self.awaiting_reason.remove(0);
            self.reports.push(Report::Command(r));
        }
    }

    /// Takes the planner's newest setpoint; one with a non-finite value is dropped (and
    /// counted): the stream keeps the previous one.
    pub fn on_setpoint(&mut self, sp: Setpoint, now_ns: u64) {
        let p = sp.position;
        if ![p.north, p.east, p.down].iter().all(|v| v.is_finite()) || sp.yaw_rad.is_infinite() {
            self.refused_setpoints += 1;
            tracing::warn!(?p, "setpoint with a non-finite value dropped");
        } else if let Some(f) = &self.fence
            && !f.contains([p.north, p.east])
        {
            self.refused_setpoints += 1;
            self.fence_refused_ns = Some(now_ns);
            tracing::warn!(
                ?p,
                "setpoint {:.1} m outside the geofence dropped",
                f.distance_to_boundary([p.north, p.east])
            );
        } else {
            self.setpoint = Some(sp);
            self.setpoint_ns = now_ns;
            if matches!(
                self.watchdog.as_deref(),
                Some(SETPOINTS_STALE | SETPOINTS_OUTSIDE)
            ) {
                // The planner speaks again; it asks for offboard itself when resumed.
                self.watchdog = None;
                self.reports.push(Report::Watchdog(None));
            }
        }
    }

    /// Ends the offboard stream; an offboard request still priming is answered as
    /// superseded, so whoever asked for it never waits for an answer that cannot come.
    fn stop_offboard(&mut self, now_ns: u64) {
        if let Offboard::Priming { request, .. } = self.offboard {
            self.reports.push(Report::Command(CommandResult {
                stamp_ns: now_ns,
                sequence: request.sequence,
                kind: request.kind,
                source: request.source,
                outcome: CommandOutcome::Superseded,
                mav_result: 255,
                attempts: 0,
                reason: static_str("replaced before it was sent"),
            }));
        }
        self.offboard = Offboard::Off;
        self.reference = None;
    }

    fn refuse(&mut self, cmd: &VehicleCommand, why: &str, now_ns: u64) {
        tracing::warn!("refusing {:?} from {:?}: {why}", cmd.kind, cmd.source);
        self.reports.push(Report::Command(CommandResult {
            stamp_ns: now_ns,
            sequence: cmd.sequence,
            kind: cmd.kind,
            source: cmd.source,
            outcome: CommandOutcome::Refused,
            mav_result: 255,
            attempts: 0,
            reason: static_str(why),
        }));
    }

    pub fn on_command(&mut self, cmd: VehicleCommand, now_ns: u64) {
        let takes_control = matches!(
            cmd.kind,
            CommandKind::Arm | CommandKind::Takeoff | CommandKind::StartOffboard
        );
        if cmd.source != CommandSource::Failsafe && takes_control {
            let why = if self.failsafe_applied.overrides_planner() {
                Some(format!("failsafe {:?} is in force", self.failsafe_applied))
            } else if let Some(w) = &self.watchdog {
                Some(format!("the bridge holds: {w}"))
            } else if !self.failsafe_alive(now_ns) {
                Some("no failsafe is running (no failsafe state heard)".to_string())
            } else {
                None
            };
            if let Some(why) = why {
                self.refuse(&cmd, &why, now_ns);
                return;
            }
        }
        // The failsafe keeps priority: nobody else replaces its action by a milder one
        // (a Hold over its Land would stop a landing on a flat battery).
        if cmd.source != CommandSource::Failsafe
            && let Some(why) = self.failsafe_applied.forbids(cmd.kind)
        {
            self.refuse(&cmd, &why, now_ns);
            return;
        }
        let nan = f32::NAN;
        let (command, params) = match cmd.kind {
            CommandKind::Arm => (
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            CommandKind::Disarm => (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7]),
            CommandKind::Takeoff => {
                let s = &self.telemetry.state;
                if !s.home_valid {
                    self.refuse(&cmd, "the autopilot has not reported home yet", now_ns);
                    return;
                }
                // PX4 takes the takeoff altitude above mean sea level.
                let amsl = (s.home.alt_m + cmd.altitude_m as f64) as f32;
                (MavCmd::MAV_CMD_NAV_TAKEOFF, [nan, 0.0, 0.0, nan, nan, nan, amsl])
            }
            CommandKind::StartOffboard => {
                self.stop_offboard(now_ns);
                self.setpoint_ns = now_ns;
                self.hold_point = Some(self.telemetry.state.position_ned);
                self.offboard = Offboard::Priming {
                    since_ns: now_ns,
                    request: cmd,
                };
                return;
            }
            CommandKind::Hold => {
                self.stop_offboard(now_ns);
                let (main, sub) = px4::encode_mode(FlightMode::Hold);
                (
                    MavCmd::MAV_CMD_DO_SET_MODE,
                    [1.0, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0],
                )
            }
            CommandKind::ReturnToLaunch => {
                self.stop_offboard(now_ns);
                (MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7])
            }
            CommandKind::Land => {
                self.stop_offboard(now_ns);
                (MavCmd::MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, nan, nan, nan, nan])
            }
        };
        self.commands.submit(Outgoing {
            request: cmd,
            command,
            params,
        });
    }

    fn failsafe_alive(&self, now_ns: u64) -> bool {
        self.failsafe_heard_ns
            .is_some_and(|t| now_ns.saturating_sub(t) as f64 <= self.policy.failsafe_heartbeat_s * 1e9)
    }

    /// Obeys the failsafe: a new action cancels whatever was queued and is sent at once.
    /// Every state is also its heartbeat.
    pub fn on_failsafe(&mut self, fs: &FailsafeState, now_ns: u64) {
        self.failsafe_heard_ns = Some(now_ns);
        if self.watchdog.as_deref() == Some(FAILSAFE_SILENT) {
            self.watchdog = None;
            self.reports.push(Report::Watchdog(None));
        }
        // A warning is the failsafe's to tell; it does not touch the vehicle.
        let action = if fs.action.overrides_planner() {
            fs.action
        } else {
            FailsafeAction::None
        };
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
        self.submit_failsafe(kind, now_ns);
    }

    /// A failsafe command: whatever was queued is cancelled, the stream stops, it goes now.
    fn submit_failsafe(&mut self, kind: CommandKind, now_ns: u64) {
        for done in self.commands.clear(now_ns) {
            self.finish(done);
        }
        self.stop_offboard(now_ns);
        self.on_command(
            VehicleCommand {
                stamp_ns: now_ns,
                sequence: 0,
                kind,
                source: CommandSource::Failsafe,
                altitude_m: 0.0,
            },
            now_ns,
        );
    }

    /// The bridge's own fail-closed rules, a second line behind the failsafe. They guard
    /// the stack's own driving only: in any mode but offboard PX4 or a pilot flies (a
    /// return or landing under way is not replaced by a Hold).
    fn watchdogs(&mut self, now_ns: u64) {
        let s = &self.telemetry.state;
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
            (now_ns.saturating_sub(since) as f64 > self.policy.failsafe_heartbeat_s * 1e9)
                .then_some(FAILSAFE_SILENT)
        } else {
            None
        };
        let stale = matches!(self.offboard, Offboard::Active | Offboard::Requested)
            && now_ns.saturating_sub(self.setpoint_ns) as f64 > self.policy.setpoint_stale_s * 1e9;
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
            self.submit_failsafe(CommandKind::Hold, now_ns);
        }
    }

    /// The offboard stream's next message: the reference point moved on toward the
    /// planner's target (or the hold point) at the planner's speed, with its velocity and
    /// acceleration as feed-forward. The point starts from the vehicle, and starts again
    /// from it when the vehicle is found far from it (flown elsewhere meanwhile).
    fn setpoint_message(&mut self, now_ns: u64) -> MavMessage {
        let (target, yaw, speed) = match (&self.setpoint, self.failsafe_applied.overrides_planner()) {
            (Some(sp), false) => (sp.position, sp.yaw_rad, sp.speed_m_s as f64),
            _ => (
                self.hold_point.unwrap_or(self.telemetry.state.position_ned),
                f32::NAN,
                0.0,
            ),
        };
        let speed = if speed > 0.0 {
            speed
        } else {
            self.cfg.offboard_default_speed_m_s
        };
        let s = &self.telemetry.state;
        let (vehicle, v) = (s.position_ned, s.velocity_ned);
        let lead_max = self.cfg.offboard_max_lead_m;
        let far = |r: &Along| r.position.horizontal_distance(&vehicle) > 2.0 * lead_max;
        let boot = self.telemetry.autopilot_boot_ns;
        let mut r = match self.reference.filter(|r| !far(r)) {
            Some(r) => r,
            None => {
                self.reference_ns = now_ns;
                self.reference_boot_ns = boot;
                // Its speed along the way: the vehicle's, toward the target.
                let (dn, de) = (target.north - vehicle.north, target.east - vehicle.east);
                let d = dn.hypot(de);
                let along = if d > 1e-3 {
                    (v.north * dn + v.east * de) / d
                } else {
                    0.0
                };
                Along::new(vehicle, along)
            }
        };
        // The point moves at the planner's speed in the autopilot's own time, the time its
        // physics and its reported velocities are in (a SITL's clock ran at 45 to 99 % of
        // ours here); by the mission clock until the autopilot's stamps come.
        let dt = match (boot, self.reference_boot_ns) {
            (Some(b), Some(b0)) if b >= b0 => b - b0,
            _ => now_ns.saturating_sub(self.reference_ns),
        } as f64
            / 1e9;
        let dt = dt.min(0.25);
        self.reference_ns = now_ns;
        self.reference_boot_ns = boot;
        // Full speed while the vehicle keeps up (PX4 trails the point by a metre or so:
        // its loop and the telemetry's age), slower beyond half the lead limit, stopping
        // (at the acceleration limit) from the limit on.
        let lead = r.position.horizontal_distance(&vehicle);
        let pace = ((lead_max - lead) / (lead_max / 2.0)).clamp(0.0, 1.0);
        let limits = motion::Limits {
            speed_xy: speed,
            climb: 2.0,
            descend: 1.0,
            accel: self.cfg.offboard_accel_m_s2,
        };
        if dt > 0.0 {
            r.step(dt, target, &limits, pace);
        }
        self.reference = Some(r);
        let local = self.telemetry.to_px4_local(&r.position);
        let mut mask = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
        if yaw.is_nan() {
            mask |= PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE;
        }
        let boot = self.boot_ns.unwrap_or(now_ns);
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: (now_ns.saturating_sub(boot) / 1_000_000) as u32,
            x: local.north as f32,
            y: local.east as f32,
            z: local.down as f32,
            vx: r.velocity.north as f32,
            vy: r.velocity.east as f32,
            vz: r.velocity.down as f32,
            afx: r.acceleration.north as f32,
            afy: r.acceleration.east as f32,
            afz: r.acceleration.down as f32,
            yaw: if yaw.is_nan() { 0.0 } else { yaw },
            type_mask: mask,
            target_system: self.cfg.target_system,
            target_component: self.cfg.target_component,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        })
    }

    /// Everything due at monotonic `now_ns`: heartbeat, setpoint stream, command sends and
    /// retries, parameter reads.
    pub fn tick(&mut self, now_ns: u64) -> Vec<MavMessage> {
        self.boot_ns.get_or_insert(now_ns);
        let mut out = Vec::new();
        if now_ns >= self.next_heartbeat_ns {
            out.push(px4::peer_heartbeat(MavType::MAV_TYPE_ONBOARD_CONTROLLER));
            self.next_heartbeat_ns = now_ns + 1_000_000_000;
        }
        if let Some(reply) = self.telemetry.timesync_reply.take() {
            out.push(MavMessage::TIMESYNC(reply));
        }
        if self.telemetry.state.link == LinkStatus::Connected && self.timesync_every.due(now_ns) {
            out.push(MavMessage::TIMESYNC(TimeSync::request(now_ns)));
        }
        if let Some(e) = self.telemetry.tick(now_ns) {
            self.reports.push(Report::Link(e));
        }
        if self.offboard == Offboard::Adopting && self.setpoint.is_none() && self.telemetry.state.home_valid {
            self.hold_point.get_or_insert(self.telemetry.state.position_ned);
        }
        let adopting =
            self.offboard == Offboard::Adopting && (self.setpoint.is_some() || self.hold_point.is_some());
        let streaming = !matches!(self.offboard, Offboard::Off | Offboard::Adopting) || adopting;
        if streaming && now_ns >= self.next_setpoint_ns {
            out.push(self.setpoint_message(now_ns));
            self.next_setpoint_ns = now_ns + self.setpoint_period_ns;
        }
        if let Offboard::Priming { since_ns, request } = self.offboard
            && now_ns.saturating_sub(since_ns) as f64 >= self.cfg.offboard_priming_s * 1e9
        {
            let (main, sub) = px4::encode_mode(FlightMode::Offboard);
            self.commands.submit(Outgoing {
                request,
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                params: [1.0, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0],
            });
            self.offboard = Offboard::Requested;
        }
        self.watchdogs(now_ns);
        let (send, done) = self.commands.poll(now_ns);
        if let Some(done) = done {
            self.finish(done);
        }
        if let Some(long) = send {
            out.push(MavMessage::COMMAND_LONG(long));
        }
        self.flush_reasonless(now_ns);
        if self.telemetry.state.link == LinkStatus::Connected {
            let (msgs, reports) = self.params.poll(now_ns, !self.telemetry.state.armed);
            out.extend(msgs);
            self.reports.extend(reports.into_iter().map(Report::Param));
            out.extend(
                self.streams
                    .poll(now_ns)
                    .into_iter()
                    .map(MavMessage::COMMAND_LONG),
            );
            let missing = self.streams.missing();
            if missing != self.streams_missing {
                self.streams_missing = missing;
                self.reports.push(Report::StreamsMissing(missing));
            }
        }
        out
    }

    /// Requested streams that never came (bits over `REQUESTED_STREAMS`).
    pub fn streams_missing(&self) -> u32 {
        self.streams_missing
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    const MS: u64 = 1_000_000;

    fn px4() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        }
    }

    fn cmd(kind: CommandKind, source: CommandSource, sequence: u64) -> VehicleCommand {
        VehicleCommand {
            stamp_ns: 0,
            sequence,
            kind,
            source,
            altitude_m: 40.0,
        }
    }

    fn longs(out: &[MavMessage]) -> Vec<COMMAND_LONG_DATA> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_LONG(c) => Some(c.clone()),
                _ => None,
            })
            .collect()
    }

    /// A bridge that has heard the failsafe but not the autopilot yet.
    fn unheard_bridge() -> Bridge {
        let mut b = Bridge::new(
            Px4BridgeConfig::default(),
            &FailsafePolicy::default(),
            Some(Polygon::new(vec![
                [-50.0, -50.0],
                [500.0, -50.0],
                [500.0, 500.0],
                [-50.0, 500.0],
            ])),
        );
        b.on_failsafe(&FailsafeState::default(), 0);
        b
    }

    /// A bridge locked to a disarmed PX4 in Hold that has reported home.
    fn bridge() -> Bridge {
        let mut b = unheard_bridge();
        b.on_mavlink(&px4(), &px4_heartbeat(false, 4), 0);
        let home = MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: 473_977_420,
            longitude: 85_455_940,
            altitude: 488_000,
            ..Default::default()
        });
        b.on_mavlink(&px4(), &home, 0);
        b
    }

    #[test]
    fn offboard_is_requested_only_after_priming_the_stream() {
        let mut b = bridge();
        b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 3), 0);
        let mut streamed = 0;
        let mut mode_request_at = None;
        for t in (0..1000).step_by(10) {
            let out = b.tick(t * MS);
            streamed += out
                .iter()
                .filter(|m| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
                .count();
            if let Some(c) = longs(&out).first() {
                assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
                assert_eq!((c.param2, c.param3), (6.0, 0.0));
                mode_request_at.get_or_insert(t);
            }
        }
        let at = mode_request_at.expect("offboard was requested");
        assert!(at >= 500, "requested after {at} ms of streaming");
        assert!(streamed >= 18, "{streamed} setpoints in 1 s at 20 Hz");
        b.on_mavlink(
            &px4(),
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                result: MavResult::MAV_RESULT_ACCEPTED,
            }),
            1000 * MS,
        );
        let reports = b.take_reports();
        assert!(reports.iter().any(
            |r| matches!(r, Report::Command(c) if c.sequence == 3 && c.outcome == CommandOutcome::Accepted)
        ));
        assert_eq!(b.offboard, Offboard::Active);
    }

    fn command_results(b: &mut Bridge) -> Vec<CommandResult> {
        b.take_reports()
            .into_iter()
            .filter_map(|r| match r {
                Report::Command(c) => Some(c),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn an_offboard_request_dropped_while_priming_is_answered_superseded() {
        for interrupt in ["hold", "land", "failsafe"] {
            let mut b = bridge();
            b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 7), 0);
            b.tick(100 * MS);
            match interrupt {
                "hold" => b.on_command(cmd(CommandKind::Hold, CommandSource::Operator, 8), 200 * MS),
                "land" => b.on_command(cmd(CommandKind::Land, CommandSource::Operator, 8), 200 * MS),
                _ => b.on_failsafe(
                    &FailsafeState {
                        action: FailsafeAction::Hold,
                        ..Default::default()
                    },
                    200 * MS,
                ),
            }
            let results = command_results(&mut b);
            let answer = results.iter().find(|r| r.sequence == 7);
            assert!(
                matches!(answer, Some(r) if r.outcome == CommandOutcome::Superseded && r.kind == CommandKind::StartOffboard),
                "{interrupt}: {results:?}"
            );
            // And offboard is never requested afterwards.
            let later = b.tick(2_000 * MS);
            assert!(
                longs(&later)
                    .iter()
                    .all(|c| c.command != MavCmd::MAV_CMD_DO_SET_MODE || c.param2 as u8 != 6),
                "{interrupt}: offboard requested after being dropped"
            );
        }
    }

    #[test]
    fn a_non_finite_setpoint_is_dropped_and_the_previous_one_kept() {
        let mut b = bridge();
        let good = Setpoint {
            position: Ned::new(10.0, 20.0, -40.0),
            ..Default::default()
        };
        b.on_setpoint(good, 0);
        for bad in [f64::NAN, f64::INFINITY] {
            b.on_setpoint(
                Setpoint {
                    position: Ned::new(bad, 0.0, -40.0),
                    ..Default::default()
                },
                0,
            );
        }
        assert_eq!(b.refused_setpoints, 2);
        assert_eq!(b.setpoint, Some(good));
    }

    #[test]
    fn takeoff_altitude_is_sent_above_mean_sea_level() {
        let mut b = bridge();
        b.on_command(cmd(CommandKind::Takeoff, CommandSource::Operator, 1), 0);
        let c = longs(&b.tick(0)).pop().unwrap();
        assert_eq!(c.command, MavCmd::MAV_CMD_NAV_TAKEOFF);
        assert_eq!(c.param7, 528.0);
    }

    #[test]
    fn failsafe_overrides_the_planner() {
        let mut b = bridge();
        b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
        b.on_setpoint(
            Setpoint {
                position: Ned::new(100.0, 0.0, -40.0),
                ..Default::default()
            },
            0,
        );
        b.tick(0);
        let fs = FailsafeState {
            action: FailsafeAction::ReturnToLaunch,
            ..Default::default()
        };
        b.on_failsafe(&fs, 10 * MS);
        let out = b.tick(10 * MS);
        let c = longs(&out).pop().expect("RTL sent at once");
        assert_eq!(c.command, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH);
        assert!(!b.offboard_streaming());
        b.take_reports();
        b.on_command(
            cmd(CommandKind::StartOffboard, CommandSource::Planner, 2),
            20 * MS,
        );
        let reports = b.take_reports();
        assert!(
            matches!(&reports[..], [Report::Command(c)] if c.outcome == CommandOutcome::Refused && c.sequence == 2)
        );
        assert!(!b.offboard_streaming());
    }

    fn px4_heartbeat(armed: bool, main_mode: u8) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: (main_mode as u32) << 16,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn armed_heartbeat(mode: FlightMode) -> MavMessage {
        let (main, sub) = px4::encode_mode(mode);
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: ((main as u32) << 16) | ((sub as u32) << 24),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn is_hold(c: &COMMAND_LONG_DATA) -> bool {
        let (main, sub) = px4::encode_mode(FlightMode::Hold);
        c.command == MavCmd::MAV_CMD_DO_SET_MODE && (c.param2, c.param3) == (main as f32, sub as f32)
    }

    /// Ticks every 10 ms from `from_ms` to `to_ms`; the first command sent, with its time.
    fn first_command(b: &mut Bridge, from_ms: u64, to_ms: u64) -> Option<(u64, COMMAND_LONG_DATA)> {
        (from_ms..to_ms)
            .step_by(10)
            .find_map(|t| longs(&b.tick(t * MS)).pop().map(|c| (t, c)))
    }

    #[test]
    fn armed_without_a_failsafe_heartbeat_the_bridge_holds_within_half_a_second() {
        let mut b = bridge();
        b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Offboard), 0);
        let (at, c) = first_command(&mut b, 0, 2000).expect("a hold");
        assert!(is_hold(&c), "{c:?}");
        assert!((500..=520).contains(&at), "held at {at} ms");
        assert!(
            b.take_reports()
                .iter()
                .any(|r| matches!(r, Report::Watchdog(Some(w)) if w.contains("failsafe")))
        );
        // Nobody takes control back while the failsafe is silent.
        b.on_command(
            cmd(CommandKind::StartOffboard, CommandSource::Planner, 4),
            2000 * MS,
        );
        assert!(
            command_results(&mut b)
                .iter()
                .any(|r| r.sequence == 4 && r.outcome == CommandOutcome::Refused)
        );
        // A failsafe heard again lets go.
        b.on_failsafe(&FailsafeState::default(), 2100 * MS);
        assert!(
            b.take_reports()
                .iter()
                .any(|r| matches!(r, Report::Watchdog(None)))
        );
    }

    #[test]
    fn no_arming_without_a_failsafe() {
        let mut b = Bridge::new(Px4BridgeConfig::default(), &FailsafePolicy::default(), None);
        b.on_command(cmd(CommandKind::Arm, CommandSource::Operator, 1), 0);
        let r = command_results(&mut b);
        assert!(
            matches!(&r[..], [r] if r.outcome == CommandOutcome::Refused),
            "{r:?}"
        );
        assert!(longs(&b.tick(0)).is_empty());
    }

    /// A bridge flying offboard for the planner since 600 ms, its one setpoint sent at 0.
    fn offboard_for_the_planner() -> Bridge {
        let mut b = bridge();
        b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
        b.on_setpoint(
            Setpoint {
                position: Ned::new(10.0, 0.0, -40.0),
                ..Default::default()
            },
            0,
        );
        let (_, c) = first_command(&mut b, 0, 1000).unwrap();
        b.on_mavlink(
            &px4(),
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: c.command,
                result: MavResult::MAV_RESULT_ACCEPTED,
            }),
            600 * MS,
        );
        b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Offboard), 600 * MS);
        b
    }

    /// When (ms) the bridge first sends a Hold between 600 ms and 3 s, the failsafe beating
    /// every 10 ms and the planner sending `setpoint` with it (or nothing).
    fn held_at(b: &mut Bridge, setpoint: Option<Setpoint>) -> Option<u64> {
        for t in (600..3000).step_by(10) {
            b.on_failsafe(&FailsafeState::default(), t * MS);
            if let Some(sp) = setpoint {
                b.on_setpoint(sp, t * MS);
            }
            if let Some(c) = longs(&b.tick(t * MS)).pop() {
                assert!(is_hold(&c));
                return Some(t);
            }
        }
        None
    }

    #[test]
    fn stale_setpoints_make_the_bridge_hold() {
        let mut b = offboard_for_the_planner();
        // The failsafe keeps beating; the planner has gone quiet since t = 0.
        let held = held_at(&mut b, None);
        assert_eq!(held, Some(1510), "1.5 s after the last setpoint");
        assert!(!b.offboard_streaming());
    }

    #[test]
    fn a_refused_return_home_is_escalated_to_land() {
        let mut b = bridge();
        b.on_failsafe(
            &FailsafeState {
                action: FailsafeAction::ReturnToLaunch,
                ..Default::default()
            },
            10 * MS,
        );
        let rtl = longs(&b.tick(10 * MS)).pop().unwrap();
        assert_eq!(rtl.command, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH);
        b.on_mavlink(
            &px4(),
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
                result: MavResult::MAV_RESULT_DENIED,
            }),
            20 * MS,
        );
        let land = longs(&b.tick(20 * MS)).pop().expect("land sent");
        assert_eq!(land.command, MavCmd::MAV_CMD_NAV_LAND);
        assert!(b.take_reports().iter().any(|r| matches!(
            r,
            Report::Escalated {
                from: CommandKind::ReturnToLaunch,
                to: CommandKind::Land
            }
        )));
    }

    #[test]
    fn setpoints_outside_the_fence_hold_naming_the_fence_until_one_inside_comes() {
        let mut b = offboard_for_the_planner();
        b.take_reports();
        // The planner keeps talking, but every setpoint from 600 ms on is outside the fence.
        let outside = Setpoint {
            position: Ned::new(600.0, 100.0, -40.0),
            ..Default::default()
        };
        let held = held_at(&mut b, Some(outside));
        assert_eq!(held, Some(1510), "1.5 s after the last setpoint inside");
        assert_eq!(b.watchdog.as_deref(), Some(SETPOINTS_OUTSIDE));
        assert!(
            b.take_reports()
                .iter()
                .any(|r| matches!(r, Report::Watchdog(Some(w)) if w.contains("outside the geofence")))
        );
        b.on_setpoint(
            Setpoint {
                position: Ned::new(20.0, 0.0, -40.0),
                ..Default::default()
            },
            1600 * MS,
        );
        assert_eq!(b.watchdog, None, "a setpoint inside ends the bridge's hold");
    }

    #[test]
    fn a_setpoint_outside_the_fence_is_never_sent() {
        let mut b = bridge();
        let inside = Setpoint {
            position: Ned::new(100.0, 100.0, -40.0),
            ..Default::default()
        };
        b.on_setpoint(inside, 0);
        b.on_setpoint(
            Setpoint {
                position: Ned::new(600.0, 100.0, -40.0),
                ..Default::default()
            },
            0,
        );
        assert_eq!(b.refused_setpoints, 1);
        assert_eq!(b.setpoint, Some(inside));
    }

    #[test]
    fn ground_station_heartbeats_become_the_ground_link() {
        let mut b = bridge();
        let gcs = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..Default::default()
        });
        b.take_reports();
        b.on_mavlink(&gcs, &hb, 123 * MS);
        let reports = b.take_reports();
        let link = reports.iter().find_map(|r| match r {
            Report::Ground(g) => Some(g.clone()),
            _ => None,
        });
        let link = link.expect("a ground-link report");
        assert_eq!(link.last_heard_ns(), Some(123 * MS));
        assert_eq!(link.peers[0].id, 255);
        // And it is no autopilot heartbeat: the vehicle's state is untouched.
        assert!(!b.telemetry.state.armed);
    }

    #[test]
    fn a_bridge_restarted_in_flight_keeps_pxs_offboard_with_the_planners_setpoints() {
        let mut b = unheard_bridge();
        b.on_setpoint(
            Setpoint {
                position: Ned::new(100.0, 100.0, -40.0),
                ..Default::default()
            },
            0,
        );
        // Before the first heartbeat: the fresh setpoint streams.
        let out = b.tick(0);
        assert!(
            out.iter()
                .any(|m| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
        );
        b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Offboard), 10 * MS);
        assert!(b.offboard_streaming(), "offboard carried on");
        assert!(
            longs(&b.tick(20 * MS)).is_empty(),
            "no mode request: it is already offboard"
        );
        // Restarted on the ground (or in another mode): nothing streams.
        let mut b = unheard_bridge();
        b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Hold), 0);
        b.on_setpoint(
            Setpoint {
                position: Ned::new(100.0, 100.0, -40.0),
                ..Default::default()
            },
            0,
        );
        assert!(!b.offboard_streaming());
        let out = b.tick(100 * MS);
        assert!(
            !out.iter()
                .any(|m| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
        );
    }

    #[test]
    fn a_refused_arm_carries_the_autopilots_reason_and_another_system_cannot_move_home() {
        let mut b = bridge();
        let home = b.telemetry.state.home;
        b.on_command(cmd(CommandKind::Arm, CommandSource::Planner, 5), 0);
        assert_eq!(longs(&b.tick(10 * MS)).len(), 1);
        let text = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_CRITICAL,
            text: "Preflight Fail: vertical velocity unstable".into(),
        });
        b.on_mavlink(&px4(), &text, 20 * MS);
        b.on_mavlink(
            &px4(),
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                result: MavResult::MAV_RESULT_DENIED,
            }),
            30 * MS,
        );
        let reports = b.take_reports();
        assert!(reports.iter().any(|r| matches!(r, Report::Text(t)
            if t.severity == 2 && t.text.to_string().starts_with("Preflight Fail"))));
        let refused = reports
            .iter()
            .find_map(|r| match r {
                Report::Command(c) if c.sequence == 5 => Some(*c),
                _ => None,
            })
            .unwrap();
        assert_eq!(refused.outcome, CommandOutcome::Refused);
        assert_eq!(
            refused.reason.to_string(),
            "Preflight Fail: vertical velocity unstable"
        );
        // A second "autopilot" (system 2) moving home, acking or heartbeating armed: dropped.
        let intruder = MavHeader {
            system_id: 2,
            component_id: 1,
            sequence: 0,
        };
        let fake_home = MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: 473_000_000,
            longitude: 85_000_000,
            altitude: 488_000,
            ..Default::default()
        });
        assert_eq!(b.on_mavlink(&intruder, &fake_home, 40 * MS), Admission::Dropped);
        assert_eq!(
            b.on_mavlink(&intruder, &armed_heartbeat(FlightMode::Offboard), 40 * MS),
            Admission::Dropped
        );
        assert_eq!(b.telemetry.state.home, home);
        assert!(!b.telemetry.state.armed);
        assert_eq!(b.autopilot.foreign_frames, 2);
    }

    #[test]
    fn under_a_failsafe_land_a_ground_station_may_land_but_not_hold_or_return() {
        let mut b = bridge();
        b.on_failsafe(
            &FailsafeState {
                action: FailsafeAction::Land,
                ..Default::default()
            },
            0,
        );
        b.take_reports();
        for (kind, seq) in [(CommandKind::Hold, 1), (CommandKind::ReturnToLaunch, 2)] {
            b.on_command(cmd(kind, CommandSource::Ground, seq), 10 * MS);
        }
        b.on_command(cmd(CommandKind::Land, CommandSource::Ground, 3), 10 * MS);
        let results = command_results(&mut b);
        assert_eq!(results.len(), 2, "{results:?}");
        for r in &results {
            assert_eq!(r.outcome, CommandOutcome::Refused);
            assert_eq!(r.reason.to_string(), "failsafe Land is in force");
        }
        assert!(b.commands.busy(), "the Land is queued");
    }

    /// PX4 accepts every command in `out`.
    fn accept_all(b: &mut Bridge, out: &[MavMessage], now_ns: u64) {
        for c in longs(out) {
            let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: c.command,
                result: MavResult::MAV_RESULT_ACCEPTED,
            });
            b.on_mavlink(&px4(), &ack, now_ns);
        }
    }

    fn position_targets(out: &[MavMessage]) -> Vec<SET_POSITION_TARGET_LOCAL_NED_DATA> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(t) => Some(t.clone()),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn the_offboard_stream_is_a_point_moving_to_the_target_at_the_planners_speed_with_its_velocity() {
        let mut b = bridge();
        b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
        let target = Ned::new(400.0, 0.0, 0.0);
        let mut sent = Vec::new();
        for t in (0..30_000).step_by(50) {
            b.on_failsafe(&FailsafeState::default(), t * MS);
            b.on_setpoint(
                Setpoint {
                    position: target,
                    speed_m_s: 5.0,
                    ..Default::default()
                },
                t * MS,
            );
            let out = b.tick(t * MS);
            accept_all(&mut b, &out, t * MS);
            let targets = position_targets(&out);
            // PX4 follows the point closely (its velocity feed-forward).
            if let Some(p) = targets.last() {
                b.telemetry.state.position_ned = Ned::new(p.x as f64, p.y as f64, p.z as f64);
            }
            sent.extend(targets.into_iter().map(|p| (t, p)));
        }
        // Not the far target itself (PX4 would fly there at 12 m/s): a point from the
        // vehicle's place, never faster than 5 m/s, accelerating at the configured 2 m/s².
        let (t0, first) = &sent[0];
        assert_eq!(*t0, 0);
        assert!(first.x.abs() < 0.5 && first.vx.abs() < 0.5, "{first:?}");
        let mut max_speed = 0.0f32;
        for w in sent.windows(2) {
            let ((ta, a), (tb, p)) = (&w[0], &w[1]);
            let dt = (tb - ta) as f32 / 1e3;
            assert!((p.x - a.x) / dt <= 5.0 + 1e-3, "{a:?} -> {p:?}");
            assert!((p.vx - a.vx).abs() / dt <= 2.0 + 1e-3, "{a:?} -> {p:?}");
            assert!(
                !p.type_mask
                    .intersects(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE),
                "velocity feed-forward"
            );
            max_speed = max_speed.max(p.vx);
        }
        assert!((max_speed - 5.0).abs() < 1e-3, "{max_speed}");
    }

    #[test]
    fn the_offboard_point_waits_for_a_vehicle_that_lags() {
        let mut b = bridge();
        b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
        let mut last = None;
        // The vehicle never moves: the point stops at the lead limit (8 m).
        for t in (0..20_000).step_by(50) {
            b.on_failsafe(&FailsafeState::default(), t * MS);
            b.on_setpoint(
                Setpoint {
                    position: Ned::new(400.0, 0.0, 0.0),
                    speed_m_s: 5.0,
                    ..Default::default()
                },
                t * MS,
            );
            let out = b.tick(t * MS);
            accept_all(&mut b, &out, t * MS);
            last = position_targets(&out).pop().or(last);
        }
        let last = last.unwrap();
        // Slowing from 4 m, stopped from 8 m on, within its braking distance (5 m/s at
        // 2 m/s²: 6.25 m).
        assert!(last.x > 4.0 && last.x < 8.0 + 6.25, "{last:?}");
        assert!(last.vx.abs() < 1e-3, "{last:?}");
    }

    #[test]
    fn a_refusal_waits_for_px4s_reason_which_comes_after_the_ack() {
        let mut b = bridge();
        b.on_command(cmd(CommandKind::Takeoff, CommandSource::Operator, 9), 0);
        assert_eq!(longs(&b.tick(10 * MS)).len(), 1);
        b.on_mavlink(
            &px4(),
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_NAV_TAKEOFF,
                result: MavResult::MAV_RESULT_DENIED,
            }),
            20 * MS,
        );
        b.tick(20 * MS);
        assert!(command_results(&mut b).is_empty(), "waits for the reason");
        b.on_mavlink(
            &px4(),
            &MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity: MavSeverity::MAV_SEVERITY_CRITICAL,
                text: "Takeoff denied: vehicle not armed".into(),
            }),
            25 * MS,
        );
        let r = command_results(&mut b);
        assert!(
            matches!(&r[..], [r] if r.sequence == 9 && r.reason == "Takeoff denied: vehicle not armed"),
            "{r:?}"
        );
        // A refusal PX4 never explains still goes out, at most half a second late.
        b.on_failsafe(&FailsafeState::default(), 4_000 * MS);
        b.on_command(cmd(CommandKind::Arm, CommandSource::Operator, 10), 4_000 * MS);
        b.tick(4_000 * MS);
        b.on_mavlink(
            &px4(),
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                result: MavResult::MAV_RESULT_DENIED,
            }),
            4_010 * MS,
        );
        b.tick(4_400 * MS);
        assert!(command_results(&mut b).is_empty());
        b.tick(4_510 * MS);
        let r = command_results(&mut b);
        assert!(
            matches!(&r[..], [r] if r.sequence == 10 && r.reason.is_empty()),
            "{r:?}"
        );
    }

    #[test]
    fn the_bridge_heartbeats_for_the_ground_only_while_the_stack_hears_it() {
        let mut b = bridge();
        assert!(b.ground_heartbeat(0).is_none(), "no ground station heard");
        // The telemetry's Zenoh ground station, reported on the bus.
        let mut g = GroundLink {
            stamp_ns: 100 * MS,
            via: GroundLinkVia::Zenoh,
            ..Default::default()
        };
        let _ = g.peers.push(GroundPeer {
            id: 7,
            last_heard_ns: 100 * MS,
        });
        b.on_ground_link(&g);
        let hb = b.ground_heartbeat(200 * MS).expect("a relayed heartbeat");
        assert!(matches!(hb, MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_GCS));
        assert!(b.ground_heartbeat(700 * MS).is_none(), "once a second");
        assert!(
            b.ground_heartbeat(1_200 * MS).is_none(),
            "ground lost after link_loss_s"
        );
        // Off by configuration.
        let cfg = Px4BridgeConfig {
            relay_ground_heartbeat: false,
            ..Default::default()
        };
        let mut b = Bridge::new(cfg, &FailsafePolicy::default(), None);
        b.on_ground_link(&g);
        assert!(b.ground_heartbeat(200 * MS).is_none());
    }

    #[test]
    fn a_failsafe_hold_unanswered_on_a_silent_link_is_sent_again_when_px4_is_heard_never_landed() {
        let mut b = bridge();
        b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Offboard), 0);
        // The link goes silent at 0; the failsafe holds at 100 ms.
        b.on_failsafe(
            &FailsafeState {
                action: FailsafeAction::Hold,
                ..Default::default()
            },
            100 * MS,
        );
        let mut sent = Vec::new();
        for t in (100..4_000).step_by(10) {
            b.on_failsafe(
                &FailsafeState {
                    action: FailsafeAction::Hold,
                    ..Default::default()
                },
                t * MS,
            );
            sent.extend(longs(&b.tick(t * MS)));
        }
        let modes = |c: &[COMMAND_LONG_DATA]| -> Vec<COMMAND_LONG_DATA> {
            c.iter()
                .filter(|c| c.command != MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
                .cloned()
                .collect()
        };
        let sent = modes(&sent);
        assert!(!sent.is_empty() && sent.iter().all(is_hold), "{sent:?}");
        assert!(
            !b.take_reports()
                .iter()
                .any(|r| matches!(r, Report::Escalated { .. })),
            "no answer on a dead link is no refusal"
        );
        // PX4 is heard again: the Hold goes again.
        b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Hold), 4_000 * MS);
        let again = modes(&longs(&b.tick(4_000 * MS)));
        assert!(matches!(&again[..], [c] if is_hold(c)), "{again:?}");
    }

    #[test]
    fn the_watchdog_guards_offboard_only_and_never_replaces_a_return_under_way() {
        for mode in [FlightMode::ReturnToLaunch, FlightMode::Land, FlightMode::Position] {
            let mut b = bridge();
            b.on_mavlink(&px4(), &armed_heartbeat(mode), 0);
            // The failsafe went silent at 0.
            let sent: Vec<_> = (0..3000)
                .step_by(10)
                .flat_map(|t| longs(&b.tick(t * MS)))
                .filter(|c| c.command != MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
                .collect();
            assert!(sent.is_empty(), "{mode:?}: {sent:?}");
        }
    }

    #[test]
    fn the_offboard_point_moves_in_the_autopilots_own_time() {
        // A SITL whose clock runs at 70 % of ours: its physics and its velocities are in
        // its time, so the point must cover 5 m per second of that clock, not of ours.
        let mut b = bridge();
        b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
        let mut sent = Vec::new();
        for t in (0..20_000u64).step_by(50) {
            let boot_ms = (1_000.0 + t as f64 * 0.7) as u32;
            let att = MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: boot_ms,
                q1: 1.0,
                ..Default::default()
            });
            b.on_mavlink(&px4(), &att, t * MS);
            b.on_failsafe(&FailsafeState::default(), t * MS);
            b.on_setpoint(
                Setpoint {
                    position: Ned::new(400.0, 0.0, 0.0),
                    speed_m_s: 5.0,
                    ..Default::default()
                },
                t * MS,
            );
            let out = b.tick(t * MS);
            accept_all(&mut b, &out, t * MS);
            if let Some(p) = position_targets(&out).pop() {
                b.telemetry.state.position_ned = Ned::new(p.x as f64, p.y as f64, p.z as f64);
                sent.push((t, boot_ms, p));
            }
        }
        // At cruise, 10 s to 15 s of our clock: 3.5 m a second of ours, 5 of its.
        let at = |ms: u64| sent.iter().find(|(t, _, _)| *t >= ms).unwrap();
        let ((t0, b0, p0), (t1, b1, p1)) = (at(10_000), at(15_000));
        let ours = (p1.x - p0.x) as f64 / ((t1 - t0) as f64 / 1e3);
        let its = (p1.x - p0.x) as f64 / ((b1 - b0) as f64 / 1e3);
        assert!(
            (its - 5.0).abs() < 0.05 && (ours - 3.5).abs() < 0.05,
            "{its} {ours}"
        );
    }

    #[test]
    fn a_vehicle_trailing_the_point_by_a_metre_and_a_half_is_flown_at_the_full_planned_speed() {
        // What a real PX4 SITL showed: its state trails the point by a metre or so (its loop,
        // the telemetry's age). That is keeping up, not lagging: no slowing down for it.
        let mut b = bridge();
        b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
        let mut speeds = Vec::new();
        let mut last: Option<(u64, f32)> = None;
        for t in (0..30_000u64).step_by(50) {
            b.on_failsafe(&FailsafeState::default(), t * MS);
            b.on_setpoint(
                Setpoint {
                    position: Ned::new(400.0, 0.0, 0.0),
                    speed_m_s: 5.0,
                    ..Default::default()
                },
                t * MS,
            );
            let out = b.tick(t * MS);
            accept_all(&mut b, &out, t * MS);
            if let Some(p) = position_targets(&out).pop() {
                b.telemetry.state.position_ned = Ned::new(p.x as f64 - 1.5, p.y as f64, p.z as f64);
                if let Some((t0, x0)) = last
                    && t > 10_000
                {
                    speeds.push((p.x - x0) as f64 / ((t - t0) as f64 / 1e3));
                }
                last = Some((t, p.x));
            }
        }
        let slowest = speeds.iter().copied().fold(f64::INFINITY, f64::min);
        assert!((slowest - 5.0).abs() < 1e-3, "{slowest} m/s");
    }
}
