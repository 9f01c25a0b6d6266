//! Routers: given the vehicle position, the pending ROIs and the sweep resume point, the
//! order to visit the ROIs in (an open path from the vehicle, ending at the resume point
//! when there is one).
//!
//! - [`NearestNeighbour`]: always the closest next.
//! - [`Lig`]: the paper's Algorithm 1 — batches of the K = 3 nearest to the vehicle, by a
//!   pure nearest-neighbour scan, visited in that order, then the next batch.
//! - [`HeldKarp`]: exact dynamic programme, for checking (up to 13 points).
//! - [`BestKnown`]: a long iterated local search (many restarts of 2-opt + Or-opt with
//!   double-bridge kicks); the benchmark's reference, labelled "best known".
//! - [`Insertion`]: incremental — new ROIs are put in by cheapest insertion into the current
//!   route, gone ones taken out, then 2-opt and Or-opt with neighbour lists and a fixed
//!   number of kicks (a count, not a clock, so replays are bit-exact). Why this method:
//!   insertion keeps most of the last route, so a replan costs about one local search
//!   near the change; the kicks close most of the rest of the gap to optimal within the
//!   latency budget (figures in the README).
//!
//! Invariant: every router returns a permutation of the pending indices (no ROI skipped
//! or repeated).

use sar_interfaces::geo::Point2;

/// One routing problem: distances between start (index n), the points (0..n) and the end
/// (index n + 1, present or not). Euclidean instances compute distances on the fly (for
/// a thousand points that beats an 8 MB matrix that misses the cache); others keep a
/// matrix of the metric given.
#[derive(Debug, Clone)]
pub struct Instance {
    n: usize,
    has_end: bool,
    coords: Vec<Point2>,
    matrix: Option<Vec<f64>>,
    stride: usize,
}

impl Instance {
    fn nodes(start: Point2, points: &[Point2], end: Option<Point2>) -> Vec<Point2> {
        let mut all: Vec<Point2> = points.to_vec();
        all.push(start);
        all.push(end.unwrap_or(start));
        all
    }

    /// Builds the instance with `metric` (e.g. the fence's inside distance).
    pub fn new(
        start: Point2,
        points: &[Point2],
        end: Option<Point2>,
        metric: &dyn Fn(Point2, Point2) -> f64,
    ) -> Self {
        let coords = Self::nodes(start, points, end);
        let stride = coords.len();
        let mut d = vec![0.0; stride * stride];
        for i in 0..stride {
            for j in i + 1..stride {
                let v = metric(coords[i], coords[j]);
                d[i * stride + j] = v;
                d[j * stride + i] = v;
            }
        }
        Self {
            n: points.len(),
            has_end: end.is_some(),
            coords,
            matrix: Some(d),
            stride,
        }
    }

    pub fn euclidean(start: Point2, points: &[Point2], end: Option<Point2>) -> Self {
        // A small matrix stays in cache and beats recomputing square roots in the hot
        // loops; past a few hundred points it would not.
        if points.len() <= 300 {
            return Self::new(start, points, end, &|a, b| {
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
            });
        }
        let coords = Self::nodes(start, points, end);
        Self {
            n: points.len(),
            has_end: end.is_some(),
            stride: coords.len(),
            coords,
            matrix: None,
        }
    }

    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    #[inline]
    pub fn dist(&self, a: usize, b: usize) -> f64 {
        match &self.matrix {
            Some(d) => d[a * self.stride + b],
            None => {
                let (p, q) = (self.coords[a], self.coords[b]);
                ((p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1])).sqrt()
            }
        }
    }

    pub fn start(&self) -> usize {
        self.n
    }

    fn end_cost(&self, last: usize) -> f64 {
        if self.has_end {
            self.dist(last, self.n + 1)
        } else {
            0.0
        }
    }

    /// Length of visiting `order` from the start (and on to the end, if any).
    pub fn length(&self, order: &[usize]) -> f64 {
        let mut prev = self.start();
        let mut total = 0.0;
        for &i in order {
            total += self.dist(prev, i);
            prev = i;
        }
        total + self.end_cost(prev)
    }
}

pub trait Router {
    fn name(&self) -> &'static str;
    /// The visiting order for `inst`, a permutation of 0..n.
    fn route(&mut self, inst: &Instance) -> Vec<usize>;
}

mod baselines;
mod insertion;
mod reference;
mod search;
#[cfg(test)]
mod tests;

pub use baselines::{Lig, NearestNeighbour};
pub use insertion::Insertion;
pub use reference::{BestKnown, HELD_KARP_MAX, HeldKarp};
pub use search::LocalSearch;
