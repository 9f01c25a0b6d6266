//! `sar-inference`: camera frames in (shared memory, read in place), detections out. When
//! the detector is slower than the camera it takes the newest frame and skips the rest,
//! so detections never lag behind the vehicle; skipped frames are counted and logged.

use clap::Parser;
use sar_inference::preprocess::check_frame;
use sar_interfaces::Vector;
use sar_interfaces::config::SarConfig;
use sar_interfaces::ipc::Bus;
use sar_interfaces::messages::{Detection, Detections, InferenceTimings, PixelFormat};
use sar_interfaces::time::monotonic_ns;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "sar-inference",
    about = "Detects victims in camera frames (YOLOv8 on NCNN)"
)]
struct Args {
    /// Configuration file (default: $SAR_CONFIG, else built-in defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override `inference.model`.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Override `inference.threads`.
    #[arg(long)]
    threads: Option<u32>,
    /// Stop after this many frames.
    #[arg(long)]
    count: Option<u64>,
}

fn main() {
    sar_interfaces::logging::run_service("inference", || run(Args::parse()));
}

fn run(args: Args) -> anyhow::Result<()> {
    let config = SarConfig::load_or_default(args.config.as_deref())?;
    let mut cfg = config.inference.clone();
    if let Some(m) = args.model {
        cfg = cfg.with_model(m);
    }
    if let Some(t) = args.threads {
        cfg.threads = t;
    }
    let mut detector = sar_inference::load(&cfg)?;
    tracing::info!(
        model = %detector.spec.param.display(),
        imgsz = detector.spec.imgsz,
        classes = ?detector.spec.class_names,
        threads = cfg.threads,
        ncnn = %sar_inference::ncnn::version(),
        "detector loaded"
    );
    let bus = Bus::new("inference")?;
    let frames = bus.frame_subscriber()?;
    let out = bus.publisher::<Detections>()?;
    let (mut processed, mut skipped, mut refused) = (0u64, 0u64, 0u64);
    let mut last_seq: Option<u64> = None;
    let mut forward_ms: Vec<f64> = Vec::new();
    let mut last_report = Instant::now();
    while bus.wait(Duration::ZERO) {
        let Some(frame) = frames.recv_timeout(Duration::from_millis(200))? else {
            continue;
        };
        // Newest first: whatever queued up while the last frame ran is stale.
        let frame = frames.latest()?.unwrap_or(frame);
        let h = *frame.user_header();
        if let Some(prev) = last_seq
            && h.sequence > prev + 1
        {
            skipped += h.sequence - prev - 1;
        }
        last_seq = Some(h.sequence);
        let unusable = if h.pixel_format != PixelFormat::Rgb8 {
            Err(format!(
                "pixel format {:?}: the detector takes RGB8",
                h.pixel_format
            ))
        } else {
            check_frame(frame.payload().len(), h.width, h.height, h.stride)
        };
        if let Err(why) = unusable {
            refused += 1;
            if refused == 1 || refused.is_power_of_two() {
                tracing::warn!(refused, "frame {} refused: {why}", h.sequence);
            }
            continue;
        }
        let found = detector.detect(frame.payload(), h.width, h.height, h.stride)?;
        drop(frame);
        out.publish(|d: &mut Detections| {
            d.frame_sequence = h.sequence;
            d.capture_time_ns = h.capture_time_ns;
            d.camera_id = h.camera_id;
            d.image_width = h.width;
            d.image_height = h.height;
            for c in &found.detections {
                let _ = d.items.push(Detection::from(c));
            }
            d.timings = InferenceTimings {
                preprocess_us: found.preprocess_us as f32,
                forward_us: found.forward_us as f32,
                postprocess_us: found.postprocess_us as f32,
                end_to_end_us: monotonic_ns().saturating_sub(h.publish_time_ns) as f32 / 1e3,
            };
        })?;
        processed += 1;
        forward_ms.push(found.forward_us / 1e3);
        if last_report.elapsed() > Duration::from_secs(10) {
            forward_ms.sort_by(f64::total_cmp);
            tracing::info!(
                processed,
                skipped,
                refused,
                forward_p50_ms = format!("{:.1}", forward_ms[forward_ms.len() / 2]),
                "frames"
            );
            forward_ms.clear();
            last_report = Instant::now();
        }
        if args.count.is_some_and(|n| processed >= n) {
            break;
        }
    }
    tracing::info!(processed, skipped, refused, "stopped");
    Ok(())
}
