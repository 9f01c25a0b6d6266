//! `sar-camera`: publishes frames from the configured source into shared memory at the
//! configured rate, until SIGINT/SIGTERM or `--count` frames.

use anyhow::Context;
use clap::Parser;
use sar_camera::{FrameSource, TestPattern};
use sar_interfaces::config::{FrameSourceKind, SarConfig};
use sar_interfaces::ipc::Bus;
use sar_interfaces::messages::FrameHeader;
use sar_interfaces::time::monotonic_ns;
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
    /// Stop after this many frames.
    #[arg(long)]
    count: Option<u64>,
}

fn main() {
    sar_interfaces::logging::init("camera");
    if let Err(e) = run(Args::parse()) {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let config = SarConfig::load_or_default(args.config.as_deref())?;
    let cam = config.camera;
    let fps = args.fps.unwrap_or(cam.fps);
    anyhow::ensure!(fps > 0.0, "--fps must be greater than 0");
    let mut source: Box<dyn FrameSource> = match cam.source {
        FrameSourceKind::Pattern => Box::new(TestPattern::new(cam.width, cam.height)),
    };
    let bus = Bus::new("camera")?;
    let bytes = (source.stride() * source.height()) as usize;
    let publisher = bus.frame_publisher(bytes).context("opening the frame topic")?;
    tracing::info!(width = cam.width, height = cam.height, fps, source = ?cam.source, "publishing frames");

    let period = Duration::from_secs_f64(1.0 / fps);
    let start = Instant::now();
    let mut last_report = Instant::now();
    let mut sequence = 0u64;
    while args.count.is_none_or(|n| sequence < n) {
        let header = FrameHeader {
            sequence,
            capture_time_ns: monotonic_ns(),
            width: source.width(),
            height: source.height(),
            stride: source.stride(),
            pixel_format: source.pixel_format(),
            camera_id: cam.camera_id,
            ..Default::default()
        };
        let mut render_result = Ok(());
        publisher.publish(header, |pixels| {
            render_result = source.render(sequence, header.capture_time_ns, pixels)
        })?;
        render_result?;
        sequence += 1;
        if last_report.elapsed() >= Duration::from_secs(10) {
            tracing::info!(frames = sequence, "publishing");
            last_report = Instant::now();
        }
        let next = start + period.mul_f64(sequence as f64);
        if !bus.wait(next.saturating_duration_since(Instant::now())) {
            break;
        }
    }
    tracing::info!(frames = sequence, "stopped");
    Ok(())
}
