//! The lawn-mower sweep over the geofence.
//!
//! Leg spacing comes from the camera footprint: `2 h tan(hfov / 2) (1 - overlap)`. Legs
//! run along the fence's longest edge (or a given angle), spaced evenly so that no point
//! is farther than half a spacing from a sweep line; each line is cut by the polygon into
//! the intervals inside it (several in a concave fence), boustrophedon order, and
//! consecutive legs are joined by the shortest path inside the fence. Invariant: every
//! waypoint and every segment between consecutive waypoints is inside the fence.

use crate::fence::Fence;
use sar_interfaces::geo::Point2;
use sar_interfaces::scenario::Scenario;

#[derive(Debug, Clone, PartialEq)]
pub struct CoverageParams {
    pub altitude_m: f64,
    pub hfov_deg: f64,
    pub side_overlap: f64,
    /// Transect direction, radians from north towards east; `None`: the longest edge.
    pub angle_rad: Option<f64>,
    /// Legs stop this far short of the fence at their ends, m.
    pub margin_m: f64,
}

impl CoverageParams {
    /// The sweep `scenario`'s vehicle flies (its altitude and camera), legs `margin_m` short
    /// of the fence, along its longest edge.
    pub fn of(scenario: &Scenario, margin_m: f64) -> Self {
        Self {
            altitude_m: scenario.flight.altitude_m,
            hfov_deg: scenario.camera.hfov_deg,
            side_overlap: scenario.camera.side_overlap,
            angle_rad: None,
            margin_m,
        }
    }

    /// Width of the ground strip the camera sees at `altitude_m`.
    pub fn footprint_m(&self) -> f64 {
        2.0 * self.altitude_m * (self.hfov_deg.to_radians() / 2.0).tan()
    }

    pub fn spacing_m(&self) -> f64 {
        self.footprint_m() * (1.0 - self.side_overlap)
    }
}

/// A planned sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct LawnMower {
    /// Points to fly through, in order.
    pub waypoints: Vec<Point2>,
    /// The legs (sweep lines inside the fence), in flying order.
    pub legs: Vec<(Point2, Point2)>,
    pub spacing_m: f64,
    pub angle_rad: f64,
}

impl LawnMower {
    /// Total length of the waypoint path, m.
    pub fn length(&self) -> f64 {
        self.waypoints
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .sum()
    }
}

fn rotate(p: Point2, angle: f64) -> Point2 {
    // (north, east) into (u along the transect, v across it).
    let (s, c) = angle.sin_cos();
    [p[0] * c + p[1] * s, -p[0] * s + p[1] * c]
}

fn unrotate(p: Point2, angle: f64) -> Point2 {
    let (s, c) = angle.sin_cos();
    [p[0] * c - p[1] * s, p[0] * s + p[1] * c]
}

/// Direction of the polygon's longest edge, radians from north towards east.
pub fn longest_edge_angle(vertices: &[Point2]) -> f64 {
    let n = vertices.len();
    (0..n)
        .map(|i| (vertices[i], vertices[(i + 1) % n]))
        .max_by(|(a, b), (c, d)| {
            let l1 = (b[0] - a[0]).hypot(b[1] - a[1]);
            let l2 = (d[0] - c[0]).hypot(d[1] - c[1]);
            l1.total_cmp(&l2)
        })
        .map(|(a, b)| (b[1] - a[1]).atan2(b[0] - a[0]).rem_euclid(std::f64::consts::PI))
        .unwrap_or(0.0)
}

/// Intervals of the line v = `v` inside the rotated polygon, as sorted (u0, u1) pairs.
fn intervals(rot: &[Point2], v: f64) -> Vec<(f64, f64)> {
    let n = rot.len();
    let mut us: Vec<f64> = (0..n)
        .filter_map(|i| {
            let (a, b) = (rot[i], rot[(i + 1) % n]);
            // Half-open rule so a vertex on the line counts once.
            if (a[1] <= v && b[1] > v) || (b[1] <= v && a[1] > v) {
                Some(a[0] + (v - a[1]) / (b[1] - a[1]) * (b[0] - a[0]))
            } else {
                None
            }
        })
        .collect();
    us.sort_by(f64::total_cmp);
    us.chunks_exact(2).map(|c| (c[0], c[1])).collect()
}

/// The parts two sorted lists of disjoint intervals share; an end of `a` that `b` matches
/// to rounding is kept as `a` has it (a rectangle's rows stay exactly as without `b`).
fn intersect(a: &[(f64, f64)], b: &[(f64, f64)]) -> Vec<(f64, f64)> {
    const ROUNDING: f64 = 1e-9;
    let (mut i, mut j, mut out) = (0, 0, Vec::new());
    while i < a.len() && j < b.len() {
        let lo = if a[i].0 >= b[j].0 - ROUNDING {
            a[i].0
        } else {
            b[j].0
        };
        let hi = if a[i].1 <= b[j].1 + ROUNDING {
            a[i].1
        } else {
            b[j].1
        };
        if hi > lo {
            out.push((lo, hi));
        }
        if a[i].1 < b[j].1 {
            i += 1;
        } else {
            j += 1;
        }
    }
    out
}

/// The parts of `a` outside every interval of `b` (both sorted, disjoint).
fn subtract(a: &[(f64, f64)], b: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for &(mut lo, hi) in a {
        for &(b0, b1) in b {
            if b1 <= lo || b0 >= hi {
                continue;
            }
            if b0 > lo {
                out.push((lo, b0));
            }
            lo = lo.max(b1);
        }
        if hi > lo {
            out.push((lo, hi));
        }
    }
    out
}

/// Intervals of the line v = `v` inside the rotated fence `rot` and outside the rotated
/// exclusion zones `holes`.
fn free_intervals(rot: &[Point2], holes: &[Vec<Point2>], v: f64) -> Vec<(f64, f64)> {
    holes
        .iter()
        .fold(intervals(rot, v), |free, h| subtract(&free, &intervals(h, v)))
}

/// The sweep of `fence`, starting at the end nearest `start`: legs round its exclusion
/// zones as round its sides.
pub fn lawn_mower(fence: &Fence, params: &CoverageParams, start: Point2) -> LawnMower {
    let angle = params
        .angle_rad
        .unwrap_or_else(|| longest_edge_angle(&fence.polygon.vertices));
    let rot: Vec<Point2> = fence.polygon.vertices.iter().map(|p| rotate(*p, angle)).collect();
    let rot_holes: Vec<Vec<Point2>> = fence
        .holes
        .iter()
        .map(|h| h.vertices.iter().map(|p| rotate(*p, angle)).collect())
        .collect();
    let (vmin, vmax) = rot
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[1]), hi.max(p[1]))
        });
    let spacing = params.spacing_m();
    let lines = (((vmax - vmin) / spacing).ceil() as usize).max(1);
    let step = (vmax - vmin) / lines as f64;
    // A row is kept `margin_m` from sides across it (the ends) and from sides along it: it
    // runs only where the scan lines `margin_m` either side of it are inside too (a row
    // passing a notch's edge would otherwise skim the fence line).
    let across = params.margin_m.min(step / 2.0 - 1e-6).max(0.0);
    let mut rows: Vec<Vec<(f64, f64)>> = (0..lines)
        .map(|k| {
            let v = vmin + (k as f64 + 0.5) * step;
            let here = free_intervals(&rot, &rot_holes, v);
            let near = intersect(
                &free_intervals(&rot, &rot_holes, v - across),
                &free_intervals(&rot, &rot_holes, v + across),
            );
            intersect(&here, &near)
                .into_iter()
                .filter(|(u0, u1)| u1 > u0)
                .map(|(u0, u1)| {
                    let m = params.margin_m.min((u1 - u0) / 2.0);
                    (u0 + m, u1 - m)
                })
                .collect()
        })
        .collect();
    let vs: Vec<f64> = (0..lines).map(|k| vmin + (k as f64 + 0.5) * step).collect();

    // Four ways to start (near or far row, west or east end); take the one nearest start.
    let start_rot = rotate(start, angle);
    let mut best: Option<(f64, bool, bool)> = None;
    for from_top in [false, true] {
        for reversed_first in [false, true] {
            let row = if from_top { rows.len() - 1 } else { 0 };
            let Some(&(u0, u1)) = (if reversed_first {
                rows[row].last()
            } else {
                rows[row].first()
            }) else {
                continue;
            };
            let p = [if reversed_first { u1 } else { u0 }, vs[row]];
            let d = (p[0] - start_rot[0]).hypot(p[1] - start_rot[1]);
            if best.is_none_or(|(bd, _, _)| d < bd) {
                best = Some((d, from_top, reversed_first));
            }
        }
    }
    let (_, from_top, mut reversed) = best.unwrap_or((0.0, false, false));
    let mut order: Vec<usize> = (0..rows.len()).collect();
    if from_top {
        order.reverse();
    }
    let mut legs_rot = Vec::new();
    for &r in &order {
        let row = std::mem::take(&mut rows[r]);
        let v = vs[r];
        let mut segs: Vec<(Point2, Point2)> = row.into_iter().map(|(u0, u1)| ([u0, v], [u1, v])).collect();
        if reversed {
            segs.reverse();
            for s in &mut segs {
                *s = (s.1, s.0);
            }
        }
        legs_rot.extend(segs);
        reversed = !reversed;
    }
    let legs: Vec<(Point2, Point2)> = legs_rot
        .iter()
        .map(|(a, b)| (unrotate(*a, angle), unrotate(*b, angle)))
        .collect();
    let mut waypoints: Vec<Point2> = Vec::new();
    for (k, (a, b)) in legs.iter().enumerate() {
        if let Some(&last) = waypoints.last() {
            let path = fence.path(last, *a);
            waypoints.extend_from_slice(&path[1..path.len() - 1]);
        }
        waypoints.push(*a);
        if (a[0] - b[0]).hypot(a[1] - b[1]) > 1e-6 {
            waypoints.push(*b);
        }
        // Boustrophedon joins neighbouring legs on alternate sides; on the other side the
        // fence between their ends is only seen if that side is square to the legs. When it
        // is slanted, run along it and back, so no point between the legs is farther than
        // half a spacing from the path.
        if k >= 1 {
            let prev_start = legs[k - 1].0;
            let side = [prev_start[0] - b[0], prev_start[1] - b[1]];
            let leg = [b[0] - a[0], b[1] - a[1]];
            let (ls, ll) = (side[0].hypot(side[1]), leg[0].hypot(leg[1]));
            let slant = if ls > 1e-6 && ll > 1e-6 {
                (side[0] * leg[0] + side[1] * leg[1]).abs() / (ls * ll)
            } else {
                0.0
            };
            if slant > 0.02 && ls < 3.0 * spacing && fence.visible(*b, prev_start) {
                waypoints.push(prev_start);
                waypoints.push(*b);
            }
        }
    }
    // Points of the fence that the legs may leave uncovered: its corners and its sides,
    // sampled every eighth of a spacing (on a slanted side the legs' ends fall short).
    let mut exposed: Vec<Point2> = Vec::new();
    for v in std::iter::once(&fence.polygon)
        .chain(&fence.holes)
        .map(|p| &p.vertices)
    {
        for i in 0..v.len() {
            let (a, b) = (v[i], v[(i + 1) % v.len()]);
            let samples = (((b[0] - a[0]).hypot(b[1] - a[1])) / (spacing / 8.0))
                .ceil()
                .max(1.0) as usize;
            exposed.extend((0..samples).map(|k| {
                let t = k as f64 / samples as f64;
                [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
            }));
        }
    }
    add_spurs(
        fence,
        &mut waypoints,
        &exposed,
        spacing / 2.0 + params.margin_m,
        params.margin_m,
    );
    LawnMower {
        waypoints,
        legs,
        spacing_m: spacing,
        angle_rad: angle,
    }
}

/// A part of the fence that sticks out between two sweep lines (a skewed tip, a slanted
/// side between two leg ends) can be farther than half a spacing from every leg; fly out
/// toward it and back from the nearest point of the path, so it is seen too. The spur ends
/// `margin` short of the fence (the camera sees that far), never on the fence line.
fn add_spurs(fence: &Fence, waypoints: &mut Vec<Point2>, exposed: &[Point2], reach: f64, margin: f64) {
    use sar_interfaces::geo::point_segment_distance;
    for &corner in exposed {
        let nearest = waypoints
            .windows(2)
            .enumerate()
            .map(|(i, w)| (i, point_segment_distance(corner, w[0], w[1])))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        let Some((i, d)) = nearest else { continue };
        if d <= reach {
            continue;
        }
        let (a, b) = (waypoints[i], waypoints[i + 1]);
        let ab = [b[0] - a[0], b[1] - a[1]];
        let len2 = ab[0] * ab[0] + ab[1] * ab[1];
        let t = if len2 > 0.0 {
            (((corner[0] - a[0]) * ab[0] + (corner[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = [a[0] + t * ab[0], a[1] + t * ab[1]];
        let back = (q[0] - corner[0]).hypot(q[1] - corner[1]);
        if back <= margin || !fence.visible(q, corner) {
            continue;
        }
        let at = |s: f64| {
            [
                corner[0] + s * (q[0] - corner[0]),
                corner[1] + s * (q[1] - corner[1]),
            ]
        };
        let clear = |s: f64| fence.distance_to_boundary(at(s)) >= margin;
        // `margin` back along the spur, or further where it meets the fence slanted.
        let (mut lo, mut hi) = (margin / back, 1.0);
        if !clear(lo) {
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if clear(mid) { hi = mid } else { lo = mid }
            }
            lo = hi;
        }
        waypoints.splice(i + 1..i + 1, [q, at(lo), q]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::geo::{Polygon, point_segment_distance};

    fn params(margin: f64) -> CoverageParams {
        CoverageParams {
            altitude_m: 40.0,
            hfov_deg: 69.0,
            side_overlap: 0.2,
            angle_rad: None,
            margin_m: margin,
        }
    }

    fn check(poly: Polygon, margin: f64) -> LawnMower {
        check_with_holes(poly, vec![], margin)
    }

    /// The sweep of `poly` less `holes`: inside, `margin` clear of every side where the
    /// sides run along or across the legs, and every free point near the path.
    fn check_with_holes(poly: Polygon, holes: Vec<Polygon>, margin: f64) -> LawnMower {
        let fence = Fence::with_holes(poly.clone(), holes.clone(), margin);
        let lm = lawn_mower(&fence, &params(margin), [0.0, 0.0]);
        assert!(!lm.waypoints.is_empty());
        for p in &lm.waypoints {
            assert!(fence.contains(*p), "waypoint {p:?} outside");
        }
        // In a fence whose sides all run along or across the legs, nothing of the path
        // comes nearer the fence line than the margin (a slanted side takes a leg's end
        // `margin` along the leg, less square to the side).
        let square = std::iter::once(&poly).chain(&holes).all(|ring| {
            (0..ring.vertices.len()).all(|i| {
                let (a, b) = (ring.vertices[i], ring.vertices[(i + 1) % ring.vertices.len()]);
                (a[0] - b[0]).abs() < 1e-9 || (a[1] - b[1]).abs() < 1e-9
            })
        });
        if square {
            for w in lm.waypoints.windows(2) {
                for k in 0..=20 {
                    let t = k as f64 / 20.0;
                    let p = [
                        w[0][0] + t * (w[1][0] - w[0][0]),
                        w[0][1] + t * (w[1][1] - w[0][1]),
                    ];
                    assert!(
                        fence.distance_to_boundary(p) >= margin - 1e-6,
                        "{p:?} on {w:?} is {:.2} m from the fence (margin {margin})",
                        fence.distance_to_boundary(p)
                    );
                }
            }
        }
        for w in lm.waypoints.windows(2) {
            assert!(fence.visible(w[0], w[1]), "segment {w:?} leaves the fence");
        }
        // Every point of the polygon is within half a spacing (plus the end margin) of the path.
        let (lo, hi) = poly.bounds();
        let limit = lm.spacing_m / 2.0 + margin + 1e-6;
        let mut worst: f64 = 0.0;
        let mut worst_at = [0.0, 0.0];
        for i in 0..=80 {
            for j in 0..=80 {
                let p = [
                    lo[0] + (hi[0] - lo[0]) * i as f64 / 80.0,
                    lo[1] + (hi[1] - lo[1]) * j as f64 / 80.0,
                ];
                if !fence.contains(p) {
                    continue;
                }
                let d = lm
                    .waypoints
                    .windows(2)
                    .map(|w| point_segment_distance(p, w[0], w[1]))
                    .fold(f64::INFINITY, f64::min);
                if d > worst {
                    worst = d;
                    worst_at = p;
                }
            }
        }
        assert!(
            worst <= limit,
            "{worst_at:?} is {worst:.2} m from the sweep (limit {limit:.2}): {:?}",
            lm.waypoints
        );
        lm
    }

    #[test]
    fn exclusion_zones_are_swept_round_never_across() {
        let field = Polygon::new(vec![[0.0, 0.0], [0.0, 600.0], [400.0, 600.0], [400.0, 0.0]]);
        // A pond square to the legs, and a slanted lake (a diamond) with a corner on a leg's
        // line, where a corner-to-corner chord crosses no edge.
        let pond = Polygon::new(vec![
            [100.0, 100.0],
            [100.0, 200.0],
            [180.0, 200.0],
            [180.0, 100.0],
        ]);
        let lake = Polygon::new(vec![
            [300.0, 400.0],
            [250.0, 450.0],
            [300.0, 500.0],
            [350.0, 450.0],
        ]);
        let holed = check_with_holes(field.clone(), vec![pond.clone(), lake.clone()], 2.0);
        let whole = check(field, 2.0);
        // Rows through the zones split in two: more legs, and none inside a zone.
        assert!(
            holed.legs.len() > whole.legs.len(),
            "{} against {}",
            holed.legs.len(),
            whole.legs.len()
        );
        for (a, b) in &holed.legs {
            let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
            for z in [&pond, &lake] {
                assert!(
                    !z.contains(mid) || z.distance_to_boundary(mid) < 1e-3,
                    "leg {a:?}-{b:?}"
                );
            }
        }
    }

    #[test]
    fn spacing_comes_from_the_footprint() {
        let p = params(0.0);
        assert!((p.footprint_m() - 2.0 * 40.0 * 34.5f64.to_radians().tan()).abs() < 1e-9);
        assert!((p.spacing_m() - 0.8 * p.footprint_m()).abs() < 1e-9);
    }

    #[test]
    fn the_paper_box_is_swept_along_its_long_side() {
        let lm = check(
            Polygon::new(vec![[0.0, 0.0], [0.0, 600.0], [400.0, 600.0], [400.0, 0.0]]),
            0.0,
        );
        assert!(
            (lm.angle_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-9,
            "legs run east"
        );
        let lines = (400.0 / lm.spacing_m).ceil() as usize;
        assert_eq!(lm.legs.len(), lines);
        assert!(
            lm.waypoints[0][0] < lm.spacing_m && lm.waypoints[0][1].abs() < 1e-6,
            "starts near home: {:?}",
            lm.waypoints[0]
        );
    }

    #[test]
    fn a_convex_slanted_fence_is_covered() {
        check(
            Polygon::new(vec![[0.0, 0.0], [50.0, 300.0], [260.0, 380.0], [330.0, 90.0]]),
            0.0,
        );
        check(
            Polygon::new(vec![[0.0, 0.0], [50.0, 300.0], [260.0, 380.0], [330.0, 90.0]]),
            3.0,
        );
    }

    #[test]
    fn a_concave_fence_is_covered_without_leaving_it() {
        // A U: two arms north, with the gap between them outside the fence.
        let u = Polygon::new(vec![
            [0.0, 0.0],
            [0.0, 300.0],
            [250.0, 300.0],
            [250.0, 200.0],
            [60.0, 200.0],
            [60.0, 100.0],
            [250.0, 100.0],
            [250.0, 0.0],
        ]);
        let lm = check(u.clone(), 0.0);
        assert!(lm.legs.len() > 6);
        check(u, 3.0);
        let ell = Polygon::new(vec![
            [0.0, 0.0],
            [0.0, 400.0],
            [200.0, 400.0],
            [200.0, 150.0],
            [400.0, 150.0],
            [400.0, 0.0],
        ]);
        check(ell, 2.0);
        // The benchmark's L (`sar bench mission`, generated 1): its notch's edges fell
        // between two rows, and a spur flew to the fence line itself.
        let generated = Polygon::new(vec![
            [-20.0, -20.0],
            [246.0, -20.0],
            [246.0, 299.5],
            [113.0, 299.5],
            [113.0, 619.0],
            [-20.0, 619.0],
        ]);
        check(generated, 2.0);
    }
}
