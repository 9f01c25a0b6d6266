//! MAVLink TIMESYNC as PX4 speaks it, from the companion's side: the offset between the
//! autopilot's boot clock and our mission clock, so every `time_boot_ms`/`time_usec` the
//! autopilot sends can be put on the mission clock.
//!
//! The exchange (PX4 `Timesync.cpp`, MAVROS, MAVSDK): we send `tc1 = 0, ts1 = our time`;
//! the autopilot answers `tc1 = its time, ts1 = ours echoed`; with the round trip `rtt =
//! now - ts1`, its clock read `tc1` half a round trip ago. The autopilot also asks us, and
//! we answer the same way. Samples whose round trip is above `max_rtt_ns` (PX4: 10 ms)
//! are rejected; so is a sample far from the current estimate, unless several in a row
//! agree (the autopilot rebooted: start again). The offset is tracked as a line over time
//! (least squares over the recent accepted samples), so a boot clock that drifts (a
//! crystal 50 ppm off is 180 ms an hour) is followed, not lagged.
//!
//! Invariant: `to_mission` only answers once `synced` (enough agreeing samples); until
//! then the caller stamps by arrival and says so.

use mavlink::dialects::common::TIMESYNC_DATA;
use std::collections::VecDeque;

/// Agreeing samples before the estimate is trusted.
const SYNCED_AFTER: usize = 5;
/// Samples the drift line is fitted over.
const WINDOW: usize = 32;
/// A sample this far from the line is an outlier...
const OUTLIER_NS: f64 = 5e6;
/// ...unless this many in a row say so: then the autopilot's clock jumped (a reboot).
const RESET_AFTER: u32 = 5;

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
}

#[derive(Debug, Clone)]
pub struct TimeSync {
    max_rtt_ns: u64,
    /// (mission time of the sample, offset) of accepted samples.
    samples: VecDeque<(f64, f64)>,
    outliers_in_a_row: u32,
    /// The fitted line: offset(t) = a + b (t - t_ref).
    line: Option<(f64, f64, f64)>,
    pub status: SyncStatus,
}

impl TimeSync {
    pub fn new(max_rtt_ns: u64) -> Self {
        Self {
            max_rtt_ns,
            samples: VecDeque::new(),
            outliers_in_a_row: 0,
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

    fn add_sample(&mut self, t: f64, offset: f64, rtt: u64) {
        if let Some(predicted) = self.predict(t)
            && (offset - predicted).abs() > OUTLIER_NS
        {
            self.outliers_in_a_row += 1;
            if self.outliers_in_a_row < RESET_AFTER {
                self.status.rejected += 1;
                return;
            }
            // The autopilot's clock jumped: what we knew is of another boot.
            self.samples.clear();
            self.line = None;
        }
        self.outliers_in_a_row = 0;
        self.samples.push_back((t, offset));
        if self.samples.len() > WINDOW {
            self.samples.pop_front();
        }
        self.fit();
        self.status.accepted += 1;
        self.status.rtt_ns = rtt;
        self.status.synced = self.samples.len() >= SYNCED_AFTER;
        if let Some(p) = self.predict(t) {
            self.status.offset_ns = p.round() as i64;
        }
        self.status.drift_ppm = self.line.map(|(_, b, _)| b * 1e6).unwrap_or(0.0);
    }

    /// Least squares over the window (times relative to the first, for precision); a flat
    /// line until there are enough samples spread in time to see a slope.
    fn fit(&mut self) {
        let n = self.samples.len() as f64;
        let t_ref = self.samples[0].0;
        let (st, so) = self
            .samples
            .iter()
            .fold((0.0, 0.0), |(st, so), (t, o)| (st + (t - t_ref), so + o));
        let (mt, mo) = (st / n, so / n);
        let (sxx, sxy) = self.samples.iter().fold((0.0, 0.0), |(sxx, sxy), (t, o)| {
            let dt = t - t_ref - mt;
            (sxx + dt * dt, sxy + dt * (o - mo))
        });
        // Below a second of spread the slope is noise.
        let slope = if self.samples.len() >= SYNCED_AFTER && sxx > 1e18 {
            sxy / sxx
        } else {
            0.0
        };
        self.line = Some((mo, slope, t_ref + mt));
    }

    fn predict(&self, t: f64) -> Option<f64> {
        self.line.map(|(a, b, t0)| a + b * (t - t0))
    }

    /// An autopilot time (boot clock, ns) on the mission clock, once synced.
    pub fn to_mission(&self, autopilot_ns: u64) -> Option<u64> {
        if !self.status.synced {
            return None;
        }
        // offset(t) = boot - t, evaluated where boot = autopilot_ns (one fixed-point step
        // is exact to far below a nanosecond for any real drift).
        let (a, b, t0) = self.line?;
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
        // A spike: one reply that claims a clock 50 ms off.
        exchange(&mut ts, 12 * s, 500_000, 500_000, 5.05e9, 0.0);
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

    #[test]
    fn the_autopilots_own_requests_are_answered_with_our_time() {
        let mut ts = TimeSync::new(10_000_000);
        let ask = TIMESYNC_DATA { tc1: 0, ts1: 77 };
        let answer = ts.on_message(&ask, 5_000).unwrap();
        assert_eq!((answer.tc1, answer.ts1), (5_000, 77));
        assert_eq!(ts.status.accepted, 0);
    }
}
