//! `[inference]`: the detector. Any Ultralytics YOLOv8 NCNN export works: the input size
//! and class names come from the export's `metadata.yaml` unless given here.

use super::section::{Section, section};
use std::path::PathBuf;

section! {
    /// `[inference]`: the detector.
    pub struct InferenceConfig {
        /// The export: its directory (what `yolo export format=ncnn` writes, e.g.
        /// `yolov8n_ncnn_model/`) or its NCNN param file.
        pub model: PathBuf = PathBuf::from("models/yolov8n-sar"),
        /// The weights; unset: the `.bin` beside the param file.
        pub weights: Option<PathBuf> = None,
        /// Ultralytics' metadata (imgsz, names); unset: `metadata.yaml` beside the param
        /// file, when present.
        pub metadata: Option<PathBuf> = None,
        /// Input blob name of the export (Ultralytics' NCNN export: `in0`).
        pub input_blob: String = "in0".into(),
        /// Output blob name of the export (Ultralytics' NCNN export: `out0`).
        pub output_blob: String = "out0".into(),
        /// Square network input, px; unset: from the metadata, else 640.
        pub imgsz: Option<u32> = None,
        /// Class names in id order; unset: from the metadata.
        pub class_names: Option<Vec<String>> = None,
        /// The model's classes that are a person to look for, by name. Only these reach
        /// the tracker, numbered in this order (the bus's class ids); a detector trained
        /// elsewhere with other names or more classes needs only this line changed.
        pub person_classes: Vec<String> = vec!["person_lying".into(), "person_standing".into()],
        /// NCNN threads.
        pub threads: u32 = 2,
        /// NCNN's packed (SIMD-width) layout of blobs; off only to measure it.
        pub ncnn_packing: bool = true,
        /// NCNN's Winograd convolution (3x3 kernels, fewer multiplies, more memory).
        pub ncnn_winograd: bool = true,
        /// NCNN's im2col + GEMM convolution.
        pub ncnn_sgemm: bool = true,
        /// fp16 storage and arithmetic where the CPU has it (ARMv8.2, the Pi 5): faster,
        /// boxes and scores a little off the fp32 ones; x86 ignores it.
        pub ncnn_fp16: bool = true,
        /// Boxes scoring below this are dropped before NMS.
        pub score_threshold: f32 = 0.25,
        /// NMS overlap (IoU) above which the weaker box of a class is dropped.
        pub nms_iou: f32 = 0.45,
        /// In a lock-step simulation, detections are published this long (simulated
        /// time) after the frame's capture, ms: the paper's YOLOv8n on NCNN on a Pi 5.
        pub simulated_latency_ms: f64 = 48.0,
    }
}

impl InferenceConfig {
    /// Another export in place of the configured one: its weights and metadata are looked
    /// for beside it, not taken from the configured model.
    pub fn with_model(mut self, param: PathBuf) -> Self {
        self.model = param;
        self.weights = None;
        self.metadata = None;
        self
    }
}

/// The range an input size must be in, wherever it comes from (this file or an export's
/// `metadata.yaml`): a multiple of 32 (YOLOv8's largest stride), 32 to 2048.
pub fn check_imgsz(sz: u32) -> Result<(), String> {
    if (32..=2048).contains(&sz) && sz.is_multiple_of(32) {
        Ok(())
    } else {
        Err(format!(
            "{sz}: use a multiple of 32 (YOLOv8's largest stride) from 32 to 2048"
        ))
    }
}

impl Section for InferenceConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        if self.person_classes.is_empty() {
            return Err((
                "person_classes".into(),
                "name at least one of the model's classes".into(),
            ));
        }
        if let Some(dup) = self
            .person_classes
            .iter()
            .enumerate()
            .find(|(i, n)| self.person_classes[..*i].contains(n))
        {
            return Err(("person_classes".into(), format!("`{}` is named twice", dup.1)));
        }
        if !(1..=64).contains(&self.threads) {
            return Err((
                "threads".into(),
                format!("{} is out of range: use 1 to 64", self.threads),
            ));
        }
        if let Some(sz) = self.imgsz {
            check_imgsz(sz).map_err(|e| ("imgsz".to_string(), e))?;
        }
        if !(0.0..1.0).contains(&self.score_threshold) {
            return Err(("score_threshold".into(), "use 0 to below 1".into()));
        }
        if !(self.nms_iou > 0.0 && self.nms_iou <= 1.0) {
            return Err(("nms_iou".into(), "use more than 0 and at most 1".into()));
        }
        if !(0.0..=10_000.0).contains(&self.simulated_latency_ms) {
            return Err(("simulated_latency_ms".into(), "use 0 to 10000 ms".into()));
        }
        Ok(())
    }
}
