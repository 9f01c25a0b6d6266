use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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
        Box::new(Insertion::default()),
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
        let ours = inst.length(&Insertion::default().route(&inst));
        assert!(ours <= opt * 1.02, "seed {seed}: ours {ours} vs optimum {opt}");
    }
}

#[test]
fn ours_keeps_its_route_across_replans_and_never_loses_an_roi() {
    let mut ours = Insertion::default();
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
