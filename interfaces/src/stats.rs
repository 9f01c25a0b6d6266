//! Summary statistics of measured samples (latencies), shared by the benchmarks and the
//! mission summary so every figure the project prints is computed the same way; and the
//! one Gaussian draw the simulations share (its stream of draws is part of golden files).

/// Latency statistics of a set of samples, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LatencyStats {
    pub samples: usize,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    pub mean_us: f64,
}

impl LatencyStats {
    /// Nearest-rank percentiles of `values_us`; `None` for no samples.
    pub fn from_us(values_us: &[f64]) -> Option<Self> {
        if values_us.is_empty() {
            return None;
        }
        let mut v = values_us.to_vec();
        v.sort_by(f64::total_cmp);
        let rank = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Some(Self {
            samples: v.len(),
            p50_us: rank(0.50),
            p90_us: rank(0.90),
            p99_us: rank(0.99),
            max_us: v[v.len() - 1],
            mean_us: v.iter().sum::<f64>() / v.len() as f64,
        })
    }
}

/// A standard normal sample (Box-Muller, cosine branch), from exactly two uniform draws of
/// `rng`. The synthetic detector's golden file depends on this stream, so the draws (and
/// their order) must not change; `rand_distr`'s ziggurat would be faster but another stream.
pub fn standard_normal(rng: &mut impl rand::Rng) -> f64 {
    let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random_range(0.0..1.0));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::LatencyStats;

    #[test]
    fn percentiles_use_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let s = LatencyStats::from_us(&v).unwrap();
        assert_eq!(
            (s.p50_us, s.p99_us, s.max_us, s.samples),
            (50.0, 99.0, 100.0, 100)
        );
        assert_eq!(LatencyStats::from_us(&[7.0]).unwrap().p99_us, 7.0);
        assert!(LatencyStats::from_us(&[]).is_none());
    }
}
