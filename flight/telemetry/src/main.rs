//! `sar-telemetry`: the bus to the ground over Zenoh, and the ground stations' heartbeats
//! back to the bus as the ground link the failsafe watches. Late joiners ask (a Zenoh
//! query on `sar/<vehicle_id>/**`) for the newest of every key, and for the events after
//! the last they have (`sar/<vehicle_id>/events/*?since=N`). The session opens in the
//! background: the vehicle starts without the ground, keeps its events, and sends once
//! the ground is there. Commands (`sar/<vehicle_id>/cmd/<name>`) are queries too: each goes
//! to the planner or the bridge over the bus, and the query is answered with the outcome.

use clap::Parser;
use sar_interfaces::clock::Every;
use sar_interfaces::config::{SarConfig, TelemetryConfig};
use sar_interfaces::ipc::{Bus, FrameSubscriber, Publisher, Subscriber, Wakeable};
use sar_interfaces::messages::*;
use sar_interfaces::node::{Flow, Node, Turn, run as run_node};
use sar_telemetry::{
    BusCommand, CommandQuery, CommandReply, Delivery, GROUND_HEARTBEATS, GroundStations, Keys, LinkCount,
    Outgoing, PendingCommands, Telemetry, decide_command, since_of, station_of,
};
use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Duration;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;
use zenoh::qos::{CongestionControl, Priority};

#[derive(Parser)]
#[command(name = "sar-telemetry", about = "Forwards the bus to the ground over Zenoh")]
struct Args {
    /// Configuration file (default: $SAR_CONFIG, else built-in defaults).
    #[arg(long)]
    config: Option<PathBuf>,
}

fn main() {
    sar_interfaces::logging::run_service("telemetry", || run(Args::parse()));
}

/// The Zenoh configuration: the file's (if any), then `[telemetry]`'s mode and
/// endpoints, scouting off unless the file turns it on.
fn zenoh_config(cfg: &TelemetryConfig) -> anyhow::Result<zenoh::Config> {
    let mut z = match &cfg.zenoh_config {
        Some(p) => zenoh::Config::from_file(p)
            .map_err(|e| anyhow::anyhow!("[telemetry] zenoh_config {}: {e}", p.display()))?,
        None => {
            let mut z = zenoh::Config::default();
            z.insert_json5("scouting/multicast/enabled", "false")
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            z
        }
    };
    let set = |z: &mut zenoh::Config, key: &str, value: String| {
        z.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("[telemetry] {key} = {value}: {e}"))
    };
    set(&mut z, "mode", serde_json::to_string(&cfg.mode)?)?;
    set(&mut z, "connect/endpoints", serde_json::to_string(&cfg.connect)?)?;
    set(&mut z, "listen/endpoints", serde_json::to_string(&cfg.listen)?)?;
    // The vehicle boots whether or not the radio reaches the ground yet, and keeps trying.
    set(&mut z, "connect/exit_on_failure", "false".into())?;
    set(&mut z, "connect/timeout_ms", "0".into())?;
    Ok(z)
}

/// The Zenoh side, once the session is open: the session, its queryable and heartbeat
/// subscriber, and a publisher per key (declared on first use with the key's delivery).
struct Ground {
    session: zenoh::Session,
    queries: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    commands: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    heartbeats: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    publishers: HashMap<(String, bool), zenoh::pubsub::Publisher<'static>>,
}

impl Ground {
    fn declare(session: zenoh::Session, keys: &Keys) -> anyhow::Result<Self> {
        let queries = session
            .declare_queryable(keys.all())
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the queryable {}: {e}", keys.all()))?;
        let commands = session
            .declare_queryable(keys.of("cmd/*"))
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the command queryable: {e}"))?;
        let heartbeats = session
            .declare_subscriber(GROUND_HEARTBEATS)
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to {GROUND_HEARTBEATS}: {e}"))?;
        Ok(Self {
            session,
            queries,
            commands,
            heartbeats,
            publishers: HashMap::new(),
        })
    }

    fn put(&mut self, o: &Outgoing) -> anyhow::Result<()> {
        let reliable = o.delivery == Delivery::Reliable;
        let encoding = if o.jpeg {
            Encoding::IMAGE_JPEG
        } else {
            Encoding::APPLICATION_JSON
        };
        let p = match self.publishers.entry((o.key.clone(), reliable)) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => {
                let (cc, priority) = if reliable {
                    (CongestionControl::Block, Priority::InteractiveHigh)
                } else {
                    (CongestionControl::Drop, Priority::DataLow)
                };
                let p = self
                    .session
                    .declare_publisher(o.key.clone())
                    .encoding(encoding)
                    .congestion_control(cc)
                    .priority(priority)
                    .wait()
                    .map_err(|e| anyhow::anyhow!("declaring {}: {e}", o.key))?;
                e.insert(p)
            }
        };
        p.put(o.json.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("putting {}: {e}", o.key))
    }

    /// Whether a router or a peer is connected now.
    fn reachable(&self) -> bool {
        self.session.info().routers_zid().wait().next().is_some()
            || self.session.info().peers_zid().wait().next().is_some()
    }
}

/// Opens the session on a thread of its own, trying again every second: a client's open
/// fails while its router is out of reach, and the vehicle must not wait for the ground.
fn open_in_background(z: zenoh::Config) -> std::sync::mpsc::Receiver<zenoh::Session> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut tries = 0u64;
        loop {
            match zenoh::open(z.clone()).wait() {
                Ok(s) => {
                    let _ = tx.send(s);
                    return;
                }
                Err(e) => {
                    tries += 1;
                    if tries.is_power_of_two() {
                        tracing::warn!(
                            tries,
                            "the ground is out of reach, trying again every second: {e}"
                        );
                    }
                    std::thread::sleep(Duration::from_secs(1));
                }
            }
        }
    });
    rx
}

fn run(args: Args) -> anyhow::Result<()> {
    let config = SarConfig::load_or_default(args.config.as_deref())?;
    let cfg = config.telemetry.clone();
    anyhow::ensure!(
        cfg.mode == "peer" || !cfg.connect.is_empty(),
        "[telemetry] connect is empty: a client needs the ground station's router (e.g. connect = [\"tcp/192.168.10.1:7447\"])"
    );
    let scenario = config.scenario().map_err(anyhow::Error::msg)?;
    let bus = Bus::new("telemetry")?;
    let mut node = TelemetryNode::open(&bus, &cfg, &scenario)?;
    // Subscribed to the bus: from here on nothing of it is missed (a readiness signal).
    tracing::info!(
        vehicle = %cfg.vehicle_id,
        mode = %cfg.mode,
        connect = ?cfg.connect,
        listen = ?cfg.listen,
        "telemetry up"
    );
    run_node(&bus, &mut node)?;
    let TelemetryNode {
        sent,
        failed,
        unsent,
        link,
        ..
    } = node;
    tracing::info!(
        sent,
        failed,
        unsent,
        drops = link.drops,
        reconnects = link.reconnects,
        "stopped"
    );
    Ok(())
}

/// How long a command waits for the planner's or the bridge's answer, s.
const COMMAND_TIMEOUT_S: f64 = 5.0;

/// Answers a command query with the reply's JSON (a reply that cannot be sent is logged:
/// the station may have given up).
fn reply_command(q: &zenoh::query::Query, r: &CommandReply) {
    let json = serde_json::to_vec(r).expect("a reply serialises");
    if let Err(e) = q
        .reply(q.key_expr().clone(), json)
        .encoding(Encoding::APPLICATION_JSON)
        .wait()
    {
        tracing::warn!(
            command = r.command.name(),
            "the command's answer did not go out: {e}"
        );
    }
}

/// A late joiner's query: the newest sample of every key it names, and the events after
/// `since` (all kept, without one) whose keys it names.
fn answer(
    q: &zenoh::query::Query,
    t: &Telemetry,
    budget: &mut sar_telemetry::QueryBudget,
    now_ns: u64,
) -> anyhow::Result<()> {
    let asked = q.key_expr().clone();
    let key = |k: String| KeyExpr::try_from(k).map_err(|e| anyhow::anyhow!("a telemetry key: {e}"));
    let since = match since_of(q.parameters().as_str()) {
        Ok(s) => s,
        Err(why) => {
            q.reply_err(why).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
            return Ok(());
        }
    };
    let mut replies: Vec<(KeyExpr<'static>, Vec<u8>, bool)> = Vec::new();
    for e in t.events_after(since) {
        let k = key(t.keys().event(e.seq))?;
        if asked.intersects(&k) {
            replies.push((k, serde_json::to_vec(e)?, false));
        }
    }
    for (k, payload, jpeg) in t.all_latest() {
        let k = key(k.to_owned())?;
        if asked.intersects(&k) {
            replies.push((k, payload.to_vec(), jpeg));
        }
    }
    // Priced before anything is sent: a query costs the radio what its answers weigh.
    let bytes = replies.iter().map(|(k, p, _)| k.as_str().len() + p.len()).sum();
    if let Err(why) = budget.admit(bytes, now_ns) {
        tracing::warn!(key = %asked, "query refused: {why}");
        q.reply_err(why).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
        return Ok(());
    }
    for (k, payload, jpeg) in replies {
        q.reply(k, payload)
            .encoding(if jpeg {
                Encoding::IMAGE_JPEG
            } else {
                Encoding::APPLICATION_JSON
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("answering {asked}: {e}"))?;
    }
    Ok(())
}

/// Telemetry as the runtime drives it: an observer (no lock-step turn) woken by any of the
/// topics it forwards, and at least every 50 ms for Zenoh's polled handlers (queries,
/// heartbeats, commands).
struct TelemetryNode {
    opening: std::sync::mpsc::Receiver<zenoh::Session>,
    ground: Option<Ground>,
    telemetry: Telemetry,
    keys: Keys,
    mission: Outgoing,
    home: GeoPoint,
    states: Subscriber<VehicleState>,
    rois: Subscriber<RoiArray>,
    statuses: Subscriber<PlannerStatus>,
    failsafe: Subscriber<FailsafeState>,
    links: Subscriber<LinkReport>,
    health: Subscriber<SupervisorHealth>,
    texts: Subscriber<AutopilotText>,
    detections: Subscriber<Detections>,
    storage: Subscriber<StorageStatus>,
    frames: FrameSubscriber,
    thumbs: sar_telemetry::thumbs::Thumbnails,
    thumbed: std::collections::BTreeSet<u32>,
    ground_out: Publisher<GroundLink>,
    vehicle_results: Subscriber<CommandResult>,
    mission_results: Subscriber<MissionCommandResult>,
    vehicle_commands: Publisher<VehicleCommand>,
    mission_commands: Publisher<MissionCommand>,
    pending: PendingCommands,
    command_limit: sar_telemetry::CommandLimit,
    query_budget: sar_telemetry::QueryBudget,
    waiting: HashMap<u64, zenoh::query::Query>,
    failsafe_action: FailsafeAction,
    stations: GroundStations,
    ground_every: Every,
    link_check: Every,
    link: LinkCount,
    sent: u64,
    failed: u64,
    unsent: u64,
}

impl TelemetryNode {
    /// Telemetry for `cfg`'s vehicle flying `scenario`, subscribed to `bus` (from its
    /// return on, nothing of the bus is missed), its Zenoh session opening in the background.
    fn open(
        bus: &Bus,
        cfg: &TelemetryConfig,
        scenario: &sar_interfaces::scenario::Scenario,
    ) -> anyhow::Result<Self> {
        let opening = open_in_background(zenoh_config(cfg)?);
        let ground: Option<Ground> = None;
        let mut telemetry = Telemetry::new(&cfg.vehicle_id, cfg);
        let keys = telemetry.keys().clone();
        let mission = telemetry.on_mission(&sar_telemetry::ground::MissionInfo {
            fence: scenario.fence().vertices,
            home: scenario.home,
            scenario: scenario.name.clone(),
        });
        let states = bus.subscriber::<VehicleState>()?;
        let rois = bus.subscriber::<RoiArray>()?;
        let statuses = bus.subscriber::<PlannerStatus>()?;
        let failsafe = bus.subscriber::<FailsafeState>()?;
        let links = bus.subscriber::<LinkReport>()?;
        let health = bus.subscriber::<SupervisorHealth>()?;
        let texts = bus.subscriber::<AutopilotText>()?;
        let detections = bus.subscriber::<Detections>()?;
        let storage = bus.subscriber::<StorageStatus>()?;
        let frames = bus.frame_subscriber()?;
        let thumbs =
            sar_telemetry::thumbs::Thumbnails::new(scenario.camera.hfov_deg, scenario.camera.mount_pitch_deg);
        let thumbed = std::collections::BTreeSet::new();
        let ground_out = bus.publisher::<GroundLink>()?;
        let vehicle_results = bus.subscriber::<CommandResult>()?;
        let mission_results = bus.subscriber::<MissionCommandResult>()?;
        let vehicle_commands = bus.publisher::<VehicleCommand>()?;
        let mission_commands = bus.publisher::<MissionCommand>()?;
        let pending = PendingCommands::new(COMMAND_TIMEOUT_S);
        let command_limit = sar_telemetry::CommandLimit::default();
        let query_budget = sar_telemetry::QueryBudget::default();
        let waiting: HashMap<u64, zenoh::query::Query> = HashMap::new();

        Ok(TelemetryNode {
            opening,
            ground,
            telemetry,
            keys,
            mission,
            home: scenario.home,
            states,
            rois,
            statuses,
            failsafe,
            links,
            health,
            texts,
            detections,
            storage,
            frames,
            thumbs,
            thumbed,
            ground_out,
            vehicle_results,
            mission_results,
            vehicle_commands,
            mission_commands,
            pending,
            command_limit,
            query_budget,
            waiting,
            failsafe_action: FailsafeAction::None,
            stations: GroundStations::default(),
            ground_every: Every::hz(1.0),
            link_check: Every::hz(1.0),
            link: LinkCount::default(),
            sent: 0,
            failed: 0,
            unsent: 0,
        })
    }
}

impl Node for TelemetryNode {
    type Error = anyhow::Error;

    fn name(&self) -> &'static str {
        "telemetry"
    }

    fn wakers(&self) -> Vec<&dyn Wakeable> {
        vec![
            &self.texts,
            &self.states,
            &self.rois,
            &self.statuses,
            &self.failsafe,
            &self.links,
            &self.health,
            &self.detections,
            &self.vehicle_results,
            &self.mission_results,
            &self.storage,
        ]
    }

    fn idle(&self) -> Duration {
        Duration::from_millis(50)
    }

    fn turn(&mut self, turn: &Turn) -> anyhow::Result<Flow> {
        let now = turn.now_ns;
        let TelemetryNode {
            opening,
            ground,
            telemetry,
            keys,
            mission,
            home,
            states,
            rois,
            statuses,
            failsafe,
            links,
            health,
            texts,
            detections,
            storage,
            frames,
            thumbs,
            thumbed,
            ground_out,
            vehicle_results,
            mission_results,
            vehicle_commands,
            mission_commands,
            pending,
            command_limit,
            query_budget,
            waiting,
            stations,
            ground_every,
            link_check,
            link,
            ..
        } = self;
        if ground.is_none()
            && let Ok(session) = opening.try_recv()
        {
            tracing::info!(zid = %session.zid(), "Zenoh session open");
            let mut g = Ground::declare(session, keys)?;
            if let Err(e) = g.put(mission) {
                tracing::warn!("the mission's facts did not go out (a query still answers them): {e:#}");
            }
            *ground = Some(g);
        }
        let mut out: Vec<Outgoing> = Vec::new();
        while let Some(f) = frames.try_recv()? {
            thumbs.on_frame(f.user_header(), f.payload());
        }
        while let Some(s) = states.try_recv()? {
            thumbs.on_state(&s);
            out.extend(telemetry.on_state(&s, now));
        }
        while let Some(d) = detections.try_recv()? {
            thumbs.on_detections(&d);
            out.extend(telemetry.on_detections(&d, now));
        }
        while let Some(r) = rois.try_recv()? {
            out.extend(telemetry.on_rois(&r));
            // Until the frame that saw it is here (it may be seen again, later).
            for roi in r.items.iter().filter(|r| r.state != RoiState::Tentative) {
                if !thumbed.contains(&roi.id)
                    && let Some(jpeg) = thumbs.of(roi)
                {
                    thumbed.insert(roi.id);
                    out.push(telemetry.on_thumbnail(roi.id, jpeg));
                }
            }
        }
        while let Some(s) = statuses.try_recv()? {
            out.extend(telemetry.on_planner(&s, now));
        }
        while let Some(f) = failsafe.try_recv()? {
            self.failsafe_action = f.action;
            out.extend(telemetry.on_failsafe(&f, now));
        }
        let mut replies: Vec<CommandReply> = Vec::new();
        while let Some(r) = vehicle_results.try_recv()? {
            replies.extend(pending.on_vehicle_result(&r));
        }
        while let Some(r) = mission_results.try_recv()? {
            replies.extend(pending.on_mission_result(&r));
        }
        replies.extend(pending.expired(now));
        for r in &replies {
            let q = waiting.remove(&r.sequence);
            tracing::info!(
                command = r.command.name(),
                station = %r.station,
                sequence = r.sequence,
                outcome = ?r.outcome,
                "ground command: {}",
                r.reason
            );
            if let Some(q) = q {
                reply_command(&q, r);
            }
            out.push(telemetry.on_command_reply(r, now));
        }
        while let Some(l) = links.try_recv()? {
            out.extend(telemetry.on_link(&l, now));
        }
        while let Some(h) = health.try_recv()? {
            out.extend(telemetry.on_health(&h, now));
        }
        while let Some(t) = texts.try_recv()? {
            out.push(telemetry.on_autopilot_text(&t));
        }
        while let Some(s) = storage.try_recv()? {
            out.push(telemetry.on_storage(&s));
        }
        let Some(g) = ground.as_mut() else {
            // No session yet: what matters is kept (the newest of every key, the events)
            // for the ground to ask for; the rest is stale by the time it could go.
            self.unsent += out.len() as u64;
            // The ground link once a second even so: the bus sees this publisher is
            // alive and heard nobody.
            if ground_every.due(now) {
                ground_out.publish_copy(&stations.link(now))?;
            }
            return Ok(Flow::Continue);
        };
        for o in &out {
            match g.put(o) {
                Ok(()) => self.sent += 1,
                Err(e) => {
                    self.failed += 1;
                    if self.failed.is_power_of_two() {
                        tracing::warn!(self.failed, "not sent: {e:#}");
                    }
                }
            }
        }
        let mut heard = false;
        while let Ok(Some(s)) = g.heartbeats.try_recv() {
            if let Some(station) = station_of(s.key_expr().as_str()) {
                stations.heard(station, now);
                heard = true;
            }
        }
        if heard || ground_every.due(now) {
            ground_out.publish_copy(&stations.link(now))?;
        }
        while let Ok(Some(q)) = g.queries.try_recv() {
            answer(&q, telemetry, query_budget, now)?;
        }
        while let Ok(Some(q)) = g.commands.try_recv() {
            // Borrowed where Zenoh holds the payload in one piece: no copy per query.
            let payload = q.payload().map(|p| p.to_bytes()).unwrap_or_default();
            let (command, station, target) = match decide_command(
                keys,
                q.key_expr().as_str(),
                q.parameters().as_str(),
                &payload,
                *home,
                self.failsafe_action,
                (command_limit, now),
            ) {
                CommandQuery::NotACommand => continue,
                CommandQuery::Unknown { station, why } => {
                    tracing::warn!(%station, "ground command refused: {why}");
                    let _ = q.reply_err(why).wait();
                    continue;
                }
                CommandQuery::Refused { reply, by_failsafe } => {
                    tracing::warn!(command = reply.command.name(), station = %reply.station, "ground command refused: {}", reply.reason);
                    reply_command(&q, &reply);
                    if by_failsafe {
                        let e = telemetry.on_command_reply(&reply, now);
                        let _ = g.put(&e);
                    }
                    continue;
                }
                CommandQuery::Accepted {
                    command,
                    station,
                    target,
                } => (command, station, target),
            };
            let sequence = pending.submit(command, &station, now);
            tracing::info!(command = command.name(), %station, sequence, "ground command");
            match command.on_bus() {
                BusCommand::Mission(kind) => mission_commands.publish_copy(&MissionCommand {
                    stamp_ns: now,
                    sequence,
                    kind,
                    source: CommandSource::Ground,
                    target,
                })?,
                BusCommand::Vehicle(kind) => vehicle_commands.publish_copy(&VehicleCommand {
                    stamp_ns: now,
                    sequence,
                    kind,
                    source: CommandSource::Ground,
                    altitude_m: 0.0,
                })?,
            }
            waiting.insert(sequence, q);
        }
        if link_check.due(now)
            && let Some(up) = link.observe(g.reachable())
        {
            if up {
                tracing::info!(reconnects = link.reconnects, "ground reachable");
            } else {
                tracing::warn!(
                    drops = link.drops,
                    "ground unreachable: states are dropped, events kept for the ground to ask for"
                );
            }
        }
        Ok(Flow::Continue)
    }
}

#[cfg(test)]
mod tests {
    //! Telemetry's process under the rig against a real Zenoh ground station on loopback:
    //! the vehicle's state goes to the ground, the station's heartbeat comes back to the
    //! bus as the ground link, in both modes. Zenoh delivers on its own threads, so the
    //! test turns the node until each thing has arrived (readiness, bounded only against
    //! a hang), and asserts what arrived.
    use super::*;
    use sar_interfaces::node::{Mode, Rig};
    use sar_interfaces::scenario::Scenario;
    use std::time::Instant;

    const STEP_NS: u64 = 100_000_000;
    const HANG: Duration = Duration::from_secs(60);

    fn station(port: u16) -> zenoh::Session {
        let mut z = zenoh::Config::default();
        for (k, v) in [
            ("mode", "\"peer\"".to_string()),
            ("scouting/multicast/enabled", "false".into()),
            ("listen/endpoints", format!("[\"tcp/127.0.0.1:{port}\"]")),
        ] {
            z.insert_json5(k, &v).unwrap();
        }
        zenoh::open(z).wait().unwrap()
    }

    #[test]
    fn the_state_goes_to_the_ground_and_the_stations_heartbeat_comes_back_as_the_ground_link_in_both_modes() {
        for mode in Mode::BOTH {
            let port = std::net::TcpListener::bind("127.0.0.1:0")
                .unwrap()
                .local_addr()
                .unwrap()
                .port();
            let ground = station(port);
            let state_sub = ground.declare_subscriber("sar/rig1/state").wait().unwrap();
            let cfg = TelemetryConfig {
                vehicle_id: "rig1".into(),
                connect: vec![format!("tcp/127.0.0.1:{port}")],
                ..Default::default()
            };
            let rig = Rig::new("telemetry", mode).unwrap();
            let mut node = TelemetryNode::open(&rig.node_bus, &cfg, &Scenario::paper_default()).unwrap();
            let states = rig.peer.publisher::<VehicleState>().unwrap();
            let links = rig.peer.subscriber::<GroundLink>().unwrap();
            let started = Instant::now();
            let clock = std::cell::Cell::new(0);
            let turn = |node: &mut TelemetryNode| {
                assert!(started.elapsed() < HANG, "{mode:?}: hung");
                clock.set(clock.get() + STEP_NS);
                assert_eq!(rig.turn(node, clock.get()).unwrap(), Flow::Continue);
                clock.get()
            };
            // Before the session: the ground link still says once a second that nobody is heard.
            turn(&mut node);
            // Samples are copied out: a subscriber may hold only two borrowed at once.
            let received = || links.try_recv().unwrap().map(|s| (*s).clone());
            let first = received().expect("a ground link before the session");
            assert!(first.peers.is_empty() && first.last_heard_ns().is_none());
            while node.ground.is_none() {
                turn(&mut node);
            }
            // A state a turn, each with its own north, until one is on the ground.
            let sent_from = clock.get();
            let got = loop {
                let t = clock.get() + STEP_NS;
                states
                    .publish(|s| {
                        s.stamp_ns = t;
                        s.position_ned.north = t as f64 / 1e9;
                    })
                    .unwrap();
                turn(&mut node);
                if let Ok(Some(sample)) = state_sub.try_recv() {
                    break serde_json::from_slice::<serde_json::Value>(&sample.payload().to_bytes()).unwrap();
                }
            };
            let (stamp, north) = (
                got["stamp_ns"].as_u64().unwrap(),
                got["position_ned"]["north"].as_f64().unwrap(),
            );
            assert!(stamp > sent_from && stamp <= clock.get(), "{mode:?}: {got}");
            assert_eq!(north, stamp as f64 / 1e9, "{mode:?}: the state as published");
            // The station's heartbeat, until the bus hears of it.
            let heard = loop {
                ground.put("sar/ground/base/heartbeat", "{}").wait().unwrap();
                let t = turn(&mut node);
                if let Some(l) = std::iter::from_fn(received).last()
                    && let Some(h) = l.last_heard_ns()
                {
                    break (l, h, t);
                }
            };
            let (link, heard_ns, at) = heard;
            assert_eq!(link.peers.len(), 1, "{mode:?}: one station");
            assert_eq!(heard_ns, at, "{mode:?}: heard in the turn that took it");
            assert_eq!(link.via, GroundLinkVia::Zenoh, "{mode:?}");
        }
    }
}
