//! The synthetic world the `synthetic` frame source renders: procedural ground (grass,
//! soil, rock, roads, trees and their shadows) and the scenario's victims seen from above
//! (lying or standing, varied clothing, some partly under a tree). Everything is a pure
//! function of the ground point and the scenario seed, so a frame is the same on every
//! machine and in every replay.
//!
//! Invariant: `colour_at` never allocates; it is called once per pixel.

use std::sync::OnceLock;

use sar_interfaces::optics::{Camera, Pose};
use sar_interfaces::scenario::{Scenario, Victim};

type Rgb = [f32; 3];

fn hash(x: i64, y: i64, seed: u64) -> u64 {
    // SplitMix64 over the lattice point: cheap, well mixed, deterministic.
    let mut z = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn unit(h: u64) -> f32 {
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Smooth value noise in [0, 1] with features about `scale` metres across.
fn noise(n: f64, e: f64, scale: f64, seed: u64) -> f32 {
    let (x, y) = (n / scale, e / scale);
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (i, j) = (x0 as i64, y0 as i64);
    let v00 = unit(hash(i, j, seed));
    let v10 = unit(hash(i + 1, j, seed));
    let v01 = unit(hash(i, j + 1, seed));
    let v11 = unit(hash(i + 1, j + 1, seed));
    let a = v00 + (v10 - v00) * sx;
    let b = v01 + (v11 - v01) * sx;
    a + (b - a) * sy
}

fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[derive(Debug, Clone)]
struct Tree {
    n: f64,
    e: f64,
    radius: f64,
}

#[derive(Debug, Clone)]
struct Road {
    /// A point on the road's centre line and its direction (unit).
    n: f64,
    e: f64,
    dn: f64,
    de: f64,
    half_width: f64,
}

/// A victim with its colours.
#[derive(Debug, Clone)]
struct Body {
    v: Victim,
    top: Rgb,
    trousers: Rgb,
    skin: Rgb,
}

/// Share of a victim that must show (not under a canopy) for it to count as seeable.
pub const MIN_VISIBLE: f64 = 0.5;

/// Trees by grid cell, so a pixel looks only at the few trees that can touch it.
#[derive(Debug, Clone)]
struct TreeGrid {
    origin: [f64; 2],
    cell: f64,
    cols: usize,
    rows: usize,
    cells: Vec<Vec<u32>>,
    /// How far beyond its radius a tree touches the ground (its shadow).
    reach: f64,
}

impl TreeGrid {
    fn new(trees: &[Tree], lo: [f64; 2], hi: [f64; 2], reach: f64) -> Self {
        let cell = 8.0;
        let origin = [lo[0] - reach, lo[1] - reach];
        let rows = (((hi[0] - lo[0]) + 2.0 * reach) / cell).ceil() as usize + 1;
        let cols = (((hi[1] - lo[1]) + 2.0 * reach) / cell).ceil() as usize + 1;
        let mut cells = vec![Vec::new(); rows * cols];
        for (k, t) in trees.iter().enumerate() {
            let r = t.radius + reach;
            let (r0, r1) = (
                ((t.n - r - origin[0]) / cell).floor(),
                ((t.n + r - origin[0]) / cell).floor(),
            );
            let (c0, c1) = (
                ((t.e - r - origin[1]) / cell).floor(),
                ((t.e + r - origin[1]) / cell).floor(),
            );
            for row in (r0.max(0.0) as usize)..=(r1.max(0.0) as usize).min(rows - 1) {
                for col in (c0.max(0.0) as usize)..=(c1.max(0.0) as usize).min(cols - 1) {
                    cells[row * cols + col].push(k as u32);
                }
            }
        }
        Self {
            origin,
            cell,
            cols,
            rows,
            cells,
            reach,
        }
    }

    fn at(&self, n: f64, e: f64) -> &[u32] {
        let row = ((n - self.origin[0]) / self.cell).floor();
        let col = ((e - self.origin[1]) / self.cell).floor();
        if row < 0.0 || col < 0.0 || row as usize >= self.rows || col as usize >= self.cols {
            return &[];
        }
        &self.cells[row as usize * self.cols + col as usize]
    }
}

/// How a world looks beyond its layout: ground and canopy colours, the sun, the clothes.
/// `Look::default()` is what the simulator renders (its frames, and so the mission digests,
/// depend on it); training sets draw a random one per image (`Look::random`) so the
/// detector learns people rather than this renderer's palette.
#[derive(Debug, Clone, PartialEq)]
pub struct Look {
    /// Colour gains of the ground (grass, soil, rock, road) and of the canopies.
    pub ground_gain: Rgb,
    pub canopy_gain: Rgb,
    /// Where shadows fall: (north, east) offset per metre of height (sun azimuth and
    /// elevation), and how dark they are (1 = no shadow).
    pub shadow: [f64; 2],
    pub shadow_darkness: f32,
    /// Clothes in any colour rather than the eight of the default palette.
    pub random_clothes: bool,
}

impl Default for Look {
    fn default() -> Self {
        Self {
            ground_gain: [1.0, 1.0, 1.0],
            canopy_gain: [1.0, 1.0, 1.0],
            shadow: [0.35, 0.25],
            shadow_darkness: 0.55,
            random_clothes: false,
        }
    }
}

impl Look {
    /// A random look: dry, lush or muddy ground, any sun azimuth with elevations from
    /// 20 to 75 degrees, light or deep shadows, clothes in any colour.
    pub fn random(rng: &mut impl rand::Rng) -> Self {
        let mut gain = |lo: f32, hi: f32| -> Rgb {
            let base = rng.random_range(lo..hi);
            [0, 1, 2].map(|_| base * rng.random_range(0.8f32..1.25))
        };
        let (ground_gain, canopy_gain) = (gain(0.7, 1.4), gain(0.6, 1.4));
        let azimuth = rng.random_range(0.0..std::f64::consts::TAU);
        let elevation = rng.random_range(20f64..75.0).to_radians();
        let reach = 1.0 / elevation.tan();
        Self {
            ground_gain,
            canopy_gain,
            shadow: [reach * azimuth.cos(), reach * azimuth.sin()],
            shadow_darkness: rng.random_range(0.35..0.85),
            random_clothes: true,
        }
    }
}

pub struct World {
    seed: u64,
    trees: Vec<Tree>,
    grid: TreeGrid,
    roads: Vec<Road>,
    bodies: Vec<Body>,
    look: Look,
}

const CLOTHES: [Rgb; 8] = [
    [0.85, 0.10, 0.10],
    [0.10, 0.25, 0.80],
    [0.95, 0.85, 0.15],
    [0.90, 0.90, 0.90],
    [0.15, 0.15, 0.15],
    [0.95, 0.45, 0.05],
    [0.45, 0.10, 0.55],
    [0.20, 0.55, 0.30],
];

impl World {
    pub fn new(scenario: &Scenario) -> Self {
        Self::with_look(scenario, Look::default())
    }

    /// The scenario's world (same trees, roads, victims) with another look.
    pub fn with_look(scenario: &Scenario, look: Look) -> Self {
        let seed = scenario.seed.wrapping_mul(0x2545_F491_4F6C_DD1D);
        let (lo, hi) = scenario.fence().bounds();
        let pad = 60.0;
        let r = |k: u64, salt: u64| unit(hash(k as i64, salt as i64, seed)) as f64;
        let area = (hi[0] - lo[0] + 2.0 * pad) * (hi[1] - lo[1] + 2.0 * pad);
        let tree_count = (area / 900.0) as u64;
        let victims = scenario.victims();
        let mut trees: Vec<Tree> = (0..tree_count)
            .map(|k| Tree {
                n: lo[0] - pad + r(k, 1) * (hi[0] - lo[0] + 2.0 * pad),
                e: lo[1] - pad + r(k, 2) * (hi[1] - lo[1] + 2.0 * pad),
                radius: 2.0 + 3.0 * r(k, 3),
            })
            .collect();
        // A few victims lie partly under a tree: the detector must cope with occlusion.
        for (k, v) in victims.iter().enumerate() {
            if r(k as u64, 9) < 0.2 {
                let a = r(k as u64, 10) * std::f64::consts::TAU;
                trees.push(Tree {
                    n: v.position[0] + 2.2 * a.cos(),
                    e: v.position[1] + 2.2 * a.sin(),
                    radius: 2.0,
                });
            }
        }
        let roads = (0..2)
            .map(|k| {
                let a = r(k, 20) * std::f64::consts::PI;
                Road {
                    n: lo[0] + r(k, 21) * (hi[0] - lo[0]),
                    e: lo[1] + r(k, 22) * (hi[1] - lo[1]),
                    dn: a.cos(),
                    de: a.sin(),
                    half_width: 2.5 + 1.5 * r(k, 23),
                }
            })
            .collect();
        let bodies = victims
            .into_iter()
            .enumerate()
            .map(|(k, v)| {
                let pick = |salt| {
                    let h = hash(k as i64, salt, seed);
                    if look.random_clothes {
                        [unit(h), unit(h.rotate_left(21)), unit(h.rotate_left(42))]
                    } else {
                        CLOTHES[(h % CLOTHES.len() as u64) as usize]
                    }
                };
                let tone = r(k as u64, 30) as f32;
                Body {
                    v,
                    top: pick(31),
                    trousers: pick(32),
                    skin: mix([0.95, 0.78, 0.62], [0.40, 0.26, 0.16], tone),
                }
            })
            .collect();
        // A canopy reaches its radius; its shadow 6 m further along the sun.
        let shadow_reach = 6.0 * look.shadow[0].hypot(look.shadow[1]);
        let grid = TreeGrid::new(
            &trees,
            [lo[0] - pad, lo[1] - pad],
            [hi[0] + pad, hi[1] + pad],
            shadow_reach.max(4.0),
        );
        Self {
            seed,
            trees,
            grid,
            roads,
            bodies,
            look,
        }
    }

    fn ground(&self, n: f64, e: f64) -> Rgb {
        let s = self.seed;
        let grass = mix([0.22, 0.42, 0.14], [0.38, 0.52, 0.20], noise(n, e, 7.0, s));
        let detail = noise(n, e, 0.7, s ^ 1) - 0.5;
        let mut c = grass;
        let soil = noise(n, e, 35.0, s ^ 2);
        if soil > 0.62 {
            c = mix(
                c,
                mix([0.45, 0.33, 0.20], [0.55, 0.42, 0.28], noise(n, e, 3.0, s ^ 3)),
                ((soil - 0.62) * 8.0).min(1.0),
            );
        }
        let rock = noise(n, e, 18.0, s ^ 4);
        if rock > 0.78 {
            c = mix(c, [0.55, 0.55, 0.52], ((rock - 0.78) * 10.0).min(1.0));
        }
        for road in &self.roads {
            let (dn, de) = (n - road.n, e - road.e);
            let off = (dn * road.de - de * road.dn).abs();
            if off < road.half_width + 0.5 {
                let edge = ((road.half_width + 0.5 - off) * 2.0).min(1.0) as f32;
                c = mix(c, [0.33, 0.33, 0.35], edge);
            }
        }
        let k = 1.0 + detail * 0.25;
        let g = self.look.ground_gain;
        [c[0] * k * g[0], c[1] * k * g[1], c[2] * k * g[2]]
    }

    /// Tree canopy (`Some(colour)`) or the darkening of its shadow at (n, e).
    fn trees_at(&self, n: f64, e: f64) -> (Option<Rgb>, f32) {
        let mut shade = 1.0f32;
        for &k in self.grid.at(n, e) {
            let t = &self.trees[k as usize];
            let (dn, de) = (n - t.n, e - t.e);
            let reach = t.radius + self.grid.reach;
            if dn.abs() > reach || de.abs() > reach {
                continue;
            }
            let d = dn.hypot(de);
            if d < t.radius * (0.85 + 0.15 * noise(n, e, 0.8, self.seed ^ 7) as f64) {
                let leaf = mix(
                    [0.08, 0.25, 0.08],
                    [0.18, 0.38, 0.12],
                    noise(n, e, 0.5, self.seed ^ 8),
                );
                let g = self.look.canopy_gain;
                return (Some([leaf[0] * g[0], leaf[1] * g[1], leaf[2] * g[2]]), 1.0);
            }
            let (sn, se) = (dn - self.look.shadow[0] * 6.0, de - self.look.shadow[1] * 6.0);
            if sn.hypot(se) < t.radius {
                shade = shade.min(self.look.shadow_darkness);
            }
        }
        (None, shade)
    }

    /// A person's colour at (n, e), if the point is on one.
    fn body_at(&self, n: f64, e: f64) -> Option<(Rgb, bool)> {
        for b in &self.bodies {
            let (dn, de) = (n - b.v.position[0], e - b.v.position[1]);
            let reach = 1.3 + self.look.shadow[0].abs().max(self.look.shadow[1].abs());
            if dn.abs() > reach || de.abs() > reach {
                continue;
            }
            let (s, c) = b.v.heading_rad.sin_cos();
            // Along and across the body.
            let along = dn * c + de * s;
            let across = -dn * s + de * c;
            if b.v.lying {
                if along.abs() <= 0.9 && across.abs() <= 0.25 {
                    let colour = if along > 0.68 {
                        b.skin
                    } else if along > -0.05 {
                        b.top
                    } else {
                        b.trousers
                    };
                    let head = along > 0.68 && across.abs() <= 0.12;
                    return Some((if head || along <= 0.68 { colour } else { b.top }, false));
                }
            } else {
                // From above: head and shoulders, and the shadow cast along the ground.
                let r = along.hypot(across);
                if r <= 0.12 {
                    return Some((b.skin, false));
                }
                if along.abs() <= 0.15 && across.abs() <= 0.28 {
                    return Some((b.top, false));
                }
                let (sn, se) = (dn - self.look.shadow[0], de - self.look.shadow[1]);
                if sn.hypot(se) <= 0.35 {
                    return Some(([0.0, 0.0, 0.0], true));
                }
            }
        }
        None
    }

    /// How much of a victim a camera above can see: the share of its body outline not
    /// under a tree canopy. Canopies are drawn on the ground plane, so this does not depend
    /// on the view. Labels and tests count a victim only when at least half of it shows,
    /// as an annotator would.
    pub fn visible_fraction(&self, v: &Victim) -> f64 {
        // 9 x 9 points over the outline: lying 1.8 m x 0.5 m, standing the shoulders.
        let (s, c) = v.heading_rad.sin_cos();
        let (len, wid) = if v.lying { (0.9, 0.25) } else { (0.15, 0.28) };
        let steps = 8;
        let (mut seen, mut all) = (0, 0);
        for i in 0..=steps {
            for j in 0..=steps {
                let along = len * (2.0 * i as f64 / steps as f64 - 1.0);
                let across = wid * (2.0 * j as f64 / steps as f64 - 1.0);
                let (n, e) = (
                    v.position[0] + along * c - across * s,
                    v.position[1] + along * s + across * c,
                );
                all += 1;
                seen += self.trees_at(n, e).0.is_none() as u32;
            }
        }
        seen as f64 / all as f64
    }

    /// The colour of the ground scene at (north, east).
    pub fn colour_at(&self, n: f64, e: f64) -> Rgb {
        let (canopy, shade) = self.trees_at(n, e);
        if let Some(c) = canopy {
            return c;
        }
        let ground = self.ground(n, e);
        let c = match self.body_at(n, e) {
            Some((_, true)) => {
                let d = self.look.shadow_darkness - 0.05;
                [ground[0] * d, ground[1] * d, ground[2] * d]
            }
            Some((c, false)) => c,
            None => ground,
        };
        [c[0] * shade, c[1] * shade, c[2] * shade]
    }

    /// Renders what `cam` sees from `pose` into `out` (RGB8, `cam.width * 3` a row): one
    /// ray per pixel onto flat ground; sky above the horizon.
    ///
    /// The rows are split in bands, one per core, rendered at once: every pixel is a pure
    /// function of its ray, so the frame is the same byte for byte as rendered in one band
    /// (the camera's frame was most of a lock-step mission's wall clock, on one core).
    pub fn render(&self, cam: &Camera, pose: &Pose, out: &mut [u8]) {
        // Asked once a process: on Linux it reads the cgroup's CPU quota from files.
        static CORES: OnceLock<usize> = OnceLock::new();
        let cores = *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        self.render_in_bands(cam, pose, out, cores);
    }

    /// As [`World::render`] in at most `bands` bands (never more bands than rows).
    fn render_in_bands(&self, cam: &Camera, pose: &Pose, out: &mut [u8], bands: usize) {
        let row_bytes = cam.width as usize * 3;
        let rows = out.len() / row_bytes.max(1);
        if bands <= 1 || rows <= 1 || row_bytes == 0 {
            return self.render_rows(cam, pose, 0, out);
        }
        let band_rows = rows.div_ceil(bands).max(1);
        std::thread::scope(|s| {
            let mut rest = out.chunks_mut(band_rows * row_bytes).enumerate();
            let first = rest.next();
            for (i, band) in rest {
                s.spawn(move || self.render_rows(cam, pose, i * band_rows, band));
            }
            // The first band on this thread: one thread fewer to start per frame.
            if let Some((_, band)) = first {
                self.render_rows(cam, pose, 0, band);
            }
        });
    }

    /// Renders the rows from `first_row` on into `out` (whole rows).
    fn render_rows(&self, cam: &Camera, pose: &Pose, first_row: usize, out: &mut [u8]) {
        let w = cam.width as usize;
        for (row_index, row) in out.chunks_exact_mut(w * 3).enumerate() {
            let y = first_row + row_index;
            for (x, px) in row.chunks_exact_mut(3).enumerate() {
                let d = cam.ray(pose, x as f64 + 0.5, y as f64 + 0.5);
                let rgb = if d.z <= 1e-6 {
                    [0.55, 0.70, 0.90]
                } else {
                    let t = -pose.position.z / d.z;
                    self.colour_at(pose.position.x + d.x * t, pose.position.y + d.y * t)
                };
                for k in 0..3 {
                    px[k] = (rgb[k].clamp(0.0, 1.0) * 255.0) as u8;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};
    use sar_interfaces::optics::victim_box;

    fn scenario() -> Scenario {
        Scenario::paper_default()
    }

    #[test]
    fn rendering_is_deterministic_and_shows_victims_where_the_labels_say() {
        let s = scenario();
        let world = World::new(&s);
        let cam = Camera::new(640, 480, 69.0, -90.0);
        let v = &s.victims()[0];
        let pose = Pose {
            position: Vector3::new(v.position[0] + 3.0, v.position[1] - 2.0, -40.0),
            attitude: UnitQuaternion::from_euler_angles(0.02, -0.03, 0.7),
        };
        let mut a = vec![0u8; 640 * 480 * 3];
        let mut b = vec![1u8; 640 * 480 * 3];
        world.render(&cam, &pose, &mut a);
        world.render(&cam, &pose, &mut b);
        assert_eq!(a, b);
        // In bands, as on any number of cores (one that does not divide the rows too),
        // the frame is the one rendered in one.
        for bands in [1, 2, 7] {
            let mut c = vec![2u8; 640 * 480 * 3];
            world.render_in_bands(&cam, &pose, &mut c, bands);
            assert!(c == a, "{bands} bands render another frame");
        }
        // More bands than rows, or no rows at all, is one band (no empty chunk).
        let mut one_row = vec![0u8; 640 * 3];
        world.render_in_bands(&cam, &pose, &mut one_row, 4);
        assert_eq!(one_row[..], a[..640 * 3]);
        world.render_in_bands(&cam, &pose, &mut [], 4);
        // The victim's box differs from the same box rendered with no victim there.
        let (bx, _) = victim_box(&cam, &pose, v).expect("victim in view");
        let mut no_victims = scenario();
        no_victims.victims.count = 0;
        no_victims.victims.at.clear();
        let empty = World::new(&no_victims);
        let mut c = vec![0u8; 640 * 480 * 3];
        empty.render(&cam, &pose, &mut c);
        let (x1, y1, x2, y2) = (
            bx.x1 as usize,
            bx.y1 as usize,
            bx.x2 as usize + 1,
            bx.y2 as usize + 1,
        );
        let changed = (y1..y2)
            .flat_map(|y| (x1..x2).map(move |x| (y * 640 + x) * 3))
            .filter(|&i| a[i..i + 3] != c[i..i + 3])
            .count();
        assert!(changed > 20, "only {changed} pixels of the victim differ");
    }

    #[test]
    fn victims_under_a_canopy_are_not_visible() {
        let s = scenario();
        let world = World::new(&s);
        let victims = s.victims();
        let fractions: Vec<f64> = victims.iter().map(|v| world.visible_fraction(v)).collect();
        assert!(fractions.iter().all(|f| (0.0..=1.0).contains(f)));
        assert!(
            fractions.iter().filter(|f| **f == 1.0).count() > victims.len() / 2,
            "{fractions:?}"
        );
        // A canopy right over a victim hides it; the renderer shows leaves there too.
        let mut world = world;
        let v = victims[0];
        world.trees.push(Tree {
            n: v.position[0],
            e: v.position[1],
            radius: 3.0,
        });
        world.grid = TreeGrid::new(&world.trees, [-100.0, -100.0], [700.0, 700.0], 4.0);
        assert_eq!(world.visible_fraction(&v), 0.0);
        assert!(world.trees_at(v.position[0], v.position[1]).0.is_some());
    }

    #[test]
    fn the_ground_is_varied() {
        let world = World::new(&scenario());
        let samples: Vec<Rgb> = (0..400)
            .map(|k| world.colour_at((k / 20) as f64 * 13.0, (k % 20) as f64 * 17.0))
            .collect();
        let mean: f32 = samples.iter().map(|c| c[1]).sum::<f32>() / samples.len() as f32;
        let var: f32 = samples.iter().map(|c| (c[1] - mean).powi(2)).sum::<f32>() / samples.len() as f32;
        assert!(var.sqrt() > 0.03, "green channel spread {}", var.sqrt());
    }
}
