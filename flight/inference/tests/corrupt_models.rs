//! A thousand damaged copies of a real model (bytes flipped in the param and in the bin,
//! each cut short at a random offset) through the loader `sar-inference` and `sar detect`
//! use: each is refused with a reason that names the file, or loads and runs a frame
//! without a crash, a hang or a non-finite box. Real NCNN, the project's tiny detector.

use rand::{Rng, SeedableRng};
use sar_interfaces::config::InferenceConfig;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

const VARIANTS: usize = 1000;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Damage {
    ParamFlips,
    BinFlips,
    ParamCut,
    BinCut,
}

/// Loads the model in `dir` and, if it loads, runs one frame; the outcome in words.
fn try_model(dir: &Path, frame: &sar_inference::image::RgbImage) -> Result<usize, String> {
    let cfg = InferenceConfig {
        model: dir.to_path_buf(),
        person_classes: vec![],
        threads: 1,
        ..Default::default()
    };
    let mut detector = sar_inference::load(&cfg).map_err(|e| format!("{e:#}"))?;
    let found = detector
        .detect(&frame.pixels, frame.width, frame.height, frame.width * 3)
        .map_err(|e| format!("{e:#}"))?;
    for d in &found.detections {
        let b = [d.x1, d.y1, d.x2, d.y2, d.score];
        assert!(
            b.iter().all(|v| v.is_finite()),
            "{}: a non-finite detection {d:?}",
            dir.display()
        );
    }
    Ok(found.detections.len())
}

#[test]
fn a_thousand_damaged_models_are_refused_with_a_reason_or_run_without_a_crash() {
    let src = root().join("tests/fixtures/casualty_ncnn_model");
    let param = std::fs::read(src.join("model.ncnn.param")).unwrap();
    let bin = std::fs::read(src.join("model.ncnn.bin")).unwrap();
    let frame = std::sync::Arc::new(
        sar_inference::image::load_rgb(&root().join("tests/fixtures/ultralytics/000000.png")).unwrap(),
    );
    let work = std::env::temp_dir().join(format!("sar-corrupt-models-{}", std::process::id()));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
    let mut tally = std::collections::BTreeMap::<(Damage, &str), usize>::new();
    for k in 0..VARIANTS {
        let damage = [
            Damage::ParamFlips,
            Damage::BinFlips,
            Damage::ParamCut,
            Damage::BinCut,
        ][k % 4];
        let (mut p, mut b) = (param.clone(), bin.clone());
        match damage {
            Damage::ParamFlips => (0..rng.random_range(1..=8)).for_each(|_| {
                let i = rng.random_range(0..p.len());
                p[i] = rng.random();
            }),
            Damage::BinFlips => (0..rng.random_range(1..=64)).for_each(|_| {
                let i = rng.random_range(0..b.len());
                b[i] = rng.random();
            }),
            Damage::ParamCut => p.truncate(rng.random_range(0..p.len())),
            Damage::BinCut => b.truncate(rng.random_range(0..b.len())),
        }
        let dir = work.join(format!("{k:04}"));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::copy(src.join("metadata.yaml"), dir.join("metadata.yaml")).unwrap();
        std::fs::write(dir.join("model.ncnn.param"), &p).unwrap();
        std::fs::write(dir.join("model.ncnn.bin"), &b).unwrap();

        // A hang is a failure too: each variant gets a minute on its own thread.
        let (tx, rx) = mpsc::channel();
        let (d, f) = (dir.clone(), frame.clone());
        std::thread::spawn(move || tx.send(try_model(&d, &f)).ok());
        let outcome = rx
            .recv_timeout(Duration::from_secs(60))
            .unwrap_or_else(|_| panic!("variant {k} ({damage:?}) hung or died: {}", dir.display()));
        let kind = match &outcome {
            Ok(_) => "ran",
            Err(e) => {
                // The reason names the file and comes from our check, not NCNN's fallback.
                assert!(
                    e.contains(&dir.display().to_string()),
                    "variant {k} ({damage:?}): the refusal names no file: {e}"
                );
                if e.contains("NCNN's own message") {
                    "refused by NCNN"
                } else {
                    "refused with a reason"
                }
            }
        };
        *tally.entry((damage, kind)).or_default() += 1;
        std::fs::remove_dir_all(&dir).unwrap();
    }
    std::fs::remove_dir_all(&work).ok();
    eprintln!("{tally:?}");
    // Every cut bin and nearly every damaged param is caught before NCNN sees it.
    for ((damage, kind), n) in &tally {
        assert!(
            !(*damage == Damage::BinCut && *kind == "ran"),
            "{n} cut-short bins loaded"
        );
        assert!(
            *kind != "refused by NCNN",
            "{n} {damage:?} variants got past our check: {tally:?}"
        );
    }
    let total: usize = tally.values().sum();
    assert_eq!(total, VARIANTS);
}
