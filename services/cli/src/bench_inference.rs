//! `sar bench inference`: what the service adds to NCNN, and how good the detector is.
//! Speed: on a rendered frame, NCNN's forward pass alone (raw) against the service's
//! whole path (letterbox + forward + decode + NMS), interleaved frame by frame so both
//! see the same machine load, at 1 and 2 threads. Quality: the Rust path over a held-out
//! set rendered from a world the committed model was not trained on.

use sar_inference::Decoding;
use sar_inference::eval::{Evaluation, Summary, dataset_images, read_labels};
use sar_inference::preprocess::InputTensor;
use sar_interfaces::config::InferenceConfig;
use sar_interfaces::stats::LatencyStats;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

#[derive(Serialize)]
struct Run {
    threads: u32,
    frames: usize,
    raw_median_ms: f64,
    raw_p90_ms: f64,
    service_median_ms: f64,
    service_p90_ms: f64,
    ratio: f64,
}

/// The held-out world: the training script trains on worlds 7 and 101-103, validates on
/// 201 and tests on 301.
pub const HELD_OUT_WORLD: u64 = 301;

pub fn run(
    cfg: &InferenceConfig,
    scenario: &sar_interfaces::scenario::Scenario,
    (width, height): (u32, u32),
    frames: usize,
    eval_frames: usize,
    eval_dir: Option<&Path>,
    json: bool,
) -> anyhow::Result<()> {
    anyhow::ensure!(frames >= 10, "--frames: use at least 10");
    // Held-out frames, rendered here unless a set is given.
    let tmp = std::env::temp_dir().join(format!("sar-bench-inference-{}", std::process::id()));
    let dir = match eval_dir {
        Some(d) => d.to_owned(),
        None => {
            eprintln!("rendering {eval_frames} held-out frames (world seed {HELD_OUT_WORLD}) ...");
            let mut world = scenario.clone();
            world.seed = HELD_OUT_WORLD;
            let spec = sar_camera::dataset::DatasetSpec {
                n: eval_frames.max(1),
                width,
                height,
                seed: HELD_OUT_WORLD,
                crop: None,
                varied: false,
            };
            sar_camera::dataset::export(&world, &tmp, &spec)?;
            tmp.clone()
        }
    };
    let images = dataset_images(&dir)?;
    // The benchmark frame: the first held-out frame with a victim in it.
    let (bench_path, _) = images
        .iter()
        .find(|(_, l)| std::fs::metadata(l).is_ok_and(|m| m.len() > 0))
        .unwrap_or(&images[0]);
    let frame = sar_inference::image::load_rgb(bench_path)?;

    let mut runs = Vec::new();
    for threads in [1u32, 2] {
        let mut detector = sar_inference::load(&InferenceConfig {
            threads,
            ..cfg.clone()
        })?;
        let mut input = InputTensor::default();
        detector.preprocess(
            &mut input,
            &frame.pixels,
            frame.width,
            frame.height,
            frame.width * 3,
        )?;
        for _ in 0..5 {
            detector.forward(&input)?; // warm caches and NCNN's allocator
        }
        let (mut raw, mut service) = (Vec::with_capacity(frames), Vec::with_capacity(frames));
        for i in 0..frames {
            let t = Instant::now();
            let out = detector.forward(&input)?;
            raw.push(t.elapsed().as_secs_f64() * 1e6);
            drop(out);
            let t = Instant::now();
            let found = detector.detect(&frame.pixels, frame.width, frame.height, frame.width * 3)?;
            service.push(t.elapsed().as_secs_f64() * 1e6);
            std::hint::black_box(found);
            if (i + 1) % 50 == 0 {
                eprintln!("  {threads} thread(s): {}/{frames} frames", i + 1);
            }
        }
        let (r, s) = (
            LatencyStats::from_us(&raw).expect("frames >= 10"),
            LatencyStats::from_us(&service).expect("frames >= 10"),
        );
        runs.push(Run {
            threads,
            frames,
            raw_median_ms: r.p50_us / 1e3,
            raw_p90_ms: r.p90_us / 1e3,
            service_median_ms: s.p50_us / 1e3,
            service_p90_ms: s.p90_us / 1e3,
            ratio: s.p50_us / r.p50_us,
        });
    }

    eprintln!(
        "evaluating on {} held-out frames from {} ...",
        images.len(),
        dir.display()
    );
    // Precision and recall with the service's own settings; AP as Ultralytics validates
    // (every class of an anchor down to 0.001, NMS at 0.7: the whole PR curve), so the
    // figure compares with the training metrics. One forward pass serves both.
    let detector = sar_inference::load(cfg)?;
    let classes = detector.spec.class_names.len();
    let mut at_threshold = Evaluation::new(classes, cfg.score_threshold);
    let mut curve = Evaluation::new(classes, cfg.score_threshold);
    let mut tensor = InputTensor::default();
    for (i, (img_path, label_path)) in images.iter().enumerate() {
        let img = sar_inference::image::load_rgb(img_path)?;
        detector.preprocess(&mut tensor, &img.pixels, img.width, img.height, img.width * 3)?;
        let out = detector.forward(&tensor)?;
        let truths = read_labels(label_path, img.width, img.height)?;
        at_threshold.add(&detector.postprocess(&out, img.width, img.height)?, &truths);
        curve.add(
            &detector.postprocess_with(&out, img.width, img.height, &Decoding::VALIDATION)?,
            &truths,
        );
        if (i + 1) % 20 == 0 {
            eprintln!("  {}/{} frames", i + 1, images.len());
        }
    }
    let ap = curve.summary();
    let summary = Summary {
        map50: ap.map50,
        ap50_per_class: ap.ap50_per_class,
        ..at_threshold.summary()
    };
    if eval_dir.is_none() {
        let _ = std::fs::remove_dir_all(&tmp);
    }

    if json {
        println!(
            "{}",
            serde_json::json!({ "model": detector.spec.param.display().to_string(), "imgsz": detector.spec.imgsz, "runs": runs, "eval": summary })
        );
        return Ok(());
    }
    println!(
        "inference on {} ({}x{} frame into {} px input, {} frames each, interleaved):",
        detector.spec.param.display(),
        frame.width,
        frame.height,
        detector.spec.imgsz,
        frames
    );
    println!("| threads | raw NCNN median / p90 ms | service path median / p90 ms | ratio |");
    println!("|---|---|---|---|");
    for r in &runs {
        println!(
            "| {} | {:.1} / {:.1} | {:.1} / {:.1} | {:.3}x |",
            r.threads, r.raw_median_ms, r.raw_p90_ms, r.service_median_ms, r.service_p90_ms, r.ratio
        );
    }
    println!(
        "held-out set ({} frames, {} victims): precision {:.3}, recall {:.3} (victims found, any class: {:.3}) at score {:.2}, {:.2} false positives a frame; mAP50 {:.3} (per class {:?})",
        summary.frames,
        summary.truths,
        summary.precision,
        summary.recall,
        summary.victim_recall,
        cfg.score_threshold,
        summary.false_positives_per_frame,
        summary.map50,
        summary
            .ap50_per_class
            .iter()
            .map(|a| (a * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
    Ok(())
}
