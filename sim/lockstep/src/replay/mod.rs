//! Lock-step replay of a recording through services run live: the recorded outputs of the
//! sources asked for (`camera`, `vehicle`, and any of the downstream ones) go back on the
//! bus, and the downstream services not replayed (detector, tracker, planner, failsafe)
//! run live on them under the supervisor, taking their turns as in `sar sim`, so a new
//! version of one of them can be judged on an old flight ([`compare`] says what changed).
//!
//! Invariant: a live service sees each replayed input at the point of the step where it
//! saw the original: a source's messages of a step go out in its stage's slot (frames
//! after the detector's turn, as the camera renders during it), nothing is published
//! while a turn runs, and every output is drained in a fixed order, so replaying one
//! recording twice gives bit-identical outputs (the digest says so).

pub mod compare;

use crate::conductor::{Conductor, order, stage_of};
use crate::digest::{RunDigest, masked_detections, masked_status};
use crate::run::{Timing, isolate_run};
use anyhow::Context;
use compare::{Compared, Difference, Outputs, Tolerance};
use sar_interfaces::config::SarConfig;
use sar_interfaces::ipc::{Bus, FramePublisher, Subscriber};
use sar_interfaces::messages::*;
use sar_interfaces::topics::{self, Message};
use sar_interfaces::with_message_type;
use sar_recorder::read::{self, RecordedFrame};
use sar_supervisor::manifest::Manifest;
use sar_supervisor::run::run;
use sar_supervisor::up::install_stop_flag;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// A producer of bus messages whose recorded outputs a replay can publish again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Source {
    Camera,
    /// The vehicle as the bridge reported it (states, command results, link, ground
    /// link, the pilot's mission commands).
    Vehicle,
    Inference,
    Tracker,
    Planner,
    Failsafe,
}

impl Source {
    pub const ALL: [Source; 6] = [
        Source::Camera,
        Source::Vehicle,
        Source::Inference,
        Source::Tracker,
        Source::Planner,
        Source::Failsafe,
    ];
    /// What `--inputs` replays: the world the downstream services see.
    pub const INPUTS: [Source; 2] = [Source::Camera, Source::Vehicle];

    pub fn name(self) -> &'static str {
        match self {
            Source::Camera => "camera",
            Source::Vehicle => "vehicle",
            Source::Inference => "inference",
            Source::Tracker => "tracker",
            Source::Planner => "planner",
            Source::Failsafe => "failsafe",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|x| x.name() == s)
    }

    /// The topics it publishes.
    pub fn topics(self) -> &'static [&'static str] {
        match self {
            Source::Camera => &[topics::FRAMES],
            Source::Vehicle => &[
                topics::VEHICLE_STATE,
                topics::COMMAND_RESULT,
                topics::LINK_REPORT,
                topics::GROUND_LINK,
                topics::MISSION_COMMAND,
            ],
            Source::Inference => &[topics::DETECTIONS],
            Source::Tracker => &[topics::ROIS],
            Source::Planner => &[topics::SETPOINT, topics::PLANNER_STATUS, topics::VEHICLE_COMMAND],
            Source::Failsafe => &[topics::FAILSAFE_STATE],
        }
    }

    /// The lock-step stage that publishes it in a run.
    pub fn stage(self) -> LockstepStage {
        match self {
            Source::Camera => LockstepStage::Camera,
            Source::Vehicle => LockstepStage::Bridge,
            Source::Inference => LockstepStage::Inference,
            Source::Tracker => LockstepStage::Tracker,
            Source::Planner => LockstepStage::Planner,
            Source::Failsafe => LockstepStage::Failsafe,
        }
    }

    /// Whether a service can take its place live in a replay.
    pub fn can_run_live(self) -> bool {
        !matches!(self, Source::Camera | Source::Vehicle)
    }

    fn of_topic(topic: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.topics().contains(&topic))
    }
}

/// A function that publishes one message of a topic from its recorded JSON.
pub type Publish = Box<dyn Fn(&[u8]) -> anyhow::Result<()>>;

/// The publisher of topic `T` for recorded JSON (a message that does not parse as `T`
/// today is an error naming the field, never half-published).
pub fn json_publisher<T: Message + Clone>(bus: &Bus) -> anyhow::Result<Publish> {
    let p = bus.publisher::<T>()?;
    Ok(Box::new(move |json| {
        let text = std::str::from_utf8(json).context("a JSON message that is no UTF-8")?;
        let value: T = topics::parse_message(text).map_err(anyhow::Error::msg)?;
        p.publish_copy(&value)?;
        Ok(())
    }))
}

/// What `sar replay --inputs` (or `--only SOURCES`) was asked to do.
pub struct LiveReplay<'a> {
    pub file: &'a Path,
    /// The services that may run live (`deploy/replay.toml`): those not replayed start.
    pub manifest: &'a Path,
    /// Replaces the recorded configuration (the scenario is always the recorded one).
    pub config: Option<&'a Path>,
    pub replayed: BTreeSet<Source>,
    /// Compare the live outputs with the recorded ones.
    pub compare: Option<Tolerance>,
    /// Simulated ms a step; default: the recording's own step.
    pub step_ms: Option<u64>,
    /// Give up after this much wall-clock time.
    pub duration: Duration,
}

/// What a live replay did.
#[derive(Debug)]
pub struct LiveReplayReport {
    pub steps: u64,
    pub step_ns: u64,
    pub span_s: f64,
    /// Replayed messages per topic (frames included).
    pub replayed: BTreeMap<&'static str, u64>,
    /// Frames given as decoded JPEG rather than as recorded (raw).
    pub jpeg_frames: u64,
    /// Recorded messages that did not parse as their topic's type today.
    pub refused: u64,
    /// Outputs of the live services per topic.
    pub live: BTreeMap<&'static str, u64>,
    pub live_services: Vec<String>,
    pub digest: String,
    pub digest_messages: u64,
    pub differences: Option<Vec<Difference>>,
    /// Recorded detections of frames whose pixels were not recorded.
    pub detections_not_compared: u64,
    /// The first compared output that is not the very same message as recorded: topic,
    /// index, mission time (`None`: identical).
    pub first_mismatch: Option<(&'static str, usize, u64)>,
    pub damage: Option<String>,
}

/// The step of a recording made in lock-step: the largest step every message time is a
/// multiple of from the first (1 ms at least, else `fallback_ns`: a real-time recording).
pub fn recorded_step_ns(times: impl Iterator<Item = u64>, fallback_ns: u64) -> u64 {
    fn gcd(a: u64, b: u64) -> u64 {
        if b == 0 { a } else { gcd(b, a % b) }
    }
    let mut t0 = None;
    let mut g = 0u64;
    for t in times {
        let first = *t0.get_or_insert(t);
        g = gcd(g, t.abs_diff(first));
    }
    if g >= 1_000_000 { g } else { fallback_ns }
}

/// The live services' outputs as they come: for the digest, the figures and `--compare`.
struct LiveOutputs {
    detections: Option<Subscriber<Detections>>,
    rois: Option<Subscriber<RoiArray>>,
    statuses: Option<Subscriber<PlannerStatus>>,
    setpoints: Option<Subscriber<Setpoint>>,
    commands: Option<Subscriber<VehicleCommand>>,
    failsafe: Option<Subscriber<FailsafeState>>,
    digest: RunDigest,
    seen: Outputs,
}

impl LiveOutputs {
    fn new(bus: &Bus, live: &BTreeSet<Source>) -> anyhow::Result<Self> {
        let has = |s| live.contains(&s);
        Ok(Self {
            detections: has(Source::Inference).then(|| bus.subscriber()).transpose()?,
            rois: has(Source::Tracker).then(|| bus.subscriber()).transpose()?,
            statuses: has(Source::Planner).then(|| bus.subscriber()).transpose()?,
            setpoints: has(Source::Planner).then(|| bus.subscriber()).transpose()?,
            commands: has(Source::Planner).then(|| bus.subscriber()).transpose()?,
            failsafe: has(Source::Failsafe).then(|| bus.subscriber()).transpose()?,
            digest: RunDigest::new(),
            seen: Outputs::default(),
        })
    }

    /// Takes everything published so far, topic by topic in a fixed order.
    fn drain(&mut self) -> anyhow::Result<()> {
        fn take<T: Message + Clone>(
            sub: &Option<Subscriber<T>>,
            mut each: impl FnMut(&T),
        ) -> anyhow::Result<()> {
            if let Some(sub) = sub {
                while let Some(s) = sub.try_recv()? {
                    each(s.payload());
                }
            }
            Ok(())
        }
        let (d, seen) = (&mut self.digest, &mut self.seen);
        take(&self.detections, |m| {
            d.add("detections", &masked_detections(m));
            seen.detections.push(m.clone());
        })?;
        take(&self.rois, |m| {
            d.add("rois", m);
            seen.rois.push(m.clone());
        })?;
        take(&self.statuses, |m| {
            d.add("status", &masked_status(m));
            seen.statuses.push(m.clone());
        })?;
        take(&self.setpoints, |m| {
            d.add("setpoint", m);
            seen.setpoints.push(*m);
        })?;
        take(&self.commands, |m| {
            d.add("command", m);
            seen.commands.push(*m);
        })?;
        take(&self.failsafe, |m| {
            d.add("failsafe", m);
            seen.failsafe.push(*m);
        })?;
        Ok(())
    }

    fn counts(&self) -> BTreeMap<&'static str, u64> {
        let s = &self.seen;
        [
            (topics::DETECTIONS, s.detections.len()),
            (topics::ROIS, s.rois.len()),
            (topics::PLANNER_STATUS, s.statuses.len()),
            (topics::SETPOINT, s.setpoints.len()),
            (topics::VEHICLE_COMMAND, s.commands.len()),
            (topics::FAILSAFE_STATE, s.failsafe.len()),
        ]
        .into_iter()
        .filter(|(_, n)| *n > 0)
        .map(|(t, n)| (t, n as u64))
        .collect()
    }
}

/// The configuration the live services run with, written where they read it: the
/// recorded one (or `explicit`), its scenario replaced by the recorded scenario.
fn replay_config(
    metadata: &BTreeMap<String, String>,
    explicit: Option<&Path>,
    dir: &Path,
) -> anyhow::Result<PathBuf> {
    let scenario = metadata
        .get("scenario_toml")
        .filter(|s| !s.is_empty())
        .context("the recording has no scenario in its `sar` metadata (not made by sar-recorder?)")?;
    std::fs::create_dir_all(dir)?;
    let scenario_path = dir.join("scenario.toml");
    std::fs::write(&scenario_path, scenario)?;
    let mut config = match explicit {
        Some(p) => SarConfig::load(p)?,
        None => {
            let text = metadata
                .get("config_toml")
                .context("the recording has no configuration in its `sar` metadata")?;
            SarConfig::parse(text, Path::new("<the recording's configuration>"))?
        }
    };
    config.mission.scenario = scenario_path;
    config.scenario().map_err(anyhow::Error::msg)?;
    let path = dir.join("config.toml");
    std::fs::write(&path, toml::to_string(&config)?)?;
    Ok(path)
}

/// What the conducting loop did.
struct Conducted {
    steps: u64,
    replayed: BTreeMap<&'static str, u64>,
    refused: u64,
    jpeg_frames: u64,
    outputs: LiveOutputs,
}

/// One recorded input, to go out in its step and slot.
struct Input {
    log_time: u64,
    topic: &'static str,
    source: Source,
    index: usize,
}

pub fn replay_live(o: &LiveReplay) -> anyhow::Result<LiveReplayReport> {
    anyhow::ensure!(
        o.replayed.contains(&Source::Vehicle),
        "a live replay needs the vehicle replayed (there is no vehicle to fly): add `vehicle`"
    );
    let live: BTreeSet<Source> = Source::ALL
        .into_iter()
        .filter(|s| s.can_run_live() && !o.replayed.contains(s))
        .collect();
    anyhow::ensure!(
        !live.is_empty(),
        "every service is replayed, none runs live: leave out one of inference, tracker, planner, failsafe"
    );
    anyhow::ensure!(
        !live.contains(&Source::Inference) || o.replayed.contains(&Source::Camera),
        "the detector runs live but camera frames are not replayed: add `camera`, or replay `inference`"
    );
    let bytes = std::fs::read(o.file).with_context(|| format!("reading {}", o.file.display()))?;
    let (messages, damage) = read::messages(&bytes);
    let metadata = read::metadata(&bytes);
    let frames: Vec<RecordedFrame> =
        if o.replayed.contains(&Source::Camera) && live.contains(&Source::Inference) {
            read::frames(&messages)
        } else {
            Vec::new()
        };
    if live.contains(&Source::Inference) {
        anyhow::ensure!(
            frames.iter().any(|f| f.pixels.is_some()),
            "{}: no frame pixels recorded ([recorder] frame_rate_hz = 0?): the detector has nothing to see",
            o.file.display()
        );
    }
    let mut inputs: Vec<Input> = messages
        .iter()
        .enumerate()
        .filter(|(_, m)| m.channel.message_encoding == "json" && m.channel.topic != topics::FRAMES)
        .filter_map(|(index, m)| {
            let topic = topics::ALL.iter().copied().find(|t| *t == m.channel.topic)?;
            let source = Source::of_topic(topic).filter(|s| o.replayed.contains(s))?;
            Some(Input {
                log_time: m.log_time,
                topic,
                source,
                index,
            })
        })
        .collect();
    inputs.sort_by_key(|i| i.log_time);
    anyhow::ensure!(
        !inputs.is_empty(),
        "{}: nothing of {:?} to replay",
        o.file.display(),
        o.replayed
    );
    let mut recorded = Outputs::default();
    for m in &messages {
        let source = Source::of_topic(&m.channel.topic);
        if source.is_some_and(|s| live.contains(&s)) && m.channel.message_encoding == "json" {
            recorded
                .take_json(&m.channel.topic, &m.data)
                .map_err(anyhow::Error::msg)?;
        }
    }
    // From the recording's first message, whatever its topic: the recorded services ran
    // from then on (their timers' phases start there), inputs or not.
    let t0 = messages
        .iter()
        .map(|m| m.log_time)
        .min()
        .unwrap_or(inputs[0].log_time);
    let t_end = inputs
        .last()
        .map_or(t0, |i| i.log_time)
        .max(frames.last().map_or(0, |f| f.log_time));
    let step_ns = match o.step_ms {
        Some(ms) => ms.max(1) * 1_000_000,
        None => recorded_step_ns(messages.iter().map(|m| m.log_time), 50_000_000),
    };

    let mut manifest = Manifest::load(o.manifest)?;
    let live_stages: std::collections::HashSet<LockstepStage> = live.iter().map(|s| s.stage()).collect();
    manifest
        .services
        .retain(|s| stage_of(&s.binary).is_some_and(|st| live_stages.contains(&st)));
    // A dependency on a replayed service is met by the recording.
    let kept: BTreeSet<String> = manifest.services.iter().map(|s| s.name.clone()).collect();
    for s in &mut manifest.services {
        s.depends_on.retain(|d| kept.contains(d));
    }
    for s in &live {
        anyhow::ensure!(
            manifest
                .services
                .iter()
                .any(|m| stage_of(&m.binary) == Some(s.stage())),
            "{}: no service for the {} (it should run live)",
            o.manifest.display(),
            s.name()
        );
    }
    let stage_names: BTreeMap<String, LockstepStage> = manifest
        .services
        .iter()
        .filter_map(|s| Some((s.name.clone(), stage_of(&s.binary)?)))
        .collect();
    let live_services: Vec<String> = manifest.services.iter().map(|s| s.name.clone()).collect();

    let ns = isolate_run(Timing::Lockstep {
        step_ms: step_ns / 1_000_000,
        max_speed: None,
    })?;
    let config_dir = std::env::temp_dir().join(format!("sar-replay-{}", std::process::id()));
    let config_path = replay_config(&metadata, o.config, &config_dir)?;
    // SAFETY: still before any thread of this process exists (isolate_run's rule).
    unsafe { std::env::set_var(sar_interfaces::config::CONFIG_ENV, &config_path) };
    let stop = install_stop_flag()?;
    eprintln!(
        "replay: {} lock-step ({} ms a step, {:.1} s), replaying {}, live: {} (namespace {ns})",
        o.file.display(),
        step_ns / 1_000_000,
        (t_end - t0) as f64 / 1e9,
        o.replayed.iter().map(|s| s.name()).collect::<Vec<_>>().join(", "),
        live_services.join(", ")
    );
    let runner_stop = stop.clone();
    let runner = std::thread::spawn(move || run(&manifest, runner_stop));

    let result = (|| -> anyhow::Result<Conducted> {
        let bus = Bus::new("sar-replay")?;
        let mut publishers: BTreeMap<&'static str, Publish> = BTreeMap::new();
        for i in &inputs {
            if !publishers.contains_key(i.topic) {
                let p = with_message_type!(i.topic, T => json_publisher::<T>(&bus)).expect("a bus topic")?;
                publishers.insert(i.topic, p);
            }
        }
        let frame_out: Option<FramePublisher> = match frames.iter().map(|f| f.header.payload_len()).max() {
            Some(bytes) if !frames.is_empty() => Some(bus.frame_publisher(bytes.max(1))?),
            _ => None,
        };
        let mut outputs = LiveOutputs::new(&bus, &live)?;
        let mut conductor = Conductor::new(&bus, stage_names)?;
        let go_on = || !stop.load(Ordering::SeqCst);
        let start = Instant::now();
        // A first turn with nothing published: every live service is up and subscribed
        // before the first recorded input goes out (the detector loads its model).
        for group in order() {
            let turns: Vec<LockstepStage> = group
                .iter()
                .copied()
                .filter(|s| live_stages.contains(s))
                .collect();
            if !turns.is_empty() && !conductor.turns(&bus, 0, t0, &turns)? {
                anyhow::bail!("stopped");
            }
        }
        outputs.drain()?;
        let (mut next_input, mut next_frame) = (0usize, 0usize);
        let mut replayed: BTreeMap<&'static str, u64> = BTreeMap::new();
        let (mut refused, mut jpeg_frames) = (0u64, 0u64);
        let mut step = 1u64;
        let mut last_progress = Instant::now();
        loop {
            let now = t0 + (step - 1) * step_ns;
            if now > t_end || !go_on() {
                break;
            }
            anyhow::ensure!(
                start.elapsed() < o.duration,
                "the replay took more than {:.0} s of wall-clock time",
                o.duration.as_secs_f64()
            );
            // This step's inputs, each in its source's slot.
            let due_end = inputs[next_input..]
                .iter()
                .take_while(|i| i.log_time <= now)
                .count()
                + next_input;
            for group in order() {
                for i in &inputs[next_input..due_end] {
                    if group.contains(&i.source.stage()) {
                        match publishers[i.topic](&messages[i.index].data) {
                            Ok(()) => *replayed.entry(i.topic).or_default() += 1,
                            Err(e) => {
                                refused += 1;
                                if refused.is_power_of_two() {
                                    tracing::warn!(
                                        refused,
                                        "a recorded {} message not replayed: {e:#}",
                                        i.topic
                                    );
                                }
                            }
                        }
                    }
                }
                let turns: Vec<LockstepStage> = group
                    .iter()
                    .copied()
                    .filter(|s| live_stages.contains(s))
                    .collect();
                if !turns.is_empty() && !conductor.turns(&bus, step, now, &turns)? {
                    anyhow::bail!("stopped");
                }
                if group.contains(&LockstepStage::Camera)
                    && let Some(out) = &frame_out
                {
                    // The camera renders during the detector's turn: its frames of this
                    // step are taken in the next.
                    while let Some(f) = frames.get(next_frame).filter(|f| f.log_time <= now) {
                        next_frame += 1;
                        match read::frame_pixels(&messages, f) {
                            Ok((header, pixels)) => {
                                out.publish(header, |px| px.copy_from_slice(&pixels))?;
                                *replayed.entry(topics::FRAMES).or_default() += 1;
                                if matches!(f.pixels, Some(read::FramePixels::Jpeg(_))) {
                                    jpeg_frames += 1;
                                }
                            }
                            Err(why) => {
                                refused += 1;
                                if refused.is_power_of_two() {
                                    tracing::warn!(refused, "a recorded frame not replayed: {why}");
                                }
                            }
                        }
                    }
                }
                outputs.drain()?;
            }
            next_input = due_end;
            // A line every 10 s, as `sar sim` does: the services log between them.
            if last_progress.elapsed() >= Duration::from_secs(10) {
                last_progress = Instant::now();
                let at = (now - t0) as f64 / 1e9;
                let span = (t_end - t0) as f64 / 1e9;
                eprintln!(
                    "  replay {at:>7.1} / {span:.1} s ({:5.1} %), {} live outputs",
                    100.0 * at / span.max(1e-9),
                    outputs.digest.messages
                );
            }
            step += 1;
        }
        Ok(Conducted {
            steps: step - 1,
            replayed,
            refused,
            jpeg_frames,
            outputs,
        })
    })();
    stop.store(true, Ordering::SeqCst);
    let reports = runner
        .join()
        .map_err(|_| anyhow::anyhow!("supervisor thread panicked"))?;
    let _ = std::fs::remove_dir_all(&config_dir);
    let Conducted {
        steps,
        replayed,
        refused,
        jpeg_frames,
        outputs,
    } = result?;
    for r in &reports {
        if let sar_supervisor::run::FinalState::GaveUp(why) = &r.final_state {
            anyhow::bail!("the supervisor gave up on {}: {why}", r.name);
        }
    }
    let which = Compared {
        detections: live.contains(&Source::Inference),
        rois: live.contains(&Source::Tracker),
        planner: live.contains(&Source::Planner),
        failsafe: live.contains(&Source::Failsafe),
    };
    // Detections of frames the recording has no pixels of cannot be made again: only
    // those of replayed frames are compared.
    let replayed_frames: BTreeSet<u64> = frames
        .iter()
        .filter(|f| f.pixels.is_some())
        .map(|f| f.header.sequence)
        .collect();
    let before = recorded.detections.len();
    if which.detections {
        recorded
            .detections
            .retain(|d| replayed_frames.contains(&d.frame_sequence));
    }
    let detections_not_compared = (before - recorded.detections.len()) as u64;
    let differences = o
        .compare
        .as_ref()
        .map(|tol| compare::compare(&recorded, &outputs.seen, which, tol));
    let first_mismatch = compare::first_mismatch(&recorded, &outputs.seen, which);
    Ok(LiveReplayReport {
        first_mismatch,
        detections_not_compared,
        steps,
        step_ns,
        span_s: (t_end - t0) as f64 / 1e9,
        replayed,
        jpeg_frames,
        refused,
        live: outputs.counts(),
        live_services,
        digest: outputs.digest.hex(),
        digest_messages: outputs.digest.messages,
        differences,
        damage,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_step_of_a_lockstep_recording_is_found_and_a_realtime_one_gets_the_default() {
        let ms = 1_000_000;
        assert_eq!(
            recorded_step_ns([5 * ms, 55 * ms, 155 * ms, 55 * ms].into_iter(), 7),
            50 * ms
        );
        assert_eq!(recorded_step_ns([0, 100 * ms, 300 * ms].into_iter(), 7), 100 * ms);
        assert_eq!(recorded_step_ns([3, 1_000_017, 2_500_101].into_iter(), 7), 7);
        assert_eq!(recorded_step_ns(std::iter::empty(), 7), 7);
    }

    #[test]
    fn every_bus_output_has_one_source_and_only_downstream_ones_run_live() {
        for t in topics::ALL {
            let owners = Source::ALL.iter().filter(|s| s.topics().contains(t)).count();
            assert!(owners <= 1, "{t} has {owners} sources");
        }
        assert_eq!(Source::of_topic(topics::ROIS), Some(Source::Tracker));
        assert_eq!(Source::parse("vehicle"), Some(Source::Vehicle));
        assert_eq!(Source::parse("bogus"), None);
        assert!(Source::INPUTS.iter().all(|s| !s.can_run_live()));
        assert!(Source::ALL.iter().filter(|s| s.can_run_live()).count() == 4);
    }

    /// What a replay publishes in a source's place is what the graph says that node gives,
    /// in the turn the graph gives it.
    #[test]
    fn each_source_replays_only_outputs_of_its_node_in_the_graph() {
        let g = sar_interfaces::graph::graph();
        for s in Source::ALL {
            let node = g
                .node_of_stage(s.stage())
                .unwrap_or_else(|| panic!("no node takes the {} stage", s.name()));
            for t in s.topics() {
                assert!(
                    node.outputs.iter().any(|o| o == t),
                    "the replay's {} publishes {t}, which the graph's {} does not give",
                    s.name(),
                    node.name
                );
            }
        }
    }
}
