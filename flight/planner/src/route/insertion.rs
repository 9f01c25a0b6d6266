//! Our router: incremental insertion into the remembered route, then local search.

use super::search::{LocalSearch, cheapest_position, iterated};
use super::{Instance, Router};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Our router. It remembers the route it gave last (by the callers' ids), so a replan after
/// new ROIs appear keeps the good part of it.
pub struct Insertion {
    /// Work per replan, in kicks times points: `kick_work / n` kicks of the iterated
    /// local search (so latency stays about flat as the route grows) up to `full_limit`
    /// points; past that, only a local search in a window around each inserted point
    /// (a full pass alone would eat the budget).
    pub kick_work: usize,
    pub full_limit: usize,
    pub window: usize,
    last: Vec<u64>,
    rng: ChaCha8Rng,
}

impl Default for Insertion {
    fn default() -> Self {
        Self {
            kick_work: 700,
            full_limit: 150,
            window: 24,
            last: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(7),
        }
    }
}

/// 2-opt restricted to positions `lo..hi` of `order` (first improvement, until none): the
/// local repair after an insertion into a long route.
fn improve_window(inst: &Instance, order: &mut [usize], lo: usize, hi: usize) {
    let n = order.len();
    let end = if inst.has_end { Some(inst.n + 1) } else { None };
    let node = |order: &[usize], k: isize| -> Option<usize> {
        if k < 0 {
            Some(inst.start())
        } else if (k as usize) < n {
            Some(order[k as usize])
        } else {
            end
        }
    };
    let d = |a: Option<usize>, b: Option<usize>| match (a, b) {
        (Some(a), Some(b)) => inst.dist(a, b),
        _ => 0.0,
    };
    let (lo, hi) = (lo.min(n), hi.min(n));
    for _round in 0..50 {
        let mut improved = false;
        for i in lo..hi {
            for j in i + 1..hi {
                let (a, b) = (node(order, i as isize - 1), node(order, i as isize));
                let (c, e) = (node(order, j as isize), node(order, j as isize + 1));
                if d(a, c) + d(b, e) < d(a, b) + d(c, e) - 1e-9 {
                    order[i..=j].reverse();
                    improved = true;
                }
            }
        }
        if !improved {
            break;
        }
    }
}

impl Insertion {
    /// Replans for points with stable ids `ids` (parallel to the instance's points).
    pub fn replan(&mut self, inst: &Instance, ids: &[u64]) -> Vec<usize> {
        assert_eq!(ids.len(), inst.len());
        let index: std::collections::HashMap<u64, usize> =
            ids.iter().enumerate().map(|(i, &id)| (id, i)).collect();
        // Keep the previous order of points still pending; insert the new ones cheapest-first.
        let mut order: Vec<usize> = self.last.iter().filter_map(|id| index.get(id).copied()).collect();
        let mut seen = vec![false; inst.len()];
        for &i in &order {
            seen[i] = true;
        }
        let mut inserted_at = Vec::new();
        for (p, _) in seen.iter().enumerate().filter(|(_, s)| !**s) {
            {
                let at = cheapest_position(inst, &order, p);
                order.insert(at, p);
                inserted_at.push(at);
            }
        }
        let n = inst.len();
        if inserted_at.is_empty() {
            // Nothing new (only ROIs visited or gone): the remembered route is kept as it
            // is, so a replan never churns a route nobody changed.
        } else if (2..=self.full_limit).contains(&n) {
            let ls = LocalSearch::new(inst);
            iterated(inst, &ls, &mut order, self.kick_work / n, &mut self.rng);
        } else if n > self.full_limit && inserted_at.len() <= self.full_limit {
            for at in inserted_at {
                improve_window(inst, &mut order, at.saturating_sub(self.window), at + self.window);
            }
        } else if n > self.full_limit {
            // Many new at once (a first plan of a long list): one full local search.
            LocalSearch::new(inst).optimise(inst, &mut order);
        }
        self.last = order.iter().map(|&i| ids[i]).collect();
        order
    }

    /// Forgets the remembered route (a new mission).
    pub fn reset(&mut self) {
        self.last.clear();
    }
}

impl Router for Insertion {
    fn name(&self) -> &'static str {
        "insertion"
    }
    fn route(&mut self, inst: &Instance) -> Vec<usize> {
        self.reset();
        let ids: Vec<u64> = (0..inst.len() as u64).collect();
        self.replan(inst, &ids)
    }
}
