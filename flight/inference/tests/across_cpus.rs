//! The committed detector on the Ultralytics fixture frames gives the boxes the x86-64 run
//! stored (`tests/fixtures/ultralytics/ours-x86_64.json`) on whatever CPU runs this test:
//! on x86-64 to rounding, on aarch64 (the Pi 5's ISA; in CI under qemu-user) within what
//! NCNN's ARM code paths (NEON, fp16 storage and arithmetic) cost. Both stay within the
//! tolerance the x86 test holds against Ultralytics' own prediction.
//! `SAR_BLESS=1` on x86-64 rewrites the stored run.

use sar_inference::agreement::{Agreement, DetectOutput, ImageBoxes};
use sar_interfaces::config::InferenceConfig;
use std::path::{Path, PathBuf};

/// The frames compared: a forward pass costs about 25 s under qemu-user, and these three
/// hold six of the fixture's nine confident boxes (two each). With fp16 (what the Pi runs)
/// all three, without it the first: fp32 differs from x86-64 by rounding only. The x86
/// system test compares all six frames with Ultralytics.
const FRAMES: [&str; 3] = ["000006.png", "000019.png", "000027.png"];
const FP32_FRAMES: usize = 1;
/// Boxes below this score may fall either side of the 0.25 cut-off on another CPU.
const CONFIDENT: f32 = 0.35;
/// Against Ultralytics (its NCNN on x86-64, PyTorch-side pre- and post-processing).
const ULTRALYTICS_BOX_PX: f32 = 2.0;
const ULTRALYTICS_SCORE: f32 = 0.05;

/// (box px, score) allowed against the stored x86-64 run, per architecture and fp16 setting.
fn tolerance(fp16: bool) -> (f32, f32) {
    match (std::env::consts::ARCH, fp16) {
        // Another x86-64 CPU may take other SIMD paths (AVX2 or SSE; the build leaves the
        // AVX-512 ones out): rounding only.
        ("x86_64", _) => (0.05, 0.002),
        // fp16 keeps 11 significant bits through 60-odd layers.
        (_, true) => (1.5, 0.03),
        (_, false) => (0.1, 0.005),
    }
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn fixture(name: &str) -> PathBuf {
    root().join("tests/fixtures/ultralytics").join(name)
}

fn read(path: &Path) -> DetectOutput {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Our boxes on the fixture frames, every class, with NCNN's fp16 paths on or off.
fn run(images: &[ImageBoxes], fp16: bool) -> Vec<ImageBoxes> {
    let cfg = InferenceConfig {
        model: root().join("models/yolov8n-sar"),
        person_classes: vec![],
        threads: 2,
        ncnn_fp16: fp16,
        ..Default::default()
    };
    let mut detector = sar_inference::load(&cfg).unwrap();
    images
        .iter()
        .map(|i| {
            let img = sar_inference::image::load_rgb(&fixture(&i.path)).unwrap();
            let found = detector
                .detect(&img.pixels, img.width, img.height, img.width * 3)
                .unwrap();
            ImageBoxes {
                path: i.path.clone(),
                detections: detector.labelled(&found.detections),
            }
        })
        .collect()
}

fn agreement(reference: &[ImageBoxes], ours: &[ImageBoxes]) -> Agreement {
    let mut a = Agreement::default();
    for (r, o) in reference.iter().zip(ours) {
        assert_eq!(r.path, o.path);
        a.add(&r.detections, &o.detections, CONFIDENT)
            .unwrap_or_else(|e| panic!("{}: {e}", r.path));
    }
    a
}

#[test]
fn the_committed_model_gives_the_stored_x86_boxes_on_this_cpu() {
    let ultralytics = read(&fixture("expected.json")).images;
    let stored = fixture("ours-x86_64.json");
    if std::env::var_os("SAR_BLESS").is_some() {
        assert_eq!(std::env::consts::ARCH, "x86_64", "the stored run is x86-64's");
        let ours = run(&ultralytics, true);
        let json = serde_json::json!({
            "made_by": "sar-inference on x86-64, models/yolov8n-sar, fp16 options on, every class",
            "images": ours,
        });
        std::fs::write(&stored, serde_json::to_string_pretty(&json).unwrap() + "\n").unwrap();
    }
    let pick = |images: Vec<ImageBoxes>| -> Vec<ImageBoxes> {
        let picked: Vec<ImageBoxes> = images
            .into_iter()
            .filter(|i| FRAMES.contains(&i.path.as_str()))
            .collect();
        assert_eq!(picked.len(), FRAMES.len(), "the fixture lacks one of {FRAMES:?}");
        picked
    };
    let (x86, ultralytics) = (pick(read(&stored).images), pick(ultralytics));
    for (fp16, frames) in [(true, FRAMES.len()), (false, FP32_FRAMES)] {
        let ours = run(&ultralytics[..frames], fp16);
        let (box_px, score) = tolerance(fp16);
        let vs_x86 = agreement(&x86[..frames], &ours);
        let vs_ultralytics = agreement(&ultralytics[..frames], &ours);
        eprintln!(
            "{} fp16 {}: against x86-64 {} boxes, max {:.4} px, score {:.5}; against Ultralytics max {:.3} px, score {:.4}",
            std::env::consts::ARCH,
            if fp16 { "on" } else { "off" },
            vs_x86.compared,
            vs_x86.max_box_px,
            vs_x86.max_score,
            vs_ultralytics.max_box_px,
            vs_ultralytics.max_score
        );
        assert!(
            vs_x86.compared >= 2 * frames,
            "too few confident boxes to compare (two a frame): {vs_x86:?}"
        );
        assert!(
            vs_x86.within(box_px, score),
            "fp16 {fp16}: {vs_x86:?} against the stored x86-64 run, tolerance {box_px} px, {score}"
        );
        assert!(
            vs_ultralytics.within(ULTRALYTICS_BOX_PX, ULTRALYTICS_SCORE),
            "fp16 {fp16}: {vs_ultralytics:?} against Ultralytics"
        );
    }
}
