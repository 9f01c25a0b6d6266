//! `sar dataset`: rendered frames with YOLO labels from the renderer's ground truth,
//! for training and evaluating the detector. Poses are drawn over the scenario's fence
//! (most near a victim, some anywhere), altitude 25-55 m, any heading, a few degrees of
//! tilt, as a sweeping multicopter sees the ground.
//!
//! With `crop = Some(s)` each image is an `s x s` tile of the frame at full resolution
//! (most around a victim): a detector trained on 320-px tiles sees victims at the size a
//! 640-px input shows them, for a quarter of the training time.
//!
//! With `varied` (training sets) every image has a random `Look` (ground and canopy
//! colours, sun azimuth and elevation, shadow depth, clothes in any colour), a pose from
//! 25 to 60 m with up to 15 degrees of pitch, and camera effects (exposure, white balance,
//! gamma, sensor noise, defocus and motion blur), so the detector cannot learn one palette.
//! Evaluation sets keep the simulator's look and a clean camera.
//!
//! Layout (Ultralytics): `DIR/images/NNNNNN.png`, `DIR/labels/NNNNNN.txt` with one
//! `class cx cy w h` line (normalised) per victim in view (in a tile: at least half of
//! its box, clipped) and not hidden under a tree (`World::visible_fraction`),
//! `DIR/meta/NNNNNN.txt` with `altitude_m visible_fraction` for each label line (the
//! evaluation's per-condition recall; Ultralytics reads only labels/), and `DIR/data.yaml`.

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use sar_interfaces::messages::BoundingBox;
use sar_interfaces::optics::{Camera, Pose, victim_box};
use sar_interfaces::scenario::Scenario;
use sar_sim_world::render::{Look, MIN_VISIBLE, World};
use std::io::Write;
use std::path::Path;

pub const CLASS_NAMES: [&str; 2] = ["person_lying", "person_standing"];

/// What to render: `n` frames of `width x height` (or `crop` tiles of them), poses drawn
/// from `seed`, and whether looks and camera effects vary (training) or not (evaluation).
#[derive(Debug, Clone)]
pub struct DatasetSpec {
    pub n: usize,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    pub crop: Option<u32>,
    pub varied: bool,
}

/// Writes `spec.n` labelled frames; returns (images, labels written).
pub fn export(scenario: &Scenario, dir: &Path, spec: &DatasetSpec) -> anyhow::Result<(usize, usize)> {
    let DatasetSpec {
        n,
        width,
        height,
        seed,
        crop,
        varied,
    } = *spec;
    if let Some(c) = crop {
        anyhow::ensure!(
            c > 0 && c <= width && c <= height,
            "--crop {c}: a tile must fit the {width}x{height} frame"
        );
    }
    std::fs::create_dir_all(dir.join("images"))?;
    std::fs::create_dir_all(dir.join("labels"))?;
    std::fs::create_dir_all(dir.join("meta"))?;
    let plain = World::new(scenario);
    let cam = Camera::new(
        width,
        height,
        scenario.camera.hfov_deg,
        scenario.camera.mount_pitch_deg,
    );
    let victims = scenario.victims();
    // A victim hidden under a canopy is no label: nothing in the image shows it.
    let visible: Vec<f64> = victims.iter().map(|v| plain.visible_fraction(v)).collect();
    let (lo, hi) = scenario.fence().bounds();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut pixels = vec![0u8; (width * height * 3) as usize];
    let mut labels_total = 0;
    for i in 0..n {
        let (north, east) = if !victims.is_empty() && rng.random_bool(0.75) {
            let v = &victims[rng.random_range(0..victims.len())];
            (
                v.position[0] + rng.random_range(-20.0..20.0),
                v.position[1] + rng.random_range(-20.0..20.0),
            )
        } else {
            (rng.random_range(lo[0]..hi[0]), rng.random_range(lo[1]..hi[1]))
        };
        let (altitude, tilt) = if varied {
            let tilt: f64 = if rng.random_bool(0.3) { 15.0 } else { 4.0 };
            (rng.random_range(25.0..60.0), tilt)
        } else {
            (rng.random_range(25.0..55.0), 4.0)
        };
        let pose = Pose {
            position: Vector3::new(north, east, -altitude),
            attitude: UnitQuaternion::from_euler_angles(
                rng.random_range(-4f64..4.0).to_radians(),
                rng.random_range(-tilt..tilt).to_radians(),
                rng.random_range(0.0..std::f64::consts::TAU),
            ),
        };
        if varied {
            // The layout (and so the labels) is the scenario's; only the look changes.
            World::with_look(scenario, Look::random(&mut rng)).render(&cam, &pose, &mut pixels);
            CameraEffects::random(&mut rng).apply(&mut pixels, width as usize, height as usize, &mut rng);
        } else {
            plain.render(&cam, &pose, &mut pixels);
        }
        let boxes: Vec<(BoundingBox, u32, f64)> = victims
            .iter()
            .zip(&visible)
            .filter(|(_, seen)| **seen >= MIN_VISIBLE)
            .filter_map(|(v, f)| victim_box(&cam, &pose, v).map(|(b, c)| (b, c, *f)))
            .collect();
        let (x0, y0, w, h) = match crop {
            None => (0, 0, width, height),
            Some(c) => {
                // Around a victim in view (anywhere inside the tile) most of the time.
                let (x, y) = match boxes.get(rng.random_range(0..boxes.len().max(1))) {
                    Some((b, _, _)) if rng.random_bool(0.8) => {
                        let (x_hi, y_hi) = (b.x1.floor() as i64, b.y1.floor() as i64);
                        let x_lo = (b.x2.ceil() as i64 - c as i64).min(x_hi);
                        let y_lo = (b.y2.ceil() as i64 - c as i64).min(y_hi);
                        (rng.random_range(x_lo..=x_hi), rng.random_range(y_lo..=y_hi))
                    }
                    _ => (
                        rng.random_range(0..=(width - c) as i64),
                        rng.random_range(0..=(height - c) as i64),
                    ),
                };
                (
                    x.clamp(0, (width - c) as i64) as u32,
                    y.clamp(0, (height - c) as i64) as u32,
                    c,
                    c,
                )
            }
        };
        let name = format!("{i:06}");
        let row = width as usize * 3;
        let tile: Vec<u8> = (y0..y0 + h)
            .flat_map(|y| {
                let start = y as usize * row + x0 as usize * 3;
                pixels[start..start + w as usize * 3].iter().copied()
            })
            .collect();
        write_png(&dir.join("images").join(format!("{name}.png")), w, h, &tile)?;
        let mut labels = std::fs::File::create(dir.join("labels").join(format!("{name}.txt")))?;
        // Beside each label line: the altitude and how much of the victim shows, for the
        // evaluation's per-condition recall (Ultralytics reads only labels/).
        let mut meta = std::fs::File::create(dir.join("meta").join(format!("{name}.txt")))?;
        for (b, class, fraction) in &boxes {
            let (x1, x2) = ((b.x1 - x0 as f32).max(0.0), (b.x2 - x0 as f32).min(w as f32));
            let (y1, y2) = ((b.y1 - y0 as f32).max(0.0), (b.y2 - y0 as f32).min(h as f32));
            let visible = (x2 - x1).max(0.0) * (y2 - y1).max(0.0);
            if visible < 0.5 * (b.x2 - b.x1) * (b.y2 - b.y1) {
                continue;
            }
            let (w, h) = (w as f32, h as f32);
            writeln!(
                labels,
                "{class} {:.6} {:.6} {:.6} {:.6}",
                (x1 + x2) / 2.0 / w,
                (y1 + y2) / 2.0 / h,
                (x2 - x1) / w,
                (y2 - y1) / h
            )?;
            writeln!(meta, "{altitude:.1} {fraction:.3}")?;
            labels_total += 1;
        }
        if (i + 1) % 50 == 0 {
            eprintln!("  {}/{n} frames, {labels_total} labels", i + 1);
        }
    }
    std::fs::write(
        dir.join("data.yaml"),
        format!(
            "# Rendered by sar dataset from scenario {} (seed {seed})\npath: {}\ntrain: images\nval: images\nnames:\n  0: {}\n  1: {}\n",
            scenario.name,
            dir.canonicalize()?.display(),
            CLASS_NAMES[0],
            CLASS_NAMES[1]
        ),
    )?;
    Ok((n, labels_total))
}

/// What a real sensor and lens do to a frame that the renderer does not: exposure, white
/// balance, gamma, read noise, defocus and motion blur (the vehicle moves during exposure).
#[derive(Debug, Clone)]
pub struct CameraEffects {
    pub gain: [f32; 3],
    pub gamma: f32,
    pub noise_sigma: f32,
    /// Box blur radius in pixels (0: sharp).
    pub defocus_px: usize,
    /// Motion blur: length in pixels and direction.
    pub motion_px: usize,
    pub motion_dir: (f32, f32),
}

impl CameraEffects {
    pub fn random(rng: &mut impl Rng) -> Self {
        let exposure = rng.random_range(0.6f32..1.5);
        let angle = rng.random_range(0.0..std::f32::consts::TAU);
        Self {
            gain: [0, 1, 2].map(|_| exposure * rng.random_range(0.85f32..1.15)),
            gamma: rng.random_range(0.8..1.25),
            noise_sigma: if rng.random_bool(0.6) {
                rng.random_range(0.0..10.0)
            } else {
                0.0
            },
            defocus_px: if rng.random_bool(0.25) { 1 } else { 0 },
            motion_px: if rng.random_bool(0.3) {
                rng.random_range(2..6)
            } else {
                0
            },
            motion_dir: (angle.cos(), angle.sin()),
        }
    }

    /// Applies the effects to an RGB8 frame in place.
    pub fn apply(&self, rgb: &mut [u8], width: usize, height: usize, rng: &mut impl Rng) {
        if self.defocus_px > 0 {
            let r = self.defocus_px as i64;
            let taps: Vec<(i64, i64)> = (-r..=r).flat_map(|dy| (-r..=r).map(move |dx| (dx, dy))).collect();
            blur(rgb, width, height, &taps);
        }
        if self.motion_px > 1 {
            let (dx, dy) = self.motion_dir;
            let half = self.motion_px as f32 / 2.0;
            let taps: Vec<(i64, i64)> = (0..self.motion_px)
                .map(|k| {
                    let t = k as f32 - half;
                    ((t * dx).round() as i64, (t * dy).round() as i64)
                })
                .collect();
            blur(rgb, width, height, &taps);
        }
        for px in rgb.chunks_exact_mut(3) {
            for (c, v) in px.iter_mut().enumerate() {
                let x = (*v as f32 / 255.0 * self.gain[c])
                    .clamp(0.0, 1.0)
                    .powf(self.gamma)
                    * 255.0;
                *v = (x + gaussian(rng, self.noise_sigma)).clamp(0.0, 255.0) as u8;
            }
        }
    }
}

/// A zero-mean Gaussian sample of standard deviation `sigma` (no draw for none).
fn gaussian(rng: &mut impl Rng, sigma: f32) -> f32 {
    if sigma <= 0.0 {
        return 0.0;
    }
    sigma * sar_interfaces::stats::standard_normal(rng) as f32
}

/// Averages each pixel over `taps` (offsets, clamped at the edges).
fn blur(rgb: &mut [u8], width: usize, height: usize, taps: &[(i64, i64)]) {
    let src = rgb.to_vec();
    let (w, h) = (width as i64, height as i64);
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0u32; 3];
            for (dx, dy) in taps {
                let (sx, sy) = ((x + dx).clamp(0, w - 1), (y + dy).clamp(0, h - 1));
                let i = ((sy * w + sx) * 3) as usize;
                for c in 0..3 {
                    sum[c] += src[i + c] as u32;
                }
            }
            let i = ((y * w + x) * 3) as usize;
            for c in 0..3 {
                rgb[i + c] = (sum[c] / taps.len() as u32) as u8;
            }
        }
    }
}

/// Writes `n` frames of the camera's test pattern with empty labels: negatives for
/// training, since a detector that fires on the pattern has learnt the renderer.
pub fn export_pattern(dir: &Path, n: usize, width: u32, height: u32, seed: u64) -> anyhow::Result<usize> {
    std::fs::create_dir_all(dir.join("images"))?;
    std::fs::create_dir_all(dir.join("labels"))?;
    let pattern = sar_camera::TestPattern::new(width, height);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut pixels = vec![0u8; (width * height * 3) as usize];
    for i in 0..n {
        pattern.fill(rng.random_range(0..100_000), &mut pixels);
        let name = format!("pattern-{i:06}");
        write_png(
            &dir.join("images").join(format!("{name}.png")),
            width,
            height,
            &pixels,
        )?;
        std::fs::write(dir.join("labels").join(format!("{name}.txt")), "")?;
    }
    Ok(n)
}

fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> anyhow::Result<()> {
    let file = std::fs::File::create(path)?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(rgb)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(n: usize, width: u32, height: u32, seed: u64, crop: Option<u32>) -> DatasetSpec {
        DatasetSpec {
            n,
            width,
            height,
            seed,
            crop,
            varied: false,
        }
    }

    #[test]
    fn varied_sets_keep_the_labels_and_change_the_look() {
        let base = std::env::temp_dir().join(format!("sar-dataset-varied-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let plain = spec(8, 320, 240, 9, None);
        let varied = DatasetSpec {
            varied: true,
            ..plain.clone()
        };
        let s = Scenario::paper_default();
        let (_, plain_labels) = export(&s, &base.join("plain"), &plain).unwrap();
        let (_, varied_labels) = export(&s, &base.join("varied"), &varied).unwrap();
        assert!(plain_labels > 0 && varied_labels > 0);
        // The renderer draws the same people in a varied look: every label is one of a
        // victim in view, and images differ from the plain ones.
        let a = std::fs::read(base.join("plain/images/000000.png")).unwrap();
        let b = std::fs::read(base.join("varied/images/000000.png")).unwrap();
        assert_ne!(a, b);
        let n = export_pattern(&base.join("pattern"), 3, 320, 240, 1).unwrap();
        assert_eq!(n, 3);
        assert_eq!(
            std::fs::read_to_string(base.join("pattern/labels/pattern-000002.txt")).unwrap(),
            ""
        );
        let _ = std::fs::remove_dir_all(&base);
    }

    #[test]
    fn camera_effects_blur_and_darken() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        // A single bright pixel spreads along the motion and dims with the exposure.
        let (w, h) = (9, 9);
        let mut rgb = vec![0u8; w * h * 3];
        rgb[(4 * w + 4) * 3..(4 * w + 4) * 3 + 3].copy_from_slice(&[255, 255, 255]);
        let fx = CameraEffects {
            gain: [0.5; 3],
            gamma: 1.0,
            noise_sigma: 0.0,
            defocus_px: 0,
            motion_px: 4,
            motion_dir: (1.0, 0.0),
        };
        fx.apply(&mut rgb, w, h, &mut rng);
        let row: Vec<u8> = (0..w).map(|x| rgb[(4 * w + x) * 3]).collect();
        assert_eq!(row.iter().filter(|v| **v > 0).count(), 4, "{row:?}");
        assert!(row.iter().all(|v| *v <= 32), "{row:?}");
    }

    #[test]
    fn writes_images_labels_and_a_data_file() {
        let dir = std::env::temp_dir().join(format!("sar-dataset-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (images, labels) = export(&Scenario::paper_default(), &dir, &spec(6, 320, 240, 3, None)).unwrap();
        assert_eq!(images, 6);
        assert!(labels >= 3, "most frames are near a victim: {labels} labels");
        let first = std::fs::read_to_string(dir.join("labels/000000.txt")).unwrap();
        for line in first.lines() {
            let f: Vec<f32> = line.split(' ').map(|x| x.parse().unwrap()).collect();
            assert!(f[0] == 0.0 || f[0] == 1.0);
            assert!(f[1..].iter().all(|v| (0.0..=1.0).contains(v)), "{line}");
        }
        let png = std::fs::read(dir.join("images/000000.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        assert!(
            std::fs::read_to_string(dir.join("data.yaml"))
                .unwrap()
                .contains("person_lying")
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn tiles_are_square_and_mostly_hold_a_victim() {
        let dir = std::env::temp_dir().join(format!("sar-dataset-crop-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (_, labels) = export(
            &Scenario::paper_default(),
            &dir,
            &spec(10, 640, 480, 5, Some(320)),
        )
        .unwrap();
        assert!(labels >= 5, "{labels} labels in 10 tiles");
        let png = std::fs::read(dir.join("images/000000.png")).unwrap();
        // IHDR: width and height, big-endian, at bytes 16..24.
        assert_eq!(&png[16..24], &[0, 0, 1, 64, 0, 0, 1, 64]);
        assert!(export(&Scenario::paper_default(), &dir, &spec(1, 640, 480, 5, Some(481))).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
