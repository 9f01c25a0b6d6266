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
//! - [`Ours`]: incremental — new ROIs are put in by cheapest insertion into the current
//!   route, gone ones taken out, then 2-opt and Or-opt with neighbour lists and a fixed
//!   number of kicks (a count, not a clock, so replays are bit-exact). Why this method:
//!   insertion keeps most of the last route, so a replan costs about one local search
//!   near the change; the kicks close most of the rest of the gap to optimal within the
//!   latency budget (figures in the README).
//!
//! Invariant: every router returns a permutation of the pending indices (no ROI skipped
//! or repeated).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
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

pub struct NearestNeighbour;

impl Router for NearestNeighbour {
    fn name(&self) -> &'static str {
        "nn"
    }
    fn route(&mut self, inst: &Instance) -> Vec<usize> {
        nearest_neighbour(inst, inst.start())
    }
}

fn nearest_neighbour(inst: &Instance, from: usize) -> Vec<usize> {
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
fn iterated(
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

/// Cheapest insertion of point `p` into `order` (between start and end): the index to
/// insert at.
fn cheapest_position(inst: &Instance, order: &[usize], p: usize) -> usize {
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

/// Our router. It remembers the route it gave last (by the callers' ids), so a replan after
/// new ROIs appear keeps the good part of it.
pub struct Ours {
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

impl Default for Ours {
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

impl Ours {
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

impl Router for Ours {
    fn name(&self) -> &'static str {
        "ours"
    }
    fn route(&mut self, inst: &Instance) -> Vec<usize> {
        self.reset();
        let ids: Vec<u64> = (0..inst.len() as u64).collect();
        self.replan(inst, &ids)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_points(seed: u64, n: usize) -> Vec<Point2> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| [rng.random_range(0.0..400.0), rng.random_range(0.0..600.0)])
            .collect()
    }

    fn is_permutation(order: &[usize], n: usize) -> bool {
        let mut seen = vec![false; n];
        order.len() == n
            && order
                .iter()
                .all(|&i| i < n && !std::mem::replace(&mut seen[i], true))
    }

    fn brute_force(inst: &Instance) -> f64 {
        fn go(inst: &Instance, order: &mut Vec<usize>, left: &mut Vec<usize>, best: &mut f64) {
            if left.is_empty() {
                *best = best.min(inst.length(order));
                return;
            }
            for k in 0..left.len() {
                let v = left.remove(k);
                order.push(v);
                go(inst, order, left, best);
                order.pop();
                left.insert(k, v);
            }
        }
        let mut best = f64::INFINITY;
        go(inst, &mut vec![], &mut (0..inst.len()).collect(), &mut best);
        best
    }

    #[test]
    fn exact_matches_brute_force() {
        for seed in 0..6 {
            let pts = random_points(seed, 7);
            for end in [None, Some([200.0, 300.0])] {
                let inst = Instance::euclidean([0.0, 0.0], &pts, end);
                let order = HeldKarp.route(&inst);
                assert!(is_permutation(&order, 7));
                assert!(
                    (inst.length(&order) - brute_force(&inst)).abs() < 1e-6,
                    "seed {seed} end {end:?}"
                );
            }
        }
    }

    #[test]
    fn lig_follows_algorithm_1_by_hand() {
        // Q at the origin; points on a line east and one north:
        //   0: (0, 10)  1: (0, 20)  2: (0, 100)  3: (15, 0)  4: (0, 105)
        // Batch 1 from Q=(0,0): distances 10, 20, 100, 15, 105 -> nearest three by distance:
        //   0 (10), 3 (15), 1 (20): flown in that order, ending at 1 = (0, 20).
        // Batch 2 from Q=(0,20): left 2 (80), 4 (85) -> 2 then 4.
        // Pure NN would chain instead: 0, 1? no: from 0 (0,10): 3 is 18.0, 1 is 10 -> 1,
        // then from (0,20): 3 is 25, 2 is 80 -> 3, ... so LIG and NN differ here.
        let pts = [[0.0, 10.0], [0.0, 20.0], [0.0, 100.0], [15.0, 0.0], [0.0, 105.0]];
        let inst = Instance::euclidean([0.0, 0.0], &pts, None);
        let b1 = Lig::batch(&inst, inst.start(), &[0, 1, 2, 3, 4], 3);
        assert_eq!(b1, vec![0, 3, 1]);
        let b2 = Lig::batch(&inst, 1, &[2, 4], 3);
        assert_eq!(b2, vec![2, 4]);
        assert_eq!(Lig::default().route(&inst), vec![0, 3, 1, 2, 4]);
        assert_eq!(NearestNeighbour.route(&inst), vec![0, 1, 3, 2, 4]);
    }

    #[test]
    fn every_router_returns_a_permutation() {
        let routers: Vec<Box<dyn Router>> = vec![
            Box::new(NearestNeighbour),
            Box::new(Lig::default()),
            Box::new(BestKnown::default()),
            Box::new(Ours::default()),
        ];
        for mut r in routers {
            for (seed, n) in [(1, 0), (2, 1), (3, 2), (4, 25), (5, 60)] {
                let pts = random_points(seed, n);
                let inst = Instance::euclidean([0.0, 0.0], &pts, Some([390.0, 10.0]));
                let order = r.route(&inst);
                assert!(is_permutation(&order, n), "{} on {n} points: {order:?}", r.name());
            }
        }
    }

    #[test]
    fn best_known_and_ours_reach_the_optimum_on_small_instances() {
        for seed in 10..20 {
            let pts = random_points(seed, 11);
            let inst = Instance::euclidean([0.0, 0.0], &pts, Some([0.0, 600.0]));
            let opt = inst.length(&HeldKarp.route(&inst));
            let reference = inst.length(&BestKnown::default().route(&inst));
            assert!(
                (reference - opt).abs() < 1e-6,
                "seed {seed}: reference {reference} vs optimum {opt}"
            );
            let ours = inst.length(&Ours::default().route(&inst));
            assert!(ours <= opt * 1.02, "seed {seed}: ours {ours} vs optimum {opt}");
        }
    }

    #[test]
    fn ours_keeps_its_route_across_replans_and_never_loses_an_roi() {
        let mut ours = Ours::default();
        let pts = random_points(42, 40);
        let mut pending: Vec<u64> = (0..20).collect();
        let route_ids =
            |order: &[usize], pending: &[u64]| order.iter().map(|&k| pending[k]).collect::<Vec<u64>>();
        for step in 0..20 {
            let coords: Vec<Point2> = pending.iter().map(|&id| pts[id as usize]).collect();
            let inst = Instance::euclidean([0.0, 0.0], &coords, Some([400.0, 0.0]));
            let order = ours.replan(&inst, &pending);
            assert!(is_permutation(&order, pending.len()), "step {step}");
            // The same problem again: the same route, not a reshuffle.
            assert_eq!(
                ours.replan(&inst, &pending),
                order,
                "step {step}: unchanged problem, new route"
            );
            let before = route_ids(&order, &pending);
            // Visit the first: the rest of the route is flown as planned.
            let visited = before[0];
            pending.retain(|&id| id != visited);
            let coords: Vec<Point2> = pending.iter().map(|&id| pts[id as usize]).collect();
            let inst = Instance::euclidean(pts[visited as usize], &coords, Some([400.0, 0.0]));
            let after = route_ids(&ours.replan(&inst, &pending), &pending);
            assert_eq!(
                after,
                before[1..],
                "step {step}: visiting the first reordered the rest"
            );
            // Reveal a new one.
            pending.push(20 + step);
        }
    }
}
