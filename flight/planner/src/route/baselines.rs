//! The baselines: nearest neighbour, and the paper's LIG (Algorithm 1) as written.

use super::{Instance, Router};

pub struct NearestNeighbour;

impl Router for NearestNeighbour {
    fn name(&self) -> &'static str {
        "nn"
    }
    fn route(&mut self, inst: &Instance) -> Vec<usize> {
        nearest_neighbour(inst, inst.start())
    }
}

pub(super) fn nearest_neighbour(inst: &Instance, from: usize) -> Vec<usize> {
    let mut left: Vec<usize> = (0..inst.len()).collect();
    let mut order = Vec::with_capacity(inst.len());
    let mut cur = from;
    while !left.is_empty() {
        let (k, _) = left
            .iter()
            .enumerate()
            .min_by(|a, b| inst.dist(cur, *a.1).total_cmp(&inst.dist(cur, *b.1)))
            .unwrap();
        cur = left.swap_remove(k);
        order.push(cur);
    }
    order
}

/// The paper's Algorithm 1, service part: from the vehicle's position Q take the K
/// nearest pending points (a pure nearest-neighbour scan: sorted by distance to Q), fly
/// them in that order, then repeat from where the batch ended.
pub struct Lig {
    pub k: usize,
}

impl Default for Lig {
    fn default() -> Self {
        Self { k: 3 }
    }
}

impl Lig {
    /// One batch: the `k` nearest of `pending` to `q`, nearest first.
    pub fn batch(inst: &Instance, q: usize, pending: &[usize], k: usize) -> Vec<usize> {
        let mut by_distance: Vec<usize> = pending.to_vec();
        by_distance.sort_by(|&a, &b| inst.dist(q, a).total_cmp(&inst.dist(q, b)).then(a.cmp(&b)));
        by_distance.truncate(k);
        by_distance
    }
}

impl Router for Lig {
    fn name(&self) -> &'static str {
        "lig"
    }
    fn route(&mut self, inst: &Instance) -> Vec<usize> {
        let mut pending: Vec<usize> = (0..inst.len()).collect();
        let mut order = Vec::with_capacity(inst.len());
        let mut q = inst.start();
        while !pending.is_empty() {
            let batch = Self::batch(inst, q, &pending, self.k);
            for b in batch {
                pending.retain(|&p| p != b);
                order.push(b);
                q = b;
            }
        }
        order
    }
}
