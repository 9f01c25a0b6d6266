//! MAVLink TIMESYNC as PX4 speaks it, from the companion's side: the offset between the
//! autopilot's boot clock and our mission clock, so every `time_boot_ms`/`time_usec` the
//! autopilot sends can be put on the mission clock.
//!
//! The exchange (PX4 `Timesync.cpp`, MAVROS, MAVSDK): we send `tc1 = 0, ts1 = our time`;
//! the autopilot answers `tc1 = its time, ts1 = ours echoed`; with the round trip `rtt =
//! now - ts1`, its clock read `tc1` half a round trip ago. The autopilot also asks us, and
//! we answer the same way. Samples whose round trip is above `max_rtt_ns` (PX4: 10 ms) are
//! not used.
//!
//! The autopilot's clock may run up to [`MAX_DRIFT`] fast or slow and its rate may wander
//! within seconds (PX4 SITL's SIH clock was measured here at 91 % to 99.6 % of real time
//! over 2 s windows beside the stack, and it advances in 4 ms steps): the offset is a line
//! fitted over the last [`WINDOW_NS`] of samples, and a sample is taken when it lies within
//! a gate of the line's prediction: the noise, half its round trip, and the largest drift
//! over the time since the newest sample. A sample outside is set aside; once
//! [`RESET_AFTER`] set-aside samples in a row agree with each other on a line of their own,
//! that line replaces the old one at once (the autopilot rebooted, or its clock jumped):
//! the estimate is never without an answer for a clock that merely drifts or wanders, and
//! a re-acquisition is counted in `resets`.
//!
//! Invariant: `to_mission` answers only once `synced` (enough agreeing samples spread over
//! at least a second); until then the caller stamps by arrival and says so.

use mavlink::dialects::common::TIMESYNC_DATA;
use std::collections::VecDeque;

/// The fastest or slowest autopilot clock held, as a fraction (15 %: a SITL starved on a
/// busy machine ran 8.5 % slow here; a crystal is within 0.01 %).
pub const MAX_DRIFT: f64 = 0.15;
/// Agreeing samples before the estimate is trusted.
const SYNCED_AFTER: usize = 5;
/// Samples the line is fitted over: at most this many, at most this old, so it follows a
/// rate that wanders within seconds.
const WINDOW: usize = 40;
pub const WINDOW_NS: f64 = 1.5e9;
/// A sample this near the prediction agrees with it (measurement noise: an autopilot
/// answering from a loop that runs every few milliseconds, a clock in 4 ms steps), ns;
/// widened by half the round trip and by [`MAX_DRIFT`] of the time since the newest
/// sample. Stamps are good to about this (5 cm at 5 m/s).
const GATE_NS: f64 = 10e6;
/// Set-aside samples that agree among themselves, this many in a row and spread over at
/// least [`MIN_SPAN_NS`], take over.
pub const RESET_AFTER: usize = 5;
/// Below this spread of sample times the slope is noise, ns.
const MIN_SPAN_NS: f64 = 1e9;

/// The state of the estimate, for the link report.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SyncStatus {
    pub synced: bool,
    /// Autopilot boot clock minus mission clock, ns (at the newest sample).
    pub offset_ns: i64,
    /// Round trip of the newest accepted sample, ns.
    pub rtt_ns: u64,
    /// Drift of the autopilot's clock against ours, parts per million.
    pub drift_ppm: f64,
    pub accepted: u64,
    pub rejected: u64,
    /// Times a synced estimate was replaced by a line of set-aside samples.
    pub resets: u32,
}

/// offset(t) = a + b (t - t0), times in ns.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Line {
    a: f64,
    b: f64,
    t0: f64,
}

impl Line {
    fn at(&self, t: f64) -> f64 {
        self.a + self.b * (t - self.t0)
    }

    /// Least squares over `samples` (t, offset); flat until they span [`MIN_SPAN_NS`].
    fn fit<'a>(samples: impl Iterator<Item = &'a (f64, f64)> + Clone) -> Option<Line> {
        let n = samples.clone().count() as f64;
        let first = samples.clone().next()?.0;
        let (st, so) = samples
            .clone()
            .fold((0.0, 0.0), |(st, so), (t, o)| (st + (t - first), so + o));
        let (mt, mo) = (st / n, so / n);
        let (sxx, sxy) = samples.clone().fold((0.0, 0.0), |(sxx, sxy), (t, o)| {
            let dt = t - first - mt;
            (sxx + dt * dt, sxy + dt * (o - mo))
        });
        let span = samples.clone().map(|s| s.0).fold(f64::MIN, f64::max) - first;
        let b = if span >= MIN_SPAN_NS && sxx > 0.0 {
            (sxy / sxx).clamp(-MAX_DRIFT, MAX_DRIFT)
        } else {
            0.0
        };
        Some(Line {
            a: mo,
            b,
            t0: first + mt,
        })
    }

    /// Whether every sample lies within the gate of the line.
    fn agrees(&self, samples: &[(f64, f64)]) -> bool {
        samples.iter().all(|(t, o)| (o - self.at(*t)).abs() <= GATE_NS)
    }
}

#[derive(Debug, Clone)]
pub struct TimeSync {
    max_rtt_ns: u64,
    /// (mission time of the sample, offset) of accepted samples, oldest first.
    samples: VecDeque<(f64, f64)>,
    /// Samples outside the gate, in a row.
    set_aside: Vec<(f64, f64)>,
    line: Option<Line>,
    pub status: SyncStatus,
}

impl TimeSync {
    pub fn new(max_rtt_ns: u64) -> Self {
        Self {
            max_rtt_ns,
            samples: VecDeque::new(),
            set_aside: Vec::new(),
            line: None,
            status: SyncStatus::default(),
        }
    }

    /// Our request, sent at mission time `now_ns`.
    pub fn request(now_ns: u64) -> TIMESYNC_DATA {
        TIMESYNC_DATA {
            tc1: 0,
            ts1: now_ns as i64,
        }
    }

    /// Handles a TIMESYNC received at mission time `now_ns`: the answer to send back if it
    /// is the autopilot asking, otherwise (an answer to us) `None` after using the sample.
    pub fn on_message(&mut self, m: &TIMESYNC_DATA, now_ns: u64) -> Option<TIMESYNC_DATA> {
        if m.tc1 == 0 {
            return Some(TIMESYNC_DATA {
                tc1: now_ns as i64,
                ts1: m.ts1,
            });
        }
        let sent = m.ts1;
        if sent <= 0 || sent as u64 > now_ns {
            self.status.rejected += 1;
            return None;
        }
        let rtt = now_ns - sent as u64;
        if rtt > self.max_rtt_ns {
            self.status.rejected += 1;
            return None;
        }
        let mid = sent as f64 + rtt as f64 / 2.0;
        self.add_sample(mid, m.tc1 as f64 - mid, rtt);
        None
    }

    /// How far a sample at `t` may lie from the prediction: the noise, half its round
    /// trip (the legs may be uneven), and the largest drift since the newest sample.
    fn gate(&self, t: f64, rtt: u64) -> f64 {
        let since = self.samples.back().map_or(0.0, |(tn, _)| (t - tn).max(0.0));
        GATE_NS + rtt as f64 / 2.0 + MAX_DRIFT * since
    }

    fn add_sample(&mut self, t: f64, offset: f64, rtt: u64) {
        if let Some(line) = self.line
            && (offset - line.at(t)).abs() > self.gate(t, rtt)
        {
            self.set_aside.push((t, offset));
            if self.set_aside.len() > WINDOW {
                self.set_aside.remove(0);
            }
            // The newest set-aside samples that agree among themselves, dropping older
            // ones that do not (a spike before a reboot's samples).
            let agreeing = loop {
                let spread = self.set_aside.last().map_or(0.0, |l| l.0) - self.set_aside[0].0;
                if self.set_aside.len() < RESET_AFTER || spread < MIN_SPAN_NS {
                    break false;
                }
                if Line::fit(self.set_aside.iter()).is_some_and(|l| l.agrees(&self.set_aside)) {
                    break true;
                }
                self.set_aside.remove(0);
            };
            if !agreeing {
                self.status.rejected += 1;
                return;
            }
            // The set-aside samples agree on a line of their own: the autopilot's clock
            // jumped (a reboot) or turned; what we knew is of the old one.
            if self.status.synced {
                self.status.resets += 1;
            }
            self.samples = self.set_aside.drain(..).collect();
        } else {
            self.set_aside.clear();
            self.samples.push_back((t, offset));
        }
        while self.samples.len() > WINDOW
            || self
                .samples
                .front()
                .is_some_and(|(t0, _)| t - t0 > WINDOW_NS && self.samples.len() > SYNCED_AFTER)
        {
            self.samples.pop_front();
        }
        self.line = Line::fit(self.samples.iter());
        self.status.accepted += 1;
        self.status.rtt_ns = rtt;
        self.status.synced = self.samples.len() >= SYNCED_AFTER && self.span() >= MIN_SPAN_NS;
        if let Some(l) = self.line {
            self.status.offset_ns = l.at(t).round() as i64;
            self.status.drift_ppm = l.b * 1e6;
        }
    }

    /// The time the accepted samples spread over, ns.
    fn span(&self) -> f64 {
        match (self.samples.front(), self.samples.back()) {
            (Some(f), Some(b)) => b.0 - f.0,
            _ => 0.0,
        }
    }

    /// An autopilot time (boot clock, ns) on the mission clock, once synced.
    pub fn to_mission(&self, autopilot_ns: u64) -> Option<u64> {
        if !self.status.synced {
            return None;
        }
        // offset(t) = boot - t, evaluated where boot = autopilot_ns (one fixed-point step
        // is exact to far below a nanosecond for any real drift).
        let Line { a, b, t0 } = self.line?;
        let t = (autopilot_ns as f64 - a + b * t0) / (1.0 + b);
        (t >= 0.0).then_some(t.round() as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An autopilot whose boot clock reads `offset + (1 + ppm 1e-6) t` at our time `t`.
    fn boot(t: u64, offset: f64, ppm: f64) -> i64 {
        (offset + t as f64 * (1.0 + ppm * 1e-6)) as i64
    }

    fn exchange(ts: &mut TimeSync, t: u64, out_ns: u64, back_ns: u64, offset: f64, ppm: f64) {
        let req = TimeSync::request(t);
        let reply = TIMESYNC_DATA {
            tc1: boot(t + out_ns, offset, ppm),
            ts1: req.ts1,
        };
        assert!(ts.on_message(&reply, t + out_ns + back_ns).is_none());
    }

    #[test]
    fn hours_of_offset_and_50_ppm_of_drift_are_tracked_to_a_millisecond() {
        let offset = 3.0 * 3600e9 + 123_456_789.0; // the autopilot booted 3 h before us
        let mut ts = TimeSync::new(10_000_000);
        assert_eq!(ts.to_mission(1_000), None, "nothing before synced");
        let s = 1_000_000_000u64;
        for k in 1..=600u64 {
            // 1 Hz for ten minutes, with uneven legs (0.2 to 1.8 ms).
            let out = 200_000 + (k * 7919 % 1_600_000);
            exchange(&mut ts, k * s, out, 400_000, offset, 50.0);
        }
        assert!(ts.status.synced);
        assert!((ts.status.drift_ppm - 50.0).abs() < 10.0, "{:?}", ts.status);
        // Any autopilot time of the last minutes maps back within a millisecond.
        for t in [595 * s, 600 * s, 600 * s + s / 2] {
            let got = ts.to_mission(boot(t, offset, 50.0) as u64).unwrap() as i64;
            assert!((got - t as i64).abs() < 1_000_000, "{t}: {got}");
        }
    }

    #[test]
    fn slow_round_trips_and_outliers_are_rejected_and_a_reboot_restarts() {
        let mut ts = TimeSync::new(10_000_000);
        let s = 1_000_000_000u64;
        for k in 1..=10 {
            exchange(&mut ts, k * s, 500_000, 500_000, 5e9, 0.0);
        }
        let before = ts.status;
        exchange(&mut ts, 11 * s, 30_000_000, 30_000_000, 5e9, 0.0); // 60 ms round trip
        // A spike: one reply that claims a clock 500 ms off.
        exchange(&mut ts, 12 * s, 500_000, 500_000, 5.5e9, 0.0);
        assert_eq!(ts.status.rejected, before.rejected + 2);
        assert!(
            (ts.to_mission(boot(12 * s, 5e9, 0.0) as u64).unwrap() as i64 - (12 * s) as i64).abs()
                < 1_000_000
        );
        // The autopilot reboots: its clock is now 2 s. Five agreeing samples take over.
        for k in 13..=22 {
            exchange(&mut ts, k * s, 500_000, 500_000, -11e9, 0.0);
        }
        let t = 22 * s;
        let got = ts.to_mission(boot(t, -11e9, 0.0) as u64).unwrap() as i64;
        assert!((got - t as i64).abs() < 1_000_000, "{got}");
    }

    /// Syncs for `seconds` at 2 Hz against the simulated vehicle's clock model (drift and a
    /// wandering rate), with uneven legs up to 8 ms; returns the estimate, when it synced,
    /// whether it ever lost the sync after, and the worst mapping error after a minute, ns.
    fn follow(clock: sar_interfaces::scenario::AutopilotClock, seconds: u64) -> (TimeSync, f64, bool, f64) {
        let mut ts = TimeSync::new(10_000_000);
        let (mut synced_at, mut lost, mut worst) = (None, false, 0.0f64);
        let step = 500_000_000u64;
        for k in 1..=seconds * 2 {
            let t = k * step;
            let out = 100_000 + (k * 7919 % 7_900_000);
            let back = 100_000 + (k * 104_729 % 1_000_000);
            let reply = TIMESYNC_DATA {
                tc1: clock.boot_ns((t + out) as f64 / 1e9) as i64,
                ts1: t as i64,
            };
            assert!(ts.on_message(&reply, t + out + back).is_none());
            match (ts.status.synced, synced_at) {
                (true, None) => synced_at = Some(t as f64 / 1e9),
                (false, Some(_)) => lost = true,
                _ => {}
            }
            if t > 60_000_000_000 {
                let got = ts.to_mission(clock.boot_ns(t as f64 / 1e9)).unwrap() as f64;
                worst = worst.max((got - t as f64).abs());
            }
        }
        (ts, synced_at.unwrap_or(f64::INFINITY), lost, worst)
    }

    #[test]
    fn a_clock_drifting_two_percent_with_a_wandering_rate_is_acquired_and_held_without_a_reset() {
        use sar_interfaces::scenario::AutopilotClock;
        for drift_ppm in [-20_000.0, -10_000.0, 10_000.0, 20_000.0] {
            let clock = AutopilotClock {
                boot_offset_s: 42.0,
                drift_ppm,
                wander_ppm: 2_000.0,
            };
            let (ts, synced_at, lost, worst) = follow(clock, 600);
            assert!(synced_at <= 5.0, "{drift_ppm} ppm: synced at {synced_at} s");
            assert!(!lost, "{drift_ppm} ppm: lost the sync after acquiring it");
            assert_eq!(ts.status.resets, 0, "{drift_ppm} ppm: {:?}", ts.status);
            assert!(worst < 5e6, "{drift_ppm} ppm: {worst} ns off");
            assert!(
                (ts.status.drift_ppm - drift_ppm).abs() < 3_000.0,
                "{drift_ppm} ppm: {:?}",
                ts.status
            );
            assert!(ts.status.rejected < 20, "{drift_ppm} ppm: {:?}", ts.status);
        }
    }

    /// PX4 SITL's SIH as measured here beside the stack: 95 % of real time, swinging
    /// between about 91 % and 99 % within seconds, in 4 ms steps.
    fn sih(t: f64) -> u64 {
        use std::f64::consts::TAU;
        let swing = |period: f64, ppm: f64| ppm * 1e-6 * period / TAU * (1.0 - (TAU * t / period).cos());
        let boot = 42.0 + t * (1.0 - 0.05) + swing(7.0, 30_000.0) + swing(23.0, 20_000.0);
        let ns = (boot * 1e9) as u64;
        ns - ns % 4_000_000
    }

    #[test]
    fn px4_sitls_clock_five_percent_slow_wandering_within_seconds_in_4_ms_steps_is_held() {
        let mut ts = TimeSync::new(10_000_000);
        let (mut synced_at, mut lost, mut worst) = (None, false, 0.0f64);
        // At 10 Hz, the default timesync_hz.
        let step = 100_000_000u64;
        for k in 1..=6_000u64 {
            let t = k * step;
            let (out, back) = (100_000 + k * 7919 % 2_000_000, 100_000 + k * 104_729 % 1_000_000);
            let reply = TIMESYNC_DATA {
                tc1: sih((t + out) as f64 / 1e9) as i64,
                ts1: t as i64,
            };
            ts.on_message(&reply, t + out + back);
            match (ts.status.synced, synced_at) {
                (true, None) => synced_at = Some(t),
                (false, Some(_)) => lost = true,
                _ => {}
            }
            if t > 30_000_000_000 {
                // A stamp of the autopilot's (its clock in 4 ms steps) maps back to within
                // the step and the gate.
                let got = ts
                    .to_mission(sih(t as f64 / 1e9))
                    .unwrap_or_else(|| panic!("unsynced at {t}: {:?}", ts.status))
                    as f64;
                worst = worst.max((got - t as f64).abs());
            }
        }
        assert!(synced_at.is_some_and(|t| t <= 2_000_000_000), "{synced_at:?}");
        assert!(!lost, "lost the sync after acquiring it");
        assert_eq!(ts.status.resets, 0, "{:?}", ts.status);
        assert!(worst < 15e6, "{worst} ns off");
    }

    #[test]
    fn a_clock_that_jumps_is_taken_over_by_the_new_line_without_a_gap() {
        let mut ts = TimeSync::new(10_000_000);
        let s = 1_000_000_000u64;
        for k in 1..=10 {
            exchange(&mut ts, k * s, 500_000, 500_000, 5e9, 10_000.0);
        }
        assert!(ts.status.synced);
        for k in 11..=20 {
            exchange(&mut ts, k * s, 500_000, 500_000, 900e9, 10_000.0);
            assert!(ts.status.synced, "synced throughout, at {k} s");
        }
        assert_eq!(ts.status.resets, 1);
        let t = 20 * s;
        let got = ts.to_mission(boot(t, 900e9, 10_000.0) as u64).unwrap() as i64;
        assert!((got - t as i64).abs() < 1_000_000, "{got}");
    }

    #[test]
    fn the_autopilots_own_requests_are_answered_with_our_time() {
        let mut ts = TimeSync::new(10_000_000);
        let ask = TIMESYNC_DATA { tc1: 0, ts1: 77 };
        let answer = ts.on_message(&ask, 5_000).unwrap();
        assert_eq!((answer.tc1, answer.ts1), (5_000, 77));
        assert_eq!(ts.status.accepted, 0);
    }
}
