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
//! is never sent; a failsafe command the autopilot refuses is escalated to Land, but one
//! unanswered because the link was down goes again when PX4 is heard. Who holds the vehicle
//! ([`crate::control`]) goes out with every state. When PX4 leaves offboard by itself, the
//! stream goes on for [`PROBE_NS`]: if that was PX4's offboard-loss fallback, PX4 returns
//! to offboard by its own rule; a pilot's choice it ignores.

use crate::admission::{Admission, AutopilotLock, StreamRequests};
use crate::commands::{CommandQueue, Finished, Outgoing};
use crate::control::Arbiter;
use crate::params::{ParamCheck, ParamReport, policy_params};
use crate::rc::MissionSwitch;
use crate::vehicle_state::{LinkEvent, VehicleStateTracker};
use mavlink::MavHeader;
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavType, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use sar_interfaces::Vector;
use sar_interfaces::authority::Authority;
use sar_interfaces::clock::Every;
use sar_interfaces::config::{FailsafePolicy, Px4BridgeConfig};
use sar_interfaces::geo::Polygon;
use sar_interfaces::messages::{
    AutopilotText, CommandKind, CommandOutcome, CommandResult, CommandSource, FailsafeAction, FailsafeState,
    FlightMode, GroundLink, GroundLinkVia, GroundPeer, LandedState, LinkStatus, MAX_GROUND_PEERS, Ned,
    Px4ParamCheck, Setpoint, VehicleCommand, static_str,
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

/// How long the stream goes on after PX4 left offboard by itself (PX4 is back in offboard
/// at the first setpoint if that was its offboard-loss fallback).
pub const PROBE_NS: u64 = 3_000_000_000;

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
    /// PX4 left offboard by itself (or a restarted bridge found it flying in another
    /// mode): the hold point streams until `until_ns`. PX4 ignores it unless its
    /// offboard-loss fallback is what holds, which then ends: PX4 is back in offboard.
    Probing {
        until_ns: u64,
    },
}

pub struct Bridge {
    cfg: Px4BridgeConfig,
    pub vehicle: VehicleStateTracker,
    commands: CommandQueue,
    params: ParamCheck,
    setpoint: Option<Setpoint>,
    /// Where to hold when offboard starts before the planner has said anything.
    hold_point: Option<Ned>,
    offboard: Offboard,
    failsafe_applied: FailsafeAction,
    policy: FailsafePolicy,
    /// How stale the failsafe's heartbeat and the setpoints may be (`deploy/graph.toml`).
    deadlines: sar_interfaces::graph::Deadlines,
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
    /// A failsafe or watchdog command that went unanswered while the autopilot was silent.
    resend_when_heard: Option<(CommandKind, CommandSource)>,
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
    /// Who holds the vehicle.
    arbiter: Arbiter,
    /// When the autopilot was heard again after a silence of a command timeout or more: a
    /// command in flight across it may never have reached PX4.
    heard_after_silence_ns: Option<u64>,
}

mod offboard;
#[cfg(test)]
mod tests;
mod watchdogs;

impl Bridge {
    pub fn new(cfg: Px4BridgeConfig, policy: &FailsafePolicy, fence: Option<Polygon>) -> Self {
        Self {
            vehicle: VehicleStateTracker::new(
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
            arbiter: Arbiter::default(),
            heard_after_silence_ns: None,
            cfg,
            setpoint: None,
            hold_point: None,
            offboard: Offboard::Adopting,
            failsafe_applied: FailsafeAction::None,
            policy: policy.clone(),
            deadlines: sar_interfaces::graph::graph().deadlines("px4-bridge", policy),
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

    /// Copies who holds the vehicle into the state published.
    fn sync_control(&mut self) {
        self.arbiter
            .set_probing(matches!(self.offboard, Offboard::Probing { .. }));
        self.vehicle.state.control = self.arbiter.state();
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
        let from_autopilot = header.system_id == self.cfg.target_system as u32
            && header.component_id == self.cfg.target_component;
        if from_autopilot && self.vehicle.silence_ms(now_ns) as f64 >= self.cfg.command_timeout_s * 1e3 {
            self.heard_after_silence_ns = Some(now_ns);
        }
        if let Some((kind, source)) = self.resend_when_heard.take() {
            let still_wanted = match source {
                CommandSource::Watchdog => self.watchdog.is_some(),
                _ => self.failsafe_applied.overrides_planner(),
            };
            if still_wanted {
                tracing::warn!("the autopilot is heard again: sending {kind:?} again");
                self.submit_override(kind, source, now_ns);
            }
        }
        self.streams.on_message(msg, now_ns);
        if let Some(e) = self
            .vehicle
            .apply(header.system_id, header.component_id, msg, now_ns)
        {
            if matches!(e, LinkEvent::Connected | LinkEvent::Recovered) {
                self.streams.on_connected(now_ns);
            }
            self.reports.push(Report::Link(e));
        }
        if let Some(shift) = self.vehicle.take_frame_shift() {
            self.on_frame_shift(shift);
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
                self.arbiter.on_text(&text, now_ns);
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
                let s = &self.vehicle.state;
                let (mode, armed) = (s.flight_mode, s.armed);
                let in_air = s.landed_state != LandedState::OnGround;
                // Whose the mode is, judged while the stream is as it was when PX4 chose it.
                self.arbiter.on_mode(mode, armed, in_air, now_ns);
                match self.offboard {
                    // PX4 left offboard by itself (offboard loss, the pilot's switch): the
                    // stream goes on a while, PX4's own rule tells which it was.
                    Offboard::Active if mode != FlightMode::Offboard => {
                        tracing::warn!(
                            "autopilot left offboard for {mode:?}: streaming on for PX4 to say whose that is"
                        );
                        self.probe(now_ns);
                    }
                    Offboard::Probing { .. } if mode == FlightMode::Offboard => {
                        tracing::warn!(
                            "PX4 is back in offboard on the stream: its offboard-loss fallback ended"
                        );
                        self.offboard = Offboard::Active;
                        // The planner has the stale-setpoint limit from now to speak.
                        self.setpoint_ns = self.setpoint_ns.max(now_ns);
                    }
                    Offboard::Adopting if armed && mode == FlightMode::Offboard => {
                        tracing::warn!(
                            "the autopilot is flying offboard: carrying on (holding until the planner speaks)"
                        );
                        // Where the vehicle is, once heard (the stream waits for it).
                        self.hold_point = self.hold_point.or(self.here());
                        self.setpoint_ns = self.setpoint_ns.max(now_ns);
                        self.reference = None;
                        self.offboard = Offboard::Active;
                    }
                    Offboard::Adopting if armed && in_air => {
                        tracing::warn!(
                            "the autopilot is flying in {mode:?}: streaming a while for PX4 to say whose that is"
                        );
                        self.probe(now_ns);
                    }
                    Offboard::Adopting => self.offboard = Offboard::Off,
                    _ => {}
                }
            }
            _ => {}
        }
        self.sync_control();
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
        // No answer while the link was down (silent now, or silent for a while since the
        // command was first sent: its attempts may never have reached PX4) is no refusal:
        // the command goes again when the autopilot is heard.
        let silent_now = self.vehicle.silence_ms(r.stamp_ns) as f64 >= self.cfg.command_timeout_s * 1e3;
        let gap_since_sent = done
            .sent_ns
            .is_some_and(|sent| self.heard_after_silence_ns.is_some_and(|h| h >= sent));
        let link_down = r.outcome == CommandOutcome::TimedOut && (silent_now || gap_since_sent);
        let overriding = matches!(r.source, CommandSource::Failsafe | CommandSource::Watchdog);
        if overriding && link_down {
            tracing::warn!(
                "{:?} unanswered while the link to the autopilot was down: sent again when it is heard",
                r.kind
            );
            self.resend_when_heard = Some((r.kind, r.source));
        } else if overriding
            && matches!(r.kind, CommandKind::ReturnToLaunch | CommandKind::Hold)
            && matches!(r.outcome, CommandOutcome::Refused | CommandOutcome::TimedOut)
        {
            // The autopilot cannot return (no home, no position) or hold: land where it is.
            tracing::error!("{:?} {:?} by the autopilot: landing instead", r.kind, r.outcome);
            self.reports.push(Report::Escalated {
                from: r.kind,
                to: CommandKind::Land,
            });
            self.submit_override(CommandKind::Land, r.source, r.stamp_ns);
        }
        self.arbiter.on_result(&r, self.failsafe_applied);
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
        let authority = Authority {
            failsafe: self.failsafe_applied,
            watchdog: self.watchdog.as_deref(),
            failsafe_alive: self.failsafe_alive(now_ns),
        };
        if let Err(why) = authority.permits(cmd.source, cmd.kind) {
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
                let s = &self.vehicle.state;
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
                self.hold_point = self.here();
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
        self.arbiter.on_sent(cmd.source, cmd.kind, now_ns);
        self.commands.submit(Outgoing {
            request: cmd,
            command,
            params,
        });
        self.sync_control();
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
        if let Some(reply) = self.vehicle.timesync_reply.take() {
            out.push(MavMessage::TIMESYNC(reply));
        }
        if self.vehicle.state.link == LinkStatus::Connected && self.timesync_every.due(now_ns) {
            out.push(MavMessage::TIMESYNC(TimeSync::request(now_ns)));
        }
        if let Some(e) = self.vehicle.tick(now_ns) {
            self.reports.push(Report::Link(e));
        }
        if self.offboard == Offboard::Adopting && self.setpoint.is_none() && self.vehicle.state.home_valid {
            self.hold_point = self.hold_point.or(self.here());
        }
        if let Offboard::Probing { until_ns } = self.offboard
            && now_ns >= until_ns
        {
            tracing::info!(
                "PX4 stayed in {:?}: not its offboard-loss fallback, the stream stops",
                self.vehicle.state.flight_mode
            );
            self.offboard = Offboard::Off;
        }
        let adopting =
            self.offboard == Offboard::Adopting && (self.setpoint.is_some() || self.hold_point.is_some());
        // Never a point before the vehicle's position is heard: the default one is PX4's
        // origin, on the ground (a bridge restarted in flight hears PX4 within a few tens of
        // milliseconds; until then PX4's own offboard-loss timer stands).
        let streaming = (!matches!(self.offboard, Offboard::Off | Offboard::Adopting) || adopting)
            && self.vehicle.position_known();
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
            self.arbiter.on_sent(request.source, request.kind, now_ns);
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
        self.sync_control();
        if self.vehicle.state.link == LinkStatus::Connected {
            let (msgs, reports) = self.params.poll(now_ns, !self.vehicle.state.armed);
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
