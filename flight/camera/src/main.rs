//! `sar-camera`: publishes frames from the configured source into shared memory at the
//! configured rate, until SIGINT/SIGTERM or `--count` frames.

use anyhow::Context;
use clap::Parser;
use sar_camera::{FrameSource, SyntheticCamera, TestPattern};
use sar_interfaces::clock::Every;
use sar_interfaces::config::{FrameSourceKind, SarConfig};
use sar_interfaces::ipc::{Bus, FramePublisher, Subscriber, Wakeable};
use sar_interfaces::messages::{FrameHeader, FrameOrigin, VehicleState};
use sar_interfaces::node::{Flow, Node, Turn, run as run_node};
use sar_interfaces::optics::Pose;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "sar-camera",
    about = "Publishes camera frames through iceoryx2 shared memory"
)]
struct Args {
    /// Configuration file (default: $SAR_CONFIG, else built-in defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override `camera.fps`.
    #[arg(long)]
    fps: Option<f64>,
    /// Override `camera.source` (`pattern` or `synthetic`).
    #[arg(long)]
    source: Option<String>,
    /// Stop after this many frames.
    #[arg(long)]
    count: Option<u64>,
}

fn main() {
    sar_interfaces::logging::init("camera");
    let args = Args::parse();
    if let Err(e) = run(args) {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let config = SarConfig::load_or_default(args.config.as_deref())?;
    let mut cam = config.camera.clone();
    if let Some(src) = &args.source {
        cam.source = match src.as_str() {
            "pattern" => FrameSourceKind::Pattern,
            "synthetic" => FrameSourceKind::Synthetic,
            "v4l" => FrameSourceKind::V4l,
            "libcamera" => FrameSourceKind::Libcamera,
            other => anyhow::bail!("--source `{other}`: use pattern, synthetic, v4l or libcamera"),
        };
    }
    let fps = args.fps.unwrap_or(cam.fps);
    anyhow::ensure!(fps > 0.0, "--fps must be greater than 0");
    let bus = Bus::new("camera")?;
    let Some(mut node) = CameraNode::open(&bus, &config, cam, fps, args.count)? else {
        return Ok(());
    };
    run_node(&bus, &mut node)?;
    tracing::info!(frames = node.sequence, "stopped");
    Ok(())
}

/// Frames at `fps` of the mission clock (a frame every `1 / fps` of simulated time in
/// lock-step and under the simulator's clock, none skipped and none depending on how fast
/// this machine renders), or as fast as a real camera delivers them; the synthetic camera
/// renders from the newest vehicle state.
struct CameraNode<'a> {
    bus: &'a Bus,
    cam: sar_interfaces::config::CameraConfig,
    fps: f64,
    source: Box<dyn FrameSource>,
    synthetic: Option<Subscriber<VehicleState>>,
    publisher: FramePublisher,
    origin: FrameOrigin,
    every: Every,
    latest: Option<VehicleState>,
    sequence: u64,
    count: Option<u64>,
    last_report: Instant,
}

impl<'a> CameraNode<'a> {
    /// The node on `bus` with the source `cam` names (the real camera opened, retrying
    /// while it is missing; `None` once a stop signal arrives first).
    fn open(
        bus: &'a Bus,
        config: &SarConfig,
        cam: sar_interfaces::config::CameraConfig,
        fps: f64,
        count: Option<u64>,
    ) -> anyhow::Result<Option<Self>> {
        let mut synthetic = None;
        let source: Box<dyn FrameSource> = match cam.source {
            FrameSourceKind::Pattern => Box::new(TestPattern::new(cam.width, cam.height)),
            FrameSourceKind::Synthetic => {
                let scenario = config.scenario().map_err(anyhow::Error::msg)?;
                synthetic = Some(bus.subscriber::<VehicleState>()?);
                Box::new(SyntheticCamera::new(&scenario, cam.width, cam.height))
            }
            _ => match open_camera(bus, &cam, fps) {
                Some(c) => c,
                None => return Ok(None),
            },
        };
        let bytes = (source.stride() * source.height()) as usize;
        let publisher = bus.frame_publisher(bytes).context("opening the frame topic")?;
        tracing::info!(width = cam.width, height = cam.height, fps, source = ?cam.source, "publishing frames");

        let origin = match cam.source {
            FrameSourceKind::Pattern => FrameOrigin::TestPattern,
            FrameSourceKind::Synthetic => FrameOrigin::Rendered,
            _ => FrameOrigin::Camera,
        };
        Ok(Some(CameraNode {
            bus,
            cam,
            fps,
            source,
            synthetic,
            publisher,
            origin,
            every: Every::hz(fps),
            latest: None,
            sequence: 0,
            count,
            last_report: Instant::now(),
        }))
    }
}

impl Node for CameraNode<'_> {
    type Error = anyhow::Error;

    fn name(&self) -> &'static str {
        "camera"
    }

    fn wakers(&self) -> Vec<&dyn Wakeable> {
        Vec::new()
    }

    fn idle(&self) -> Duration {
        if self.cam.source.is_camera() {
            // The driver's read waits for the next frame.
            Duration::ZERO
        } else {
            // The test sources (simulation, benches) poll the mission clock, which may be
            // the simulator's at any time scale: a frame is due every 1 / fps of it.
            Duration::from_millis(2)
        }
    }

    fn turn(&mut self, turn: &Turn) -> anyhow::Result<Flow> {
        if let Some(states) = &self.synthetic {
            while let Some(s) = states.try_recv()? {
                self.latest = Some(*s);
            }
            if self.latest.is_none() {
                return Ok(Flow::Continue);
            }
        }
        if !self.cam.source.is_camera() && !self.every.due(turn.now_ns) {
            return Ok(Flow::Continue);
        }
        // The synthetic camera renders from the latest pose and takes its time; a real
        // camera's frame carries the driver's capture time.
        let capture_time_ns = match self.latest {
            Some(state) if self.synthetic.is_some() => {
                self.source.set_pose(Pose::from_state(&state));
                state.stamp_ns
            }
            _ => turn.now_ns,
        };
        let source = self.source.as_ref();
        let header = FrameHeader {
            sequence: self.sequence,
            capture_time_ns,
            width: source.width(),
            height: source.height(),
            stride: source.stride(),
            pixel_format: source.pixel_format(),
            camera_id: self.cam.camera_id,
            origin: self.origin,
            ..Default::default()
        };
        let sequence = self.sequence;
        let source = &mut self.source;
        if let Err(e) = self.publisher.try_publish_with_header(header, |pixels, h| {
            source.render(sequence, h.capture_time_ns, pixels)?;
            if let Some(t) = source.captured_at_ns() {
                h.capture_time_ns = t;
            }
            Ok::<(), anyhow::Error>(())
        })? {
            if !self.cam.source.is_camera() {
                return Err(e);
            }
            // Unplugged, stalled or its app ended: say so and reopen until it is back (or
            // we are stopped). A libcamera app holds the sensor: the old one must end before
            // a new one starts.
            tracing::warn!("{e:#}; reopening the camera");
            self.source = Box::new(TestPattern::new(1, 1));
            return Ok(match open_camera(self.bus, &self.cam, self.fps) {
                Some(c) => {
                    self.source = c;
                    Flow::Continue
                }
                None => Flow::Stop,
            });
        }
        self.sequence += 1;
        if self.last_report.elapsed() >= Duration::from_secs(10) {
            tracing::info!(frames = self.sequence, "publishing");
            self.last_report = Instant::now();
        }
        Ok(if self.count.is_some_and(|n| self.sequence >= n) {
            Flow::Stop
        } else {
            Flow::Continue
        })
    }
}

/// Opens the real camera (the V4L2 device, or the libcamera app), retrying every 2 s with
/// a clear message while it is missing. `None` once a stop signal arrives.
fn open_camera(
    bus: &Bus,
    cam: &sar_interfaces::config::CameraConfig,
    fps: f64,
) -> Option<Box<dyn FrameSource>> {
    loop {
        // What the camera is to its user: the app's command line, or the device.
        let (opened, what): (Result<Box<dyn FrameSource>, String>, String) = match cam.source {
            FrameSourceKind::Libcamera => {
                let command =
                    sar_camera::libcamera::command_line(&cam.libcamera_command, cam.width, cam.height, fps);
                let opened = sar_camera::libcamera::LibcameraCamera::spawn(&command, cam.width, cam.height)
                    .map(|c| Box::new(c) as Box<dyn FrameSource>);
                (opened, command.join(" "))
            }
            _ => (
                sar_camera::v4l2::V4lCamera::open(&cam.device, cam.width, cam.height, fps)
                    .map(|c| Box::new(c) as Box<dyn FrameSource>),
                cam.device.clone(),
            ),
        };
        match opened {
            Ok(c) => {
                tracing::info!(camera = %what, source = ?cam.source, "camera opened");
                return Some(c);
            }
            Err(e) => {
                tracing::warn!("cannot open the camera: {e}; retrying in 2 s");
                if !bus.wait(Duration::from_secs(2)) {
                    return None;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::messages::Ned;
    use sar_interfaces::node::{Mode, Rig};

    /// A frame as the test saw it on the bus.
    #[derive(Debug, PartialEq)]
    struct Seen {
        sequence: u64,
        capture_time_ns: u64,
        pixels: Vec<u8>,
    }

    /// The synthetic camera at 2 frames a second of mission time over a vehicle flying
    /// north at 5 m/s (a state every 100 ms), stopped after 6 frames: the frames the peer
    /// received and the turn the node stopped at.
    /// The defaults, with the paper scenario found from the test's directory.
    fn config() -> SarConfig {
        SarConfig::defaults_under(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."))
    }

    fn film(mode: Mode) -> (Vec<Seen>, u64, Vec<VehicleState>) {
        let config = config();
        let mut cam = config.camera.clone();
        cam.source = FrameSourceKind::Synthetic;
        (cam.width, cam.height) = (160, 120);
        let rig = Rig::new("camera", mode).unwrap();
        let mut node = CameraNode::open(&rig.node_bus, &config, cam, 2.0, Some(6))
            .unwrap()
            .unwrap();
        let states = rig.peer.publisher::<VehicleState>().unwrap();
        let frames = rig.peer.frame_subscriber().unwrap();
        let (mut seen, mut sent) = (Vec::new(), Vec::new());
        for step in 1..=60u64 {
            let now = step * 100_000_000;
            let s = VehicleState {
                stamp_ns: now,
                position_ned: Ned::new(50.0 + 0.5 * step as f64, 100.0, -40.0),
                ..Default::default()
            };
            states.publish_copy(&s).unwrap();
            sent.push(s);
            let flow = rig.turn(&mut node, now).unwrap();
            while let Some(f) = frames.try_recv().unwrap() {
                let h = f.user_header();
                seen.push(Seen {
                    sequence: h.sequence,
                    capture_time_ns: h.capture_time_ns,
                    pixels: f.payload().to_vec(),
                });
            }
            if flow == Flow::Stop {
                return (seen, now, sent);
            }
        }
        panic!("{mode:?}: the node never stopped at its frame count");
    }

    #[test]
    fn the_node_renders_each_frame_from_its_turns_pose_at_the_rate_alike_in_both_modes() {
        let (frames, stopped_ns, states) = film(Mode::Lockstep);
        assert_eq!(frames.len(), 6, "stopped at --count");
        assert_eq!(frames.last().map(|f| f.capture_time_ns), Some(stopped_ns));
        let mut world = SyntheticCamera::new(&config().scenario().unwrap(), 160, 120);
        let mut pixels = vec![0; (world.stride() * world.height()) as usize];
        for (i, f) in frames.iter().enumerate() {
            assert_eq!(f.sequence, i as u64);
            // The first turn with a pose, then on the mission clock's half seconds.
            let due = if i == 0 {
                100_000_000
            } else {
                i as u64 * 500_000_000
            };
            assert_eq!(
                f.capture_time_ns, due,
                "frame {i}: 2 frames a second of mission time"
            );
            // The pixels are the world seen from the newest state of the frame's turn.
            let state = states.iter().find(|s| s.stamp_ns == f.capture_time_ns).unwrap();
            world.set_pose(Pose::from_state(state));
            world.render(f.sequence, f.capture_time_ns, &mut pixels).unwrap();
            assert!(f.pixels == pixels, "frame {i} is not the render of its pose");
        }
        assert_ne!(frames[0].pixels, frames[5].pixels, "the vehicle moved 12.5 m");
        assert_eq!(film(Mode::Free).0, frames);
    }
}
