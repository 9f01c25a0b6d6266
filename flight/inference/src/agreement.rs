//! How far two detectors' boxes on the same images are apart: ours against Ultralytics'
//! prediction, or this CPU's run against the stored x86-64 run (NCNN takes other code paths
//! on ARM: NEON, fp16 arithmetic). Boxes near the score cut-off may fall either side of it,
//! so only confident boxes are compared; each must find a box of its class in the other set.

use serde::{Deserialize, Serialize};

/// One box as `sar detect --json` prints it (and `tools/make-inference-fixture.py` stores
/// Ultralytics' prediction).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelledBox {
    pub class: String,
    pub score: f32,
    #[serde(rename = "box")]
    pub bbox: [f32; 4],
}

/// The boxes of one image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageBoxes {
    pub path: String,
    pub detections: Vec<LabelledBox>,
}

/// The JSON `sar detect --json` prints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectOutput {
    pub images: Vec<ImageBoxes>,
}

/// The largest differences seen between matched boxes.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Agreement {
    /// Confident boxes compared.
    pub compared: usize,
    /// Largest difference of a box corner coordinate, in pixels.
    pub max_box_px: f32,
    /// Largest difference of a score.
    pub max_score: f32,
}

impl Agreement {
    /// Adds one image: every box of `reference` scoring at least `confident` is matched with
    /// the nearest box of its class in `ours`; the two sets must hold as many confident boxes.
    pub fn add(
        &mut self,
        reference: &[LabelledBox],
        ours: &[LabelledBox],
        confident: f32,
    ) -> Result<(), String> {
        let sure = |v: &[LabelledBox]| v.iter().filter(|d| d.score >= confident).count();
        if sure(reference) != sure(ours) {
            return Err(format!(
                "{} boxes scoring >= {confident} in the reference, {} in ours\nreference: {reference:?}\nours: {ours:?}",
                sure(reference),
                sure(ours)
            ));
        }
        let corner_gap =
            |a: &[f32; 4], b: &[f32; 4]| a.iter().zip(b).map(|(p, q)| (p - q).abs()).fold(0.0, f32::max);
        for r in reference.iter().filter(|d| d.score >= confident) {
            let nearest = ours
                .iter()
                .filter(|o| o.class == r.class)
                .min_by(|a, b| corner_gap(&a.bbox, &r.bbox).total_cmp(&corner_gap(&b.bbox, &r.bbox)))
                .ok_or_else(|| format!("no {} box of ours for the reference's {:?}", r.class, r.bbox))?;
            self.max_box_px = self.max_box_px.max(corner_gap(&nearest.bbox, &r.bbox));
            self.max_score = self.max_score.max((nearest.score - r.score).abs());
            self.compared += 1;
        }
        Ok(())
    }

    /// Whether every difference is within the tolerance.
    pub fn within(&self, box_px: f32, score: f32) -> bool {
        self.max_box_px <= box_px && self.max_score <= score
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(class: &str, score: f32, x: f32) -> LabelledBox {
        LabelledBox {
            class: class.into(),
            score,
            bbox: [x, 10.0, x + 20.0, 30.0],
        }
    }

    #[test]
    fn differences_are_taken_from_the_nearest_box_of_the_same_class() {
        let mut a = Agreement::default();
        let reference = [
            b("lying", 0.8, 100.0),
            b("standing", 0.6, 300.0),
            b("lying", 0.2, 500.0),
        ];
        let ours = [
            b("standing", 0.58, 300.5),
            b("lying", 0.81, 100.25),
            b("lying", 0.9, 200.0),
        ];
        // Ours has a third confident box (0.9 at x = 200): the counts differ.
        assert!(
            a.add(&reference, &ours, 0.5)
                .unwrap_err()
                .contains("2 boxes scoring >= 0.5 in the reference, 3 in ours")
        );
        let ours = [
            b("standing", 0.58, 300.5),
            b("lying", 0.81, 100.25),
            b("lying", 0.3, 200.0),
        ];
        a.add(&reference, &ours, 0.5).unwrap();
        assert_eq!(a.compared, 2);
        assert_eq!(a.max_box_px, 0.5);
        assert!((a.max_score - 0.02).abs() < 1e-6);
        assert!(a.within(0.5, 0.03) && !a.within(0.4, 0.03) && !a.within(0.5, 0.01));
    }

    #[test]
    fn a_box_without_one_of_its_class_is_an_error() {
        let err = Agreement::default()
            .add(&[b("lying", 0.8, 100.0)], &[b("standing", 0.8, 100.0)], 0.5)
            .unwrap_err();
        assert!(err.contains("no lying box"), "{err}");
    }
}
