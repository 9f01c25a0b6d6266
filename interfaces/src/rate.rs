//! A token bucket on the caller's clock: how the stack bounds what others may make it do
//! (a ground station's frames relayed to PX4, a station's commands and queries).
//!
//! Invariant: over any interval `t`, at most `burst + rate * t` events are admitted. It is
//! written here rather than taken from a crate (`governor`) because it runs on the
//! stack's clock, which is simulated in lock-step: the same inputs admit the same events.

/// Admits `rate` events a second on average and `burst` at once.
#[derive(Debug, Clone, PartialEq)]
pub struct TokenBucket {
    rate: f64,
    burst: f64,
    tokens: f64,
    last_ns: Option<u64>,
    /// Events refused so far.
    pub refused: u64,
}

impl TokenBucket {
    /// Full at the start: a burst is allowed at once.
    pub fn new(rate: f64, burst: f64) -> Self {
        Self {
            rate,
            burst,
            tokens: burst,
            last_ns: None,
            refused: 0,
        }
    }

    /// Whether one event at `now_ns` is admitted; counted in `refused` if not.
    pub fn admit(&mut self, now_ns: u64) -> bool {
        self.take(now_ns, 1.0)
    }

    /// Whether an event costing `cost` tokens (bytes, say) at `now_ns` is admitted.
    pub fn take(&mut self, now_ns: u64, cost: f64) -> bool {
        let dt = self
            .last_ns
            .map_or(0.0, |t| now_ns.saturating_sub(t) as f64 * 1e-9);
        self.last_ns = Some(self.last_ns.map_or(now_ns, |t| t.max(now_ns)));
        self.tokens = (self.tokens + dt * self.rate).min(self.burst);
        if self.tokens >= cost {
            self.tokens -= cost;
            true
        } else {
            self.refused += 1;
            false
        }
    }

    /// Whether the bucket is full again at `now_ns` (nothing to remember about its user).
    pub fn is_full(&self, now_ns: u64) -> bool {
        let dt = self
            .last_ns
            .map_or(0.0, |t| now_ns.saturating_sub(t) as f64 * 1e-9);
        self.tokens + dt * self.rate >= self.burst
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn admits_the_burst_then_the_rate() {
        let mut b = TokenBucket::new(10.0, 5.0);
        let admitted = (0..100).filter(|_| b.admit(0)).count();
        assert_eq!((admitted, b.refused), (5, 95));
        // From a second later, 100 events in 0.99 s: the five the burst refilled, and the
        // rate's ten a second.
        let admitted = (0..100)
            .filter(|i| b.admit(1_000_000_000 + i * 10_000_000))
            .count();
        assert!((14..=15).contains(&admitted), "{admitted}");
        assert!(!b.is_full(2_000_000_000) && b.is_full(3_000_000_000));
    }
}
