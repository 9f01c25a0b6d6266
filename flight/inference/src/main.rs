//! `sar-inference`: camera frames in (shared memory, read in place), detections out. When
//! the detector is slower than the camera it takes the newest frame and skips the rest,
//! so detections never lag behind the vehicle; skipped frames are counted and logged.

use clap::Parser;
use sar_inference::detector::Detector;
use sar_inference::preprocess::check_frame;
use sar_interfaces::Vector;
use sar_interfaces::config::SarConfig;
use sar_interfaces::ipc::{Bus, FrameSample, FrameSubscriber, Publisher, Wakeable};
use sar_interfaces::messages::{Detections, InferenceTimings, PixelFormat};
use sar_interfaces::node::{Flow, Node, Turn, run as run_node};
use sar_interfaces::time::monotonic_ns;
use std::collections::VecDeque;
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
    let detector = sar_inference::load(&cfg)?;
    tracing::info!(
        model = %detector.spec.param.display(),
        input = format!("{}x{}", detector.spec.input_w, detector.spec.input_h),
        classes = ?detector.spec.class_names,
        people = ?cfg.person_classes,
        threads = cfg.threads,
        ncnn = %sar_inference::ncnn::version(),
        "detector loaded"
    );
    let bus = Bus::new("inference")?;
    let latency_ns = (cfg.simulated_latency_ms * 1e6) as u64;
    let mut node = InferenceNode::open(&bus, detector, latency_ns, args.count)?;
    run_node(&bus, &mut node)?;
    let tally = node.tally;
    let Tally {
        processed,
        skipped,
        refused,
        not_people,
        ..
    } = tally;
    tracing::info!(processed, skipped, refused, not_people, "stopped");
    Ok(())
}

/// Frames in, detections out. In lock-step every frame, none skipped, each frame's
/// detections published once the modelled latency (simulated time) has passed since its
/// capture, whatever this machine's speed; free-running the newest frame, at once.
struct InferenceNode {
    frames: FrameSubscriber,
    out: Publisher<Detections>,
    detector: Detector,
    tally: Tally,
    latency_ns: u64,
    /// Received, not yet this turn's to take (published after the turn was issued).
    waiting: VecDeque<FrameSample>,
    /// Detections made, with the mission time they are released at.
    held: VecDeque<(u64, Detections)>,
    count: Option<u64>,
}

impl InferenceNode {
    /// The node on `bus` around `detector`; `latency_ns` is the detector's modelled time
    /// in lock-step.
    fn open(bus: &Bus, detector: Detector, latency_ns: u64, count: Option<u64>) -> anyhow::Result<Self> {
        Ok(Self {
            frames: bus.frame_subscriber()?,
            out: bus.publisher()?,
            detector,
            tally: Tally::default(),
            latency_ns,
            waiting: Default::default(),
            held: Default::default(),
            count,
        })
    }
}

impl Node for InferenceNode {
    type Error = anyhow::Error;

    fn name(&self) -> &'static str {
        "inference"
    }

    fn wakers(&self) -> Vec<&dyn Wakeable> {
        vec![&self.frames]
    }

    fn idle(&self) -> Duration {
        Duration::from_millis(200)
    }

    fn turn(&mut self, turn: &Turn) -> anyhow::Result<Flow> {
        while let Some(frame) = self.frames.try_recv()? {
            self.waiting.push_back(frame);
        }
        // The camera renders during this same turn in lock-step: only frames of earlier
        // turns are certain to be here, so only those are taken.
        let mut take = Vec::new();
        while self
            .waiting
            .front()
            .is_some_and(|f| turn.may_take(f.user_header().publish_time_ns))
        {
            take.push(self.waiting.pop_front().expect("checked"));
        }
        // Newest first when it may skip: whatever queued up while the last frame ran is stale.
        if turn.may_skip() && take.len() > 1 {
            take.drain(..take.len() - 1);
        }
        let latency_ns = if turn.lockstep { self.latency_ns } else { 0 };
        for frame in take {
            let release = frame.user_header().capture_time_ns + latency_ns;
            if let Some(d) = self.tally.detect(&mut self.detector, &frame)? {
                self.held.push_back((release, d));
            }
        }
        while self
            .held
            .front()
            .is_some_and(|(release, _)| !turn.lockstep || *release <= turn.now_ns)
        {
            let (_, d) = self.held.pop_front().expect("checked");
            self.out.publish(|m| m.clone_from(&d))?;
        }
        Ok(if self.count.is_some_and(|n| self.tally.processed >= n) {
            Flow::Stop
        } else {
            Flow::Continue
        })
    }
}

/// What the service has done with frames, and the per-frame work.
#[derive(Default)]
struct Tally {
    processed: u64,
    skipped: u64,
    refused: u64,
    /// Detections of classes that are not in `inference.person_classes`, left out.
    not_people: u64,
    last_seq: Option<u64>,
    forward_ms: Vec<f64>,
    last_report: Option<Instant>,
}

impl Tally {
    /// Runs the detector on `frame`; `None` (counted, logged) for a frame it cannot read.
    fn detect(&mut self, detector: &mut Detector, frame: &FrameSample) -> anyhow::Result<Option<Detections>> {
        let h = *frame.user_header();
        if let Some(prev) = self.last_seq
            && h.sequence > prev + 1
        {
            self.skipped += h.sequence - prev - 1;
        }
        self.last_seq = Some(h.sequence);
        let unusable = if h.pixel_format != PixelFormat::Rgb8 {
            Err(format!(
                "pixel format {:?}: the detector takes RGB8",
                h.pixel_format
            ))
        } else {
            check_frame(frame.payload().len(), h.width, h.height, h.stride)
        };
        if let Err(why) = unusable {
            self.refused += 1;
            if self.refused == 1 || self.refused.is_power_of_two() {
                tracing::warn!(refused = self.refused, "frame {} refused: {why}", h.sequence);
            }
            return Ok(None);
        }
        let found = detector.detect(frame.payload(), h.width, h.height, h.stride)?;
        let mut d = Detections {
            frame_sequence: h.sequence,
            capture_time_ns: h.capture_time_ns,
            camera_id: h.camera_id,
            image_width: h.width,
            image_height: h.height,
            frame_origin: h.origin,
            timings: InferenceTimings {
                preprocess_us: found.preprocess_us as f32,
                forward_us: found.forward_us as f32,
                postprocess_us: found.postprocess_us as f32,
                end_to_end_us: monotonic_ns().saturating_sub(h.publish_time_ns) as f32 / 1e3,
            },
            ..Default::default()
        };
        for det in detector.people(&found.detections) {
            let _ = d.items.push(det);
        }
        self.not_people += (found.detections.len() - d.items.len()) as u64;
        self.processed += 1;
        self.forward_ms.push(found.forward_us / 1e3);
        let last = *self.last_report.get_or_insert_with(Instant::now);
        if last.elapsed() > Duration::from_secs(10) {
            self.forward_ms.sort_by(f64::total_cmp);
            tracing::info!(
                processed = self.processed,
                skipped = self.skipped,
                refused = self.refused,
                forward_p50_ms = format!("{:.1}", self.forward_ms[self.forward_ms.len() / 2]),
                "frames"
            );
            self.forward_ms.clear();
            self.last_report = Some(Instant::now());
        }
        Ok(Some(d))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_inference::image::load_rgb;
    use sar_interfaces::config::InferenceConfig;
    use sar_interfaces::ipc::FramePublisher;
    use sar_interfaces::messages::{FrameHeader, FrameOrigin};
    use sar_interfaces::node::{Mode, Rig};
    use std::path::Path;

    const MS: u64 = 1_000_000;
    const LATENCY_NS: u64 = 48 * MS;

    fn root() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
    }

    fn detector() -> Detector {
        sar_inference::load(&InferenceConfig {
            model: root().join("models/yolov8n-sar"),
            person_classes: vec![],
            threads: 2,
            ..Default::default()
        })
        .unwrap()
    }

    /// A photo with people in it (Ultralytics' fixture), and what the detector finds in it
    /// run directly.
    fn photo() -> (
        sar_inference::image::RgbImage,
        Vec<sar_interfaces::messages::Detection>,
    ) {
        let img = load_rgb(&root().join("tests/fixtures/ultralytics/000019.png")).unwrap();
        let mut d = detector();
        let found = d
            .detect(&img.pixels, img.width, img.height, img.width * 3)
            .unwrap();
        let people = d.people(&found.detections).collect::<Vec<_>>();
        assert!(!people.is_empty(), "the fixture shows people");
        (img, people)
    }

    fn publish(frames: &FramePublisher, img: &sar_inference::image::RgbImage, sequence: u64) {
        let header = FrameHeader {
            sequence,
            capture_time_ns: (sequence + 1) * 100 * MS,
            width: img.width,
            height: img.height,
            stride: img.width * 3,
            pixel_format: PixelFormat::Rgb8,
            origin: FrameOrigin::Camera,
            ..Default::default()
        };
        frames
            .publish(header, |p| p.copy_from_slice(&img.pixels))
            .unwrap();
    }

    fn published(out: &sar_interfaces::ipc::Subscriber<Detections>) -> Vec<Detections> {
        let mut all = Vec::new();
        while let Some(d) = out.try_recv().unwrap() {
            all.push(d.clone());
        }
        all
    }

    /// Lock-step: every frame published before the turn was issued, none skipped, each
    /// frame's detections out once the modelled latency has passed since its capture; a
    /// frame published after the turn was issued waits for the next turn.
    #[test]
    fn in_lockstep_the_node_takes_every_frame_of_earlier_turns_and_holds_detections_for_the_latency() {
        let (img, people) = photo();
        let rig = Rig::new("inference", Mode::Lockstep).unwrap();
        let mut node = InferenceNode::open(&rig.node_bus, detector(), LATENCY_NS, None).unwrap();
        let frames = rig.peer.frame_publisher(img.pixels.len()).unwrap();
        let out = rig.peer.subscriber::<Detections>().unwrap();
        // The frame topic queues two (a camera frame is large): the camera publishes one a
        // turn, so two are never outrun.
        for seq in 0..2 {
            publish(&frames, &img, seq);
        }
        // Frames captured at 100 and 200 ms: at 200 ms the first one is released.
        rig.turn(&mut node, 200 * MS).unwrap();
        let first = published(&out);
        assert_eq!(first.iter().map(|d| d.frame_sequence).collect::<Vec<_>>(), [0]);
        assert!(
            first[0].items.iter().copied().eq(people.iter().copied()),
            "the detector's own boxes"
        );
        rig.turn(&mut node, 200 * MS + LATENCY_NS).unwrap();
        assert_eq!(
            published(&out)
                .iter()
                .map(|d| d.frame_sequence)
                .collect::<Vec<_>>(),
            [1]
        );
        // Published while this turn runs (after it was issued): the next turn's.
        let issued = monotonic_ns();
        publish(&frames, &img, 2);
        let turn = Turn::lockstep(400 * MS, issued);
        node.turn(&turn).unwrap();
        assert!(
            published(&out).is_empty() && node.tally.processed == 2,
            "frame 2 is not this turn's"
        );
        rig.turn(&mut node, 500 * MS).unwrap();
        assert_eq!(
            published(&out)
                .iter()
                .map(|d| d.frame_sequence)
                .collect::<Vec<_>>(),
            [2]
        );
        assert_eq!(node.tally.skipped, 0);
    }

    /// Free-running: the newest frame only (the rest are stale), its detections at once.
    #[test]
    fn free_running_the_node_skips_to_the_newest_frame_and_publishes_at_once() {
        let (img, people) = photo();
        let rig = Rig::new("inference", Mode::Free).unwrap();
        let mut node = InferenceNode::open(&rig.node_bus, detector(), LATENCY_NS, Some(2)).unwrap();
        let frames = rig.peer.frame_publisher(img.pixels.len()).unwrap();
        let out = rig.peer.subscriber::<Detections>().unwrap();
        for seq in 0..2 {
            publish(&frames, &img, seq);
        }
        assert_eq!(rig.turn(&mut node, 200 * MS).unwrap(), Flow::Continue);
        let got = published(&out);
        assert_eq!(got.iter().map(|d| d.frame_sequence).collect::<Vec<_>>(), [1]);
        assert!(got[0].items.iter().copied().eq(people.iter().copied()));
        for seq in 2..4 {
            publish(&frames, &img, seq);
        }
        assert_eq!(
            rig.turn(&mut node, 400 * MS).unwrap(),
            Flow::Stop,
            "stopped at --count"
        );
        assert_eq!(
            published(&out)
                .iter()
                .map(|d| d.frame_sequence)
                .collect::<Vec<_>>(),
            [3]
        );
        assert_eq!(
            (node.tally.processed, node.tally.skipped),
            (2, 1),
            "frame 2 skipped, counted"
        );
    }
}
