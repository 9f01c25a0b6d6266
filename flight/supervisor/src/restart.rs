//! Restart decisions: exponential backoff, capped, reset after a stable run, and giving
//! up after too many crashes in a sliding window. Pure: time is passed in, so every
//! decision is unit-tested without processes.

use crate::manifest::{RestartMode, RestartPolicy};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// How a child ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitKind {
    /// Exit code 0.
    Clean,
    /// A non-zero exit code.
    Failed(i32),
    /// Killed by this signal.
    Signalled(i32),
}

impl ExitKind {
    pub fn from_status(status: std::process::ExitStatus) -> Self {
        use std::os::unix::process::ExitStatusExt;
        match (status.code(), status.signal()) {
            (Some(0), _) => ExitKind::Clean,
            (Some(code), _) => ExitKind::Failed(code),
            (None, Some(sig)) => ExitKind::Signalled(sig),
            (None, None) => ExitKind::Failed(-1),
        }
    }

    pub fn is_crash(self) -> bool {
        self != ExitKind::Clean
    }
}

impl std::fmt::Display for ExitKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ExitKind::Clean => write!(f, "exited cleanly"),
            ExitKind::Failed(code) => write!(f, "exited with code {code}"),
            ExitKind::Signalled(sig) => write!(f, "was killed by signal {sig}"),
        }
    }
}

/// What to do about a child that ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    RestartAfter(Duration),
    /// The run is over and that is fine (clean exit of a one-shot or on-failure service).
    Finished,
    /// Too many crashes: stop trying, with the reason for the log.
    GiveUp(String),
}

/// The crash history of one service.
#[derive(Debug, Clone)]
pub struct RestartTracker {
    policy: RestartPolicy,
    crashes: VecDeque<Instant>,
    consecutive: u32,
}

impl RestartTracker {
    pub fn new(policy: RestartPolicy) -> Self {
        Self {
            policy,
            crashes: VecDeque::new(),
            consecutive: 0,
        }
    }

    /// Crashes counted in the current window.
    pub fn crashes_in_window(&self) -> usize {
        self.crashes.len()
    }

    /// Decides what follows a child that ran for `ran_for` and ended as `exit` at `now`.
    pub fn on_exit(&mut self, exit: ExitKind, ran_for: Duration, now: Instant) -> Decision {
        let p = &self.policy;
        if ran_for.as_secs_f64() >= p.stable_after_s {
            self.consecutive = 0;
        }
        let wanted = match p.mode {
            RestartMode::Always => true,
            RestartMode::OnFailure => exit.is_crash(),
            RestartMode::Never => false,
        };
        if exit.is_crash() {
            let window = Duration::from_secs_f64(p.window_s);
            self.crashes.push_back(now);
            while self
                .crashes
                .front()
                .is_some_and(|&t| now.duration_since(t) > window)
            {
                self.crashes.pop_front();
            }
            if wanted && self.crashes.len() as u32 >= p.max_crashes {
                return Decision::GiveUp(format!(
                    "{} crashes within {} s (restart.max_crashes = {})",
                    self.crashes.len(),
                    p.window_s,
                    p.max_crashes
                ));
            }
        }
        if !wanted {
            return Decision::Finished;
        }
        let delay = p
            .backoff_initial_ms
            .saturating_mul(1u64 << self.consecutive.min(20))
            .min(p.backoff_max_ms);
        self.consecutive = self.consecutive.saturating_add(1);
        Decision::RestartAfter(Duration::from_millis(delay))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy() -> RestartPolicy {
        RestartPolicy {
            max_crashes: 4,
            window_s: 10.0,
            backoff_initial_ms: 100,
            backoff_max_ms: 500,
            ..Default::default()
        }
    }

    #[test]
    fn backoff_doubles_and_is_capped() {
        let mut t = RestartTracker::new(RestartPolicy {
            max_crashes: 100,
            ..policy()
        });
        let t0 = Instant::now();
        let delays: Vec<Decision> = (0..5)
            .map(|i| {
                t.on_exit(
                    ExitKind::Signalled(9),
                    Duration::from_millis(50),
                    t0 + Duration::from_millis(i),
                )
            })
            .collect();
        let ms = |d: u64| Decision::RestartAfter(Duration::from_millis(d));
        assert_eq!(delays, [ms(100), ms(200), ms(400), ms(500), ms(500)]);
    }

    #[test]
    fn a_stable_run_resets_the_backoff() {
        let mut t = RestartTracker::new(policy());
        let t0 = Instant::now();
        t.on_exit(ExitKind::Failed(1), Duration::from_millis(10), t0);
        t.on_exit(ExitKind::Failed(1), Duration::from_millis(10), t0);
        let d = t.on_exit(ExitKind::Failed(1), Duration::from_secs(30), t0);
        assert_eq!(d, Decision::RestartAfter(Duration::from_millis(100)));
    }

    #[test]
    fn gives_up_after_max_crashes_in_the_window_only() {
        let mut t = RestartTracker::new(policy());
        let t0 = Instant::now();
        let short = Duration::from_millis(10);
        // Three crashes spread over 30 s never fill a 10 s window of four.
        for i in 0..3 {
            let d = t.on_exit(ExitKind::Signalled(9), short, t0 + Duration::from_secs(i * 11));
            assert!(matches!(d, Decision::RestartAfter(_)), "{d:?}");
        }
        let burst = t0 + Duration::from_secs(40);
        for i in 0..3 {
            let d = t.on_exit(ExitKind::Signalled(9), short, burst + Duration::from_millis(i));
            assert!(matches!(d, Decision::RestartAfter(_)), "{d:?}");
        }
        match t.on_exit(ExitKind::Signalled(9), short, burst + Duration::from_millis(5)) {
            Decision::GiveUp(why) => assert!(why.contains("4 crashes"), "{why}"),
            d => panic!("{d:?}"),
        }
    }

    #[test]
    fn modes_decide_on_clean_exits() {
        let now = Instant::now();
        let run = Duration::from_secs(1);
        let mut on_failure = RestartTracker::new(RestartPolicy {
            mode: RestartMode::OnFailure,
            ..policy()
        });
        assert_eq!(on_failure.on_exit(ExitKind::Clean, run, now), Decision::Finished);
        assert!(matches!(
            on_failure.on_exit(ExitKind::Failed(2), run, now),
            Decision::RestartAfter(_)
        ));
        let mut never = RestartTracker::new(RestartPolicy {
            mode: RestartMode::Never,
            ..policy()
        });
        assert_eq!(
            never.on_exit(ExitKind::Signalled(9), run, now),
            Decision::Finished
        );
        let mut always = RestartTracker::new(policy());
        assert!(matches!(
            always.on_exit(ExitKind::Clean, run, now),
            Decision::RestartAfter(_)
        ));
        assert_eq!(always.crashes_in_window(), 0);
    }
}
