//! `sar bench inference`: the options NCNN offers, measured in one run, and how good the
//! detector is. Speed: on a rendered frame, NCNN's forward pass alone (raw) against the
//! service's whole path (letterbox + forward + decode + NMS), interleaved frame by frame
//! so both see the same machine load, for each model given (exports at other input sizes,
//! an INT8 one), at 1 and 2 threads, and with NCNN's packing, Winograd and GEMM
//! convolution each switched off. Quality: the Rust path over a held-out set rendered from
//! a world the committed model was not trained on (mAP50, recall), and false positives on
//! images with no person seen from above (`--negatives-dir`).

use sar_eval::detector::{Evaluation, Summary, dataset_images, read_conditions, read_labels};
use sar_inference::Decoding;
use sar_inference::preprocess::InputTensor;
use sar_interfaces::config::InferenceConfig;
use sar_interfaces::stats::LatencyStats;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Serialize)]
struct Run {
    model: String,
    input: String,
    /// What differs from the configured NCNN options.
    options: String,
    threads: u32,
    frames: usize,
    raw_median_ms: f64,
    raw_p90_ms: f64,
    service_median_ms: f64,
    service_p90_ms: f64,
    ratio: f64,
    /// Frames a second through the service's whole path (median).
    fps: f64,
}

#[derive(Serialize)]
struct ModelQuality {
    model: String,
    input: String,
    eval: Summary,
    /// False positives an image on `--negatives-dir`, and per image.
    negatives: Option<Negatives>,
}

#[derive(Serialize)]
struct Negatives {
    images: usize,
    false_positives_per_image: f64,
    per_image: Vec<(String, usize)>,
}

/// Turns one NCNN option off in a config.
type Switch = fn(&mut InferenceConfig);

/// The held-out world: the training script trains on worlds 7 and 101-106, validates on
/// 201 and tests on 301.
pub const HELD_OUT_WORLD: u64 = 301;

/// What `sar bench inference` is asked to do.
pub struct BenchInference<'a> {
    pub frames: usize,
    pub eval_frames: usize,
    pub eval_dir: Option<&'a Path>,
    /// Exports to compare; empty: the configured one.
    pub models: &'a [PathBuf],
    pub negatives_dir: Option<&'a Path>,
    /// Also time NCNN's options switched off one by one (on the first model).
    pub options: bool,
    pub json: bool,
}

fn timed(
    cfg: &InferenceConfig,
    frame: &sar_inference::image::RgbImage,
    frames: usize,
    options: &str,
) -> anyhow::Result<Run> {
    let mut detector = sar_inference::load(cfg)?;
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
            eprintln!(
                "  {options}, {} thread(s): {}/{frames} frames",
                cfg.threads,
                i + 1
            );
        }
    }
    let (r, s) = (
        LatencyStats::from_us(&raw).expect("frames >= 10"),
        LatencyStats::from_us(&service).expect("frames >= 10"),
    );
    Ok(Run {
        model: detector.spec.param.display().to_string(),
        input: format!("{}x{}", detector.spec.input_w, detector.spec.input_h),
        options: options.to_string(),
        threads: cfg.threads,
        frames,
        raw_median_ms: r.p50_us / 1e3,
        raw_p90_ms: r.p90_us / 1e3,
        service_median_ms: s.p50_us / 1e3,
        service_p90_ms: s.p90_us / 1e3,
        ratio: s.p50_us / r.p50_us,
        fps: 1e6 / s.p50_us,
    })
}

/// Precision and recall with the service's own settings; AP as Ultralytics validates
/// (every class of an anchor down to 0.001, NMS at 0.7: the whole PR curve), so the figure
/// compares with the training metrics. One forward pass serves both.
fn quality(
    cfg: &InferenceConfig,
    dir: &Path,
    images: &[(PathBuf, PathBuf)],
    negatives: Option<&Path>,
) -> anyhow::Result<ModelQuality> {
    let mut detector = sar_inference::load(cfg)?;
    let classes = detector.spec.class_names.len();
    let mut at_threshold = Evaluation::new(classes, cfg.score_threshold);
    let mut curve = Evaluation::new(classes, cfg.score_threshold);
    let mut tensor = InputTensor::default();
    for (i, (img_path, label_path)) in images.iter().enumerate() {
        let img = sar_inference::image::load_rgb(img_path)?;
        detector.preprocess(&mut tensor, &img.pixels, img.width, img.height, img.width * 3)?;
        let out = detector.forward(&tensor)?;
        let truths = read_labels(label_path, img.width, img.height)?;
        let tags = read_conditions(dir, label_path)?;
        at_threshold.add_tagged(
            &detector.postprocess(&out, img.width, img.height)?,
            &truths,
            &tags,
        );
        curve.add(
            &detector.postprocess_with(&out, img.width, img.height, &Decoding::VALIDATION)?,
            &truths,
        );
        if (i + 1) % 20 == 0 {
            eprintln!("  {}/{} frames", i + 1, images.len());
        }
    }
    let ap = curve.summary();
    let eval = Summary {
        map50: ap.map50,
        ap50_per_class: ap.ap50_per_class,
        ..at_threshold.summary()
    };
    let negatives = match negatives {
        None => None,
        Some(dir) => {
            let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
                .map_err(|e| anyhow::anyhow!("--negatives-dir {}: {e}", dir.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension()
                        .is_some_and(|x| x == "png" || x == "jpg" || x == "jpeg")
                })
                .collect();
            files.sort();
            anyhow::ensure!(
                !files.is_empty(),
                "--negatives-dir {}: no PNG or JPEG in it",
                dir.display()
            );
            let mut per_image = Vec::new();
            for f in &files {
                let img = sar_inference::image::load_rgb(f)?;
                let n = detector
                    .detect(&img.pixels, img.width, img.height, img.width * 3)?
                    .detections
                    .len();
                per_image.push((
                    f.file_name().unwrap_or_default().to_string_lossy().into_owned(),
                    n,
                ));
            }
            Some(Negatives {
                images: files.len(),
                false_positives_per_image: per_image.iter().map(|p| p.1).sum::<usize>() as f64
                    / files.len() as f64,
                per_image,
            })
        }
    };
    Ok(ModelQuality {
        model: detector.spec.param.display().to_string(),
        input: format!("{}x{}", detector.spec.input_w, detector.spec.input_h),
        eval,
        negatives,
    })
}

pub fn run(
    cfg: &InferenceConfig,
    scenario: &sar_interfaces::scenario::Scenario,
    (width, height): (u32, u32),
    b: &BenchInference,
) -> anyhow::Result<()> {
    anyhow::ensure!(b.frames >= 10, "--frames: use at least 10");
    // Held-out frames, rendered here unless a set is given.
    let tmp = std::env::temp_dir().join(format!("sar-bench-inference-{}", std::process::id()));
    let dir = match b.eval_dir {
        Some(d) => d.to_owned(),
        None => {
            eprintln!(
                "rendering {} held-out frames (world seed {HELD_OUT_WORLD}) ...",
                b.eval_frames
            );
            let mut world = scenario.clone();
            world.seed = HELD_OUT_WORLD;
            let spec = sar_eval::dataset::DatasetSpec {
                n: b.eval_frames.max(1),
                width,
                height,
                seed: HELD_OUT_WORLD,
                crop: None,
                varied: false,
            };
            sar_eval::dataset::export(&world, &tmp, &spec)?;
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

    let mut models: Vec<InferenceConfig> = if b.models.is_empty() {
        vec![cfg.clone()]
    } else {
        b.models
            .iter()
            .map(|m| cfg.clone().with_model(m.clone()))
            .collect()
    };
    // Scored on every class, whatever the classes are called.
    for m in &mut models {
        m.person_classes.clear();
    }
    let mut runs = Vec::new();
    let mut qualities = Vec::new();
    for (k, m) in models.iter().enumerate() {
        for threads in [1u32, 2] {
            runs.push(timed(
                &InferenceConfig { threads, ..m.clone() },
                &frame,
                b.frames,
                "defaults",
            )?);
        }
        if b.options && k == 0 {
            let off: [(&str, Switch); 3] = [
                ("packing off", |c| c.ncnn_packing = false),
                ("winograd off", |c| c.ncnn_winograd = false),
                ("sgemm off", |c| c.ncnn_sgemm = false),
            ];
            for (name, switch) in off {
                let mut c = m.clone();
                switch(&mut c);
                runs.push(timed(&c, &frame, b.frames, name)?);
            }
        }
        eprintln!(
            "evaluating {} on {} held-out frames from {} ...",
            m.model.display(),
            images.len(),
            dir.display()
        );
        qualities.push(quality(m, &dir, &images, b.negatives_dir)?);
    }
    if b.eval_dir.is_none() {
        let _ = std::fs::remove_dir_all(&tmp);
    }

    if b.json {
        println!("{}", serde_json::json!({ "runs": runs, "models": qualities }));
        return Ok(());
    }
    // The services run with OpenMP's threads sleeping when idle (the supervisor's
    // default); a shell's default is libgomp's spinning, which is faster alone and far
    // slower beside other busy processes.
    let policy_key = sar_supervisor::run::OPENMP_WAIT_POLICY.0;
    let wait_policy = std::env::var(policy_key).unwrap_or_else(|_| "unset (libgomp spins)".into());
    println!(
        "inference on a {}x{} frame, {} frames each, raw NCNN and the service path interleaved, {policy_key} {wait_policy}:",
        frame.width, frame.height, b.frames
    );
    println!(
        "| model | input | NCNN options | threads | raw median / p90 ms | service median / p90 ms | ratio | FPS |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for r in &runs {
        println!(
            "| {} | {} | {} | {} | {:.1} / {:.1} | {:.1} / {:.1} | {:.3}x | {:.1} |",
            r.model,
            r.input,
            r.options,
            r.threads,
            r.raw_median_ms,
            r.raw_p90_ms,
            r.service_median_ms,
            r.service_p90_ms,
            r.ratio,
            r.fps
        );
    }
    println!(
        "\nheld-out set ({} frames, {} victims), score {:.2}:",
        qualities[0].eval.frames, qualities[0].eval.truths, cfg.score_threshold
    );
    println!(
        "| model | input | mAP50 (per class) | precision | recall | victims found (any class) | FP a frame | FP an image, negatives |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for q in &qualities {
        let e = &q.eval;
        println!(
            "| {} | {} | {:.3} ({}) | {:.3} | {:.3} | {:.3} | {:.2} | {} |",
            q.model,
            q.input,
            e.map50,
            e.ap50_per_class
                .iter()
                .map(|a| format!("{a:.3}"))
                .collect::<Vec<_>>()
                .join(", "),
            e.precision,
            e.recall,
            e.victim_recall,
            e.false_positives_per_frame,
            q.negatives
                .as_ref()
                .map(|n| format!(
                    "{:.2} ({})",
                    n.false_positives_per_image,
                    n.per_image
                        .iter()
                        .map(|(f, k)| format!("{f} {k}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
                .unwrap_or_else(|| "-".into())
        );
    }
    for q in &qualities {
        let e = &q.eval;
        println!(
            "\n{} ({}): victims found by a box of either class, by condition:",
            q.model, q.input
        );
        for (tag, found, n) in &e.recall_by_condition {
            println!(
                "  {tag:<24} {found:>4} / {n:<4} {:.3}",
                *found as f64 / (*n).max(1) as f64
            );
        }
        println!(
            "  confusion at score {:.2} (rows: truth; columns: class found, then missed):",
            cfg.score_threshold
        );
        for (c, row) in e.confusion.iter().enumerate() {
            println!("    class {c}: {row:?}");
        }
        println!("    boxes on no victim, per class: {:?}", e.background);
    }
    Ok(())
}
