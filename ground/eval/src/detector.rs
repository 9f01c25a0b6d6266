//! Detector evaluation on a YOLO-format set (`images/*.png`, `labels/*.txt`, as
//! `sar dataset` writes): precision and recall at the operating threshold, AP at
//! IoU 0.5 per class and its mean (computed as Ultralytics does).
//! Matching: best score first, each ground-truth box taken by at most one detection of its
//! class with IoU >= 0.5.

use sar_inference::decode::Candidate;
use sar_interfaces::messages::BoundingBox;
use std::path::{Path, PathBuf};

/// A ground-truth box in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    pub class_id: u32,
    pub x1: f32,
    pub y1: f32,
    pub x2: f32,
    pub y2: f32,
}

/// A truth as a certain candidate, for IoU against detections.
impl From<&Truth> for Candidate {
    fn from(t: &Truth) -> Self {
        Candidate {
            x1: t.x1,
            y1: t.y1,
            x2: t.x2,
            y2: t.y2,
            class_id: t.class_id,
            score: 1.0,
        }
    }
}

/// A box and its class (as `optics::victim_box` gives them) as a truth.
impl From<(BoundingBox, u32)> for Truth {
    fn from((b, class_id): (BoundingBox, u32)) -> Self {
        Truth {
            class_id,
            x1: b.x1,
            y1: b.y1,
            x2: b.x2,
            y2: b.y2,
        }
    }
}

/// Reads a YOLO label file (`class cx cy w h`, normalised) for an image of this size.
pub fn read_labels(path: &Path, width: u32, height: u32) -> anyhow::Result<Vec<Truth>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => anyhow::bail!("{}: {e}", path.display()),
    };
    let (w, h) = (width as f32, height as f32);
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, line)| {
            let f: Vec<f32> = line
                .split_whitespace()
                .map(str::parse)
                .collect::<Result<_, _>>()
                .map_err(|e| anyhow::anyhow!("{}:{}: {e}", path.display(), i + 1))?;
            anyhow::ensure!(
                f.len() == 5,
                "{}:{}: want `class cx cy w h`",
                path.display(),
                i + 1
            );
            Ok(Truth {
                class_id: f[0] as u32,
                x1: (f[1] - f[3] / 2.0) * w,
                y1: (f[2] - f[4] / 2.0) * h,
                x2: (f[1] + f[3] / 2.0) * w,
                y2: (f[2] + f[4] / 2.0) * h,
            })
        })
        .collect()
}

/// The images of a set, sorted, with their label files.
pub fn dataset_images(dir: &Path) -> anyhow::Result<Vec<(PathBuf, PathBuf)>> {
    let images = dir.join("images");
    let mut out: Vec<(PathBuf, PathBuf)> = std::fs::read_dir(&images)
        .map_err(|e| anyhow::anyhow!("{}: {e}", images.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            matches!(
                p.extension().and_then(|e| e.to_str()),
                Some("png" | "jpg" | "jpeg")
            )
        })
        .map(|p| {
            let label = dir
                .join("labels")
                .join(p.file_stem().unwrap())
                .with_extension("txt");
            (p, label)
        })
        .collect();
    out.sort();
    anyhow::ensure!(!out.is_empty(), "{}: no images", images.display());
    Ok(out)
}

/// Reads the conditions `sar dataset` writes beside a label file
/// (`meta/NNNNNN.txt`: `altitude_m visible_fraction` per label line), as tags for
/// per-condition recall: the altitude band and whether the victim is partly under a
/// canopy. A set without them (not rendered here) has none.
pub fn read_conditions(dir: &Path, label: &Path) -> anyhow::Result<Vec<Vec<String>>> {
    let Some(stem) = label.file_stem() else {
        return Ok(Vec::new());
    };
    let path = dir.join("meta").join(stem).with_extension("txt");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => anyhow::bail!("{}: {e}", path.display()),
    };
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, line)| {
            let f: Vec<f64> = line
                .split_whitespace()
                .map(str::parse)
                .collect::<Result<_, _>>()
                .map_err(|e| anyhow::anyhow!("{}:{}: {e}", path.display(), i + 1))?;
            anyhow::ensure!(
                f.len() == 2,
                "{}:{}: want `altitude_m visible_fraction`",
                path.display(),
                i + 1
            );
            let band = match f[0] {
                a if a < 35.0 => "altitude 25-35 m",
                a if a < 45.0 => "altitude 35-45 m",
                _ => "altitude 45-60 m",
            };
            let cover = if f[1] >= 0.999 {
                "in the open"
            } else {
                "partly under a canopy"
            };
            Ok(vec![band.to_string(), cover.to_string()])
        })
        .collect()
}

/// Accumulates matched detections over a set.
#[derive(Debug, Default)]
pub struct Evaluation {
    classes: usize,
    /// `confusion[truth class][detected class]` at the operating threshold, the last
    /// column a missed truth; `background[class]` detections that match no truth.
    confusion: Vec<Vec<usize>>,
    background: Vec<usize>,
    /// Per condition tag: (victims found by a box of any class, victims).
    by_condition: std::collections::BTreeMap<String, (usize, usize)>,
    /// (class, score, true positive) of every detection.
    scored: Vec<(u32, f32, bool)>,
    truths_per_class: Vec<usize>,
    /// Truths matched by a detection of any class at the operating threshold.
    found_any_class: usize,
    pub frames: usize,
    pub score_threshold: f32,
}

/// What a set's evaluation comes to.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Summary {
    pub frames: usize,
    pub truths: usize,
    /// At the operating threshold.
    pub precision: f64,
    pub recall: f64,
    /// Recall when the class does not matter (a victim found, lying or standing).
    pub victim_recall: f64,
    pub false_positives_per_frame: f64,
    pub map50: f64,
    pub ap50_per_class: Vec<f64>,
    /// Rows: the truth's class; columns: the class of the box that found it at the
    /// operating threshold, then "missed". `background`: boxes that found no victim.
    pub confusion: Vec<Vec<usize>>,
    pub background: Vec<usize>,
    /// Recall (any class) per condition: (tag, found, victims).
    pub recall_by_condition: Vec<(String, usize, usize)>,
}

impl Evaluation {
    /// `score_threshold` is the operating point for precision and recall; AP uses every
    /// detection given (run the detector with a low threshold for a full curve).
    pub fn new(classes: usize, score_threshold: f32) -> Self {
        Evaluation {
            classes,
            truths_per_class: vec![0; classes],
            confusion: vec![vec![0; classes + 1]; classes],
            background: vec![0; classes],
            score_threshold,
            ..Default::default()
        }
    }

    /// Adds one frame: matches its detections to its ground truth.
    pub fn add(&mut self, detections: &[Candidate], truths: &[Truth]) {
        self.add_tagged(detections, truths, &[]);
    }

    /// The same, with each truth's condition tags (`read_conditions`; empty: none).
    pub fn add_tagged(&mut self, detections: &[Candidate], truths: &[Truth], tags: &[Vec<String>]) {
        self.frames += 1;
        for t in truths {
            if (t.class_id as usize) < self.classes {
                self.truths_per_class[t.class_id as usize] += 1;
            }
        }
        let confident: Vec<Candidate> = detections
            .iter()
            .filter(|d| d.score >= self.score_threshold)
            .copied()
            .collect();
        let pairs = match_pairs(&confident, truths, false);
        self.found_any_class += pairs.iter().filter(|p| p.is_some()).count();
        let mut order_conf: Vec<&Candidate> = confident.iter().collect();
        order_conf.sort_by(|a, b| b.score.total_cmp(&a.score));
        let mut found_by = vec![None; truths.len()];
        for (d, p) in order_conf.iter().zip(&pairs) {
            match p {
                Some(t) => found_by[*t] = Some(d.class_id),
                None if (d.class_id as usize) < self.classes => self.background[d.class_id as usize] += 1,
                None => {}
            }
        }
        for (i, t) in truths.iter().enumerate() {
            if (t.class_id as usize) < self.classes {
                let col = found_by[i]
                    .map(|c| c as usize)
                    .filter(|&c| c < self.classes)
                    .unwrap_or(self.classes);
                self.confusion[t.class_id as usize][col] += 1;
            }
            for tag in tags.get(i).into_iter().flatten() {
                let e = self.by_condition.entry(tag.clone()).or_default();
                e.0 += found_by[i].is_some() as usize;
                e.1 += 1;
            }
        }
        let mut order = detections.to_vec();
        order.sort_by(|a, b| b.score.total_cmp(&a.score));
        let hits = match_truths(&order, truths, true);
        self.scored
            .extend(order.iter().zip(hits).map(|(d, hit)| (d.class_id, d.score, hit)));
    }

    pub fn summary(&self) -> Summary {
        let truths: usize = self.truths_per_class.iter().sum();
        let at_op: Vec<&(u32, f32, bool)> = self
            .scored
            .iter()
            .filter(|s| s.1 >= self.score_threshold)
            .collect();
        let tp = at_op.iter().filter(|s| s.2).count();
        let fp = at_op.len() - tp;
        let ap: Vec<f64> = (0..self.classes as u32)
            .filter(|&c| self.truths_per_class[c as usize] > 0)
            .map(|c| {
                let mut mine: Vec<&(u32, f32, bool)> = self.scored.iter().filter(|s| s.0 == c).collect();
                mine.sort_by(|a, b| b.1.total_cmp(&a.1));
                average_precision(
                    &mine.iter().map(|s| s.2).collect::<Vec<_>>(),
                    self.truths_per_class[c as usize],
                )
            })
            .collect();
        let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        Summary {
            frames: self.frames,
            truths,
            precision: ratio(tp, tp + fp),
            recall: ratio(tp, truths),
            victim_recall: ratio(self.found_any_class, truths),
            false_positives_per_frame: ratio(fp, self.frames),
            map50: if ap.is_empty() {
                0.0
            } else {
                ap.iter().sum::<f64>() / ap.len() as f64
            },
            ap50_per_class: ap,
            confusion: self.confusion.clone(),
            background: self.background.clone(),
            recall_by_condition: self
                .by_condition
                .iter()
                .map(|(k, (f, n))| (k.clone(), *f, *n))
                .collect(),
        }
    }
}

/// Greedy matching as [`match_pairs`]; a hit flag per detection in score order.
fn match_truths(detections: &[Candidate], truths: &[Truth], same_class: bool) -> Vec<bool> {
    match_pairs(detections, truths, same_class)
        .iter()
        .map(Option::is_some)
        .collect()
}

/// Greedy matching, best score first: each detection takes the unmatched truth it overlaps
/// most at IoU >= 0.5 (of its own class if `same_class`). Returns the truth index each
/// detection took, in score order, best first (a stable sort: equal scores keep their
/// order).
fn match_pairs(detections: &[Candidate], truths: &[Truth], same_class: bool) -> Vec<Option<usize>> {
    let mut order: Vec<&Candidate> = detections.iter().collect();
    order.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut taken = vec![false; truths.len()];
    order
        .into_iter()
        .map(|d| {
            let best = truths
                .iter()
                .enumerate()
                .filter(|(i, t)| !taken[*i] && (!same_class || t.class_id == d.class_id))
                .map(|(i, t)| (i, d.iou(&Candidate::from(t))))
                .filter(|&(_, iou)| iou >= 0.5)
                .max_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((i, _)) = best {
                taken[i] = true;
            }
            best.map(|(i, _)| i)
        })
        .collect()
}

/// AP of detections sorted best first (`true` = matched), computed as Ultralytics does
/// (`ultralytics.utils.metrics.compute_ap`), so the figure compares with training's: the
/// precision envelope over recall, with sentinels (0, 1) before and (last recall, 0),
/// (1, 0) after, sampled at 101 recall points as `numpy.interp` does and integrated with
/// the trapezoid rule.
fn average_precision(hits: &[bool], truths: usize) -> f64 {
    let mut mrec = vec![0.0];
    let mut mpre = vec![1.0];
    let mut tp = 0usize;
    for (i, &hit) in hits.iter().enumerate() {
        tp += hit as usize;
        mrec.push(tp as f64 / truths as f64);
        mpre.push(tp as f64 / (i + 1) as f64);
    }
    mrec.push(*mrec.last().unwrap());
    mpre.push(0.0);
    mrec.push(1.0);
    mpre.push(0.0);
    for i in (0..mpre.len() - 1).rev() {
        mpre[i] = mpre[i].max(mpre[i + 1]);
    }
    // numpy.interp: the segment from the last point at or left of x to the next one.
    let interp = |x: f64| -> f64 {
        let j = mrec.partition_point(|&r| r <= x);
        if j == 0 {
            return mpre[0];
        }
        if j == mrec.len() {
            return mpre[j - 1];
        }
        let (x0, x1, y0, y1) = (mrec[j - 1], mrec[j], mpre[j - 1], mpre[j]);
        y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    };
    let ys: Vec<f64> = (0..=100).map(|k| interp(k as f64 / 100.0)).collect();
    ys.windows(2).map(|w| (w[0] + w[1]) / 2.0 / 100.0).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f32, class_id: u32, score: f32) -> Candidate {
        Candidate {
            x1: x,
            y1: 0.0,
            x2: x + 10.0,
            y2: 10.0,
            class_id,
            score,
        }
    }

    fn truth(x: f32, class_id: u32) -> Truth {
        Truth {
            class_id,
            x1: x,
            y1: 0.0,
            x2: x + 10.0,
            y2: 10.0,
        }
    }

    #[test]
    fn perfect_detections_score_one() {
        let mut e = Evaluation::new(2, 0.25);
        e.add(
            &[det(0.0, 0, 0.9), det(50.0, 1, 0.8)],
            &[truth(0.0, 0), truth(51.0, 1)],
        );
        let s = e.summary();
        assert_eq!((s.precision, s.recall), (1.0, 1.0));
        // Ultralytics' AP of a perfect detector: the last trapezoid step drops to 0.
        assert!((s.map50 - 0.995).abs() < 1e-9, "{}", s.map50);
        assert_eq!(s.false_positives_per_frame, 0.0);
    }

    #[test]
    fn misses_wrong_classes_duplicates_and_low_scores_count_against() {
        let mut e = Evaluation::new(2, 0.5);
        // Frame 1: a hit, a duplicate of it (FP), a box of the wrong class (FP).
        e.add(
            &[det(0.0, 0, 0.9), det(1.0, 0, 0.8), det(100.0, 0, 0.7)],
            &[truth(0.0, 0), truth(100.0, 1)],
        );
        // Frame 2: the victim found only below the operating threshold.
        e.add(&[det(0.0, 0, 0.3)], &[truth(0.0, 0)]);
        let s = e.summary();
        assert_eq!(s.truths, 3);
        assert_eq!(s.precision, 1.0 / 3.0);
        assert_eq!(s.recall, 1.0 / 3.0);
        // The wrong-class box still finds that victim.
        assert_eq!(s.victim_recall, 2.0 / 3.0);
        assert_eq!(s.false_positives_per_frame, 1.0);
        // Class 0: hits at ranks 1 and 4 of 4 -> AP between 0.5 and 1; class 1: 0.
        assert!(
            s.ap50_per_class[0] > 0.5 && s.ap50_per_class[0] < 1.0,
            "{:?}",
            s.ap50_per_class
        );
        assert_eq!(s.ap50_per_class[1], 0.0);
    }

    #[test]
    fn the_confusion_matrix_and_per_condition_recall_count_each_victim_once() {
        let mut e = Evaluation::new(2, 0.5);
        let tags = |t: &[&str]| t.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        // A lying victim found as standing, a standing one missed, a box on nothing.
        e.add_tagged(
            &[det(0.0, 1, 0.9), det(200.0, 0, 0.8)],
            &[truth(0.0, 0), truth(100.0, 1)],
            &[tags(&["low", "open"]), tags(&["low", "canopy"])],
        );
        let s = e.summary();
        assert_eq!(s.confusion, vec![vec![0, 1, 0], vec![0, 0, 1]]);
        assert_eq!(s.background, vec![1, 0]);
        assert_eq!(
            s.recall_by_condition,
            vec![
                ("canopy".into(), 0, 1),
                ("low".into(), 1, 2),
                ("open".into(), 1, 1)
            ]
        );
    }

    #[test]
    fn average_precision_matches_ultralytics_compute_ap() {
        // Figures from ultralytics 8.4's compute_ap on the same recall/precision curves.
        let ap = average_precision(&[true, false, false, true], 2);
        assert!((ap - 0.745).abs() < 1e-9, "{ap}");
        let ap = average_precision(&[true, true], 2);
        assert!((ap - 0.995).abs() < 1e-9, "{ap}");
        // Half the truths never found: the area stops at recall 0.5.
        let ap = average_precision(&[true, true, false], 4);
        assert!((ap - 0.495).abs() < 1e-9, "{ap}");
    }

    #[test]
    fn labels_are_read_in_pixels() {
        let path = std::env::temp_dir().join(format!("sar-labels-{}.txt", std::process::id()));
        std::fs::write(&path, "1 0.5 0.25 0.1 0.2\n\n").unwrap();
        let t = read_labels(&path, 640, 480).unwrap();
        assert_eq!(
            t,
            vec![Truth {
                class_id: 1,
                x1: 288.0,
                y1: 72.0,
                x2: 352.0,
                y2: 168.0
            }]
        );
        std::fs::write(&path, "1 0.5 0.25\n").unwrap();
        assert!(
            read_labels(&path, 640, 480)
                .unwrap_err()
                .to_string()
                .contains(":1:")
        );
        let _ = std::fs::remove_file(&path);
        assert!(
            read_labels(&path, 640, 480).unwrap().is_empty(),
            "a frame without victims has no file"
        );
    }
}
