//! Distances and paths that stay inside the geofence.
//!
//! In a convex fence the straight segment is the shortest path. In a concave one, the
//! shortest path inside the polygon bends only at reflex vertices (a classic result), so
//! we precompute all-pairs shortest paths over the reflex vertices' visibility graph and
//! join the two end points to the vertices they see. Invariant: every path returned lies
//! inside the fence (boundary included) and no shorter path inside it exists, among those
//! that round each reflex corner at the fence's clearance (none: through the corner).
//!
//! A path through the corner itself puts the vehicle on the fence line, where a metre of
//! GNSS error is a breach: the planner builds its fence with its `fence_margin_m` as the
//! clearance, so bends sit that far from both sides of the corner.
//!
//! Exclusion zones (no-fly holes inside the fence, a team's "keep out") are more
//! obstacles of the same kind: their convex corners are where a path round them bends, so
//! they join the reflex corners in the visibility graph, and no path enters one.

use sar_interfaces::geo::{Point2, Polygon, segments_cross};

fn dist(a: Point2, b: Point2) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[derive(Debug, Clone)]
pub struct Fence {
    pub polygon: Polygon,
    /// Exclusion zones inside the polygon: no path enters one (its boundary is allowed).
    pub holes: Vec<Polygon>,
    convex: bool,
    /// Reflex vertices: the only places a shortest path inside the polygon bends.
    corners: Vec<Point2>,
    /// Where paths bend: each corner, moved `clearance` inside both its sides.
    nodes: Vec<Point2>,
    clearance: f64,
    /// All-pairs shortest distance between nodes, inside the polygon.
    node_dist: Vec<Vec<f64>>,
    /// Next hop for path reconstruction.
    next: Vec<Vec<usize>>,
}

impl Fence {
    /// Paths bend at the reflex corners themselves.
    pub fn new(polygon: Polygon) -> Self {
        Self::with_clearance(polygon, 0.0)
    }

    /// Paths bend `clearance_m` inside both sides of each reflex corner (at the corner
    /// itself where the notch is too narrow for that).
    pub fn with_clearance(polygon: Polygon, clearance_m: f64) -> Self {
        Self::with_holes(polygon, Vec::new(), clearance_m)
    }

    /// As [`Fence::with_clearance`], with exclusion zones `holes` inside `polygon` (each
    /// a simple ring, apart from each other: see [`check_holes`]).
    pub fn with_holes(polygon: Polygon, holes: Vec<Polygon>, clearance_m: f64) -> Self {
        let v = &polygon.vertices;
        let n = v.len();
        let orientation = polygon.area().signum();
        let inward = |a: Point2, b: Point2| inward_normal(a, b, orientation);
        let reflex: Vec<usize> = (0..n)
            .filter(|&i| turn(v[(i + n - 1) % n], v[i], v[(i + 1) % n]) * orientation < -1e-9)
            .collect();
        // Each bend: a corner and the unit normals, into the free space, of its two sides.
        let mut bends: Vec<(Point2, Point2, Point2)> = reflex
            .iter()
            .map(|&i| {
                let (a, b, c) = (v[(i + n - 1) % n], v[i], v[(i + 1) % n]);
                (b, inward(a, b), inward(b, c))
            })
            .collect();
        // A hole's convex corners stick out into the free space: paths bend round them,
        // on the side away from the hole.
        for h in &holes {
            let (hv, m) = (&h.vertices, h.vertices.len());
            // Away from the hole: the normal into a ring of the other orientation.
            let hole_orientation = h.area().signum();
            let outward = |a: Point2, b: Point2| inward_normal(a, b, -hole_orientation);
            for i in 0..m {
                let (a, b, c) = (hv[(i + m - 1) % m], hv[i], hv[(i + 1) % m]);
                if turn(a, b, c) * hole_orientation > 1e-9 {
                    bends.push((b, outward(a, b), outward(b, c)));
                }
            }
        }
        let corners: Vec<Point2> = bends.iter().map(|b| b.0).collect();
        let mut fence = Fence {
            polygon,
            holes,
            convex: corners.is_empty(),
            corners,
            nodes: vec![],
            clearance: clearance_m.max(0.0),
            node_dist: vec![],
            next: vec![],
        };
        fence.nodes = bends
            .iter()
            .map(|&(b, n1, n2)| {
                // The point `clearance_m` from both sides' lines: p·n1 = p·n2 = clearance.
                let k = clearance_m / (1.0 + n1[0] * n2[0] + n1[1] * n2[1]).max(0.1);
                let p = [b[0] + k * (n1[0] + n2[0]), b[1] + k * (n1[1] + n2[1])];
                if clearance_m > 0.0
                    && fence.contains(p)
                    && fence.distance_to_boundary(p) >= 0.99 * clearance_m
                {
                    p
                } else {
                    b
                }
            })
            .collect();
        let k = fence.nodes.len();
        let mut d = vec![vec![f64::INFINITY; k]; k];
        let mut next = vec![vec![usize::MAX; k]; k];
        for i in 0..k {
            d[i][i] = 0.0;
            next[i][i] = i;
            for j in 0..k {
                if i != j && fence.clear_view(fence.nodes[i], fence.nodes[j]) {
                    d[i][j] = dist(fence.nodes[i], fence.nodes[j]);
                    next[i][j] = j;
                }
            }
        }
        for m in 0..k {
            for i in 0..k {
                for j in 0..k {
                    if d[i][m] + d[m][j] < d[i][j] {
                        d[i][j] = d[i][m] + d[m][j];
                        next[i][j] = next[i][m];
                    }
                }
            }
        }
        fence.node_dist = d;
        fence.next = next;
        fence
    }

    pub fn is_convex(&self) -> bool {
        self.convex
    }

    /// Inside the polygon (boundary included) and in no exclusion zone (its boundary is
    /// outside it).
    pub fn contains(&self, p: Point2) -> bool {
        self.polygon.contains(p) && !self.holes.iter().any(|h| in_hole(h, p))
    }

    /// Distance from `p` to the nearest edge of the polygon or of an exclusion zone.
    pub fn distance_to_boundary(&self, p: Point2) -> f64 {
        self.holes
            .iter()
            .map(|h| h.distance_to_boundary(p))
            .fold(self.polygon.distance_to_boundary(p), f64::min)
    }

    /// Whether the segment a–b lies inside the polygon and outside every exclusion zone
    /// (touching a boundary is fine).
    pub fn visible(&self, a: Point2, b: Point2) -> bool {
        let v = &self.polygon.vertices;
        let n = v.len();
        if (0..n).any(|i| segments_cross(a, b, v[i], v[(i + 1) % n])) {
            return false;
        }
        // No proper crossing: the segment may still run outside through vertices or along
        // a notch; sample it.
        const SAMPLES: usize = 16;
        let inside = (1..SAMPLES).all(|k| {
            let t = k as f64 / SAMPLES as f64;
            self.polygon
                .contains([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])])
        });
        inside && self.holes.iter().all(|h| clear_of_hole(h, a, b))
    }

    /// Whether the segment a–b is a path: inside the fence and, in its course, no nearer
    /// a reflex corner than the clearance (or than where it starts or ends).
    fn clear_view(&self, a: Point2, b: Point2) -> bool {
        self.visible(a, b)
            && self.corners.iter().all(|&c| {
                let d = sar_interfaces::geo::point_segment_distance(c, a, b);
                d >= 0.99 * self.clearance.min(dist(a, c)).min(dist(b, c))
            })
    }

    /// Length of the shortest path from a to b inside the fence (both inside).
    pub fn distance(&self, a: Point2, b: Point2) -> f64 {
        if self.convex || self.clear_view(a, b) {
            return dist(a, b);
        }
        match self.via_nodes(a, b) {
            Some((d, _, _)) => d,
            None if self.visible(a, b) => dist(a, b),
            None => f64::INFINITY,
        }
    }

    fn via_nodes(&self, a: Point2, b: Point2) -> Option<(f64, usize, usize)> {
        let from_a: Vec<(usize, f64)> = (0..self.nodes.len())
            .filter(|&i| self.clear_view(a, self.nodes[i]))
            .map(|i| (i, dist(a, self.nodes[i])))
            .collect();
        let to_b: Vec<(usize, f64)> = (0..self.nodes.len())
            .filter(|&j| self.clear_view(self.nodes[j], b))
            .map(|j| (j, dist(self.nodes[j], b)))
            .collect();
        let mut best: Option<(f64, usize, usize)> = None;
        for &(i, da) in &from_a {
            for &(j, db) in &to_b {
                let total = da + self.node_dist[i][j] + db;
                if best.is_none_or(|(d, _, _)| total < d) {
                    best = Some((total, i, j));
                }
            }
        }
        best
    }

    /// The shortest path from a to b inside the fence, end points included.
    pub fn path(&self, a: Point2, b: Point2) -> Vec<Point2> {
        if self.convex || self.clear_view(a, b) {
            return vec![a, b];
        }
        let Some((_, i, j)) = self.via_nodes(a, b) else {
            return vec![a, b];
        };
        let mut out = vec![a, self.nodes[i]];
        let mut k = i;
        while k != j {
            k = self.next[k][j];
            out.push(self.nodes[k]);
        }
        out.push(b);
        out
    }
}

/// The unit normal of the side from a to b into a ring of `orientation` (the sign of its
/// area).
fn inward_normal(a: Point2, b: Point2, orientation: f64) -> Point2 {
    let l = dist(a, b).max(1e-12);
    [-orientation * (b[1] - a[1]) / l, orientation * (b[0] - a[0]) / l]
}

/// How the path a, b, c turns at b: positive anticlockwise (in (north, east)).
fn turn(a: Point2, b: Point2, c: Point2) -> f64 {
    (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
}

/// In the hole's interior (its boundary, within a millimetre, is not).
fn in_hole(hole: &Polygon, p: Point2) -> bool {
    hole.contains(p) && hole.distance_to_boundary(p) >= 1e-3
}

/// Whether the segment a–b keeps out of the hole's interior: it crosses no edge, and
/// between any two of its ends and the vertices it passes through it is outside (with no
/// proper crossing, those are the only places it can go in or out). Exact, not sampled:
/// a diagonal from corner to corner crosses no edge but runs inside.
fn clear_of_hole(hole: &Polygon, a: Point2, b: Point2) -> bool {
    let v = &hole.vertices;
    let n = v.len();
    if (0..n).any(|i| segments_cross(a, b, v[i], v[(i + 1) % n])) {
        return false;
    }
    let ab = [b[0] - a[0], b[1] - a[1]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    let at = |t: f64| [a[0] + t * ab[0], a[1] + t * ab[1]];
    let mut ts = vec![0.0, 1.0];
    if len2 > 0.0 {
        for &p in v {
            let t = ((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2;
            if (0.0..=1.0).contains(&t) && dist(at(t), p) < 1e-3 {
                ts.push(t);
            }
        }
    }
    ts.sort_by(f64::total_cmp);
    ts.windows(2).all(|w| !in_hole(hole, at(0.5 * (w[0] + w[1]))))
}

/// Whether `holes` fit `polygon` as exclusion zones: each a simple ring with some area,
/// inside the polygon, none crossing or inside another. Named by index.
pub fn check_holes(polygon: &Polygon, holes: &[Polygon]) -> Result<(), String> {
    for (i, h) in holes.iter().enumerate() {
        h.validate().map_err(|e| format!("exclusion zone {i}: {e}"))?;
        if let Some(p) = h.vertices.iter().find(|p| !polygon.contains(**p)) {
            return Err(format!(
                "exclusion zone {i}: its vertex ({:.1}, {:.1}) is outside the fence",
                p[0], p[1]
            ));
        }
        for (j, g) in holes.iter().enumerate().take(i) {
            let (hv, gv) = (&h.vertices, &g.vertices);
            let crossing = (0..hv.len()).any(|a| {
                (0..gv.len())
                    .any(|b| segments_cross(hv[a], hv[(a + 1) % hv.len()], gv[b], gv[(b + 1) % gv.len()]))
            });
            if crossing || in_hole(g, hv[0]) || in_hole(h, gv[0]) {
                return Err(format!("exclusion zones {j} and {i} overlap: draw them as one"));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An L: the north-east quadrant (5..10, 5..10) is cut out.
    pub fn ell() -> Polygon {
        Polygon::new(vec![
            [0.0, 0.0],
            [0.0, 10.0],
            [5.0, 10.0],
            [5.0, 5.0],
            [10.0, 5.0],
            [10.0, 0.0],
        ])
    }

    /// A 10 m square with a 4 m square hole in the middle.
    fn holed() -> Fence {
        Fence::with_holes(
            Polygon::new(vec![[0.0, 0.0], [0.0, 10.0], [10.0, 10.0], [10.0, 0.0]]),
            vec![Polygon::new(vec![[3.0, 3.0], [3.0, 7.0], [7.0, 7.0], [7.0, 3.0]])],
            0.0,
        )
    }

    #[test]
    fn a_path_goes_round_an_exclusion_zone_by_its_corner_never_through_it() {
        let f = holed();
        assert!(!f.is_convex());
        assert!(!f.contains([5.0, 5.0]) && f.contains([3.0, 5.0]) && f.contains([1.0, 1.0]));
        // Straight across the hole: refused; round it: by the nearer corner.
        let (a, b) = ([5.0, 1.0], [5.0, 9.0]);
        assert!(!f.visible(a, b));
        let p = f.path(a, b);
        assert_eq!(p.len(), 4, "{p:?}");
        assert!(p[1] == [3.0, 3.0] || p[1] == [7.0, 3.0], "{p:?}");
        let expected = 2.0 * 2f64.hypot(2.0) + 4.0;
        assert!((f.distance(a, b) - expected).abs() < 1e-9, "{}", f.distance(a, b));
        for w in p.windows(2) {
            assert!(f.visible(w[0], w[1]), "{w:?}");
        }
        // A diagonal from corner to corner crosses no edge but runs inside: not a path.
        assert!(!f.visible([3.0, 3.0], [7.0, 7.0]));
        // Along a side of the hole is fine.
        assert!(f.visible([3.0, 1.0], [3.0, 9.0]));
        // With a clearance, the bends sit that far off both sides' lines of the hole's
        // corners (a square corner's point is then √2 from the corner itself).
        let c = Fence::with_holes(f.polygon.clone(), f.holes.clone(), 1.0);
        let p = c.path(a, b);
        assert_eq!(p.len(), 4, "{p:?}");
        for q in &p[1..p.len() - 1] {
            assert!(
                (c.distance_to_boundary(*q) - 2f64.sqrt()).abs() < 1e-6,
                "{q:?} in {p:?}"
            );
        }
        for w in p.windows(2) {
            assert!(c.visible(w[0], w[1]), "{w:?}");
        }
    }

    #[test]
    fn exclusion_zones_outside_the_fence_or_overlapping_are_refused() {
        let f = holed();
        assert_eq!(check_holes(&f.polygon, &f.holes), Ok(()));
        let out = Polygon::new(vec![[8.0, 8.0], [8.0, 12.0], [9.0, 12.0], [9.0, 8.0]]);
        assert!(
            check_holes(&f.polygon, &[out])
                .unwrap_err()
                .contains("outside the fence")
        );
        let other = Polygon::new(vec![[5.0, 5.0], [5.0, 8.0], [8.0, 8.0], [8.0, 5.0]]);
        let e = check_holes(&f.polygon, &[f.holes[0].clone(), other]).unwrap_err();
        assert!(e.contains("overlap"), "{e}");
        let inner = Polygon::new(vec![[4.0, 4.0], [4.0, 5.0], [5.0, 5.0], [5.0, 4.0]]);
        let e = check_holes(&f.polygon, &[f.holes[0].clone(), inner]).unwrap_err();
        assert!(e.contains("overlap"), "{e}");
    }

    #[test]
    fn convex_distance_is_straight() {
        let f = Fence::new(Polygon::new(vec![
            [0.0, 0.0],
            [0.0, 10.0],
            [10.0, 10.0],
            [10.0, 0.0],
        ]));
        assert!(f.is_convex());
        assert_eq!(f.distance([1.0, 1.0], [4.0, 5.0]), 5.0);
    }

    #[test]
    fn concave_path_bends_round_the_reflex_corner() {
        let f = Fence::new(ell());
        assert!(!f.is_convex());
        // From the east arm to the north arm the straight line crosses the notch.
        let (a, b) = ([9.0, 2.0], [2.0, 9.0]);
        assert!(!f.visible(a, b));
        let p = f.path(a, b);
        assert_eq!(p, vec![a, [5.0, 5.0], b]);
        let expected = dist(a, [5.0, 5.0]) + dist([5.0, 5.0], b);
        assert!((f.distance(a, b) - expected).abs() < 1e-9);
        for w in p.windows(2) {
            assert!(f.visible(w[0], w[1]));
        }
    }

    #[test]
    fn with_a_clearance_the_path_rounds_the_corner_that_far_inside() {
        let f = Fence::with_clearance(ell(), 1.0);
        let (a, b) = ([9.0, 2.0], [2.0, 9.0]);
        let p = f.path(a, b);
        assert_eq!(p.len(), 3, "{p:?}");
        // One metre inside both sides of the notch's corner (5, 5).
        assert!(dist(p[1], [4.0, 4.0]) < 1e-9, "{p:?}");
        assert!((f.polygon.distance_to_boundary(p[1]) - 2f64.sqrt()).abs() < 1e-9);
        assert!(f.distance(a, b) > Fence::new(ell()).distance(a, b));
        for w in p.windows(2) {
            assert!(f.visible(w[0], w[1]));
        }
        // A clearance the notch has no room for falls back to the corner.
        let tight = Fence::with_clearance(ell(), 6.0);
        assert_eq!(tight.path(a, b)[1], [5.0, 5.0]);
    }
}
