//! The routers used only to judge the others: the exact Held-Karp optimum (small
//! instances) and the benchmark's "best known" (a long iterated local search).

use super::baselines::nearest_neighbour;
use super::search::{LocalSearch, iterated};
use super::{Instance, Router};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Exact open-path optimum by dynamic programming over subsets.
pub struct HeldKarp;

pub const HELD_KARP_MAX: usize = 13;

impl Router for HeldKarp {
    fn name(&self) -> &'static str {
        "exact"
    }
    fn route(&mut self, inst: &Instance) -> Vec<usize> {
        let n = inst.len();
        assert!(
            n <= HELD_KARP_MAX,
            "Held-Karp is for at most {HELD_KARP_MAX} points, got {n}"
        );
        if n == 0 {
            return vec![];
        }
        let full = 1usize << n;
        let mut cost = vec![f64::INFINITY; full * n];
        let mut parent = vec![usize::MAX; full * n];
        for i in 0..n {
            cost[(1 << i) * n + i] = inst.dist(inst.start(), i);
        }
        for set in 1..full {
            for last in 0..n {
                if set & (1 << last) == 0 {
                    continue;
                }
                let c = cost[set * n + last];
                if !c.is_finite() {
                    continue;
                }
                for next in 0..n {
                    if set & (1 << next) != 0 {
                        continue;
                    }
                    let ns = set | (1 << next);
                    let nc = c + inst.dist(last, next);
                    if nc < cost[ns * n + next] {
                        cost[ns * n + next] = nc;
                        parent[ns * n + next] = last;
                    }
                }
            }
        }
        let set = full - 1;
        let mut last = (0..n)
            .min_by(|&a, &b| {
                (cost[set * n + a] + inst.end_cost(a)).total_cmp(&(cost[set * n + b] + inst.end_cost(b)))
            })
            .unwrap();
        let mut order = Vec::with_capacity(n);
        let mut s = set;
        loop {
            order.push(last);
            let p = parent[s * n + last];
            s &= !(1 << last);
            if p == usize::MAX {
                break;
            }
            last = p;
        }
        order.reverse();
        order
    }
}

/// The benchmark's reference: many restarts of a long iterated local search.
pub struct BestKnown {
    pub restarts: usize,
    pub kicks: usize,
    pub seed: u64,
}

impl Default for BestKnown {
    fn default() -> Self {
        Self {
            restarts: 8,
            kicks: 400,
            seed: 1,
        }
    }
}

impl Router for BestKnown {
    fn name(&self) -> &'static str {
        "reference"
    }
    fn route(&mut self, inst: &Instance) -> Vec<usize> {
        if inst.len() <= 9 {
            return HeldKarp.route(inst);
        }
        let ls = LocalSearch::new(inst);
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut best: Option<(f64, Vec<usize>)> = None;
        for r in 0..self.restarts {
            let mut order = if r == 0 {
                nearest_neighbour(inst, inst.start())
            } else {
                let mut o: Vec<usize> = (0..inst.len()).collect();
                for i in (1..o.len()).rev() {
                    o.swap(i, rng.random_range(0..=i));
                }
                o
            };
            let l = iterated(inst, &ls, &mut order, self.kicks, &mut rng);
            if best.as_ref().is_none_or(|(bl, _)| l < *bl) {
                best = Some((l, order));
            }
        }
        best.map(|(_, o)| o).unwrap_or_default()
    }
}
