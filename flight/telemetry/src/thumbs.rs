//! ROI thumbnails: when an ROI is confirmed, a small JPEG of where it is in the frame that
//! saw it last (`sar/<vehicle_id>/thumb/<roi_id>`), for the people on the ground to judge
//! at a glance whether it is a person.
//!
//! The frame is the one captured at the ROI's `last_seen_ns`; the box is that frame's
//! detection of the ROI's class nearest to where the ROI projects (the camera model and
//! the vehicle's pose at that instant), so with several people in one frame each ROI gets
//! its own. Invariant: a bounded memory (the last `FRAMES` frames, the last `FRAMES`
//! detection lists and states); no thumbnail rather than a wrong one when the frame is
//! gone.

use sar_interfaces::messages::*;
use sar_interfaces::optics::{Camera, Pose, pixel_of};
use std::collections::VecDeque;

/// Frames kept: two seconds at the camera's 10 Hz, about 18 MB at 640 x 480 RGB.
const FRAMES: usize = 20;
/// States kept (the bridge publishes at 50 Hz: two seconds).
const STATES: usize = 100;
/// The thumbnail's longest side, pixels.
pub const THUMB_SIDE: usize = 96;

pub struct Thumbnails {
    frames: VecDeque<(FrameHeader, Vec<u8>)>,
    detections: VecDeque<Detections>,
    states: VecDeque<VehicleState>,
    hfov_deg: f64,
    mount_pitch_deg: f64,
}

impl Thumbnails {
    pub fn new(hfov_deg: f64, mount_pitch_deg: f64) -> Self {
        Self {
            frames: VecDeque::new(),
            detections: VecDeque::new(),
            states: VecDeque::new(),
            hfov_deg,
            mount_pitch_deg,
        }
    }

    pub fn on_frame(&mut self, h: &FrameHeader, pixels: &[u8]) {
        if matches!(h.pixel_format, PixelFormat::Yuyv) {
            return;
        }
        // The oldest buffer is reused: no allocation per frame once full.
        let mut buf = if self.frames.len() >= FRAMES {
            self.frames.pop_front().map(|(_, b)| b).unwrap_or_default()
        } else {
            Vec::new()
        };
        buf.clear();
        buf.extend_from_slice(pixels);
        self.frames.push_back((*h, buf));
    }

    pub fn on_detections(&mut self, d: &Detections) {
        self.detections.push_back(d.clone());
        while self.detections.len() > FRAMES {
            self.detections.pop_front();
        }
    }

    pub fn on_state(&mut self, s: &VehicleState) {
        self.states.push_back(*s);
        while self.states.len() > STATES {
            self.states.pop_front();
        }
    }

    /// The JPEG of `roi` in the newest frame kept that saw it: the frame captured at its
    /// `last_seen_ns` if it is here, else an earlier one of the last two seconds whose
    /// detections hold a box of its class where it projects.
    pub fn of(&self, roi: &Roi) -> Option<Vec<u8>> {
        let t = roi.last_seen_ns;
        self.frames
            .iter()
            .rev()
            .filter(|(h, _)| h.capture_time_ns <= t && t - h.capture_time_ns <= 2_000_000_000)
            .find_map(|(h, pixels)| {
                let exact = h.capture_time_ns == t;
                let b = self.box_in(roi, h, exact)?;
                crop_jpeg(h, pixels, &b)
            })
    }

    /// The box of `roi` among the detections of frame `h`: of its class, the nearest to
    /// where it projects; in a frame other than the one that last saw it, only one near
    /// that point.
    fn box_in(&self, roi: &Roi, h: &FrameHeader, exact: bool) -> Option<BoundingBox> {
        let d = self
            .detections
            .iter()
            .find(|d| d.capture_time_ns == h.capture_time_ns)?;
        let t = h.capture_time_ns;
        let state = self
            .states
            .iter()
            .min_by_key(|s| s.position_stamp_ns.abs_diff(t))?;
        let cam = Camera::new(h.width, h.height, self.hfov_deg, self.mount_pitch_deg);
        let at = pixel_of(&cam, &Pose::from_state(state), roi.position_ned);
        let centre = |b: &BoundingBox| [(b.x1 + b.x2) as f64 / 2.0, (b.y1 + b.y2) as f64 / 2.0];
        let dist = |x: &Detection| {
            let c = centre(&x.bbox);
            at.map(|p| ((c[0] - p[0]).powi(2) + (c[1] - p[1]).powi(2)).sqrt())
        };
        let best = d
            .items
            .iter()
            .filter(|x| x.class_id == roi.class_id)
            .min_by(|a, b| {
                let key = |x: &Detection| dist(x).unwrap_or(-(x.score as f64));
                key(a).total_cmp(&key(b))
            })?;
        let size = ((best.bbox.x2 - best.bbox.x1).max(best.bbox.y2 - best.bbox.y1) as f64).max(20.0);
        (exact || dist(best).is_some_and(|d| d <= 2.0 * size)).then_some(best.bbox)
    }
}

/// `b` with a quarter of its size around it, scaled (nearest pixel) to at most
/// [`THUMB_SIDE`], as JPEG.
pub fn crop_jpeg(h: &FrameHeader, pixels: &[u8], b: &BoundingBox) -> Option<Vec<u8>> {
    let (color, bpp) = match h.pixel_format {
        PixelFormat::Rgb8 => (jpeg_encoder::ColorType::Rgb, 3),
        PixelFormat::Bgr8 => (jpeg_encoder::ColorType::Bgr, 3),
        PixelFormat::Gray8 => (jpeg_encoder::ColorType::Luma, 1),
        PixelFormat::Yuyv => return None,
    };
    let (w, hgt, stride) = (h.width as f64, h.height as f64, h.stride as usize);
    let mx = 0.25 * (b.x2 - b.x1).max(4.0) as f64;
    let my = 0.25 * (b.y2 - b.y1).max(4.0) as f64;
    let x0 = (b.x1 as f64 - mx).clamp(0.0, w - 1.0) as usize;
    let x1 = (b.x2 as f64 + mx).clamp(x0 as f64 + 1.0, w) as usize;
    let y0 = (b.y1 as f64 - my).clamp(0.0, hgt - 1.0) as usize;
    let y1 = (b.y2 as f64 + my).clamp(y0 as f64 + 1.0, hgt) as usize;
    let (cw, ch) = (x1 - x0, y1 - y0);
    let scale = (THUMB_SIDE as f64 / cw.max(ch) as f64).min(4.0);
    let (tw, th) = (
        ((cw as f64 * scale) as usize).max(1),
        ((ch as f64 * scale) as usize).max(1),
    );
    let mut out = Vec::with_capacity(tw * th * bpp);
    for ty in 0..th {
        let y = y0 + ((ty as f64 / scale) as usize).min(ch - 1);
        for tx in 0..tw {
            let x = x0 + ((tx as f64 / scale) as usize).min(cw - 1);
            let i = y * stride + x * bpp;
            out.extend_from_slice(pixels.get(i..i + bpp)?);
        }
    }
    let mut jpeg = Vec::new();
    jpeg_encoder::Encoder::new(&mut jpeg, 80)
        .encode(&out, tw as u16, th as u16, color)
        .ok()?;
    Some(jpeg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::Vector;

    fn frame(t: u64) -> (FrameHeader, Vec<u8>) {
        let (w, h) = (64u32, 48u32);
        let mut px = vec![0u8; (w * h * 3) as usize];
        // A white square at x 20..30, y 10..20: the "person".
        for y in 10..20 {
            for x in 20..30 {
                let i = (y * w as usize + x) * 3;
                px[i..i + 3].copy_from_slice(&[255, 255, 255]);
            }
        }
        let hdr = FrameHeader {
            capture_time_ns: t,
            width: w,
            height: h,
            stride: w * 3,
            pixel_format: PixelFormat::Rgb8,
            ..Default::default()
        };
        (hdr, px)
    }

    #[test]
    fn a_confirmed_roi_gets_a_small_jpeg_of_its_box_from_the_frame_that_saw_it() {
        let mut t = Thumbnails::new(69.0, -90.0);
        let (h, px) = frame(5_000);
        t.on_frame(&h, &px);
        let mut d = Detections {
            capture_time_ns: 5_000,
            image_width: 64,
            image_height: 48,
            ..Default::default()
        };
        d.items
            .push(Detection {
                bbox: BoundingBox {
                    x1: 20.0,
                    y1: 10.0,
                    x2: 30.0,
                    y2: 20.0,
                },
                class_id: 0,
                score: 0.9,
            })
            .unwrap();
        t.on_detections(&d);
        t.on_state(&VehicleState {
            position_stamp_ns: 5_000,
            position_ned: Ned::new(0.0, 0.0, -40.0),
            attitude: Quaternion {
                w: 1.0,
                x: 0.0,
                y: 0.0,
                z: 0.0,
            },
            ..Default::default()
        });
        let roi = Roi {
            id: 3,
            last_seen_ns: 5_000,
            ..Default::default()
        };
        let jpeg = t.of(&roi).expect("a thumbnail");
        let img = zune_jpeg::JpegDecoder::new(&jpeg).decode().unwrap();
        // 10 px box + a quarter each side = 15 px, scaled to 60 (at most 4x).
        assert_eq!(img.len(), 60 * 60 * 3);
        let centre = (30 * 60 + 30) * 3;
        assert!(img[centre] > 200, "the box is in the middle of the thumbnail");
        assert!(img[0] < 50, "the margin around it is the background");
        // A frame that is gone: no thumbnail, not a wrong one.
        assert!(
            t.of(&Roi {
                last_seen_ns: 4_000,
                ..roi
            })
            .is_none()
        );
    }
}
