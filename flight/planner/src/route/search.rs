//! Local search on open paths (2-opt, Or-opt, double-bridge kicks, cheapest insertion):
//! the machinery `Insertion` and `BestKnown` share. Deterministic for a given seed.

use super::Instance;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Local search on an open path with fixed start and end: 2-opt and Or-opt (segments of
/// 1 to 3 moved, either way round), first improvement, candidate moves from neighbour
/// lists so a pass costs O(n K) rather than O(n²).
pub struct LocalSearch {
    /// For every node (points, start, end), its nearest points (never start or end).
    neighbours: Vec<Vec<usize>>,
}

const NEIGHBOURS: usize = 10;

impl LocalSearch {
    pub fn new(inst: &Instance) -> Self {
        let n = inst.len();
        let nodes = if inst.has_end { n + 2 } else { n + 1 };
        let neighbours = (0..nodes)
            .map(|i| {
                let mut v: Vec<usize> = (0..n).filter(|&j| j != i).collect();
                let k = NEIGHBOURS.min(v.len());
                if k > 0 && k < v.len() {
                    v.select_nth_unstable_by(k - 1, |&a, &b| inst.dist(i, a).total_cmp(&inst.dist(i, b)));
                    v.truncate(k);
                }
                v.sort_by(|&a, &b| inst.dist(i, a).total_cmp(&inst.dist(i, b)));
                v
            })
            .collect();
        Self { neighbours }
    }

    /// Improves `order` until no candidate move helps. Returns the length.
    pub fn optimise(&self, inst: &Instance, order: &mut Vec<usize>) -> f64 {
        let n = order.len();
        if n < 2 {
            return inst.length(order);
        }
        // seq = [start, order..., end]; the ends never move. Without an end, a virtual one
        // at zero distance from everything.
        const FREE: usize = usize::MAX;
        let end = if inst.has_end { inst.n + 1 } else { FREE };
        let mut seq: Vec<usize> = Vec::with_capacity(n + 2);
        seq.push(inst.start());
        seq.extend_from_slice(order);
        seq.push(end);
        let d = |a: usize, b: usize| {
            if a == FREE || b == FREE {
                0.0
            } else {
                inst.dist(a, b)
            }
        };
        let nb = |v: usize| -> &[usize] { if v == FREE { &[] } else { &self.neighbours[v] } };
        let mut pos = vec![0usize; inst.n];
        loop {
            for (p, &v) in seq.iter().enumerate().skip(1).take(n) {
                pos[v] = p;
            }
            if self.two_opt(&mut seq, &pos, &d, &nb) || self.or_opt(&mut seq, &pos, &d, &nb) {
                continue;
            }
            break;
        }
        order.clear();
        order.extend_from_slice(&seq[1..=n]);
        inst.length(order)
    }

    /// One improving 2-opt move (reverse seq[i..=j]), if any.
    fn two_opt<'a>(
        &self,
        seq: &mut [usize],
        pos: &[usize],
        d: &impl Fn(usize, usize) -> f64,
        nb: &impl Fn(usize) -> &'a [usize],
    ) -> bool {
        let n = seq.len() - 2;
        for i in 1..=n {
            let (a, b) = (seq[i - 1], seq[i]);
            let ab = d(a, b);
            // New edge (a, c): c = seq[j], j > i.
            for &c in nb(a) {
                let j = pos[c];
                if j <= i {
                    continue;
                }
                let e = seq[j + 1];
                if d(a, c) + d(b, e) < ab + d(c, e) - 1e-9 {
                    seq[i..=j].reverse();
                    return true;
                }
            }
            // New edge (b, x) where x = seq[j + 1], j > i: reverse seq[i..=j].
            for &x in nb(b) {
                let j1 = pos[x];
                if j1 <= i + 1 {
                    continue;
                }
                let c = seq[j1 - 1];
                if d(a, c) + d(b, x) < ab + d(c, x) - 1e-9 {
                    seq[i..j1].reverse();
                    return true;
                }
            }
        }
        false
    }

    /// One improving Or-opt move, if any: seq[i..i+len] reinserted next to a neighbour.
    fn or_opt<'a>(
        &self,
        seq: &mut Vec<usize>,
        pos: &[usize],
        d: &impl Fn(usize, usize) -> f64,
        nb: &impl Fn(usize) -> &'a [usize],
    ) -> bool {
        let n = seq.len() - 2;
        for len in 1..=3.min(n) {
            for i in 1..=n + 1 - len {
                let (a, s0, s1, b) = (seq[i - 1], seq[i], seq[i + len - 1], seq[i + len]);
                let removed = d(a, s0) + d(s1, b) - d(a, b);
                if removed <= 1e-9 {
                    continue;
                }
                for &x in nb(s0).iter().chain(nb(s1)) {
                    let px = pos[x];
                    if px >= i && px < i + len {
                        continue;
                    }
                    // Insert between (px - 1, px) or (px, px + 1).
                    for k in [px - 1, px] {
                        if k + 1 >= i && k < i + len {
                            continue;
                        }
                        let (x0, y0) = (seq[k], seq[k + 1]);
                        let fwd = d(x0, s0) + d(s1, y0) - d(x0, y0);
                        let rev = d(x0, s1) + d(s0, y0) - d(x0, y0);
                        let best = fwd.min(rev);
                        if removed - best > 1e-9 {
                            let mut seg: Vec<usize> = seq[i..i + len].to_vec();
                            if rev < fwd {
                                seg.reverse();
                            }
                            seq.drain(i..i + len);
                            let at = if k < i { k + 1 } else { k + 1 - len };
                            seq.splice(at..at, seg);
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
}

/// Double-bridge kick on an open path: cut into four pieces A B C D, reassemble A C B D.
fn double_bridge(order: &mut Vec<usize>, rng: &mut ChaCha8Rng) {
    let n = order.len();
    if n < 8 {
        let (i, j) = (rng.random_range(0..n), rng.random_range(0..n));
        order.swap(i, j);
        return;
    }
    let mut cuts = [
        rng.random_range(1..n),
        rng.random_range(1..n),
        rng.random_range(1..n),
    ];
    cuts.sort_unstable();
    let [p, q, r] = cuts;
    if p == q || q == r {
        order.swap(p.min(n - 1), r.min(n - 1));
        return;
    }
    let mut out = Vec::with_capacity(n);
    out.extend_from_slice(&order[..p]);
    out.extend_from_slice(&order[q..r]);
    out.extend_from_slice(&order[p..q]);
    out.extend_from_slice(&order[r..]);
    *order = out;
}

/// Iterated local search from `order`: `kicks` perturbations, keeping the best.
pub(super) fn iterated(
    inst: &Instance,
    ls: &LocalSearch,
    order: &mut Vec<usize>,
    kicks: usize,
    rng: &mut ChaCha8Rng,
) -> f64 {
    let mut best_len = ls.optimise(inst, order);
    let mut cand = order.clone();
    for _ in 0..kicks {
        cand.clear();
        cand.extend_from_slice(order);
        double_bridge(&mut cand, rng);
        let l = ls.optimise(inst, &mut cand);
        if l < best_len - 1e-9 {
            best_len = l;
            order.clone_from(&cand);
        }
    }
    best_len
}

/// Cheapest insertion of point `p` into `order` (between start and end): the index to
/// insert at.
pub(super) fn cheapest_position(inst: &Instance, order: &[usize], p: usize) -> usize {
    let end = if inst.has_end { Some(inst.n + 1) } else { None };
    let mut best = (f64::INFINITY, 0);
    let mut prev = inst.start();
    for k in 0..=order.len() {
        let next = order.get(k).copied().or(end);
        let delta = inst.dist(prev, p) + next.map_or(0.0, |x| inst.dist(p, x) - inst.dist(prev, x));
        if delta < best.0 {
            best = (delta, k);
        }
        if let Some(&o) = order.get(k) {
            prev = o;
        }
    }
    best.1
}
