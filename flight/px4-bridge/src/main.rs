//! `sar-px4-bridge`: moves bytes between the autopilot link and the bridge logic, and
//! samples between the bus and the bridge logic. Optionally forwards the raw MAVLink
//! stream to a ground station both ways.

use anyhow::Context;
use clap::Parser;
use sar_interfaces::config::SarConfig;
use sar_interfaces::ipc::{Bus, Publisher, Subscriber, Wakeable};
use sar_interfaces::messages::{
    AutopilotText, CommandResult, CommandSource, FailsafeState, GroundLink, LinkReport, MissionCommand,
    MissionCommandKind, Setpoint, VehicleCommand, VehicleState,
};
use sar_interfaces::node::{Flow, Node, Turn, run as run_node};
use sar_mavlink::codec::{Decoder, Encoder, Signing};
use sar_mavlink::link::{Link, LinkAddress};
use sar_px4_bridge::admission::{Admission, StreamRequests};
use sar_px4_bridge::bridge::{Bridge, GROUND_RELAY_COMPONENT, Report};
use sar_px4_bridge::gcs::{GroundFrame, RelayLimit, classify};
use sar_px4_bridge::params::ParamReport;
use sar_px4_bridge::vehicle_state::LinkEvent;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(name = "sar-px4-bridge", about = "Bridges PX4 (MAVLink) and the SAR bus")]
struct Args {
    /// Configuration file (default: $SAR_CONFIG, else built-in defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override `px4_bridge.link` (e.g. serial:/dev/ttyAMA0:921600).
    #[arg(long)]
    link: Option<String>,
}

fn main() {
    sar_interfaces::logging::run_service("px4-bridge", || run(Args::parse()));
}

const STATE_PERIOD_NS: u64 = 20_000_000;
const LINK_REPORT_PERIOD_NS: u64 = 1_000_000_000;
/// Free-running, the longest the bridge sleeps on a silent autopilot link.
const LINK_WAIT: Duration = Duration::from_millis(5);

fn run(args: Args) -> anyhow::Result<()> {
    let config = SarConfig::load_or_default(args.config.as_deref())?;
    let mut cfg = config.px4_bridge.clone();
    if let Some(l) = args.link {
        cfg.link = l;
    }
    let address: LinkAddress = cfg
        .link
        .parse()
        .map_err(anyhow::Error::msg)
        .context("px4_bridge.link")?;
    let link = Link::open(&address).with_context(|| format!("opening {address}"))?;
    let gcs = match &cfg.gcs_forward {
        Some(a) => {
            let a: LinkAddress = a
                .parse()
                .map_err(anyhow::Error::msg)
                .context("px4_bridge.gcs_forward")?;
            Some(Link::open(&a).with_context(|| format!("opening the ground-station forward {a}"))?)
        }
        None => None,
    };
    let bus = Bus::new("px4-bridge")?;
    tracing::info!(link = %address, "bridging");
    let fence = config.scenario().map_err(anyhow::Error::msg)?.fence();
    let mut node = BridgeNode::open(&bus, cfg, &config.failsafe, Some(fence), link, gcs)?;
    run_node(&bus, &mut node)?;
    tracing::info!("stopped");
    Ok(())
}

/// The bridge as the runtime drives it. Free-running the autopilot link's read is its
/// sleep (it returns as soon as the autopilot speaks); a turn takes everything the link
/// has, then the bus, then ticks the bridge logic and reports.
struct BridgeNode {
    cfg: sar_interfaces::config::Px4BridgeConfig,
    bridge: Bridge,
    link: Link,
    gcs: Option<Link>,
    decoder: Decoder,
    encoder: Encoder,
    /// The heartbeat the bridge sends for the ground station (`relay_ground_heartbeat`).
    ground_encoder: Encoder,
    gcs_decoder: Decoder,
    state_pub: Publisher<VehicleState>,
    result_pub: Publisher<CommandResult>,
    link_pub: Publisher<LinkReport>,
    text_pub: Publisher<AutopilotText>,
    ground_pub: Publisher<GroundLink>,
    mission_pub: Publisher<MissionCommand>,
    commands: Subscriber<VehicleCommand>,
    setpoints: Subscriber<Setpoint>,
    failsafe: Subscriber<FailsafeState>,
    ground_links: Subscriber<GroundLink>,
    gcs_refused: u64,
    relay_limit: RelayLimit,
    next_relay_warning_ns: u64,
    next_gcs_warning_ns: u64,
    mission_switches: u64,
    frames_out: u64,
    next_state_ns: u64,
    next_link_report_ns: u64,
    reported_params: (sar_interfaces::messages::Px4ParamCheck, u32),
    state_dirty: bool,
    last_garbage: u64,
    next_garbage_warning_ns: u64,
    last_implausible: u64,
    next_implausible_warning_ns: u64,
    was_synced: bool,
    reported_resets: u32,
    /// What the link delivered for this turn, with its sender.
    chunks: Vec<(Vec<u8>, Option<SocketAddr>)>,
}

impl BridgeNode {
    /// The bridge between `link` (to PX4) and `bus`, with the ground station's forward
    /// `gcs` if any, wired as the process is.
    fn open(
        bus: &Bus,
        cfg: sar_interfaces::config::Px4BridgeConfig,
        policy: &sar_interfaces::config::FailsafePolicy,
        fence: Option<sar_interfaces::geo::Polygon>,
        link: Link,
        gcs: Option<Link>,
    ) -> anyhow::Result<Self> {
        let mut decoder = if link.is_stream() {
            Decoder::stream()
        } else {
            Decoder::datagram()
        };
        let mut encoder = Encoder::new(cfg.system_id, cfg.component_id);
        // The heartbeat the bridge sends for the ground station (`relay_ground_heartbeat`).
        let mut ground_encoder = Encoder::new(cfg.system_id, GROUND_RELAY_COMPONENT);
        if let Some(path) = &cfg.signing_key_file {
            let key = Signing::read_key(path)
                .map_err(anyhow::Error::msg)
                .context("px4_bridge.signing_key_file")?;
            let signing = Signing::new(key, 0, cfg.signing_accept_unsigned);
            decoder = decoder.with_signing(signing.clone());
            ground_encoder = ground_encoder.with_signing(signing.clone());
            encoder = encoder.with_signing(signing);
            tracing::info!(
                accept_unsigned = cfg.signing_accept_unsigned,
                "MAVLink 2 signing on the autopilot link"
            );
        }
        let gcs_decoder = Decoder::datagram();

        let bridge = Bridge::new(cfg.clone(), policy, fence);
        Ok(BridgeNode {
            state_pub: bus.publisher()?,
            result_pub: bus.publisher()?,
            link_pub: bus.publisher()?,
            text_pub: bus.publisher()?,
            ground_pub: bus.publisher()?,
            mission_pub: bus.publisher()?,
            commands: bus.subscriber()?,
            setpoints: bus.subscriber()?,
            failsafe: bus.subscriber()?,
            ground_links: bus.subscriber()?,
            reported_params: bridge.param_summary(),
            bridge,
            cfg,
            link,
            gcs,
            decoder,
            encoder,
            ground_encoder,
            gcs_decoder,
            gcs_refused: 0,
            relay_limit: RelayLimit::default(),
            next_relay_warning_ns: 0,
            next_gcs_warning_ns: 0,
            mission_switches: 0,
            frames_out: 0,
            next_state_ns: 0,
            next_link_report_ns: 0,
            state_dirty: false,
            last_garbage: 0,
            next_garbage_warning_ns: 0,
            last_implausible: 0,
            next_implausible_warning_ns: 0,
            was_synced: false,
            reported_resets: 0,
            chunks: Vec::new(),
        })
    }
}

impl Node for BridgeNode {
    type Error = anyhow::Error;

    fn name(&self) -> &'static str {
        "px4-bridge"
    }

    fn wakers(&self) -> Vec<&dyn Wakeable> {
        Vec::new()
    }

    fn idle(&self) -> Duration {
        LINK_WAIT
    }

    fn wait(&mut self, bus: &Bus) -> anyhow::Result<bool> {
        if !bus.wait(Duration::ZERO) {
            return Ok(false);
        }
        self.link
            .take(LINK_WAIT, &mut self.chunks)
            .context("reading the autopilot link")?;
        Ok(true)
    }

    fn turn(&mut self, turn: &Turn) -> anyhow::Result<Flow> {
        self.link
            .take(Duration::ZERO, &mut self.chunks)
            .context("reading the autopilot link")?;
        let now = turn.now_ns;
        let received_ns = turn.arrived_ns();
        let chunks = std::mem::take(&mut self.chunks);
        let BridgeNode {
            cfg,
            bridge,
            link,
            gcs,
            decoder,
            encoder,
            ground_encoder,
            gcs_decoder,
            state_pub,
            result_pub,
            link_pub,
            text_pub,
            ground_pub,
            mission_pub,
            commands,
            setpoints,
            failsafe,
            ground_links,
            relay_limit,
            ..
        } = self;
        for (chunk, source) in &chunks {
            // Before the lock, what the link hears is anyone's: nothing of it is relayed.
            if let Some(g) = gcs.as_mut()
                && bridge.autopilot.is_locked()
            {
                let _ = g.send(chunk);
            }
            for (header, msg) in decoder.decode(chunk) {
                match bridge.on_mavlink(&header, &msg, received_ns) {
                    Admission::Locked => {
                        // From now on the link hears this sender only.
                        if let Some(from) = source {
                            link.lock_peer(*from);
                        }
                        tracing::info!(
                            system = header.system_id,
                            component = header.component_id,
                            from = ?source,
                            "locked to the autopilot: frames of any other sender are counted and dropped"
                        );
                    }
                    Admission::Autopilot => self.state_dirty = true,
                    _ => {}
                }
            }
        }
        if !chunks.is_empty() {
            if decoder.stats.garbage_bytes > self.last_garbage && now >= self.next_garbage_warning_ns {
                self.next_garbage_warning_ns = now + 5_000_000_000;
                tracing::warn!(
                    garbage_bytes = decoder.stats.garbage_bytes,
                    malformed_chunks = decoder.stats.malformed_chunks,
                    "dropped bytes that were no valid MAVLink frame (reported at most every 5 s)"
                );
                self.last_garbage = decoder.stats.garbage_bytes;
            }
            if bridge.vehicle.implausible > self.last_implausible && now >= self.next_implausible_warning_ns {
                self.next_implausible_warning_ns = now + 5_000_000_000;
                tracing::warn!(
                    implausible = bridge.vehicle.implausible,
                    last = bridge.vehicle.last_implausible.as_deref().unwrap_or(""),
                    "dropped telemetry with values that are not finite or not plausible (reported at most every 5 s)"
                );
                self.last_implausible = bridge.vehicle.implausible;
            }
        }
        if let Some(g) = gcs.as_mut() {
            // The ground station's reads reach the autopilot (its commands and writes too
            // with `gcs_control`); its heartbeats also tell the failsafe the ground link is
            // up. Never waited on: a blocking read here (even "1 µs", a whole scheduler
            // tick) would starve the autopilot's.
            let mut gbuf = [0u8; 2048];
            while let Ok(gn @ 1..) = g.try_recv(&mut gbuf) {
                for (header, msg) in gcs_decoder.decode(&gbuf[..gn]) {
                    match classify(&msg, cfg.gcs_control) {
                        GroundFrame::Read => {}
                        GroundFrame::Control(what) => {
                            tracing::info!(
                                system = header.system_id,
                                "ground station sent {what} (gcs_control on)"
                            )
                        }
                        GroundFrame::Refused(what) => {
                            self.gcs_refused += 1;
                            if now >= self.next_gcs_warning_ns {
                                self.next_gcs_warning_ns = now + 5_000_000_000;
                                tracing::warn!(
                                    system = header.system_id,
                                    refused = self.gcs_refused,
                                    "ground station's {what} not forwarded: it may only read (gcs_control = false; reported at most every 5 s)"
                                );
                            }
                            continue;
                        }
                    }
                    // Its heartbeats still count for the failsafe when too many to relay.
                    bridge.on_ground_message(&header, &msg, now);
                    if !relay_limit.admit(&msg, now) {
                        if now >= self.next_relay_warning_ns {
                            self.next_relay_warning_ns = now + 5_000_000_000;
                            tracing::warn!(
                                dropped = relay_limit.dropped,
                                "ground station sends faster than its link to the autopilot may carry: frames over the rate are counted and dropped (reported at most every 5 s)"
                            );
                        }
                        continue;
                    }
                    link.send(&encoder.relay(header, &msg))?;
                }
            }
        }
        while let Some(c) = commands.try_recv()? {
            tracing::info!(kind = ?c.kind, source = ?c.source, sequence = c.sequence, "command");
            bridge.on_command(*c, now);
        }
        while let Some(sp) = setpoints.try_recv()? {
            bridge.on_setpoint(*sp, now);
        }
        while let Some(fs) = failsafe.try_recv()? {
            bridge.on_failsafe(&fs, now);
        }
        while let Some(g) = ground_links.try_recv()? {
            bridge.on_ground_link(&g);
        }
        for msg in bridge.tick(now) {
            if link.send(&encoder.encode(&msg))? {
                self.frames_out += 1;
            }
        }
        if let Some(hb) = bridge.ground_heartbeat(now)
            && link.send(&ground_encoder.encode(&hb))?
        {
            self.frames_out += 1;
        }
        let mut link_changed = false;
        for report in bridge.take_reports() {
            match report {
                Report::Command(r) => {
                    match r.outcome {
                        sar_interfaces::messages::CommandOutcome::Accepted => {
                            tracing::info!(kind = ?r.kind, sequence = r.sequence, attempts = r.attempts, "accepted")
                        }
                        outcome => tracing::warn!(
                            kind = ?r.kind,
                            sequence = r.sequence,
                            mav_result = r.mav_result,
                            attempts = r.attempts,
                            reason = %r.reason,
                            "command {outcome:?}"
                        ),
                    }
                    result_pub.publish_copy(&r)?;
                }
                Report::Link(e) => {
                    link_changed = true;
                    match e {
                        LinkEvent::Lost => tracing::warn!("link to the autopilot lost"),
                        LinkEvent::Recovered => tracing::info!("link to the autopilot recovered"),
                        LinkEvent::Connected => tracing::info!("autopilot connected"),
                    }
                }
                Report::Param(p @ ParamReport::Differs { .. })
                | Report::Param(p @ ParamReport::NoAnswer { .. }) => {
                    tracing::warn!("{p}")
                }
                Report::Param(p) => tracing::info!("{p}"),
                Report::Failsafe(a) => tracing::warn!("failsafe {a:?}: handed to the autopilot"),
                Report::Watchdog(Some(why)) => tracing::error!("the bridge holds the vehicle: {why}"),
                Report::Watchdog(None) => tracing::info!("the bridge's watchdog hold is over"),
                Report::Escalated { from, to } => {
                    tracing::error!("failsafe {from:?} failed at the autopilot: escalated to {to:?}")
                }
                Report::Ground(g) => ground_pub.publish(|m| m.clone_from(&g))?,
                Report::Text(t) => {
                    match t.severity {
                        0..=3 => tracing::error!(severity = t.severity, "autopilot: {}", t.text),
                        4 => tracing::warn!(severity = t.severity, "autopilot: {}", t.text),
                        _ => tracing::info!(severity = t.severity, "autopilot: {}", t.text),
                    }
                    text_pub.publish_copy(&t)?;
                }
                Report::NotPx4(why) => tracing::error!("refusing the autopilot: {why}"),
                Report::StreamsMissing(0) => tracing::info!("every requested autopilot stream comes"),
                Report::StreamsMissing(bits) => tracing::warn!(
                    missing = ?StreamRequests::names(bits),
                    "the autopilot does not send these although asked three times (MAV_CMD_SET_MESSAGE_INTERVAL)"
                ),
                Report::MissionSwitch => {
                    self.mission_switches += 1;
                    tracing::warn!("the pilot's mission switch is up: asking the planner to start");
                    mission_pub.publish_copy(&MissionCommand {
                        stamp_ns: now,
                        sequence: self.mission_switches,
                        kind: MissionCommandKind::Start,
                        source: CommandSource::Operator,
                        ..Default::default()
                    })?;
                }
            }
        }
        // Nothing is said of the vehicle before its first heartbeat (armed? which mode?):
        // a restarted bridge must not tell the stack "disarmed, mode unknown" mid-flight.
        let heard = bridge.vehicle.state.flight_mode != sar_interfaces::messages::FlightMode::Unknown;
        if heard && ((self.state_dirty && now >= self.next_state_ns) || link_changed) {
            state_pub.publish_copy(&bridge.vehicle.state)?;
            self.next_state_ns = now + STATE_PERIOD_NS;
            self.state_dirty = false;
        }
        // The pre-flight check waits on the parameter check: tell it as soon as it moves.
        let params_changed = bridge.param_summary() != self.reported_params;
        if now >= self.next_link_report_ns || link_changed || params_changed {
            let s = decoder.stats;
            let sync = bridge.vehicle.timesync.status;
            if sync.synced && !self.was_synced {
                tracing::info!(
                    offset_ms = sync.offset_ns as f64 / 1e6,
                    rtt_us = sync.rtt_ns / 1000,
                    "time-synced with the autopilot"
                );
            }
            if sync.resets > self.reported_resets {
                tracing::warn!(
                    resets = sync.resets,
                    offset_ms = sync.offset_ns as f64 / 1e6,
                    drift_ppm = format!("{:.0}", sync.drift_ppm),
                    "the autopilot's clock jumped: time sync took the new clock over"
                );
                self.reported_resets = sync.resets;
            }
            self.was_synced = sync.synced;
            self.reported_params = bridge.param_summary();
            let (px4_params, px4_params_bad) = self.reported_params;
            link_pub.publish_copy(&LinkReport {
                stamp_ns: now,
                status: bridge.vehicle.state.link,
                losses: bridge.vehicle.losses,
                frames_in: s.frames,
                frames_out: self.frames_out,
                bytes_in: s.bytes_in,
                garbage_bytes: s.garbage_bytes,
                malformed_chunks: s.malformed_chunks,
                implausible_messages: bridge.vehicle.implausible,
                silence_ms: bridge.vehicle.silence_ms(now),
                clock_synced: sync.synced,
                clock_offset_ns: sync.offset_ns,
                clock_rtt_ns: sync.rtt_ns,
                clock_drift_ppm: sync.drift_ppm as f32,
                px4_params,
                px4_params_bad,
                clock_resets: sync.resets,
                foreign_datagrams: link.foreign_datagrams + gcs.as_ref().map_or(0, |g| g.foreign_datagrams),
                foreign_frames: bridge.autopilot.foreign_frames,
                gcs_refused: self.gcs_refused,
                streams_missing: bridge.streams_missing(),
                unsigned_frames: s.unsigned,
            })?;
            self.next_link_report_ns = now + LINK_REPORT_PERIOD_NS;
        }
        self.chunks = chunks;
        self.chunks.clear();
        Ok(Flow::Continue)
    }
}

#[cfg(test)]
mod tests {
    //! The bridge's process under the rig, the project's simulated PX4 behind a loopback
    //! socket: nothing said of the vehicle before PX4's heartbeat, the planner's command
    //! carried to PX4 and its answer back, in both modes.
    use super::*;
    use mavlink::dialects::common::MavMessage;
    use sar_interfaces::config::{FailsafePolicy, Px4BridgeConfig};
    use sar_interfaces::messages::{CommandKind, CommandOutcome, FlightMode, LinkStatus};
    use sar_interfaces::node::{Mode, Rig};
    use sar_interfaces::scenario::Scenario;
    use sar_sim_vehicle::autopilot::Autopilot;

    /// 5 ms turns: free-running, a time-sync round trip is the time between two turns,
    /// and PX4 (and the bridge) drop samples slower than 10 ms.
    const STEP_NS: u64 = 5_000_000;
    const TURNS: u32 = 1200;
    /// At 4 s, PX4 has had its GNSS fix for a second.
    const ARM_TURN: u32 = 800;

    /// PX4 on its side of the link: physics, its streams, its answers.
    struct Px4 {
        ap: Autopilot,
        link: Link,
        encoder: Encoder,
        decoder: Decoder,
        first_heartbeat_turn: Option<u32>,
    }

    impl Px4 {
        fn advance_to(&mut self, t: f64, turn: u32) {
            while self.ap.t + 1e-9 < t {
                self.ap.step((t - self.ap.t).min(0.005));
                for m in self.ap.streams_due() {
                    if matches!(m, MavMessage::HEARTBEAT(_)) {
                        self.first_heartbeat_turn.get_or_insert(turn);
                    }
                    self.link.send(&self.encoder.encode(&m)).unwrap();
                }
            }
        }

        fn answer(&mut self) {
            let mut buf = [0u8; 4096];
            while let n @ 1.. = self.link.try_recv(&mut buf).unwrap() {
                for (_, msg) in self.decoder.decode(&buf[..n]) {
                    for reply in self.ap.handle(&msg) {
                        self.link.send(&self.encoder.encode(&reply)).unwrap();
                    }
                }
            }
        }
    }

    /// (turn, armed, mode, link) of each state; (turn, kind, outcome) of each result; the
    /// last link report; the turn of PX4's first heartbeat.
    type Flown = (
        Vec<(u32, bool, FlightMode, LinkStatus)>,
        Vec<(u32, CommandKind, CommandOutcome)>,
        LinkReport,
        u32,
    );

    fn fly(mode: Mode) -> Flown {
        let rig = Rig::new("px4-bridge", mode).unwrap();
        let scenario = Scenario::paper_default();
        let link = Link::open(&"udpin:127.0.0.1:0".parse().unwrap()).unwrap();
        let to = link.local_addr().unwrap();
        let mut px4 = Px4 {
            ap: Autopilot::new(&scenario),
            link: Link::open(&format!("udp:127.0.0.1:0->{to}").parse().unwrap()).unwrap(),
            encoder: Encoder::new(1, 1),
            decoder: Decoder::datagram(),
            first_heartbeat_turn: None,
        };
        let mut node = BridgeNode::open(
            &rig.node_bus,
            Px4BridgeConfig::default(),
            &FailsafePolicy::default(),
            Some(scenario.fence()),
            link,
            None,
        )
        .unwrap();
        let states = rig.peer.subscriber::<VehicleState>().unwrap();
        let results = rig.peer.subscriber::<CommandResult>().unwrap();
        let reports = rig.peer.subscriber::<LinkReport>().unwrap();
        let commands = rig.peer.publisher::<VehicleCommand>().unwrap();
        let failsafe = rig.peer.publisher::<FailsafeState>().unwrap();
        let mut flown: Flown = (Vec::new(), Vec::new(), LinkReport::default(), 0);
        for k in 1..=TURNS {
            let now = u64::from(k) * STEP_NS;
            px4.advance_to(now as f64 / 1e9, k);
            if k % 20 == 0 {
                failsafe.publish(|m| m.stamp_ns = now).unwrap();
            }
            if k == ARM_TURN {
                commands
                    .publish_copy(&VehicleCommand {
                        stamp_ns: now,
                        sequence: 1,
                        kind: CommandKind::Arm,
                        source: CommandSource::Planner,
                        altitude_m: 0.0,
                    })
                    .unwrap();
            }
            assert_eq!(rig.turn(&mut node, now).unwrap(), Flow::Continue);
            px4.answer();
            while let Some(s) = states.try_recv().unwrap() {
                flown.0.push((k, s.armed, s.flight_mode, s.link));
            }
            while let Some(r) = results.try_recv().unwrap() {
                flown.1.push((k, r.kind, r.outcome));
            }
            while let Some(r) = reports.try_recv().unwrap() {
                flown.2 = *r;
            }
        }
        flown.3 = px4.first_heartbeat_turn.unwrap();
        flown
    }

    #[test]
    fn the_bridge_tells_nothing_before_px4s_heartbeat_and_carries_a_command_both_ways_in_both_modes() {
        let flown = Mode::BOTH.map(fly);
        for (mode, (states, results, report, heartbeat)) in Mode::BOTH.into_iter().zip(flown.clone()) {
            // PX4's first heartbeat went out before turn `heartbeat`: no state before it.
            assert!(
                states.first().is_some_and(|s| s.0 == heartbeat),
                "{mode:?}: first state {:?}, heartbeat before turn {heartbeat}",
                states.first()
            );
            assert!(states.iter().all(|s| s.3 == LinkStatus::Connected), "{mode:?}");
            // At most one state a turn (50 Hz), and the stream keeps up.
            assert!(states.windows(2).all(|w| w[0].0 < w[1].0), "{mode:?}");
            assert!(states.len() > 250, "{mode:?}: {} states in 6 s", states.len());
            // The planner's Arm: sent in its turn, PX4's answer read in the next.
            assert_eq!(
                results,
                vec![(ARM_TURN + 1, CommandKind::Arm, CommandOutcome::Accepted)],
                "{mode:?}"
            );
            // Armed from PX4's first word after the answer on, never before the command.
            let armed = states.iter().position(|s| s.1).expect("armed");
            assert!(
                states[armed].0 > ARM_TURN && states[armed..].iter().all(|s| s.1),
                "{mode:?}"
            );
            assert_eq!(report.status, LinkStatus::Connected, "{mode:?}");
            assert!(report.clock_synced, "{mode:?}: time-synced in 6 s");
            assert_eq!(report.garbage_bytes + report.foreign_datagrams, 0, "{mode:?}");
        }
        // The vehicle as the stack sees it is the same in both modes.
        let [lockstep, free] = flown;
        assert_eq!((lockstep.0, lockstep.1), (free.0, free.1));
    }
}
