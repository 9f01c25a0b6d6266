//! `sar-camera dataset`: rendered frames with YOLO labels from the renderer's ground truth,
//! for training and evaluating the detector. Poses are drawn over the scenario's fence
//! (most near a victim, some anywhere), altitude 25-55 m, any heading, a few degrees of
//! tilt, as a sweeping multicopter sees the ground.
//!
//! Layout (Ultralytics): `DIR/images/NNNNNN.png`, `DIR/labels/NNNNNN.txt` with one
//! `class cx cy w h` line (normalised) per victim fully in view, and `DIR/data.yaml`.

use crate::world::World;
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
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
) -> anyhow::Result<(usize, usize)> {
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
        let name = format!("{i:06}");
        let file = std::fs::File::create(dir.join("images").join(format!("{name}.png")))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()?.write_image_data(&pixels)?;
        let mut labels = std::fs::File::create(dir.join("labels").join(format!("{name}.txt")))?;
        for v in &victims {
            if let Some((b, class)) = victim_box(&cam, &pose, v) {
                let (w, h) = (width as f32, height as f32);
                writeln!(
                    labels,
                    "{class} {:.6} {:.6} {:.6} {:.6}",
                    (b.x1 + b.x2) / 2.0 / w,
                    (b.y1 + b.y2) / 2.0 / h,
                    (b.x2 - b.x1) / w,
                    (b.y2 - b.y1) / h
                )?;
                labels_total += 1;
            }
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
        let (images, labels) = export(&Scenario::paper_default(), &dir, 6, 320, 240, 3).unwrap();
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
}
