//! The `sar sim` runner: a complete simulated mission. It runs the simulation manifest under
//! the supervisor in a fresh IPC namespace, state folder and mission, and watches from
//! outside: the vehicle (through the bridge), the tracker's ROIs, the planner, the camera
//! frames (re-rendered here and compared byte for byte), the detections.
//!
//! In lock-step (the default) this process is also the conductor: simulated time moves one
//! step at a time and every service takes its turn in each step, so the outcome is the
//! same on any machine at any load, and a digest of what the stack published says so.
//! With `--realtime` the simulator runs against the wall clock (times `--time-scale`).
//!
//! The detector is the manifest's inference service (YOLOv8 on NCNN over the rendered
//! frames); with `--detector synthetic` this process plays it instead, seeing the
//! scenario's victims from the vehicle's pose (misses, pixel noise, one-frame false
//! positives), to tell tracker and planner problems apart from detector ones.

use crate::conductor::{Conductor, RunningServices, order, stage_of};
use crate::digest::{RunDigest, masked_detections, masked_status};
use crate::frames::FrameCheck;
use sar_camera::TestPattern;
use sar_interfaces::Vector;
use sar_interfaces::clock::{CLOCK_ENV, LOCKSTEP_ENV};
use sar_interfaces::config::SarConfig;
use sar_interfaces::ipc::{Bus, FrameSample, FrameSubscriber, Publisher, Subscriber};
use sar_interfaces::messages::*;
use sar_interfaces::optics::{Camera, Pose};
use sar_interfaces::scenario::{Scenario, Victim};
use sar_interfaces::stats::LatencyStats;
use sar_interfaces::time::monotonic_ns;
use sar_sim_world::score::{MATCH_RADIUS_M, score};
use sar_supervisor::manifest::Manifest;
use sar_supervisor::run::{FinalState, run};
use sar_supervisor::up::{MissionStart, install_stop_flag};
use std::collections::{BTreeMap, VecDeque};
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Who turns frames into detections.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DetectorChoice {
    /// The manifest's `sar-inference` service (the real detector).
    Ncnn,
    /// The synthetic detector, played here from the vehicle's pose.
    Synthetic,
}

/// How simulated time moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Timing {
    /// One step of `step_ms` simulated milliseconds at a time, every service in turn; with
    /// `max_speed`, no step before the wall clock reaches its time divided by it (a peer
    /// that runs on the wall clock, a ground station's heartbeat, then keeps up with the
    /// mission whatever the machine's speed: load can only slow the mission).
    Lockstep { step_ms: u64, max_speed: Option<f64> },
    /// Against the wall clock, at the simulator's `--time-scale` (from the manifest).
    Realtime,
}

/// What `sar sim` was asked to do.
#[derive(Debug, Clone)]
pub struct SimOptions<'a> {
    pub manifest: &'a Path,
    pub config: Option<&'a Path>,
    /// Give up after this much wall-clock time.
    pub duration: Duration,
    pub detector: DetectorChoice,
    pub timing: Timing,
    /// Services to SIGKILL at simulated times.
    pub kills: Vec<Kill>,
    /// End the run at this simulated time, s (a mission that cannot end by itself).
    pub max_sim_s: Option<f64>,
}

/// `--kill SERVICE@SECONDS` (simulated time), or `--kill random`.
#[derive(Debug, Clone, PartialEq)]
pub enum Kill {
    At { service: String, at_s: f64 },
    Random,
}

impl std::str::FromStr for Kill {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        if s == "random" {
            return Ok(Kill::Random);
        }
        let (service, at) = s
            .split_once('@')
            .ok_or_else(|| format!("`{s}`: use SERVICE@SECONDS (e.g. planner@600) or random"))?;
        let at_s: f64 = at
            .parse()
            .ok()
            .filter(|t: &f64| t.is_finite() && *t >= 0.0)
            .ok_or_else(|| format!("`{s}`: `{at}` is no time in seconds"))?;
        Ok(Kill::At {
            service: service.to_string(),
            at_s,
        })
    }
}

/// Makes the kills concrete: a random one picks a service of the manifest (not the
/// simulated vehicle, which is the world) and a time between 30 s and the sweep's end
/// (estimated from the fence's area, the camera's swath and the speed), and says which,
/// so the run can be repeated.
fn plan_kills(
    kills: &[Kill],
    manifest: &Manifest,
    scenario: &Scenario,
) -> anyhow::Result<Vec<(String, f64)>> {
    let swath = 2.0
        * scenario.flight.altitude_m
        * (scenario.camera.hfov_deg.to_radians() / 2.0).tan()
        * (1.0 - scenario.camera.side_overlap);
    let sweep_s = scenario.fence().area().abs() / swath.max(1.0) / scenario.flight.speed_m_s.max(0.1);
    let window_ds = ((sweep_s.max(60.0)) * 10.0) as u64;
    let names: Vec<&str> = manifest
        .services
        .iter()
        .map(|s| s.name.as_str())
        .filter(|n| *n != "sim-vehicle")
        .collect();
    let mut seed = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(1)
        | 1;
    let mut next = || {
        // xorshift64: a random pick needs no more than this.
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    kills
        .iter()
        .map(|k| match k {
            Kill::At { service, at_s } if names.contains(&service.as_str()) => Ok((service.clone(), *at_s)),
            Kill::At { service, .. } => {
                anyhow::bail!(
                    "--kill {service}: no such service in the manifest ({})",
                    names.join(", ")
                )
            }
            Kill::Random => {
                let service = names[(next() % names.len() as u64) as usize].to_string();
                let at_s = 30.0 + (next() % window_ds) as f64 / 10.0;
                println!("sar sim: --kill random chose {service}@{at_s:.1} (give that to repeat it)");
                Ok((service, at_s))
            }
        })
        .collect()
}

/// What the inference service published, as seen here.
#[derive(Debug, Default)]
struct InferenceLog {
    frames: u64,
    /// The newest frame that got detections: frames before it without any were skipped.
    last_frame: Option<u64>,
    detections: u64,
    forward_us: Vec<f64>,
    end_to_end_us: Vec<f64>,
}

impl InferenceLog {
    fn add(&mut self, d: &Detections) {
        self.frames += 1;
        self.last_frame = self.last_frame.max(Some(d.frame_sequence));
        self.detections += d.items.len() as u64;
        self.forward_us.push(d.timings.forward_us as f64);
        self.end_to_end_us.push(d.timings.end_to_end_us as f64);
    }
}

/// A change of the failsafe's action, as published.
#[derive(Debug, Clone, Copy)]
struct FailsafeEvent {
    at_ns: u64,
    action: FailsafeAction,
    reason: FailsafeReason,
}

#[derive(Debug, Default)]
struct FlightLog {
    states: u64,
    distance_m: f64,
    last: Option<VehicleState>,
    first_stamp_ns: Option<u64>,
    outside_fence: u64,
    /// Farthest outside the fence while in the air, m.
    max_outside_m: f64,
    max_altitude_m: f64,
    /// Flight-mode changes: (mission time, mode).
    modes: Vec<(u64, FlightMode)>,
    link_losses: u32,
    /// Horizontal speeds while the planner sweeps offboard, m/s.
    sweep_speeds: Vec<f64>,
    /// Lowest and highest altitude above home while the planner sweeps offboard, m.
    sweep_altitude_m: Option<(f64, f64)>,
}

/// Everything `sar sim` sees, and the checks it makes as it goes.
struct Watch {
    world: sar_sim_world::render::World,
    optics: Camera,
    pattern: TestPattern,
    expected: Vec<u8>,
    fence: sar_interfaces::geo::Polygon,
    victims: Vec<Victim>,
    check: FrameCheck,
    flight: FlightLog,
    inference: InferenceLog,
    status: PlannerStatus,
    replans_us: Vec<f64>,
    last_replan: f32,
    rois: RoiArray,
    /// Sim time each ROI id first appeared in a snapshot.
    confirmed_at: BTreeMap<u32, u64>,
    recent_states: VecDeque<VehicleState>,
    /// Rendered frames to check once their state is here: (capture time, crc, since).
    unresolved: Vec<(u64, u32, Instant)>,
    digest: RunDigest,
    done: bool,
    failsafe: Vec<FailsafeEvent>,
    /// Services killed on purpose: (name, simulated time).
    killed: Vec<(String, f64)>,
    /// The recorder's file, as it last said (`….mcap.tmp` while open).
    recording: Option<String>,
    /// Why the recorder stopped recording, if it did (a full disk).
    recording_stopped: Option<String>,
    /// What PX4 said (STATUSTEXT through the bridge).
    texts: Vec<String>,
    /// The bridge's newest link report (its time sync).
    link: Option<LinkReport>,
}

impl Watch {
    fn on_frame(&mut self, frame: &FrameSample) {
        let h = *frame.user_header();
        self.check
            .latencies_us
            .push(monotonic_ns().saturating_sub(h.publish_time_ns) as f64 / 1e3);
        self.check.received += 1;
        if let Some(prev) = self.check.last_seq
            && h.sequence > prev + 1
        {
            self.check.gaps += h.sequence - prev - 1;
        }
        self.check.last_seq = Some(h.sequence);
        // Check one frame in ten (rendering is the camera's whole job; doing all of it
        // twice would slow the mission).
        if h.sequence.is_multiple_of(10) {
            match h.origin {
                FrameOrigin::TestPattern => {
                    self.pattern.fill(h.sequence, &mut self.expected);
                    self.check.tally(frame.payload() == self.expected.as_slice());
                }
                FrameOrigin::Rendered => {
                    let crc = pixel_checksum(frame.payload());
                    self.digest.add("frame", &(h.sequence, h.capture_time_ns, crc));
                    self.unresolved.push((h.capture_time_ns, crc, Instant::now()));
                }
                _ => {}
            }
        }
    }

    /// Rendered frames are checked once the state they were rendered from is here too.
    fn resolve_frames(&mut self) {
        let mut unresolved = std::mem::take(&mut self.unresolved);
        unresolved.retain(|&(t, crc, since)| {
            match self.recent_states.iter().find(|s| s.stamp_ns == t).copied() {
                Some(state) => {
                    self.world
                        .render(&self.optics, &Pose::from_state(&state), &mut self.expected);
                    self.check.rendered_checked += 1;
                    self.check.tally(pixel_checksum(&self.expected) == crc);
                    false
                }
                None if since.elapsed() > Duration::from_secs(2) => {
                    self.check.unverified += 1;
                    false
                }
                None => true,
            }
        });
        self.unresolved = unresolved;
    }

    fn on_state(&mut self, v: VehicleState) {
        self.digest.add("state", &v);
        self.recent_states.push_back(v);
        if self.recent_states.len() > 200 {
            self.recent_states.pop_front();
        }
        let f = &mut self.flight;
        f.states += 1;
        f.first_stamp_ns.get_or_insert(v.stamp_ns);
        if let Some(prev) = f.last {
            // Positions about home mean nothing until home is known (a run once counted
            // the jump from the origin as 4,700 km flown).
            if prev.home_valid && v.home_valid {
                f.distance_m += prev.position_ned.horizontal_distance(&v.position_ned);
            }
            if prev.link == LinkStatus::Connected && v.link == LinkStatus::Lost {
                f.link_losses += 1;
            }
        }
        if v.home_valid {
            f.max_altitude_m = f.max_altitude_m.max(-v.position_ned.down);
        }
        let p = [v.position_ned.north, v.position_ned.east];
        if v.landed_state == LandedState::InAir && !self.fence.contains(p) {
            f.outside_fence += 1;
            f.max_outside_m = f.max_outside_m.max(self.fence.distance_to_boundary(p));
        }
        if f.modes.last().is_none_or(|(_, m)| *m != v.flight_mode) {
            f.modes.push((v.stamp_ns, v.flight_mode));
        }
        if v.flight_mode == FlightMode::Offboard
            && v.landed_state == LandedState::InAir
            && self.status.mode == PlannerMode::Sweep
        {
            f.sweep_speeds
                .push(v.velocity_ned.north.hypot(v.velocity_ned.east));
            if v.home_valid {
                let alt = -v.position_ned.down;
                let (lo, hi) = f.sweep_altitude_m.unwrap_or((alt, alt));
                f.sweep_altitude_m = Some((lo.min(alt), hi.max(alt)));
            }
        }
        f.last = Some(v);
    }

    fn on_status(&mut self, s: &PlannerStatus) {
        self.digest.add("status", &masked_status(s));
        self.status = s.clone();
        if s.replan_us != self.last_replan {
            self.replans_us.push(s.replan_us as f64);
            self.last_replan = s.replan_us;
        }
        self.done = s.mode == PlannerMode::Done;
    }

    fn on_rois(&mut self, r: &RoiArray) {
        self.digest.add("rois", r);
        let now = self.flight.last.map(|v| v.stamp_ns).unwrap_or(r.stamp_ns);
        for roi in r.items.iter() {
            self.confirmed_at.entry(roi.id).or_insert(now);
        }
        self.rois = r.clone();
    }

    fn on_failsafe(&mut self, f: &FailsafeState) {
        self.digest.add("failsafe", f);
        if self
            .failsafe
            .last()
            .is_none_or(|e| e.action != f.action || e.reason != f.reason)
        {
            self.failsafe.push(FailsafeEvent {
                at_ns: f.stamp_ns,
                action: f.action,
                reason: f.reason,
            });
        }
    }

    /// The failsafe took the vehicle and it is down, disarmed: a safe end.
    fn ended_safely(&self) -> bool {
        self.failsafe.iter().any(|e| e.action.overrides_planner())
            && self
                .flight
                .last
                .is_some_and(|v| !v.armed && v.landed_state == LandedState::OnGround)
    }

    fn on_detections(&mut self, d: &Detections) {
        self.digest.add("detections", &masked_detections(d));
        self.inference.add(d);
    }

    fn sim_s(&self) -> f64 {
        match (self.flight.first_stamp_ns, self.flight.last) {
            (Some(t0), Some(v)) => (v.stamp_ns - t0) as f64 / 1e9,
            _ => 0.0,
        }
    }
}

/// The bus ports `sar sim` watches.
struct Ports {
    frames: FrameSubscriber,
    states: Subscriber<VehicleState>,
    statuses: Subscriber<PlannerStatus>,
    rois: Subscriber<RoiArray>,
    setpoints: Subscriber<Setpoint>,
    detections: Subscriber<Detections>,
    detections_out: Publisher<Detections>,
    failsafe: Subscriber<FailsafeState>,
    recorder: Subscriber<RecorderStatus>,
    texts: Subscriber<AutopilotText>,
    links: Subscriber<LinkReport>,
}

impl Ports {
    /// Plays the detector for state `v`: one frame's detections while flying.
    fn detect_synthetic(
        &self,
        det: &mut sar_sim_world::detector::SyntheticDetector,
        v: &VehicleState,
        frames: &mut u64,
    ) -> anyhow::Result<()> {
        if v.landed_state != LandedState::InAir {
            return Ok(());
        }
        let pose = sar_tracker::projection::Pose::from_state(v);
        let d = det.detect(&pose, *frames, v.stamp_ns);
        *frames += 1;
        self.detections_out.publish(|m| m.clone_from(&d))?;
        Ok(())
    }

    /// Drains everything but states (which the loops take in their own order).
    fn drain(&self, w: &mut Watch) -> anyhow::Result<()> {
        while let Some(frame) = self.frames.try_recv()? {
            w.on_frame(&frame);
        }
        while let Some(s) = self.statuses.try_recv()? {
            w.on_status(&s);
        }
        while let Some(sp) = self.setpoints.try_recv()? {
            w.digest.add("setpoint", &*sp);
        }
        while let Some(d) = self.detections.try_recv()? {
            w.on_detections(&d);
        }
        while let Some(r) = self.rois.try_recv()? {
            w.on_rois(&r);
        }
        while let Some(f) = self.failsafe.try_recv()? {
            w.on_failsafe(&f);
        }
        while let Some(r) = self.recorder.try_recv()? {
            w.recording = Some(r.path.to_string());
            if r.stopped {
                w.recording_stopped = Some(r.stopped_reason.to_string());
            }
        }
        while let Some(t) = self.texts.try_recv()? {
            w.texts.push(t.text.to_string());
        }
        while let Some(l) = self.links.try_recv()? {
            w.link = Some(*l);
        }
        Ok(())
    }
}

/// Sets the children's namespace, state folder, clock and (new) mission. Must run before
/// any thread starts.
pub(crate) fn isolate_run(timing: Timing) -> anyhow::Result<String> {
    let ns = format!("sim{}", std::process::id());
    let state = std::env::temp_dir().join(format!("sar-sim-state-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&state);
    std::fs::create_dir_all(&state)?;
    // SAFETY: called at the start of `sar sim`, before any other thread exists.
    unsafe {
        std::env::set_var(sar_interfaces::ipc::NAMESPACE_ENV, &ns);
        std::env::set_var(sar_interfaces::state::STATE_DIR_ENV, &state);
        std::env::set_var(CLOCK_ENV, "sim");
        if matches!(timing, Timing::Lockstep { .. }) {
            std::env::set_var(LOCKSTEP_ENV, "1");
        } else {
            std::env::remove_var(LOCKSTEP_ENV);
        }
    }
    sar_supervisor::up::enter_mission(MissionStart::New)?;
    Ok(ns)
}

pub fn sim(opts: &SimOptions) -> anyhow::Result<()> {
    let mut manifest = Manifest::load(opts.manifest)?;
    if opts.detector == DetectorChoice::Synthetic {
        // This process is the detector then: the manifest's detector stays out of it.
        manifest
            .services
            .retain(|s| stage_of(&s.binary) != Some(LockstepStage::Inference));
    }
    let stages: Vec<LockstepStage> = manifest
        .services
        .iter()
        .filter_map(|s| stage_of(&s.binary))
        .collect();
    let runs_inference = stages.contains(&LockstepStage::Inference);
    match opts.detector {
        DetectorChoice::Ncnn if !runs_inference => anyhow::bail!(
            "{}: no sar-inference service: add one, or run with --detector synthetic",
            opts.manifest.display()
        ),
        _ => {}
    }
    let kills = {
        let config = SarConfig::load_or_default(opts.config)?;
        plan_kills(
            &opts.kills,
            &manifest,
            &config.scenario().map_err(anyhow::Error::msg)?,
        )?
    };
    let stage_names: BTreeMap<String, LockstepStage> = manifest
        .services
        .iter()
        .filter_map(|s| Some((s.name.clone(), stage_of(&s.binary)?)))
        .collect();
    let config = SarConfig::load_or_default(opts.config)?;
    let scenario = config.scenario().map_err(anyhow::Error::msg)?;
    let ns = isolate_run(opts.timing)?;
    let stop = install_stop_flag()?;
    let victims = scenario.victims();
    println!(
        "sar sim: scenario {} ({} victims), {} service(s) from {}, namespace {ns}, {}, at most {:.0} s wall",
        scenario.name,
        victims.len(),
        manifest.services.len(),
        opts.manifest.display(),
        match opts.timing {
            Timing::Lockstep {
                step_ms,
                max_speed: None,
            } => format!("lock-step at {step_ms} ms a step"),
            Timing::Lockstep {
                step_ms,
                max_speed: Some(x),
            } => format!("lock-step at {step_ms} ms a step, at most {x}x real time"),
            Timing::Realtime => "real time".into(),
        },
        opts.duration.as_secs_f64()
    );
    let runner_stop = stop.clone();
    let runner = std::thread::spawn(move || run(&manifest, runner_stop));

    let bus = Bus::new("sar-sim")?;
    let ports = Ports {
        frames: bus.frame_subscriber()?,
        states: bus.subscriber::<VehicleState>()?,
        statuses: bus.subscriber::<PlannerStatus>()?,
        rois: bus.subscriber::<RoiArray>()?,
        setpoints: bus.subscriber::<Setpoint>()?,
        detections: bus.subscriber::<Detections>()?,
        detections_out: bus.publisher::<Detections>()?,
        failsafe: bus.subscriber::<FailsafeState>()?,
        recorder: bus.subscriber::<RecorderStatus>()?,
        texts: bus.subscriber::<AutopilotText>()?,
        links: bus.subscriber::<LinkReport>()?,
    };
    let mut watch = Watch {
        world: sar_sim_world::render::World::new(&scenario),
        optics: Camera::new(
            config.camera.width,
            config.camera.height,
            scenario.camera.hfov_deg,
            scenario.camera.mount_pitch_deg,
        ),
        pattern: TestPattern::new(config.camera.width, config.camera.height),
        expected: vec![0u8; (config.camera.width * config.camera.height * 3) as usize],
        fence: scenario.fence(),
        victims: victims.clone(),
        check: FrameCheck::default(),
        flight: FlightLog::default(),
        inference: InferenceLog::default(),
        status: PlannerStatus::default(),
        replans_us: Vec::new(),
        last_replan: 0.0,
        rois: RoiArray::default(),
        confirmed_at: BTreeMap::new(),
        recent_states: VecDeque::new(),
        unresolved: Vec::new(),
        digest: RunDigest::new(),
        done: false,
        failsafe: Vec::new(),
        killed: Vec::new(),
        recording: None,
        recording_stopped: None,
        texts: Vec::new(),
        link: None,
    };
    let mut synthetic = (opts.detector == DetectorChoice::Synthetic).then(|| {
        sar_sim_world::detector::SyntheticDetector::new(
            config.camera.width,
            config.camera.height,
            scenario.camera.hfov_deg,
            scenario.camera.mount_pitch_deg,
            victims.clone(),
            scenario.seed,
        )
    });
    let start = Instant::now();
    let mut conductor_figures = None;
    let mut detection_frames = 0u64;
    let result = match opts.timing {
        Timing::Lockstep { step_ms, max_speed } => {
            let mut conductor = Conductor::new(&bus, stage_names)?;
            let r = lockstep(
                &bus,
                &ports,
                &mut watch,
                &mut conductor,
                &stages,
                synthetic.as_mut(),
                &mut detection_frames,
                &kills,
                step_ms * 1_000_000,
                max_speed,
                opts.max_sim_s.map(|s| (s * 1e9) as u64),
                || start.elapsed() < opts.duration && !stop.load(Ordering::SeqCst),
            );
            conductor_figures = Some((conductor.turns, conductor.repeats));
            r
        }
        Timing::Realtime => realtime(
            &bus,
            &ports,
            &mut watch,
            synthetic.as_mut(),
            &mut detection_frames,
            &kills,
            opts.max_sim_s.map(|s| (s * 1e9) as u64),
            || start.elapsed() < opts.duration && !stop.load(Ordering::SeqCst),
        ),
    };
    let wall = start.elapsed();
    stop.store(true, Ordering::SeqCst);
    let reports = runner
        .join()
        .map_err(|_| anyhow::anyhow!("supervisor thread panicked"))?;
    result?;

    println!("\nservices:");
    for r in &reports {
        let state = match &r.final_state {
            FinalState::Stopped => "stopped at the end".to_string(),
            FinalState::Finished(how) => format!("finished ({how})"),
            FinalState::GaveUp(why) => format!("GAVE UP: {why}"),
        };
        println!(
            "  {:<12} starts {}  crashes {}  {state}",
            r.name, r.starts, r.crashes
        );
    }
    if let Some(why) = &watch.recording_stopped {
        println!("recording stopped early: {why}");
    }
    if let Some(tmp) = &watch.recording {
        after_the_recording(tmp);
    }
    let gave_up = reports
        .iter()
        .any(|r| matches!(r.final_state, FinalState::GaveUp(_)));
    let ok = summary(&watch, &scenario, opts, wall, detection_frames, conductor_figures) && !gave_up;
    let safe = !ok && watch.ended_safely();
    let last = watch.flight.last.unwrap_or_default();
    let result = if ok {
        "OK: searched, found every visible victim, serviced every ROI, landed at home".to_string()
    } else if safe {
        let e = watch
            .failsafe
            .iter()
            .rev()
            .find(|e| e.action.overrides_planner())
            .copied();
        format!(
            "ENDED SAFELY: the failsafe's {:?} ({:?}) brought the vehicle down and disarmed it {:.1} m from home",
            e.map(|e| e.action).unwrap_or_default(),
            e.map(|e| e.reason).unwrap_or_default(),
            last.position_ned.north.hypot(last.position_ned.east)
        )
    } else {
        "FAILED".to_string()
    };
    println!("result: {result}");
    if !ok && !safe {
        anyhow::bail!("the simulated mission did not complete (see above)");
    }
    Ok(())
}

/// The recording's line of the summary, its picture (`report.png`) and its Rerun file
/// (`run.rrd`, by `sar-rerun`) beside it. The recorder renames its file once closed, at
/// the end of the run: `….mcap.tmp` means it never closed.
fn after_the_recording(tmp: &str) {
    let path = tmp.strip_suffix(".tmp").unwrap_or(tmp);
    let closed = Path::new(path).exists();
    let shown = Path::new(if closed { path } else { tmp });
    let bytes = match std::fs::read(shown) {
        Ok(b) => b,
        Err(e) => {
            println!("recording: {} (unreadable: {e})", shown.display());
            return;
        }
    };
    let (messages, _) = sar_recorder::read::messages(&bytes);
    println!(
        "recording: {} ({} messages, {:.1} MB{})",
        shown.display(),
        messages.len(),
        bytes.len() as f64 / 1e6,
        if closed {
            ""
        } else {
            ", NOT CLOSED: `sar record recover` it"
        }
    );
    let dir = shown.parent().unwrap_or(Path::new("."));
    let mission = sar_report::mission(&messages, &sar_recorder::read::metadata(&bytes));
    drop(messages);
    let png = dir.join("report.png");
    match sar_report::draw(&mission, &png, (1600, 1000)) {
        Ok(()) => println!("report: {}", png.display()),
        Err(e) => println!("report: not drawn: {e:#}"),
    }
    let rrd = dir.join("run.rrd");
    let rerun = sar_supervisor::run::resolve_binary("sar-rerun");
    // Its own process: the Rerun SDK is heavy to build, and only that binary links it.
    match std::process::Command::new(&rerun)
        .arg(shown)
        .arg("-o")
        .arg(&rrd)
        .stderr(std::process::Stdio::null())
        .status()
    {
        Ok(s) if s.success() => {}
        Ok(s) => println!("rerun: not written ({} {s})", rerun.display()),
        Err(e) => println!("rerun: not written ({}: {e})", rerun.display()),
    }
}

/// The lock-step loop: one step at a time, every stage in turn.
#[allow(clippy::too_many_arguments)]
fn lockstep(
    bus: &Bus,
    ports: &Ports,
    w: &mut Watch,
    conductor: &mut Conductor,
    stages: &[LockstepStage],
    mut synthetic: Option<&mut sar_sim_world::detector::SyntheticDetector>,
    detection_frames: &mut u64,
    kills: &[(String, f64)],
    step_ns: u64,
    max_speed: Option<f64>,
    max_ns: Option<u64>,
    go_on: impl Fn() -> bool,
) -> anyhow::Result<()> {
    let mut last_progress = Instant::now();
    let wall_start = Instant::now();
    let mut step = 0u64;
    while go_on() && max_ns.is_none_or(|m| step * step_ns <= m) {
        let now = step * step_ns;
        if let Some(speed) = max_speed {
            let due = Duration::from_secs_f64(now as f64 / 1e9 / speed);
            let early = due.saturating_sub(wall_start.elapsed());
            if !early.is_zero() && !bus.wait(early) {
                return Ok(());
            }
        }
        conductor.take_health()?;
        kill_due(w, kills, now, &conductor.running);
        for group in order() {
            let mut turns: Vec<LockstepStage> =
                group.iter().copied().filter(|s| stages.contains(s)).collect();
            if group.contains(&LockstepStage::Inference)
                && let Some(det) = synthetic.as_deref_mut()
            {
                // This process is the detector: one frame a step while flying.
                if let Some(v) = w.flight.last {
                    ports.detect_synthetic(det, &v, detection_frames)?;
                }
                turns.retain(|s| *s != LockstepStage::Inference);
            }
            if turns.is_empty() {
                continue;
            }
            if !conductor.turns(bus, step, now, &turns)? {
                return Ok(());
            }
            if group.contains(&LockstepStage::Bridge) {
                while let Some(s) = ports.states.try_recv()? {
                    w.on_state(*s);
                }
            }
        }
        ports.drain(w)?;
        w.resolve_frames();
        if w.done || w.ended_safely() {
            return Ok(());
        }
        if last_progress.elapsed() >= Duration::from_secs(10) {
            progress(w);
            last_progress = Instant::now();
        }
        step += 1;
    }
    Ok(())
}

/// The real-time loop: the simulator runs against the wall clock; this process watches
/// (and plays the synthetic detector on every vehicle state).
#[allow(clippy::too_many_arguments)]
fn realtime(
    bus: &Bus,
    ports: &Ports,
    w: &mut Watch,
    mut synthetic: Option<&mut sar_sim_world::detector::SyntheticDetector>,
    detection_frames: &mut u64,
    kills: &[(String, f64)],
    max_ns: Option<u64>,
    go_on: impl Fn() -> bool,
) -> anyhow::Result<()> {
    let mut last_progress = Instant::now();
    let mut pending: VecDeque<VehicleState> = VecDeque::new();
    let health = bus.subscriber::<SupervisorHealth>()?;
    let mut running = RunningServices::default();
    // Ends once the planner says Done and every state published before that has been
    // read (the planner decides Done on a disarmed state: the summary must see it too).
    while go_on() && !(w.done && pending.is_empty()) {
        // Wake on whichever comes first, a frame or a vehicle state: no polling, and
        // frames do not wait behind states (their latency is measured).
        if pending.is_empty() && !bus.wait_any(&[&ports.frames, &ports.states], Duration::from_millis(50))? {
            break;
        }
        while let Some(s) = ports.states.try_recv()? {
            pending.push_back(*s);
        }
        ports.drain(w)?;
        if w.done {
            while let Some(s) = ports.states.try_recv()? {
                pending.push_back(*s);
            }
        }
        while let Some(h) = health.try_recv()? {
            running.take(&h);
        }
        let Some(v) = pending.pop_front() else {
            w.resolve_frames();
            continue;
        };
        w.on_state(v);
        kill_due(w, kills, v.stamp_ns, &running);
        if w.ended_safely() || max_ns.is_some_and(|m| v.stamp_ns > m) {
            break;
        }
        w.resolve_frames();
        if let Some(det) = synthetic.as_deref_mut() {
            ports.detect_synthetic(det, &v, detection_frames)?;
        }
        if last_progress.elapsed() >= Duration::from_secs(10) {
            progress(w);
            last_progress = Instant::now();
        }
    }
    Ok(())
}

/// SIGKILLs the services whose kill time has come (each once).
fn kill_due(w: &mut Watch, kills: &[(String, f64)], now_ns: u64, running: &RunningServices) {
    let t = now_ns as f64 / 1e9;
    for (service, at_s) in kills {
        if t < *at_s || w.killed.iter().any(|(s, at)| s == service && at == at_s) {
            continue;
        }
        // Not running now (restarting): tried again next step.
        if let Some(pid) = running.pid(service) {
            // SAFETY: kill has no memory effects; a stale pid fails with ESRCH.
            unsafe { libc::kill(pid as i32, libc::SIGKILL) };
            eprintln!("  sim {t:>6.1} s: killed {service} (pid {pid}) with SIGKILL");
            w.killed.push((service.clone(), *at_s));
        }
    }
}

fn progress(w: &Watch) {
    eprintln!(
        "  sim {:>6.0} s: {:?}, sweep {}/{}, ROIs found {} serviced {}, battery {:.0} %",
        w.sim_s(),
        w.status.mode,
        w.status.sweep_index,
        w.status.sweep_total,
        w.rois.items.len(),
        w.status.visited_rois,
        w.flight.last.map(|v| v.battery_percent).unwrap_or(0.0)
    );
}

/// Prints the mission summary; whether the mission passed.
fn summary(
    w: &Watch,
    scenario: &Scenario,
    opts: &SimOptions,
    wall: Duration,
    detection_frames: u64,
    conductor: Option<(u64, u64)>,
) -> bool {
    let last = w.flight.last.unwrap_or_default();
    let sim_s = w.sim_s();
    let s = score(&w.victims, w.rois.items.iter(), MATCH_RADIUS_M);
    let hidden: Vec<bool> = w
        .victims
        .iter()
        .map(|v| w.world.visible_fraction(v) < sar_sim_world::render::MIN_VISIBLE)
        .collect();
    let visible_missed = s
        .per_victim
        .iter()
        .zip(&hidden)
        .filter(|(ids, hidden)| ids.is_empty() && !**hidden)
        .count();
    let t0 = w.flight.first_stamp_ns.unwrap_or(0);
    let at = |ns: u64| ns.saturating_sub(t0) as f64 / 1e9;
    println!("mission ({}):", scenario.name);
    println!(
        "  {:?} after {sim_s:.0} s of sim time in {:.0} s wall ({:.1}x real time), {:.0} m flown, max altitude {:.1} m",
        w.status.mode,
        wall.as_secs_f64(),
        sim_s / wall.as_secs_f64().max(1e-9),
        w.flight.distance_m,
        w.flight.max_altitude_m
    );
    println!(
        "  sweep waypoints {}/{}, victims found {}/{} ({} hidden under trees; ROIs {}, ghosts {}, duplicates {}), ROIs serviced {}, in the air outside the fence {} time(s)",
        w.status.sweep_index.min(w.status.sweep_total),
        w.status.sweep_total,
        s.found(),
        w.victims.len(),
        hidden.iter().filter(|h| **h).count(),
        w.rois.items.len(),
        s.ghosts.len(),
        s.duplicated(),
        w.status.visited_rois,
        w.flight.outside_fence
    );
    match opts.detector {
        DetectorChoice::Synthetic => println!(
            "  detector: synthetic (the scenario's victims seen from the vehicle's pose), {detection_frames} frames, {:.1} a sim second",
            detection_frames as f64 / sim_s.max(1e-9)
        ),
        DetectorChoice::Ncnn => match (
            LatencyStats::from_us(&w.inference.forward_us),
            LatencyStats::from_us(&w.inference.end_to_end_us),
        ) {
            (Some(f), Some(e)) => println!(
                "  detector (YOLOv8 on NCNN): {} of {} frames ({} skipped), {:.2} a sim second, {} detections; here: forward p50 {:.1} ms, frame to detections p50 {:.1} ms, p99 {:.1} ms",
                w.inference.frames,
                w.check.received,
                w.inference
                    .last_frame
                    .map(|l| l + 1)
                    .unwrap_or(0)
                    .saturating_sub(w.inference.frames),
                w.inference.frames as f64 / sim_s.max(1e-9),
                w.inference.detections,
                f.p50_us / 1e3,
                e.p50_us / 1e3,
                e.p99_us / 1e3
            ),
            _ => println!("  detector (YOLOv8 on NCNN): no frame processed"),
        },
    }
    println!(
        "  final position ({:.1}, {:.1}) m from home, {}, battery {:.0} %, link losses {}",
        last.position_ned.north,
        last.position_ned.east,
        if last.armed { "armed" } else { "disarmed" },
        last.battery_percent,
        w.flight.link_losses
    );
    if let Some(r) = LatencyStats::from_us(&w.replans_us) {
        println!(
            "  planner replans {}: p50 {:.0} us, max {:.0} us (here)",
            r.samples, r.p50_us, r.max_us
        );
    }
    let mut speeds = w.flight.sweep_speeds.clone();
    speeds.sort_by(f64::total_cmp);
    if let (Some(median), Some(max)) = (speeds.get(speeds.len() / 2), speeds.last()) {
        println!("  sweep speed (offboard): median {median:.2} m/s, max {max:.2} m/s");
    }
    if let Some((lo, hi)) = w.flight.sweep_altitude_m {
        println!("  sweep altitude (offboard): {lo:.2} to {hi:.2} m above home");
    }
    if let Some(l) = &w.link {
        println!(
            "  time sync: {}, drift {:.0} ppm, {} reset(s) after converging",
            if l.clock_synced { "synced" } else { "NOT SYNCED" },
            l.clock_drift_ppm,
            l.clock_resets
        );
    }
    let quoted: Vec<String> = w.texts.iter().take(4).map(|t| format!("{t:?}")).collect();
    println!(
        "  autopilot texts: {}{}{}",
        w.texts.len(),
        if quoted.is_empty() { "" } else { ": " },
        quoted.join(", ")
    );
    println!("victims (id: first seen, confirmed, error; sim time):");
    for (i, v) in w.victims.iter().enumerate() {
        let line = match s.per_victim[i].as_slice() {
            [] if hidden[i] => "hidden under a tree (not expected)".to_string(),
            [] => "MISSED".to_string(),
            ids => {
                let r = w.rois.items.iter().find(|r| r.id == ids[0]);
                let first_seen = r.map(|r| at(r.first_seen_ns)).unwrap_or(0.0);
                let confirmed = w.confirmed_at.get(&ids[0]).map(|&t| at(t)).unwrap_or(0.0);
                format!(
                    "ROI {} first seen {first_seen:.0} s, confirmed {confirmed:.0} s, error {:.2} m{}",
                    ids[0],
                    s.error_m[i].unwrap_or(f64::NAN),
                    if ids.len() > 1 { " (DUPLICATED)" } else { "" }
                )
            }
        };
        println!(
            "  {:>3} ({:>6.1}, {:>6.1}): {line}",
            v.id, v.position[0], v.position[1]
        );
    }
    for g in &s.ghosts {
        if let Some(r) = w.rois.items.iter().find(|r| r.id == *g) {
            let nearest = w
                .victims
                .iter()
                .map(|v| (r.position_ned.north - v.position[0]).hypot(r.position_ned.east - v.position[1]))
                .fold(f64::INFINITY, f64::min);
            println!(
                "  GHOST ROI {} at ({:.1}, {:.1}), {nearest:.1} m from the nearest victim",
                r.id, r.position_ned.north, r.position_ned.east
            );
        }
    }
    let c = &w.check;
    println!(
        "camera: {} frames through iceoryx2, one in ten checked ({} re-rendered here): intact {}, corrupt {}, unverified {}, missed {}",
        c.received, c.rendered_checked, c.intact, c.corrupt, c.unverified, c.gaps
    );
    if let Some(l) = LatencyStats::from_us(&c.latencies_us) {
        println!(
            "  hop latency p50 {:.0} us, p99 {:.0} us (here)",
            l.p50_us, l.p99_us
        );
    }
    if w.flight.outside_fence > 0 {
        println!("  outside the fence by at most {:.1} m", w.flight.max_outside_m);
    }
    println!(
        "flight modes: {}",
        w.flight
            .modes
            .iter()
            .map(|(t, m)| format!("{m:?} at {:.1} s", at(*t)))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!("failsafe ({} change(s)):", w.failsafe.len().saturating_sub(1));
    for e in &w.failsafe {
        println!("  {:>7.2} s  {:?} ({:?})", at(e.at_ns), e.action, e.reason);
    }
    for (service, at_s) in &w.killed {
        println!("  killed {service} at {at_s:.1} s");
    }
    if let Some((turns, repeats)) = conductor {
        println!("lock-step: {turns} turns ({repeats} ticks repeated)");
    }
    let messages = w.digest.messages;
    let digest = w.digest.hex();
    println!("digest: {digest} ({messages} messages; same scenario, same digest)");
    w.done
        && c.corrupt == 0
        && w.flight.outside_fence == 0
        && w.status.visited_rois as usize == w.rois.items.len()
        && s.ghosts.is_empty()
        && s.duplicated() == 0
        && visible_missed == 0
        && !last.armed
}
