//! `sar-camera dataset`: rendered frames with YOLO labels from the renderer's ground truth,
//! for training and evaluating the detector. Poses are drawn over the scenario's fence
//! (most near a victim, some anywhere), altitude 25-55 m, any heading, a few degrees of
//! tilt, as a sweeping multicopter sees the ground.
//!
//! With `crop = Some(s)` each image is an `s x s` tile of the frame at full resolution
//! (most around a victim): a detector trained on 320-px tiles sees victims at the size a
//! 640-px input shows them, for a quarter of the training time.
//!
//! Layout (Ultralytics): `DIR/images/NNNNNN.png`, `DIR/labels/NNNNNN.txt` with one
//! `class cx cy w h` line (normalised) per victim in view (in a tile: at least half of
//! its box, clipped) and not hidden under a tree (`World::visible_fraction`), and
//! `DIR/data.yaml`.

use crate::world::{MIN_VISIBLE, World};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use sar_interfaces::messages::BoundingBox;
use sar_interfaces::optics::{Camera, Pose, victim_box};
use sar_interfaces::scenario::Scenario;
use std::io::Write;
use std::path::Path;

pub const CLASS_NAMES: [&str; 2] = ["person_lying", "person_standing"];

/// Writes `n` labelled frames; returns (images, labels written).
pub fn export(
    scenario: &Scenario,
    dir: &Path,
    n: usize,
    width: u32,
    height: u32,
    seed: u64,
    crop: Option<u32>,
) -> anyhow::Result<(usize, usize)> {
    if let Some(c) = crop {
        anyhow::ensure!(
            c > 0 && c <= width && c <= height,
            "--crop {c}: a tile must fit the {width}x{height} frame"
        );
    }
    std::fs::create_dir_all(dir.join("images"))?;
    std::fs::create_dir_all(dir.join("labels"))?;
    let world = World::new(scenario);
    let cam = Camera::new(
        width,
        height,
        scenario.camera.hfov_deg,
        scenario.camera.mount_pitch_deg,
    );
    let victims = scenario.victims();
    // A victim hidden under a canopy is no label: nothing in the image shows it.
    let visible: Vec<bool> = victims
        .iter()
        .map(|v| world.visible_fraction(v) >= MIN_VISIBLE)
        .collect();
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
        let pose = Pose {
            position: Vector3::new(north, east, -rng.random_range(25.0..55.0)),
            attitude: UnitQuaternion::from_euler_angles(
                rng.random_range(-4f64..4.0).to_radians(),
                rng.random_range(-4f64..4.0).to_radians(),
                rng.random_range(0.0..std::f64::consts::TAU),
            ),
        };
        world.render(&cam, &pose, &mut pixels);
        let boxes: Vec<(BoundingBox, u32)> = victims
            .iter()
            .zip(&visible)
            .filter(|(_, seen)| **seen)
            .filter_map(|(v, _)| victim_box(&cam, &pose, v))
            .collect();
        let (x0, y0, w, h) = match crop {
            None => (0, 0, width, height),
            Some(c) => {
                // Around a victim in view (anywhere inside the tile) most of the time.
                let (x, y) = match boxes.get(rng.random_range(0..boxes.len().max(1))) {
                    Some((b, _)) if rng.random_bool(0.8) => {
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
        let file = std::fs::File::create(dir.join("images").join(format!("{name}.png")))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let row = width as usize * 3;
        let tile: Vec<u8> = (y0..y0 + h)
            .flat_map(|y| {
                let start = y as usize * row + x0 as usize * 3;
                pixels[start..start + w as usize * 3].iter().copied()
            })
            .collect();
        enc.write_header()?.write_image_data(&tile)?;
        let mut labels = std::fs::File::create(dir.join("labels").join(format!("{name}.txt")))?;
        for (b, class) in &boxes {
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
            labels_total += 1;
        }
        if (i + 1) % 50 == 0 {
            eprintln!("  {}/{n} frames, {labels_total} labels", i + 1);
        }
    }
    std::fs::write(
        dir.join("data.yaml"),
        format!(
            "# Rendered by sar-camera dataset from scenario {} (seed {seed})\npath: {}\ntrain: images\nval: images\nnames:\n  0: {}\n  1: {}\n",
            scenario.name,
            dir.canonicalize()?.display(),
            CLASS_NAMES[0],
            CLASS_NAMES[1]
        ),
    )?;
    Ok((n, labels_total))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_images_labels_and_a_data_file() {
        let dir = std::env::temp_dir().join(format!("sar-dataset-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (images, labels) = export(&Scenario::paper_default(), &dir, 6, 320, 240, 3, None).unwrap();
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
        let (_, labels) = export(&Scenario::paper_default(), &dir, 10, 640, 480, 5, Some(320)).unwrap();
        assert!(labels >= 5, "{labels} labels in 10 tiles");
        let png = std::fs::read(dir.join("images/000000.png")).unwrap();
        // IHDR: width and height, big-endian, at bytes 16..24.
        assert_eq!(&png[16..24], &[0, 0, 1, 64, 0, 0, 1, 64]);
        assert!(export(&Scenario::paper_default(), &dir, 1, 640, 480, 5, Some(481)).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
