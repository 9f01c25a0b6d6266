//! The detector: one loaded YOLOv8 NCNN export and the full path of a frame through it
//! (letterbox → forward → decode → NMS → frame pixels), timed per stage. The same code
//! serves the inference service, `sar detect` and `sar bench inference`.

use crate::decode::{self, Candidate, Labels};
use crate::model::ModelSpec;
use crate::ncnn::{Mat, Net, NetOptions};
use crate::preprocess::{InputTensor, Placement, letterbox_into};
use sar_interfaces::messages::Detection;
use std::ffi::CString;
use std::time::Instant;

/// One frame's detections (in frame pixels) and where the time went, µs.
#[derive(Debug, Clone, Default)]
pub struct FrameDetections {
    pub detections: Vec<Candidate>,
    pub preprocess_us: f64,
    pub forward_us: f64,
    pub postprocess_us: f64,
}

/// From the head's output to published boxes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decoding {
    /// Boxes scoring below this are dropped before NMS.
    pub score_threshold: f32,
    pub nms_iou: f32,
    pub max_detections: usize,
    /// Best class per anchor (the service) or every class above the threshold.
    pub labels: Labels,
}

impl Decoding {
    /// Ultralytics' validation settings: the whole PR curve for AP.
    pub const VALIDATION: Decoding = Decoding {
        score_threshold: 0.001,
        nms_iou: 0.7,
        max_detections: 300,
        labels: Labels::Every,
    };
}

pub struct Detector {
    pub spec: ModelSpec,
    net: Net,
    input: CString,
    output: CString,
    /// How `detect` turns the head into boxes (the configured service settings).
    pub decoding: Decoding,
    /// The network input, kept across frames (filled in place, read in place by NCNN).
    tensor: InputTensor,
}

impl Detector {
    /// Loads the model and checks it: blob names, and one forward pass on a grey input
    /// whose output must have the head's shape for the configured class count.
    pub fn load(
        spec: ModelSpec,
        options: &NetOptions,
        score_threshold: f32,
        nms_iou: f32,
    ) -> anyhow::Result<Detector> {
        let net = Net::load(&spec.param, &spec.weights, options)?;
        net.check_blobs(&spec.input_blob, &spec.output_blob)?;
        let mut detector = Detector {
            input: CString::new(spec.input_blob.as_str())?,
            output: CString::new(spec.output_blob.as_str())?,
            net,
            spec,
            decoding: Decoding {
                score_threshold,
                nms_iou,
                max_detections: sar_interfaces::messages::MAX_DETECTIONS,
                labels: Labels::Best,
            },
            tensor: InputTensor::default(),
        };
        let (w, h) = (detector.spec.input_w, detector.spec.input_h);
        let probe = vec![114u8; (w * h * 3) as usize];
        let mut tensor = InputTensor::default();
        detector.preprocess(&mut tensor, &probe, w, h, w * 3)?;
        let out = detector.forward(&tensor)?;
        let (_, rows, anchors) = out.as_2d(&detector.spec.output_blob)?;
        let classes = detector.spec.class_names.len();
        anyhow::ensure!(
            rows == 4 + classes,
            "{}: output `{}` has {rows} rows x {anchors} anchors, but {classes} class names give {} rows: \
             the class names (inference.class_names or metadata.yaml) do not belong to this model",
            detector.spec.param.display(),
            detector.spec.output_blob,
            4 + classes
        );
        drop(out);
        detector.tensor = tensor;
        Ok(detector)
    }

    pub fn placement(&self, width: u32, height: u32) -> Placement {
        letterbox_into(width, height, self.spec.input_w, self.spec.input_h)
    }

    /// Fills `tensor` with the network input for an RGB8 frame (refused with the reason
    /// if the frame is not what its description says).
    pub fn preprocess(
        &self,
        tensor: &mut InputTensor,
        rgb: &[u8],
        width: u32,
        height: u32,
        stride: u32,
    ) -> anyhow::Result<()> {
        tensor
            .fill(rgb, width, height, stride, &self.placement(width, height))
            .map_err(anyhow::Error::msg)
    }

    /// NCNN's forward pass alone (what `sar bench inference` calls raw).
    pub fn forward(&self, input: &InputTensor) -> anyhow::Result<Mat<'static>> {
        Ok(self.net.run(&self.input, &Mat::view(input), &self.output)?)
    }

    /// Decodes a forward pass's output into boxes in frame pixels.
    pub fn postprocess(&self, out: &Mat, width: u32, height: u32) -> anyhow::Result<Vec<Candidate>> {
        self.postprocess_with(out, width, height, &self.decoding)
    }

    /// The same with other decoding settings (the evaluation's).
    pub fn postprocess_with(
        &self,
        out: &Mat,
        width: u32,
        height: u32,
        how: &Decoding,
    ) -> anyhow::Result<Vec<Candidate>> {
        let (data, rows, anchors) = out.as_2d(&self.spec.output_blob)?;
        let candidates = decode::decode(
            data,
            rows,
            anchors,
            self.spec.class_names.len(),
            how.score_threshold,
            how.labels,
        )?;
        let at = self.placement(width, height);
        Ok(decode::nms(candidates, how.nms_iou, how.max_detections)
            .iter()
            .map(|c| decode::to_frame(c, &at, width, height))
            .collect())
    }

    /// The whole path for one RGB8 frame.
    pub fn detect(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
        stride: u32,
    ) -> anyhow::Result<FrameDetections> {
        let t0 = Instant::now();
        let at = self.placement(width, height);
        self.tensor
            .fill(rgb, width, height, stride, &at)
            .map_err(anyhow::Error::msg)?;
        let t1 = Instant::now();
        let out = self.forward(&self.tensor)?;
        let t2 = Instant::now();
        let detections = self.postprocess(&out, width, height)?;
        let t3 = Instant::now();
        let us = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e6;
        Ok(FrameDetections {
            detections,
            preprocess_us: us(t0, t1),
            forward_us: us(t1, t2),
            postprocess_us: us(t2, t3),
        })
    }

    /// The detections that are people (`inference.person_classes`) as the bus carries them:
    /// class id renumbered to the index in that list. Other classes are left out.
    pub fn people<'a>(&'a self, found: &'a [Candidate]) -> impl Iterator<Item = Detection> + 'a {
        found.iter().filter_map(|c| {
            self.spec.person_class(c.class_id).map(|class_id| Detection {
                class_id,
                ..Detection::from(c)
            })
        })
    }

    /// Boxes with their class names, as `sar detect --json` prints them.
    pub fn labelled(&self, found: &[Candidate]) -> Vec<crate::agreement::LabelledBox> {
        found
            .iter()
            .map(|d| crate::agreement::LabelledBox {
                class: self.class_name(d.class_id).to_string(),
                score: d.score,
                bbox: [d.x1, d.y1, d.x2, d.y2],
            })
            .collect()
    }

    pub fn class_name(&self, id: u32) -> &str {
        self.spec
            .class_names
            .get(id as usize)
            .map(String::as_str)
            .unwrap_or("?")
    }
}
