//! Frame sources for the camera service, behind one trait.
//!
//! Invariant: a source fills exactly `stride * height` bytes of the buffer it is given
//! (shared memory, loaned by the publisher), so frames are rendered once, in place, and
//! never copied on their way to subscribers.

pub mod libcamera;
pub mod v4l2;
pub mod yuv;

use sar_interfaces::messages::PixelFormat;
use sar_interfaces::optics::{Camera, Pose};
use sar_interfaces::scenario::Scenario;
use sar_sim_world::render::World;

/// Something that produces frames.
pub trait FrameSource {
    fn width(&self) -> u32;
    fn height(&self) -> u32;
    /// Every source converts to RGB8 before publishing.
    fn pixel_format(&self) -> PixelFormat {
        PixelFormat::Rgb8
    }
    /// Bytes per row.
    fn stride(&self) -> u32 {
        self.width() * self.pixel_format().bytes_per_pixel() as u32
    }
    /// Writes frame number `sequence`, taken at mission time `capture_time_ns`, into `out`.
    fn render(&mut self, sequence: u64, capture_time_ns: u64, out: &mut [u8]) -> anyhow::Result<()>;
    /// When the frame just rendered was captured, if the source knows better than the
    /// caller (a driver's timestamp).
    fn captured_at_ns(&self) -> Option<u64> {
        None
    }
    /// The vehicle pose at the coming frame's capture; only a rendering source uses it.
    fn set_pose(&mut self, _pose: Pose) {}
}

/// A moving colour pattern that is a pure function of (sequence, x, y): any consumer
/// can recompute a frame and check it arrived intact. The frame number is also burnt in
/// as a row of black and white blocks along the top for a human looking at it.
#[derive(Debug, Clone)]
pub struct TestPattern {
    width: u32,
    height: u32,
}

impl TestPattern {
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height }
    }

    /// Renders frame `sequence` into `out` (RGB8, `width * 3` bytes a row).
    pub fn fill(&self, sequence: u64, out: &mut [u8]) {
        let (w, h) = (self.width as usize, self.height as usize);
        let shift = (sequence.wrapping_mul(7) % 256) as u8;
        let bar = (sequence as usize * 4) % w.max(1);
        let block = (w / 64).max(1);
        for (y, row) in out.chunks_exact_mut(w * 3).take(h).enumerate() {
            let green = ((y * 255) / h.max(1)) as u8;
            for (x, px) in row.chunks_exact_mut(3).enumerate() {
                let bit = if y < block && x / block < 64 {
                    Some((sequence >> (63 - x / block)) & 1)
                } else {
                    None
                };
                let rgb = match bit {
                    Some(1) => [255, 255, 255],
                    Some(_) => [0, 0, 0],
                    None if x.abs_diff(bar) < 8 => [255, 32, 32],
                    None => [
                        ((x * 255) / w.max(1)) as u8 ^ shift,
                        green,
                        shift.wrapping_add((x + y) as u8),
                    ],
                };
                px.copy_from_slice(&rgb);
            }
        }
    }
}

impl FrameSource for TestPattern {
    fn width(&self) -> u32 {
        self.width
    }
    fn height(&self) -> u32 {
        self.height
    }
    fn render(&mut self, sequence: u64, _capture_time_ns: u64, out: &mut [u8]) -> anyhow::Result<()> {
        anyhow::ensure!(
            out.len() == (self.stride() * self.height) as usize,
            "frame buffer holds {} bytes, the pattern needs {}",
            out.len(),
            self.stride() * self.height
        );
        self.fill(sequence, out);
        Ok(())
    }
}

/// What a camera on the vehicle would see over the scenario's world, rendered from the
/// pose given before each frame (the vehicle state at the capture time).
pub struct SyntheticCamera {
    world: World,
    camera: Camera,
    width: u32,
    height: u32,
    pose: Option<Pose>,
}

impl SyntheticCamera {
    pub fn new(scenario: &Scenario, width: u32, height: u32) -> Self {
        Self {
            world: World::new(scenario),
            camera: Camera::new(
                width,
                height,
                scenario.camera.hfov_deg,
                scenario.camera.mount_pitch_deg,
            ),
            width,
            height,
            pose: None,
        }
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }
}

impl FrameSource for SyntheticCamera {
    fn set_pose(&mut self, pose: Pose) {
        self.pose = Some(pose);
    }
    fn width(&self) -> u32 {
        self.width
    }
    fn height(&self) -> u32 {
        self.height
    }
    fn render(&mut self, _sequence: u64, _capture_time_ns: u64, out: &mut [u8]) -> anyhow::Result<()> {
        let pose = self.pose.ok_or_else(|| anyhow::anyhow!("no vehicle pose yet"))?;
        anyhow::ensure!(
            out.len() == (self.width * self.height * 3) as usize,
            "frame buffer holds {} bytes",
            out.len()
        );
        self.world.render(&self.camera, &pose, out);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::messages::pixel_checksum;

    #[test]
    fn pattern_is_deterministic_and_differs_per_frame() {
        let mut p = TestPattern::new(64, 48);
        let mut a = vec![0u8; 64 * 48 * 3];
        let mut b = vec![1u8; 64 * 48 * 3];
        p.render(5, 0, &mut a).unwrap();
        p.render(5, 99, &mut b).unwrap();
        assert_eq!(a, b);
        p.render(6, 0, &mut b).unwrap();
        assert_ne!(pixel_checksum(&a), pixel_checksum(&b));
    }

    #[test]
    fn frame_number_is_burnt_in() {
        let p = TestPattern::new(640, 480);
        let mut f = vec![0u8; 640 * 480 * 3];
        p.fill(0b101, &mut f);
        let block = 10;
        let pixel = |bit: usize| f[(bit * block) * 3];
        assert_eq!(pixel(63), 255);
        assert_eq!(pixel(62), 0);
        assert_eq!(pixel(61), 255);
        assert_eq!(pixel(0), 0);
    }

    #[test]
    fn wrong_buffer_size_is_refused() {
        let mut p = TestPattern::new(64, 48);
        let e = p.render(0, 0, &mut [0u8; 10]).unwrap_err();
        assert!(e.to_string().contains("10 bytes"), "{e}");
    }
}
