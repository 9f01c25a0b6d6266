//! The `sar sim` runner: a complete simulated mission. It runs the simulation manifest under the
//! supervisor in a fresh IPC namespace and state folder, and watches from outside: the
//! vehicle (through the bridge), the tracker's ROIs, the planner, the camera frames
//! (re-rendered here and compared byte for byte), the detections. The detector is the
//! manifest's inference service (YOLOv8 on NCNN over the rendered frames); with
//! `--detector synthetic` this process plays it instead, seeing the scenario's victims from
//! the vehicle's pose (misses, pixel noise, one-frame false positives), to tell tracker and
//! planner problems apart from detector ones.

use crate::frames::FrameCheck;
use sar_camera::TestPattern;
use sar_interfaces::Vector;
use sar_interfaces::config::SarConfig;
use sar_interfaces::ipc::Bus;
use sar_interfaces::messages::*;
use sar_interfaces::score::{MATCH_RADIUS_M, score};
use sar_interfaces::stats::LatencyStats;
use sar_interfaces::time::monotonic_ns;
use sar_supervisor::manifest::Manifest;
use sar_supervisor::run::{FinalState, run};
use sar_supervisor::up::{MissionStart, install_stop_flag};
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// What the inference service published, as seen here.
#[derive(Debug, Default)]
struct InferenceLog {
    frames: u64,
    detections: u64,
    forward_us: Vec<f64>,
    end_to_end_us: Vec<f64>,
}

impl InferenceLog {
    fn add(&mut self, d: &Detections) {
        self.frames += 1;
        self.detections += d.items.len() as u64;
        self.forward_us.push(d.timings.forward_us as f64);
        self.end_to_end_us.push(d.timings.end_to_end_us as f64);
    }

    fn print(&self) {
        let (Some(f), Some(e)) = (
            LatencyStats::from_us(&self.forward_us),
            LatencyStats::from_us(&self.end_to_end_us),
        ) else {
            println!("  detector (YOLOv8 on NCNN): no frame processed");
            return;
        };
        println!(
            "  detector (YOLOv8 on NCNN): {} frames, {} detections; forward p50 {:.1} ms, frame to detections p50 {:.1} ms, p99 {:.1} ms",
            self.frames,
            self.detections,
            f.p50_us / 1e3,
            e.p50_us / 1e3,
            e.p99_us / 1e3
        );
    }
}

#[derive(Debug, Default)]
struct FlightLog {
    states: u64,
    distance_m: f64,
    last: Option<VehicleState>,
    first_stamp_ns: Option<u64>,
    outside_fence: u64,
    max_altitude_m: f64,
    link_losses: u32,
}

/// Sets the children's namespace, state folder and (new) mission. Must run before any
/// thread starts.
fn isolate_run() -> anyhow::Result<String> {
    let ns = format!("sim{}", std::process::id());
    let state = std::env::temp_dir().join(format!("sar-sim-state-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&state);
    std::fs::create_dir_all(&state)?;
    // SAFETY: called at the start of `sar sim`, before any other thread exists.
    unsafe {
        std::env::set_var(sar_interfaces::ipc::NAMESPACE_ENV, &ns);
        std::env::set_var(sar_interfaces::state::STATE_DIR_ENV, &state);
    }
    sar_supervisor::up::enter_mission(MissionStart::New)?;
    Ok(ns)
}

/// Who turns frames into detections.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DetectorChoice {
    /// The manifest's `sar-inference` service (the real detector).
    Ncnn,
    /// The synthetic detector, played here from the vehicle's pose.
    Synthetic,
}

pub fn sim(
    manifest_path: &Path,
    config_path: Option<&Path>,
    duration: Duration,
    detector_choice: DetectorChoice,
) -> anyhow::Result<()> {
    let manifest = Manifest::load(manifest_path)?;
    let runs_inference = manifest
        .services
        .iter()
        .any(|s| s.binary.ends_with("sar-inference"));
    match detector_choice {
        DetectorChoice::Ncnn if !runs_inference => anyhow::bail!(
            "{}: no sar-inference service: add one, or run with --detector synthetic",
            manifest_path.display()
        ),
        DetectorChoice::Synthetic if runs_inference => anyhow::bail!(
            "{}: runs sar-inference; with --detector synthetic two detectors would publish",
            manifest_path.display()
        ),
        _ => {}
    }
    let config = SarConfig::load_or_default(config_path)?;
    let scenario = config.scenario().map_err(anyhow::Error::msg)?;
    let ns = isolate_run()?;
    let stop = install_stop_flag()?;
    let victims = scenario.victims();
    println!(
        "sar sim: scenario {} ({} victims), {} service(s) from {}, namespace {ns}, at most {:.0} s",
        scenario.name,
        victims.len(),
        manifest.services.len(),
        manifest_path.display(),
        duration.as_secs_f64()
    );
    let runner_stop = stop.clone();
    let runner = std::thread::spawn(move || run(&manifest, runner_stop));

    let bus = Bus::new("sar-sim")?;
    let frames = bus.frame_subscriber()?;
    let states = bus.subscriber::<VehicleState>()?;
    let statuses = bus.subscriber::<PlannerStatus>()?;
    let roi_sub = bus.subscriber::<RoiArray>()?;
    let det_pub = bus.publisher::<Detections>()?;
    let det_sub = bus.subscriber::<Detections>()?;
    let mut inference = InferenceLog::default();
    let mut detector = sar_tracker::synth::SyntheticDetector::new(
        config.camera.width,
        config.camera.height,
        scenario.camera.hfov_deg,
        scenario.camera.mount_pitch_deg,
        victims.clone(),
        scenario.seed,
    );
    let mut detection_frames = 0u64;
    let mut rois = RoiArray::default();
    let pattern = TestPattern::new(config.camera.width, config.camera.height);
    // A synthetic frame is the world seen from the vehicle state of its capture time:
    // re-render some of them here and compare byte for byte.
    let world = sar_camera::world::World::new(&scenario);
    let optics = sar_interfaces::optics::Camera::new(
        config.camera.width,
        config.camera.height,
        scenario.camera.hfov_deg,
        scenario.camera.mount_pitch_deg,
    );
    let mut recent_states: std::collections::VecDeque<VehicleState> = std::collections::VecDeque::new();
    let mut unresolved: Vec<(u64, u32, Instant)> = Vec::new();
    let mut expected = vec![0u8; (config.camera.width * config.camera.height * 3) as usize];
    let fence = scenario.fence();

    let mut check = FrameCheck::default();
    let mut flight = FlightLog::default();
    let mut status = PlannerStatus::default();
    let mut replans_us: Vec<f64> = Vec::new();
    let mut last_replan = 0.0f32;
    let start = Instant::now();
    let mut last_progress = Instant::now();
    let mut done = false;
    let mut pending_states: Vec<VehicleState> = Vec::new();
    // Ends once the planner says Done and every state published before that has been
    // read (the planner decides Done on a disarmed state: the summary must see it too).
    while start.elapsed() < duration && !stop.load(Ordering::SeqCst) && !(done && pending_states.is_empty()) {
        // Wake on whichever comes first, a frame or a vehicle state: no polling, and
        // frames do not wait behind states (their latency is measured).
        if pending_states.is_empty() && !bus.wait_any(&[&frames, &states], Duration::from_millis(50))? {
            break;
        }
        while let Some(frame) = frames.try_recv()? {
            let h = *frame.user_header();
            check
                .latencies_us
                .push(monotonic_ns().saturating_sub(h.publish_time_ns) as f64 / 1e3);
            check.received += 1;
            if let Some(prev) = check.last_seq
                && h.sequence > prev + 1
            {
                check.gaps += h.sequence - prev - 1;
            }
            check.last_seq = Some(h.sequence);
            // Check one frame in ten (rendering is the camera's whole job; doing all of it
            // twice would slow the mission).
            if h.sequence % 10 == 0 {
                match h.origin {
                    FrameOrigin::TestPattern => {
                        pattern.fill(h.sequence, &mut expected);
                        check.tally(frame.payload() == expected.as_slice());
                    }
                    FrameOrigin::Rendered => {
                        let crc = pixel_checksum(frame.payload());
                        unresolved.push((h.capture_time_ns, crc, Instant::now()));
                    }
                    _ => {}
                }
            }
        }
        // Rendered frames are checked once the state they were rendered from is here too.
        while let Some(s) = states.try_recv()? {
            pending_states.push(*s.payload());
        }
        unresolved.retain(|&(t, crc, since)| {
            let state = recent_states
                .iter()
                .chain(pending_states.iter())
                .find(|s| s.stamp_ns == t);
            match state {
                Some(state) => {
                    world.render(
                        &optics,
                        &sar_interfaces::optics::Pose::from_state(state),
                        &mut expected,
                    );
                    check.rendered_checked += 1;
                    check.tally(pixel_checksum(&expected) == crc);
                    false
                }
                None if since.elapsed() > Duration::from_secs(2) => {
                    check.unverified += 1;
                    false
                }
                None => true,
            }
        });
        while let Some(s) = statuses.try_recv()? {
            status = s.payload().clone();
            if status.replan_us != last_replan {
                replans_us.push(status.replan_us as f64);
                last_replan = status.replan_us;
            }
            done = status.mode == PlannerMode::Done;
        }
        if done {
            while let Some(s) = states.try_recv()? {
                pending_states.push(*s.payload());
            }
        }
        if pending_states.is_empty() {
            continue;
        }
        let v = pending_states.remove(0);
        recent_states.push_back(v);
        if recent_states.len() > 200 {
            recent_states.pop_front();
        }
        flight.states += 1;
        flight.first_stamp_ns.get_or_insert(v.stamp_ns);
        if let Some(prev) = flight.last {
            // Positions about home mean nothing until home is known (a run once counted
            // the jump from the origin as 4,700 km flown).
            if prev.home_valid && v.home_valid {
                flight.distance_m += prev.position_ned.horizontal_distance(&v.position_ned);
            }
            if prev.link == LinkStatus::Connected && v.link == LinkStatus::Lost {
                flight.link_losses += 1;
            }
        }
        if v.home_valid {
            flight.max_altitude_m = flight.max_altitude_m.max(-v.position_ned.down);
        }
        if v.landed_state == LandedState::InAir
            && !fence.contains([v.position_ned.north, v.position_ned.east])
        {
            flight.outside_fence += 1;
        }
        flight.last = Some(v);
        while let Some(d) = det_sub.try_recv()? {
            inference.add(d.payload());
        }
        // The stand-in detector: one frame per vehicle state while flying.
        if detector_choice == DetectorChoice::Synthetic && v.landed_state == LandedState::InAir {
            let pose = sar_tracker::projection::Pose::from_state(&v);
            let d = detector.detect(&pose, detection_frames, v.stamp_ns);
            detection_frames += 1;
            det_pub.publish(|m| m.clone_from(&d))?;
        }
        while let Some(r) = roi_sub.try_recv()? {
            rois = r.payload().clone();
        }
        if last_progress.elapsed() >= Duration::from_secs(10) {
            let t = (v.stamp_ns - flight.first_stamp_ns.unwrap_or(0)) as f64 / 1e9;
            eprintln!(
                "  sim {:>6.0} s: {:?}, sweep {}/{}, ROIs found {} serviced {}, battery {:.0} %",
                t,
                status.mode,
                status.sweep_index,
                status.sweep_total,
                rois.items.len(),
                status.visited_rois,
                v.battery_percent
            );
            last_progress = Instant::now();
        }
    }
    let wall = start.elapsed();
    stop.store(true, Ordering::SeqCst);
    let reports = runner
        .join()
        .map_err(|_| anyhow::anyhow!("supervisor thread panicked"))?;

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
    let last = flight.last.unwrap_or_default();
    let sim_s = flight
        .first_stamp_ns
        .map(|t| (last.stamp_ns - t) as f64 / 1e9)
        .unwrap_or(0.0);
    let found_n = rois.items.len();
    let s = score(&victims, rois.items.iter(), MATCH_RADIUS_M);
    let (found_once, duplicated, ghosts) = (s.found(), s.duplicated(), s.ghosts.len());
    let hidden = victims
        .iter()
        .filter(|v| world.visible_fraction(v) < sar_camera::world::MIN_VISIBLE)
        .count();
    println!("mission ({}):", scenario.name);
    println!(
        "  {:?} after {sim_s:.0} s of sim time ({:.0} s wall), {:.0} m flown, max altitude {:.1} m",
        status.mode,
        wall.as_secs_f64(),
        flight.distance_m,
        flight.max_altitude_m
    );
    println!(
        "  sweep waypoints {}/{}, victims found {found_once}/{} ({hidden} hidden under trees; ROIs {found_n}, ghosts {ghosts}, duplicates {duplicated}), ROIs serviced {}, in the air outside the fence {} time(s)",
        status.sweep_index.min(status.sweep_total),
        status.sweep_total,
        victims.len(),
        status.visited_rois,
        flight.outside_fence
    );
    match detector_choice {
        DetectorChoice::Synthetic => println!(
            "  detector frames {detection_frames} (synthetic: the scenario's victims seen from the vehicle's pose)"
        ),
        DetectorChoice::Ncnn => inference.print(),
    }
    println!(
        "  final position ({:.1}, {:.1}) m from home, {}, battery {:.0} %, link losses {}",
        last.position_ned.north,
        last.position_ned.east,
        if last.armed { "armed" } else { "disarmed" },
        last.battery_percent,
        flight.link_losses
    );
    if let Some(s) = LatencyStats::from_us(&replans_us) {
        println!(
            "  planner replans {}: p50 {:.0} us, max {:.0} us",
            s.samples, s.p50_us, s.max_us
        );
    }
    println!(
        "camera: {} frames {}x{} through iceoryx2, one in ten checked ({} re-rendered here): intact {}, corrupt {}, unverified {}, missed {}",
        check.received,
        config.camera.width,
        config.camera.height,
        check.rendered_checked,
        check.intact,
        check.corrupt,
        check.unverified,
        check.gaps
    );
    if let Some(s) = LatencyStats::from_us(&check.latencies_us) {
        println!("  hop latency p50 {:.0} us, p99 {:.0} us", s.p50_us, s.p99_us);
    }
    let gave_up = reports
        .iter()
        .any(|r| matches!(r.final_state, FinalState::GaveUp(_)));
    let ok = done
        && !gave_up
        && check.corrupt == 0
        && flight.outside_fence == 0
        && status.visited_rois as usize == found_n
        && ghosts == 0
        && duplicated == 0
        && !last.armed;
    println!(
        "result: {}",
        if ok {
            "OK: searched, serviced every ROI found, landed at home"
        } else {
            "FAILED"
        }
    );
    if !ok {
        anyhow::bail!("the simulated mission did not complete (see above)");
    }
    Ok(())
}
