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

use sar_interfaces::geo::{Point2, Polygon, segments_cross};

fn dist(a: Point2, b: Point2) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[derive(Debug, Clone)]
pub struct Fence {
    pub polygon: Polygon,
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
        let v = &polygon.vertices;
        let n = v.len();
        let orientation = polygon.area().signum();
        // The inward unit normal of the side from a to b.
        let inward = |a: Point2, b: Point2| {
            let l = dist(a, b).max(1e-12);
            [-orientation * (b[1] - a[1]) / l, orientation * (b[0] - a[0]) / l]
        };
        let reflex: Vec<usize> = (0..n)
            .filter(|&i| {
                let (a, b, c) = (v[(i + n - 1) % n], v[i], v[(i + 1) % n]);
                let cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]);
                cross * orientation < -1e-9
            })
            .collect();
        let corners: Vec<Point2> = reflex.iter().map(|&i| v[i]).collect();
        let nodes: Vec<Point2> = reflex
            .iter()
            .map(|&i| {
                let (a, b, c) = (v[(i + n - 1) % n], v[i], v[(i + 1) % n]);
                let (n1, n2) = (inward(a, b), inward(b, c));
                // The point `clearance_m` from both sides' lines: p·n1 = p·n2 = clearance.
                let k = clearance_m / (1.0 + n1[0] * n2[0] + n1[1] * n2[1]).max(0.1);
                let p = [b[0] + k * (n1[0] + n2[0]), b[1] + k * (n1[1] + n2[1])];
                if clearance_m > 0.0
                    && polygon.contains(p)
                    && polygon.distance_to_boundary(p) >= 0.99 * clearance_m
                {
                    p
                } else {
                    b
                }
            })
            .collect();
        let convex = corners.is_empty();
        let mut fence = Fence {
            polygon,
            convex,
            corners,
            nodes,
            clearance: clearance_m.max(0.0),
            node_dist: vec![],
            next: vec![],
        };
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

    pub fn contains(&self, p: Point2) -> bool {
        self.polygon.contains(p)
    }

    /// Whether the segment a–b lies inside the polygon (touching the boundary is fine).
    pub fn visible(&self, a: Point2, b: Point2) -> bool {
        let v = &self.polygon.vertices;
        let n = v.len();
        if (0..n).any(|i| segments_cross(a, b, v[i], v[(i + 1) % n])) {
            return false;
        }
        // No proper crossing: the segment may still run outside through vertices or along
        // a notch; sample it.
        const SAMPLES: usize = 16;
        (1..SAMPLES).all(|k| {
            let t = k as f64 / SAMPLES as f64;
            self.polygon
                .contains([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])])
        })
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
