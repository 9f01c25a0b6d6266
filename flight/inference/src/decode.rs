//! From a YOLOv8 head to boxes in the original frame: the decode
//! of the `(4 + classes) x anchors` output (box centre and size in input pixels, then one
//! already-sigmoided score per class), per-class NMS. Pure; matches Ultralytics'
//! `LetterBox` and `non_max_suppression` so a model behaves as it did in training.

use crate::preprocess::Placement;
use sar_interfaces::messages::{BoundingBox, Detection};

/// A box in pixels, its class and score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub x1: f32,
    pub y1: f32,
    pub x2: f32,
    pub y2: f32,
    pub class_id: u32,
    pub score: f32,
}

/// What the service publishes for a decoded box.
impl From<&Candidate> for Detection {
    fn from(c: &Candidate) -> Self {
        Detection {
            bbox: BoundingBox {
                x1: c.x1,
                y1: c.y1,
                x2: c.x2,
                y2: c.y2,
            },
            class_id: c.class_id,
            score: c.score,
        }
    }
}

/// A published box back as a candidate (evaluating what came over the bus).
impl From<&Detection> for Candidate {
    fn from(d: &Detection) -> Self {
        Candidate {
            x1: d.bbox.x1,
            y1: d.bbox.y1,
            x2: d.bbox.x2,
            y2: d.bbox.y2,
            class_id: d.class_id,
            score: d.score,
        }
    }
}

impl Candidate {
    pub fn iou(&self, o: &Candidate) -> f32 {
        let iw = (self.x2.min(o.x2) - self.x1.max(o.x1)).max(0.0);
        let ih = (self.y2.min(o.y2) - self.y1.max(o.y1)).max(0.0);
        let inter = iw * ih;
        let union = (self.x2 - self.x1) * (self.y2 - self.y1) + (o.x2 - o.x1) * (o.y2 - o.y1) - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecodeError {
    #[error(
        "output has {rows} rows; a YOLOv8 head for {classes} classes has {} (4 box + 1 per class)",
        4 + classes
    )]
    Rows { rows: usize, classes: usize },
}

/// Which classes an anchor may give a box for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Labels {
    /// Its best class only (what Ultralytics' predict does; what the service publishes).
    Best,
    /// Every class scoring above the threshold (what Ultralytics' validation does, so an
    /// evaluation here compares with the training metrics).
    Every,
}

/// Candidates scoring at least `threshold`, in input pixels. `output` is row-major,
/// `rows x anchors`.
pub fn decode(
    output: &[f32],
    rows: usize,
    anchors: usize,
    classes: usize,
    threshold: f32,
    labels: Labels,
) -> Result<Vec<Candidate>, DecodeError> {
    if rows != 4 + classes || output.len() < rows * anchors {
        return Err(DecodeError::Rows { rows, classes });
    }
    let row = |r: usize| &output[r * anchors..(r + 1) * anchors];
    let (cx, cy, w, h) = (row(0), row(1), row(2), row(3));
    let mut out = Vec::new();
    for a in 0..anchors {
        // A damaged model's NaN or infinite box is no detection.
        if ![cx[a], cy[a], w[a], h[a]].iter().all(|v| v.is_finite()) {
            continue;
        }
        let boxed = |class_id: usize, score: f32| Candidate {
            x1: cx[a] - w[a] / 2.0,
            y1: cy[a] - h[a] / 2.0,
            x2: cx[a] + w[a] / 2.0,
            y2: cy[a] + h[a] / 2.0,
            class_id: class_id as u32,
            score,
        };
        let scores = (0..classes)
            .map(|c| (c, output[(4 + c) * anchors + a]))
            .filter(|(_, s)| s.is_finite());
        match labels {
            Labels::Best => {
                let (c, s) = scores.fold((0, f32::MIN), |b, x| if x.1 > b.1 { x } else { b });
                if s >= threshold {
                    out.push(boxed(c, s));
                }
            }
            Labels::Every => out.extend(scores.filter(|&(_, s)| s >= threshold).map(|(c, s)| boxed(c, s))),
        }
    }
    Ok(out)
}

/// Per-class non-maximum suppression: best first, a box is kept unless it overlaps a kept
/// box of its class by more than `iou`. At most `max` boxes.
pub fn nms(mut candidates: Vec<Candidate>, iou: f32, max: usize) -> Vec<Candidate> {
    candidates.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Candidate> = Vec::new();
    for c in candidates {
        if kept.len() == max {
            break;
        }
        if kept.iter().all(|k| k.class_id != c.class_id || k.iou(&c) <= iou) {
            kept.push(c);
        }
    }
    kept
}

/// Maps a box from input pixels back to the original frame, clipped to it.
pub fn to_frame(c: &Candidate, at: &Placement, width: u32, height: u32) -> Candidate {
    let sx = at.resized_w as f32 / width as f32;
    let sy = at.resized_h as f32 / height as f32;
    let fx = |x: f32| ((x - at.left as f32) / sx).clamp(0.0, width as f32);
    let fy = |y: f32| ((y - at.top as f32) / sy).clamp(0.0, height as f32);
    Candidate {
        x1: fx(c.x1),
        y1: fy(c.y1),
        x2: fx(c.x2),
        y2: fy(c.y2),
        ..*c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(x1: f32, y1: f32, x2: f32, y2: f32, class_id: u32, score: f32) -> Candidate {
        Candidate {
            x1,
            y1,
            x2,
            y2,
            class_id,
            score,
        }
    }

    #[test]
    fn decode_reads_the_head_column_wise_and_takes_the_best_class() {
        // Three anchors, two classes: rows cx, cy, w, h, score0, score1.
        #[rustfmt::skip]
        let out = [
            10.0, 50.0, 90.0,
            20.0, 60.0, 100.0,
            4.0, 8.0, 2.0,
            6.0, 10.0, 2.0,
            0.9, 0.1, 0.2,
            0.3, 0.8, 0.24,
        ];
        let c = decode(&out, 6, 3, 2, 0.25, Labels::Best).unwrap();
        assert_eq!(c.len(), 2, "the third anchor scores 0.24 at best: {c:?}");
        assert_eq!(c[0], cand(8.0, 17.0, 12.0, 23.0, 0, 0.9));
        assert_eq!(c[1], cand(46.0, 55.0, 54.0, 65.0, 1, 0.8));
        // Every class above the threshold: the first anchor's 0.3 for class 1 too.
        let c = decode(&out, 6, 3, 2, 0.25, Labels::Every).unwrap();
        assert_eq!(c.len(), 3);
        assert_eq!(c[1], cand(8.0, 17.0, 12.0, 23.0, 1, 0.3));
    }

    #[test]
    fn decode_refuses_a_head_of_another_class_count() {
        let out = vec![0.0; 7 * 10];
        assert_eq!(
            decode(&out, 7, 10, 2, 0.25, Labels::Best),
            Err(DecodeError::Rows { rows: 7, classes: 2 })
        );
    }

    #[test]
    fn nms_keeps_the_best_of_overlapping_boxes_per_class() {
        let a = cand(0.0, 0.0, 10.0, 10.0, 0, 0.9);
        let b = cand(1.0, 1.0, 11.0, 11.0, 0, 0.8); // IoU 0.68 with a
        let c = cand(1.0, 1.0, 11.0, 11.0, 1, 0.7); // same place, other class
        let d = cand(20.0, 20.0, 30.0, 30.0, 0, 0.6);
        let kept = nms(vec![d, b, c, a], 0.45, 10);
        assert_eq!(kept, vec![a, c, d]);
        assert_eq!(
            nms(vec![d, b, c, a], 0.7, 10),
            vec![a, b, c, d],
            "0.68 < 0.7 keeps b"
        );
        assert_eq!(nms(vec![d, b, c, a], 0.45, 2), vec![a, c]);
    }

    #[test]
    fn boxes_map_back_to_the_frame_and_are_clipped() {
        let p = crate::preprocess::letterbox(640, 480, 320);
        let c = cand(10.0, 40.0, 20.0, 60.0, 0, 0.5);
        let f = to_frame(&c, &p, 640, 480);
        assert_eq!((f.x1, f.y1, f.x2, f.y2), (20.0, 0.0, 40.0, 40.0));
        let off = to_frame(&cand(-5.0, 10.0, 330.0, 300.0, 1, 0.5), &p, 640, 480);
        assert_eq!((off.x1, off.y1, off.x2, off.y2), (0.0, 0.0, 640.0, 480.0));
    }
}
