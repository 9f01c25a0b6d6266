//! Geo-tagged detections to ROIs: gating by Mahalanobis distance, an optimal assignment per
//! frame (Kuhn-Munkres, from the `pathfinding` crate), a static-target Kalman update,
//! M-of-N confirmation counted over the frames in which an ROI was actually in view, and
//! visits reported by the planner.
//!
//! Invariants: ids are stable, increasing and never reused; a confirmed ROI is never
//! dropped; a new ROI is never created within the gate or `min_separation_m` of an
//! existing one (one victim, one ROI).

use crate::projection::{Camera, Pose, in_image, pixel_of};
use nalgebra::{Matrix2, Vector2};
use pathfinding::prelude::{Matrix, kuhn_munkres};
use sar_interfaces::config::TrackerConfig;
use sar_interfaces::messages::{MAX_ROIS, Ned, RoiState};
use serde::{Deserialize, Serialize};

/// A located detection: ground point, covariance, detector score, class.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    pub position: [f64; 2],
    pub covariance: Matrix2<f64>,
    pub score: f32,
    pub class_id: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Track {
    pub id: u32,
    pub state: RoiState,
    pub position: [f64; 2],
    /// Row-major 2x2.
    pub covariance: [f64; 4],
    pub hits: u32,
    /// The last `confirm_window` frames in which the track was in view: 1 = detected.
    pub window: Vec<bool>,
    pub confidence: f32,
    pub class_id: u32,
    pub first_seen_ns: u64,
    pub last_seen_ns: u64,
}

impl Track {
    fn p(&self) -> Matrix2<f64> {
        Matrix2::new(
            self.covariance[0],
            self.covariance[1],
            self.covariance[2],
            self.covariance[3],
        )
    }

    fn mahalanobis2(&self, m: &Measurement) -> f64 {
        let s = self.p() + m.covariance;
        let d = Vector2::new(m.position[0] - self.position[0], m.position[1] - self.position[1]);
        match s.try_inverse() {
            Some(inv) => (d.transpose() * inv * d)[(0, 0)],
            None => f64::INFINITY,
        }
    }

    /// Static-target Kalman update: the victim does not move, so there is no prediction.
    fn update(&mut self, m: &Measurement, stamp_ns: u64) {
        let p = self.p();
        let s = p + m.covariance;
        let Some(s_inv) = s.try_inverse() else { return };
        let k = p * s_inv;
        let x = Vector2::new(self.position[0], self.position[1]);
        let z = Vector2::new(m.position[0], m.position[1]);
        let x = x + k * (z - x);
        let p = (Matrix2::identity() - k) * p;
        // Keep it symmetric against rounding.
        let p = (p + p.transpose()) * 0.5;
        self.position = [x[0], x[1]];
        self.covariance = [p[(0, 0)], p[(0, 1)], p[(1, 0)], p[(1, 1)]];
        self.hits += 1;
        self.last_seen_ns = stamp_ns;
        // Fused confidence: 1 - product of (1 - score) over the hits, the chance that at
        // least one detection was right if they were independent.
        self.confidence = 1.0 - (1.0 - self.confidence) * (1.0 - m.score);
    }
}

/// What one frame changed.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct FrameOutcome {
    pub updated: Vec<u32>,
    pub created: Vec<u32>,
    pub confirmed: Vec<u32>,
    pub dropped: Vec<u32>,
    /// Tracks that met the confirmation rule when MAX_ROIS ROIs already existed.
    pub refused: Vec<u32>,
}

impl FrameOutcome {
    pub fn changed(&self) -> bool {
        !(self.updated.is_empty()
            && self.created.is_empty()
            && self.confirmed.is_empty()
            && self.dropped.is_empty())
    }
}

#[derive(Debug)]
pub struct Tracker {
    cfg: TrackerConfig,
    pub tracks: Vec<Track>,
    next_id: u32,
}

/// Kuhn-Munkres works on integers; costs are kept to a thousandth.
const SCALE: f64 = 1000.0;

impl Tracker {
    pub fn new(cfg: TrackerConfig) -> Self {
        Self {
            cfg,
            tracks: Vec::new(),
            next_id: 1,
        }
    }

    /// Restores confirmed tracks (from a journal or the last snapshot); ids continue after
    /// the highest seen.
    pub fn restore(&mut self, tracks: impl IntoIterator<Item = Track>) {
        for t in tracks {
            if self.tracks.iter().any(|x| x.id == t.id) {
                continue;
            }
            self.next_id = self.next_id.max(t.id + 1);
            self.tracks.push(t);
        }
        self.tracks.sort_by_key(|t| t.id);
    }

    /// The id the next new track gets.
    pub fn next_id(&self) -> u32 {
        self.next_id
    }

    /// New tracks get ids from `id` on (or later): ids handed out before a restart whose
    /// tracks were lost with a damaged journal are never given to another place.
    pub fn skip_ids_to(&mut self, id: u32) {
        self.next_id = self.next_id.max(id);
    }

    pub fn mark_visited(&mut self, ids: &[u32]) -> bool {
        let mut changed = false;
        for t in &mut self.tracks {
            if t.state == RoiState::Confirmed && ids.contains(&t.id) {
                t.state = RoiState::Visited;
                changed = true;
            }
        }
        changed
    }

    /// One frame's measurements, taken from `pose` with `cam` at `stamp_ns`.
    pub fn frame(
        &mut self,
        cam: &Camera,
        pose: &Pose,
        measurements: &[Measurement],
        stamp_ns: u64,
    ) -> FrameOutcome {
        let mut out = FrameOutcome::default();
        let gate = self.cfg.gate;
        let (nt, nm) = (self.tracks.len(), measurements.len());
        // Assignment over tracks x measurements, padded square; pairs outside the gate cost
        // as much as not assigning, so the optimum never uses them.
        let mut assigned_track = vec![None; nm];
        if nt > 0 && nm > 0 {
            let n = nt.max(nm);
            let reject = -(gate * SCALE).round() as i64;
            let weights = Matrix::from_fn(n, n, |(i, j)| {
                if i < nt && j < nm {
                    let d2 = self.tracks[i].mahalanobis2(&measurements[j]);
                    if d2 < gate {
                        -(d2 * SCALE).round() as i64
                    } else {
                        reject
                    }
                } else {
                    reject
                }
            });
            let (_, cols) = kuhn_munkres(&weights);
            for (i, &j) in cols.iter().enumerate() {
                if i < nt && j < nm && self.tracks[i].mahalanobis2(&measurements[j]) < gate {
                    assigned_track[j] = Some(i);
                }
            }
        }
        let mut detected = vec![false; nt];
        for (j, m) in measurements.iter().enumerate() {
            if let Some(i) = assigned_track[j] {
                self.tracks[i].update(m, stamp_ns);
                detected[i] = true;
                out.updated.push(self.tracks[i].id);
            }
        }
        // Windows: only frames in which a track was in view count for or against it.
        let window = self.cfg.confirm_window as usize;
        for (i, t) in self.tracks.iter_mut().enumerate() {
            let in_view = pixel_of(cam, pose, Ned::new(t.position[0], t.position[1], 0.0))
                .is_some_and(|px| in_image(cam, px));
            if detected[i] || in_view {
                t.window.push(detected[i]);
                if t.window.len() > window {
                    t.window.remove(0);
                }
            }
        }
        // Unassigned measurements start tentative tracks unless they are a second box on a
        // victim we already have.
        for (j, m) in measurements.iter().enumerate() {
            if assigned_track[j].is_some() {
                continue;
            }
            let near = self.tracks.iter().any(|t| {
                let d = (t.position[0] - m.position[0]).hypot(t.position[1] - m.position[1]);
                d < self.cfg.min_separation_m || t.mahalanobis2(m) < gate
            });
            if near {
                continue;
            }
            let id = self.next_id;
            self.next_id += 1;
            let c = m.covariance;
            self.tracks.push(Track {
                id,
                state: RoiState::Tentative,
                position: m.position,
                covariance: [c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]],
                hits: 1,
                window: vec![true],
                confidence: m.score,
                class_id: m.class_id,
                first_seen_ns: stamp_ns,
                last_seen_ns: stamp_ns,
            });
            out.created.push(id);
        }
        // Confirm M of N; drop tentative tracks whose window is full without M hits, and
        // those not seen for `tentative_expiry_s` (they left the view unconfirmed: kept,
        // they would gate out the detections of a later pass). No more than MAX_ROIS are
        // ever confirmed, so a snapshot always holds every ROI.
        let hits_needed = self.cfg.confirm_hits as usize;
        let expiry_ns = (self.cfg.tentative_expiry_s * 1e9) as u64;
        let mut rois = self.rois().count();
        let mut keep = Vec::with_capacity(self.tracks.len());
        for mut t in std::mem::take(&mut self.tracks) {
            if t.state == RoiState::Tentative {
                let hits = t.window.iter().filter(|&&h| h).count();
                if hits >= hits_needed && rois >= MAX_ROIS {
                    out.refused.push(t.id);
                    continue;
                } else if hits >= hits_needed {
                    t.state = RoiState::Confirmed;
                    out.confirmed.push(t.id);
                    rois += 1;
                } else if t.window.len() >= window || stamp_ns.saturating_sub(t.last_seen_ns) > expiry_ns {
                    out.dropped.push(t.id);
                    continue;
                }
            }
            keep.push(t);
        }
        self.tracks = keep;
        out
    }

    /// Confirmed and visited tracks: what the rest of the stack sees as ROIs.
    pub fn rois(&self) -> impl Iterator<Item = &Track> {
        self.tracks.iter().filter(|t| t.state != RoiState::Tentative)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::projection::{FlatGround, ProjectionNoise, project_with_covariance};
    use nalgebra::{UnitQuaternion, Vector3};

    fn cam() -> Camera {
        Camera::new(640, 480, 69.0, -90.0)
    }

    fn pose(n: f64, e: f64) -> Pose {
        Pose {
            position: Vector3::new(n, e, -40.0),
            attitude: UnitQuaternion::identity(),
        }
    }

    fn meas(pose: &Pose, target: [f64; 2], jitter: [f64; 2]) -> Measurement {
        let px = pixel_of(&cam(), pose, Ned::new(target[0], target[1], 0.0)).unwrap();
        let noise = ProjectionNoise {
            pixel: 3.0,
            tilt_rad: 0.02,
            yaw_rad: 0.03,
            horizontal_m: 1.0,
            vertical_m: 0.5,
        };
        let (p, c) = project_with_covariance(&cam(), pose, px[0], px[1], &noise, &FlatGround).unwrap();
        Measurement {
            position: [p[0] + jitter[0], p[1] + jitter[1]],
            covariance: c,
            score: 0.8,
            class_id: 0,
        }
    }

    #[test]
    fn confirms_after_m_of_n_and_never_duplicates() {
        let mut t = Tracker::new(TrackerConfig::default());
        let victim = [10.0, 5.0];
        for k in 0..4 {
            let p = pose(k as f64 * 2.0, 0.0);
            // Two boxes on the same victim in one frame, a metre apart.
            let ms = [meas(&p, victim, [0.3, -0.2]), meas(&p, victim, [1.0, 0.8])];
            let out = t.frame(&cam(), &p, &ms, k * 100);
            if k == 2 {
                assert_eq!(out.confirmed, vec![1], "{out:?}");
            }
        }
        assert_eq!(t.rois().count(), 1);
        let r = t.rois().next().unwrap();
        assert!(
            (r.position[0] - victim[0]).hypot(r.position[1] - victim[1]) < 1.0,
            "{r:?}"
        );
        assert_eq!(r.hits, 4);
        assert!(
            r.covariance[0] < meas(&pose(0.0, 0.0), victim, [0.0, 0.0]).covariance[(0, 0)],
            "fusion shrinks it"
        );
    }

    #[test]
    fn a_one_frame_false_positive_is_dropped_and_ids_are_not_reused() {
        let mut t = Tracker::new(TrackerConfig::default());
        let p = pose(0.0, 0.0);
        t.frame(&cam(), &p, &[meas(&p, [5.0, 5.0], [0.0, 0.0])], 0);
        for k in 1..6 {
            let out = t.frame(&cam(), &p, &[], k);
            if k == 4 {
                assert_eq!(out.dropped, vec![1], "window of 5 in view, 1 hit");
            }
        }
        assert_eq!(t.tracks.len(), 0);
        t.frame(&cam(), &p, &[meas(&p, [-5.0, 5.0], [0.0, 0.0])], 10);
        assert_eq!(t.tracks[0].id, 2);
    }

    #[test]
    fn out_of_view_frames_do_not_count_against_a_track() {
        let mut t = Tracker::new(TrackerConfig::default());
        let here = pose(0.0, 0.0);
        t.frame(&cam(), &here, &[meas(&here, [0.0, 0.0], [0.0, 0.0])], 0);
        let far = pose(500.0, 0.0);
        for k in 1..20 {
            t.frame(&cam(), &far, &[], k);
        }
        assert_eq!(t.tracks.len(), 1, "not in view: not dropped");
        for k in 20..22 {
            t.frame(&cam(), &here, &[meas(&here, [0.0, 0.0], [0.1, 0.0])], k);
        }
        assert_eq!(t.tracks[0].state, RoiState::Confirmed);
        assert!(t.mark_visited(&[1]));
        assert_eq!(t.tracks[0].state, RoiState::Visited);
        // Confirmed tracks survive any number of misses.
        for k in 30..50 {
            t.frame(&cam(), &here, &[], k);
        }
        assert_eq!(t.rois().count(), 1);
    }

    #[test]
    fn two_close_victims_stay_two_rois() {
        let mut t = Tracker::new(TrackerConfig::default());
        for k in 0..4 {
            let p = pose(0.0, 0.0);
            let ms = [meas(&p, [0.0, 0.0], [0.0, 0.0]), meas(&p, [8.0, 0.0], [0.0, 0.0])];
            t.frame(&cam(), &p, &ms, k);
        }
        assert_eq!(t.rois().count(), 2);
    }

    const S: u64 = 1_000_000_000;

    #[test]
    fn a_tentative_track_that_leaves_view_unconfirmed_expires() {
        let mut t = Tracker::new(TrackerConfig::default());
        let here = pose(0.0, 0.0);
        let far = pose(500.0, 0.0);
        t.frame(&cam(), &here, &[meas(&here, [0.0, 0.0], [0.0, 0.0])], 0);
        t.frame(&cam(), &far, &[], 4 * S);
        assert_eq!(t.tracks.len(), 1, "within tentative_expiry_s it is kept");
        let out = t.frame(&cam(), &far, &[], 6 * S);
        assert_eq!(out.dropped, vec![1], "{out:?}");
        assert!(t.tracks.is_empty());
        // A confirmed one is never dropped, however long out of view.
        for k in 0..3 {
            t.frame(&cam(), &here, &[meas(&here, [0.0, 0.0], [0.0, 0.0])], 10 * S + k);
        }
        t.frame(&cam(), &far, &[], 1000 * S);
        assert_eq!(t.rois().count(), 1);
    }

    #[test]
    fn no_more_than_max_rois_are_confirmed_and_the_rest_are_refused() {
        let mut t = Tracker::new(TrackerConfig::default());
        t.restore((0..MAX_ROIS as u32).map(|i| Track {
            id: i + 1,
            state: RoiState::Confirmed,
            position: [1000.0 + 10.0 * i as f64, 0.0],
            covariance: [1.0, 0.0, 0.0, 1.0],
            hits: 3,
            window: vec![true; 3],
            confidence: 0.9,
            class_id: 0,
            first_seen_ns: 0,
            last_seen_ns: 0,
        }));
        let p = pose(0.0, 0.0);
        let mut refused = Vec::new();
        for k in 0..3 {
            refused.extend(
                t.frame(&cam(), &p, &[meas(&p, [0.0, 0.0], [0.0, 0.0])], k)
                    .refused,
            );
        }
        assert_eq!(refused.len(), 1, "the 129th ROI is refused, and said");
        assert_eq!(t.rois().count(), MAX_ROIS);
    }
}
