//! `sar-inference`: finds possible victims in camera frames with a YOLOv8 model on NCNN.
//! The logic here is pure Rust over a thin NCNN layer (`ncnn`); the process in `main.rs`
//! only wires frames in and detections out. Invariant: boxes leave this crate in pixels
//! of the original frame, whatever the network's input size.

pub mod agreement;
pub mod decode;
pub mod detector;
pub mod image;
pub mod model;
pub mod ncnn;
pub mod param;
pub mod preprocess;

pub use detector::{Decoding, Detector, FrameDetections};
pub use model::ModelSpec;

/// Loads the detector `[inference]` describes, with every failure naming its field or file.
pub fn load(cfg: &sar_interfaces::config::InferenceConfig) -> anyhow::Result<Detector> {
    let spec = ModelSpec::resolve(cfg)?;
    Detector::load(spec, &ncnn::NetOptions::of(cfg), cfg.score_threshold, cfg.nms_iou)
}
