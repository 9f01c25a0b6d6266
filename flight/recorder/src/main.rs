//! `sar-recorder`: every topic of the bus (the one list in `interfaces`) into a crash-safe
//! MCAP file, with JPEG camera frames at `[recorder] frame_rate_hz` and Foxglove's views
//! beside the JSON channels. In lock-step it takes the last turn of every step, so a
//! simulated run is recorded whole and the same way every time.

use anyhow::Context;
use clap::Parser;
use sar_interfaces::clock::Every;
use sar_interfaces::config::{RecorderConfig, SarConfig};
use sar_interfaces::graph::graph;
use sar_interfaces::ipc::{Bus, FrameSubscriber, Publisher, Subscriber, Wakeable};
use sar_interfaces::messages::{
    Detections, FailsafeAction, FailsafeReason, FailsafeState, FlightMode, PlannerStatus, RecorderStatus,
    RoiArray, StorageKind, StorageStatus, VehicleState,
};
use sar_interfaces::node::{Flow, Node, Turn, run as run_node};
use sar_interfaces::state::StorageWatch;
use sar_interfaces::topics::{self, Message};
use sar_interfaces::with_message_type;
use sar_recorder::foxglove_view as fx;
use sar_recorder::{Recording, RunInfo};
use std::any::Any;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Parser)]
#[command(name = "sar-recorder", about = "Records every bus topic to MCAP")]
struct Args {
    /// Configuration file (default: $SAR_CONFIG, else built-in defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The file to write (default: `[recorder] dir`/<UTC time>-<scenario>/run.mcap).
    #[arg(long)]
    output: Option<PathBuf>,
}

fn main() {
    sar_interfaces::logging::run_service("recorder", || run(Args::parse()));
}

/// What the Foxglove views need from the messages going by.
#[derive(Default)]
struct Views {
    class_names: Vec<String>,
    flight_mode: Option<FlightMode>,
    failsafe: Option<(FailsafeAction, FailsafeReason)>,
    /// The route last drawn (redrawn only when it changes).
    route: Vec<(f32, f32)>,
}

impl Views {
    fn add(&mut self, rec: &mut Recording, now: u64, message: &dyn Any) -> anyhow::Result<()> {
        if let Some(v) = message.downcast_ref::<VehicleState>() {
            rec.foxglove(fx::LOCATION, now, &fx::location_fix(v))?;
            if self.flight_mode != Some(v.flight_mode) {
                let text = format!("flight mode {:?}", v.flight_mode);
                rec.foxglove(fx::EVENTS, now, &fx::event(now, false, "px4", text))?;
                self.flight_mode = Some(v.flight_mode);
            }
        } else if let Some(r) = message.downcast_ref::<RoiArray>() {
            rec.foxglove(fx::MAP, now, &fx::rois_scene(r, now))?;
        } else if let Some(p) = message.downcast_ref::<PlannerStatus>() {
            let route: Vec<(f32, f32)> = p.route.iter().map(|g| (g.north, g.east)).collect();
            if route != self.route {
                rec.foxglove(fx::MAP, now, &fx::route_scene(p, now))?;
                self.route = route;
            }
        } else if let Some(d) = message.downcast_ref::<Detections>() {
            rec.foxglove(
                fx::DETECTION_BOXES,
                now,
                &fx::image_annotations(d, &self.class_names),
            )?;
        } else if let Some(f) = message.downcast_ref::<FailsafeState>() {
            let key = (f.action, f.reason);
            if self.failsafe != Some(key) {
                let text = format!("failsafe {:?} ({:?})", f.action, f.reason);
                let warning = f.action != FailsafeAction::None;
                rec.foxglove(fx::EVENTS, now, &fx::event(now, warning, "failsafe", text))?;
                self.failsafe = Some(key);
            }
        }
        Ok(())
    }
}

/// One recorded topic.
trait Tap {
    /// Records what arrived since the last call; returns how many messages.
    fn drain(&mut self, rec: &mut Recording, views: &mut Views, now: u64) -> anyhow::Result<u64>;
    /// Takes what arrived without recording it.
    fn discard(&mut self) -> anyhow::Result<()>;
}

struct Typed<T: Message> {
    sub: Subscriber<T>,
    type_name: &'static str,
}

impl<T: Message + serde::Serialize + schemars::JsonSchema + 'static> Tap for Typed<T> {
    fn drain(&mut self, rec: &mut Recording, views: &mut Views, now: u64) -> anyhow::Result<u64> {
        let mut n = 0;
        while let Some(s) = self.sub.try_recv()? {
            rec.message(T::TOPIC.name, self.type_name, now, now, s.payload())?;
            views.add(rec, now, s.payload())?;
            n += 1;
        }
        Ok(n)
    }

    fn discard(&mut self) -> anyhow::Result<()> {
        while self.sub.try_recv()?.is_some() {}
        Ok(())
    }
}

/// Stops recording for `e`: closes what `rec` has (a file that cannot be closed is left
/// as `….mcap.tmp`, which `sar record recover` reads up to its damage), says why once in the
/// log, and marks `status` stopped for the bus.
fn stop_recording(status: &mut RecorderStatus, rec: Option<Recording>, e: &anyhow::Error) {
    let why = format!("{e:#}");
    tracing::error!("recording stopped: {why}; the flight goes on without a record");
    if let Some(r) = rec {
        let tmp = sar_recorder::temporary_path(r.path());
        match r.close() {
            Ok(p) => tracing::warn!(path = %p.display(), "what was recorded is closed"),
            Err(c) => tracing::warn!(
                path = %tmp.display(),
                "could not close it ({c:#}): `sar record recover` reads it up to the damage"
            ),
        }
    }
    status.stopped = true;
    status.stopped_reason = sar_interfaces::messages::static_str(&why);
}

fn tap<T: Message + serde::Serialize + schemars::JsonSchema + 'static>(
    bus: &Bus,
) -> anyhow::Result<Box<dyn Tap>> {
    // SAFETY: the type name is a constant of the type (iceoryx2's trait marks it unsafe
    // only to implement).
    let type_name = unsafe { <T as iceoryx2::prelude::ZeroCopySend>::type_name() };
    Ok(Box::new(Typed::<T> {
        sub: bus.subscriber::<T>()?,
        type_name,
    }))
}

/// Frames: the newest one, at most `frame_rate_hz`, as JPEG (and raw on request).
struct Frames {
    sub: FrameSubscriber,
    /// Frames closer than this to the last one recorded are not recorded.
    min_gap_ns: u64,
    last_ns: Option<u64>,
    quality: u8,
    raw: bool,
    refused: u64,
}

impl Frames {
    fn drain(&mut self, rec: &mut Recording, now: u64) -> anyhow::Result<u64> {
        let Some(frame) = self.sub.latest()? else {
            return Ok(0);
        };
        let h = *frame.user_header();
        if self
            .last_ns
            .is_some_and(|t| h.capture_time_ns < t.saturating_add(self.min_gap_ns))
        {
            return Ok(0);
        }
        self.last_ns = Some(h.capture_time_ns);
        match fx::jpeg(&h, frame.payload(), self.quality) {
            Ok(jpeg) => {
                rec.foxglove(fx::CAMERA_JPEG, now, &fx::compressed_image(&h, jpeg))?;
            }
            Err(why) => {
                self.refused += 1;
                if self.refused.is_power_of_two() {
                    tracing::warn!(refused = self.refused, "frame not recorded: {why}");
                }
            }
        }
        rec.message(topics::FRAMES, "sar::FrameHeader.v1", now, h.capture_time_ns, &h)?;
        if self.raw {
            rec.raw(
                fx::CAMERA_RAW,
                "sar.pixels",
                now,
                h.capture_time_ns,
                frame.payload(),
            )?;
        }
        Ok(1)
    }
}

/// A new folder `<dir>/<UTC time>-<scenario>` (with `-2`, `-3`… when one of that second
/// exists already: parallel simulations).
fn run_folder(dir: &Path, scenario: &str) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let base = format!("{}-{scenario}", sar_interfaces::state::utc_stamp());
    for n in 1.. {
        let name = if n == 1 {
            base.clone()
        } else {
            format!("{base}-{n}")
        };
        let p = dir.join(name);
        match std::fs::create_dir(&p) {
            Ok(()) => return Ok(p),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("creating {}", p.display())),
        }
    }
    unreachable!()
}

/// The `n`th file of a run: `run.mcap`, then `run-2.mcap`, ….
fn nth_file(first: &Path, n: u32) -> PathBuf {
    if n <= 1 {
        return first.to_owned();
    }
    let stem = first.file_stem().and_then(|s| s.to_str()).unwrap_or("run");
    first.with_file_name(format!("{stem}-{n}.mcap"))
}

fn disk_free_mb(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: a valid C string and a zeroed statvfs to fill.
    (unsafe { libc::statvfs(c.as_ptr(), &mut s) } == 0)
        .then(|| s.f_bavail as u64 * s.f_frsize as u64 / (1 << 20))
}

/// What one minute of recording costs at these settings, MB (frames dominate).
fn budget_mb_per_minute(cfg: &RecorderConfig) -> f64 {
    // Measured on the paper mission: a 640x480 JPEG of the rendered world at quality 80
    // is about 24 kB; the messages about 9 kB/s after zstd.
    let jpeg_kb = 24.0 * (cfg.jpeg_quality as f64 / 80.0).powi(2);
    let raw_kb = if cfg.raw_frames { 900.0 } else { 0.0 };
    (cfg.frame_rate_hz * (jpeg_kb + raw_kb) + 9.0) * 60.0 / 1024.0
}

fn run(args: Args) -> anyhow::Result<()> {
    let config = SarConfig::load_or_default(args.config.as_deref())?;
    let scenario = config.scenario().map_err(anyhow::Error::msg)?;
    let cfg = config.recorder.clone();
    let (first, no_folder) = match args.output {
        Some(p) => (p, None),
        None => match run_folder(&cfg.dir, &scenario.name) {
            Ok(d) => (d.join("run.mcap"), None),
            Err(e) => (cfg.dir.join("run.mcap"), Some(e)),
        },
    };
    let info = RunInfo {
        mission_id: sar_interfaces::state::mission_id(),
        scenario_name: scenario.name.clone(),
        config_toml: toml::to_string(&config).unwrap_or_default(),
        scenario_toml: toml::to_string(&scenario).unwrap_or_default(),
        git_revision: option_env!("SAR_GIT_REVISION").unwrap_or("unknown").into(),
    };
    let bus = Bus::new("recorder")?;
    let mut node = RecorderNode::open(&bus, &config, &scenario, first, no_folder, info)?;
    run_node(&bus, &mut node)?;
    node.close()?;
    Ok(())
}

/// The recorder as the runtime drives it: a turn drains every tap and the frames into the
/// recording, flushes when due, and once a second checks the disk, rotates and says how it
/// stands. Woken by its flush period free-running (every sample waits in its tap's queue).
struct RecorderNode {
    cfg: RecorderConfig,
    first: PathBuf,
    info: RunInfo,
    taps: Vec<Box<dyn Tap>>,
    frames: Option<Frames>,
    status_pub: Publisher<RecorderStatus>,
    storage_pub: Publisher<StorageStatus>,
    storage: StorageWatch,
    views: Views,
    files: u32,
    status: RecorderStatus,
    rec: Option<Recording>,
    fence: sar_interfaces::geo::Polygon,
    fence_drawn: bool,
    status_every: Every,
    frames_paused: bool,
    idle: Duration,
}

impl RecorderNode {
    /// The node on `bus`: a tap on every topic the graph gives the recorder, the frames
    /// at `[recorder] frame_rate_hz`, and the recording at `first` (none, said once, if
    /// `no_folder` or the file cannot be made: the flight goes on without a record).
    fn open(
        bus: &Bus,
        config: &SarConfig,
        scenario: &sar_interfaces::scenario::Scenario,
        first: PathBuf,
        no_folder: Option<anyhow::Error>,
        info: RunInfo,
    ) -> anyhow::Result<Self> {
        let cfg = config.recorder.clone();
        let mut taps = Vec::new();
        // What the graph gives the recorder is what it records (every topic but the runtime's
        // clock and acknowledgements, a unit test of the graph says).
        let recorded = &graph().node("recorder").expect("the graph's recorder").inputs;
        for name in recorded.iter().filter(|n| *n != topics::FRAMES) {
            taps.push(with_message_type!(name.as_str(), T => tap::<T>(bus)).expect("a message topic")?);
        }
        let frames = (cfg.frame_rate_hz > 0.0)
            .then(|| -> anyhow::Result<Frames> {
                Ok(Frames {
                    sub: bus.frame_subscriber()?,
                    // 10 % short of the period: a camera at the recording's own rate, a
                    // little early now and then, is recorded whole (a strict timer lost one
                    // frame in a hundred to that).
                    min_gap_ns: (0.9e9 / cfg.frame_rate_hz) as u64,
                    last_ns: None,
                    quality: cfg.jpeg_quality,
                    raw: cfg.raw_frames,
                    refused: 0,
                })
            })
            .transpose()?;
        let status_pub: Publisher<RecorderStatus> = bus.publisher()?;
        let storage_pub: Publisher<StorageStatus> = bus.publisher()?;
        let storage = StorageWatch::new("recorder", StorageKind::Recording);
        let views = Views {
            class_names: config.inference.class_names.clone().unwrap_or_default(),
            ..Default::default()
        };
        let files = 1u32;
        let mut status = RecorderStatus::default();
        // A recording that cannot be written (a full disk, a folder that cannot be made) costs
        // the record, never the flight: the recorder says so once, closes what it has, and
        // goes on taking its turns (lock-step waits for it) without writing.
        let created = match no_folder {
            Some(e) => Err(e),
            None => Recording::create(&first, &info, cfg.flush_ms),
        };
        let rec = match created {
            Ok(r) => Some(r),
            Err(e) => {
                stop_recording(&mut status, None, &e);
                None
            }
        };
        tracing::info!(
            path = %first.display(),
            topics = taps.len(),
            budget_mb_per_min = format!("{:.1}", budget_mb_per_minute(&cfg)),
            frame_rate_hz = cfg.frame_rate_hz,
            "recording"
        );
        Ok(RecorderNode {
            fence: scenario.fence(),
            fence_drawn: false,
            status_every: Every::hz(1.0),
            frames_paused: false,
            idle: Duration::from_millis(cfg.flush_ms.min(50)),
            cfg,
            first,
            info,
            taps,
            frames,
            status_pub,
            storage_pub,
            storage,
            views,
            files,
            status,
            rec,
        })
    }

    /// Closes the recording (its summary and index written, its final name) and says so
    /// on the bus, the recorder's last word.
    fn close(self) -> anyhow::Result<()> {
        let RecorderNode {
            rec,
            mut status,
            status_pub,
            ..
        } = self;
        if let Some(rec) = rec {
            let path = rec.close()?;
            let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            // The last word: the file under its final name, complete.
            status.set_path(&path.display().to_string());
            status.bytes = bytes;
            status_pub.publish_copy(&status)?;
            tracing::info!(path = %path.display(), messages = status.messages, frames = status.frames, bytes, "recording closed");
        } else {
            tracing::warn!(messages = status.messages, reason = %status.stopped_reason, "stopped; the recording ended early");
        }
        Ok(())
    }
}

impl Node for RecorderNode {
    type Error = anyhow::Error;

    fn name(&self) -> &'static str {
        "recorder"
    }

    fn wakers(&self) -> Vec<&dyn Wakeable> {
        Vec::new()
    }

    fn idle(&self) -> Duration {
        self.idle
    }

    fn turn(&mut self, turn: &Turn) -> anyhow::Result<Flow> {
        let now = turn.now_ns;
        let RecorderNode {
            cfg,
            first,
            info,
            taps,
            frames,
            status_pub,
            storage_pub,
            storage,
            views,
            status,
            rec,
            fence,
            status_every,
            ..
        } = self;
        let status_due = status_every.due(now);
        if let Some(r) = rec.as_mut() {
            let written = (|| -> anyhow::Result<()> {
                if !self.fence_drawn {
                    r.foxglove(fx::MAP, now, &fx::fence_scene(fence, now))?;
                    self.fence_drawn = true;
                }
                for t in taps.iter_mut() {
                    status.messages += t.drain(r, views, now)?;
                }
                if let Some(f) = frames.as_mut()
                    && !self.frames_paused
                {
                    status.frames += f.drain(r, now)?;
                }
                r.flush_if_due(now)?;
                if !status_due {
                    return Ok(());
                }
                let free = disk_free_mb(first.parent().unwrap_or(Path::new(".")));
                let low = free.is_some_and(|f| f < cfg.min_free_mb);
                if low != self.frames_paused {
                    if low {
                        tracing::error!(
                            free_mb = free,
                            "the disk is nearly full: frames are no longer recorded (messages are)"
                        );
                    } else {
                        tracing::warn!(free_mb = free, "disk space is back: recording frames again");
                    }
                    let text = format!(
                        "frames {} (disk free {free:?} MB)",
                        if low { "paused" } else { "resumed" }
                    );
                    r.foxglove(fx::EVENTS, now, &fx::event(now, low, "recorder", text))?;
                    self.frames_paused = low;
                }
                status.disk_free_mb = free.unwrap_or(0);
                let age_min = r.started_ns.map_or(0.0, |s| now.saturating_sub(s) as f64 / 60e9);
                if r.bytes() >= cfg.rotate_mb << 20 || age_min >= cfg.rotate_minutes {
                    self.files += 1;
                    let next = nth_file(first, self.files);
                    let done = std::mem::replace(r, Recording::create(&next, info, cfg.flush_ms)?);
                    let closed = done.close()?;
                    tracing::info!(closed = %closed.display(), next = %next.display(), "rotating");
                    self.fence_drawn = false;
                }
                Ok(())
            })();
            if let Err(e) = written {
                stop_recording(status, rec.take(), &e);
                status.stamp_ns = now;
                status_pub.publish_copy(status)?;
            }
        } else {
            // Not recording: the topics are still taken, so nobody's buffer fills for us.
            for t in taps.iter_mut() {
                t.discard()?;
            }
        }
        if status_due {
            status.stamp_ns = now;
            if let Some(r) = &rec {
                status.set_path(&sar_recorder::temporary_path(r.path()).display().to_string());
                status.bytes = r.bytes();
            }
            status.files = self.files;
            status.frames_paused_for_disk = self.frames_paused;
            status_pub.publish_copy(status)?;
        }
        let stopped = status.stopped.then(|| status.stopped_reason.to_string());
        if let Some(s) = storage.on(stopped.as_deref(), now) {
            storage_pub.publish_copy(&s)?;
        }
        Ok(Flow::Continue)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::node::{Mode, Rig};

    const MS: u64 = 1_000_000;

    /// 3 s of a flight through the node on a bus (a vehicle state every 100 ms turn, the
    /// planner's status every other, the failsafe's every fifth), then closed: what the
    /// file holds, (topic, log time) in order, and the recorder's last word.
    fn record(mode: Mode) -> (Vec<(String, u64)>, RecorderStatus) {
        let mut config = SarConfig::defaults_under(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."));
        config.recorder.frame_rate_hz = 0.0;
        let dir = std::env::temp_dir().join(format!("sar-recorder-node-{}-{mode:?}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let scenario = config.scenario().unwrap();
        let info = RunInfo {
            mission_id: "node-test".into(),
            scenario_name: scenario.name.clone(),
            config_toml: String::new(),
            scenario_toml: String::new(),
            git_revision: "test".into(),
        };
        let rig = Rig::new("recorder", mode).unwrap();
        let mut node = RecorderNode::open(
            &rig.node_bus,
            &config,
            &scenario,
            dir.join("run.mcap"),
            None,
            info,
        )
        .unwrap();
        let states = rig.peer.publisher::<VehicleState>().unwrap();
        let statuses = rig.peer.publisher::<PlannerStatus>().unwrap();
        let failsafe = rig.peer.publisher::<FailsafeState>().unwrap();
        let said = rig.peer.subscriber::<RecorderStatus>().unwrap();
        for step in 1..=30u64 {
            let now = step * 100 * MS;
            states
                .publish_copy(&VehicleState {
                    stamp_ns: now,
                    ..Default::default()
                })
                .unwrap();
            if step % 2 == 0 {
                statuses
                    .publish_copy(&PlannerStatus {
                        stamp_ns: now,
                        ..Default::default()
                    })
                    .unwrap();
            }
            if step % 5 == 0 {
                failsafe
                    .publish_copy(&FailsafeState {
                        stamp_ns: now,
                        ..Default::default()
                    })
                    .unwrap();
            }
            assert_eq!(rig.turn(&mut node, now).unwrap(), Flow::Continue);
        }
        node.close().unwrap();
        let mut last = None;
        while let Some(s) = said.try_recv().unwrap() {
            last = Some(*s);
        }
        let bytes = std::fs::read(dir.join("run.mcap")).expect("closed under its final name");
        let (messages, damage) = sar_recorder::read::messages(&bytes);
        assert_eq!(damage, None, "{mode:?}: a whole file");
        let ours = [
            topics::VEHICLE_STATE,
            topics::PLANNER_STATUS,
            topics::FAILSAFE_STATE,
        ];
        let got = messages
            .iter()
            .filter(|m| ours.contains(&m.channel.topic.as_str()))
            .map(|m| (m.channel.topic.clone(), m.log_time))
            .collect();
        let _ = std::fs::remove_dir_all(&dir);
        (got, last.expect("the recorder said how it stands"))
    }

    #[test]
    fn the_node_records_every_message_at_its_turns_time_alike_in_both_modes() {
        let (lockstep, status) = record(Mode::Lockstep);
        let count = |t: &str| lockstep.iter().filter(|(topic, _)| topic == t).count();
        assert_eq!(
            (
                count(topics::VEHICLE_STATE),
                count(topics::PLANNER_STATUS),
                count(topics::FAILSAFE_STATE)
            ),
            (30, 15, 6),
            "every message, none twice"
        );
        // Each at the mission time of the turn that took it.
        let states: Vec<u64> = lockstep
            .iter()
            .filter(|(t, _)| t == topics::VEHICLE_STATE)
            .map(|(_, at)| *at)
            .collect();
        assert_eq!(states, (1..=30).map(|s| s * 100 * MS).collect::<Vec<_>>());
        assert!(status.messages >= 51 && !status.stopped, "{status:?}");
        assert!(
            status.path.to_string().ends_with("run.mcap"),
            "the closed file: {status:?}"
        );
        assert_eq!(record(Mode::Free).0, lockstep);
    }
}
