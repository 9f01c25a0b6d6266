//! A model's param, bin and `metadata.yaml` loaded as `sar-inference` loads them at start
//! (`sar_inference::load`: the metadata, our check of the pair, then NCNN's own loader),
//! and where it loads, a frame through it. An error with a reason or detections: never a
//! crash, and never a hang (`tools/fuzz.sh` gives every input 10 s). NCNN itself is not
//! instrumented: the fuzzer steers by our code's coverage, AddressSanitizer still sees
//! NCNN's allocations.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sar_interfaces::config::InferenceConfig;
use std::path::PathBuf;

/// One model directory per fuzzing process, rewritten for every input.
fn model_dir() -> &'static PathBuf {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("sar-fuzz-model-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("a temporary model directory");
        d
    })
}

/// The frame every model that loads is run on: 64x48 RGB, made once.
const FRAME: (u32, u32) = (64, 48);
fn frame() -> &'static [u8] {
    static FRAME_BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    FRAME_BYTES.get_or_init(|| (0..FRAME.0 * FRAME.1 * 3).map(|i| (i % 251) as u8).collect())
}

fuzz_target!(|data: &[u8]| {
    let Some((param, meta, bin)) = sar_fuzz_inputs::model_parts(data) else {
        return;
    };
    let dir = model_dir();
    std::fs::write(dir.join("model.ncnn.param"), param).unwrap();
    std::fs::write(dir.join("model.ncnn.bin"), bin).unwrap();
    std::fs::write(dir.join("metadata.yaml"), meta).unwrap();
    let cfg = InferenceConfig {
        model: dir.clone(),
        person_classes: vec![],
        threads: 1,
        ..Default::default()
    };
    if let Ok(mut detector) = sar_inference::load(&cfg) {
        let (w, h) = FRAME;
        let _ = detector.detect(frame(), w, h, w * 3);
    }
});
