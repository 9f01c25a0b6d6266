//! A synthetic detector: the scenario's victims seen through the camera model from the
//! true pose, as a detector would report them — boxes from the body's outline projected
//! into the image, pixel noise, missed detections and one-frame false positives. It feeds
//! the tracker in `sar sim` and made the tracker's golden recording; the NCNN detector
//! replaces it on real frames.
//!
//! Invariant: deterministic for a seed, so recordings made with it are reproducible.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sar_interfaces::Vector;
use sar_interfaces::messages::{BoundingBox, Detection, Detections, FrameOrigin, MAX_DETECTIONS};
use sar_interfaces::optics::{Camera, Pose, victim_box};
use sar_interfaces::scenario::Victim;

pub const CLASS_LYING: u32 = 0;
pub const CLASS_STANDING: u32 = 1;

pub struct SyntheticDetector {
    pub camera: Camera,
    pub width: u32,
    pub height: u32,
    pub victims: Vec<Victim>,
    pub miss_rate: f64,
    pub false_positive_rate: f64,
    pub pixel_sigma: f64,
    rng: ChaCha8Rng,
}

impl SyntheticDetector {
    pub fn new(
        width: u32,
        height: u32,
        hfov_deg: f64,
        mount_pitch_deg: f64,
        victims: Vec<Victim>,
        seed: u64,
    ) -> Self {
        Self {
            camera: Camera::new(width, height, hfov_deg, mount_pitch_deg),
            width,
            height,
            victims,
            miss_rate: 0.1,
            false_positive_rate: 0.05,
            pixel_sigma: 1.5,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    fn gauss(&mut self) -> f64 {
        sar_interfaces::stats::standard_normal(&mut self.rng)
    }

    /// Detections for a frame captured at `capture_time_ns` from `pose`.
    pub fn detect(&mut self, pose: &Pose, frame_sequence: u64, capture_time_ns: u64) -> Detections {
        let mut d = Detections {
            frame_sequence,
            capture_time_ns,
            image_width: self.width,
            image_height: self.height,
            frame_origin: FrameOrigin::Rendered,
            ..Default::default()
        };
        let victims = self.victims.clone();
        for v in &victims {
            let Some((b, class)) = victim_box(&self.camera, pose, v) else {
                continue;
            };
            if self.rng.random_bool(self.miss_rate) {
                continue;
            }
            let (dx, dy) = (self.gauss() * self.pixel_sigma, self.gauss() * self.pixel_sigma);
            let score = self.rng.random_range(0.55..0.95);
            let _ = d.items.push(Detection {
                bbox: BoundingBox {
                    x1: b.x1 + dx as f32,
                    y1: b.y1 + dy as f32,
                    x2: b.x2 + dx as f32,
                    y2: b.y2 + dy as f32,
                },
                class_id: class,
                score,
            });
        }
        if self.rng.random_bool(self.false_positive_rate) && d.items.len() < MAX_DETECTIONS {
            let (x, y) = (
                self.rng.random_range(20.0..self.width as f64 - 40.0),
                self.rng.random_range(20.0..self.height as f64 - 40.0),
            );
            let _ = d.items.push(Detection {
                bbox: BoundingBox {
                    x1: x as f32,
                    y1: y as f32,
                    x2: x as f32 + 14.0,
                    y2: y as f32 + 30.0,
                },
                class_id: CLASS_LYING,
                score: self.rng.random_range(0.3..0.6),
            });
        }
        d
    }
}
