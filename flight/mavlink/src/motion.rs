//! A point flying to a target under speed and acceleration limits, braking so as to stop
//! on it: how PX4's auto modes move (Hold, Return, the takeoff climb: cruise at
//! MPC_XY_CRUISE, accelerate at MPC_ACC_HOR), what the simulated vehicle flies in them,
//! and the reference the bridge streams in offboard, where PX4's position controller has
//! no such limits of its own (it flies a far position setpoint at MPC_XY_VEL_MAX).
//!
//! Invariants: the speed never exceeds the limit of its axis, the change of velocity in a
//! step never exceeds `accel * dt`, and the point stops on the target.

use sar_interfaces::messages::Ned;

/// Speeds and acceleration of a motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Horizontal speed, m/s (PX4 MPC_XY_CRUISE: 5).
    pub speed_xy: f64,
    /// Climb rate, m/s (PX4 MPC_Z_V_AUTO_UP: 3).
    pub climb: f64,
    /// Descent rate, m/s (PX4 MPC_Z_V_AUTO_DN: 1.5).
    pub descend: f64,
    /// Acceleration, m/s² (PX4 MPC_ACC_HOR: 3).
    pub accel: f64,
}

impl Limits {
    /// PX4's auto-mode defaults at cruise speed `speed_xy`.
    pub fn px4_auto(speed_xy: f64) -> Self {
        Self {
            speed_xy,
            climb: 3.0,
            descend: 1.5,
            accel: 3.0,
        }
    }
}

/// The speed to fly toward a target `dist` away: `cruise`, braking so as to stop at the
/// target with a margin on `accel`, linear in the last metres (where a square-root curve
/// would chatter).
fn approach_speed(dist: f64, cruise: f64, accel: f64) -> f64 {
    cruise.min((2.0 * accel * 0.8 * dist).sqrt()).min(1.5 * dist)
}

/// The velocity wanted at `pos` to reach `target` (NED, m/s).
pub fn approach_velocity(pos: Ned, target: Ned, lim: &Limits) -> Ned {
    let (dn, de) = (target.north - pos.north, target.east - pos.east);
    let dxy = dn.hypot(de);
    let sxy = approach_speed(dxy, lim.speed_xy, lim.accel);
    let (vn, ve) = if dxy > 1e-6 {
        (dn / dxy * sxy, de / dxy * sxy)
    } else {
        (0.0, 0.0)
    };
    let dz = target.down - pos.down;
    let vz_limit = if dz < 0.0 { lim.climb } else { lim.descend };
    Ned::new(
        vn,
        ve,
        dz.signum() * approach_speed(dz.abs(), vz_limit, lim.accel),
    )
}

/// The acceleration that takes velocity `v` toward `wanted` in `dt` within `accel`
/// (horizontally as a vector, vertically on its own), m/s².
pub fn limited_accel(v: Ned, wanted: Ned, dt: f64, accel: f64) -> [f64; 3] {
    let mut a = [
        (wanted.north - v.north) / dt,
        (wanted.east - v.east) / dt,
        (wanted.down - v.down) / dt,
    ];
    let ah = a[0].hypot(a[1]);
    if ah > accel {
        a[0] *= accel / ah;
        a[1] *= accel / ah;
    }
    a[2] = a[2].clamp(-accel, accel);
    a
}

/// A point that moves on the straight line to its target at an acceleration-limited
/// speed: the bridge's offboard reference. Its direction follows the target at once (so it
/// never leaves the segment between two points inside a fence, as a point that turned
/// under an acceleration limit would), keeping only the speed it had in the new direction;
/// its speed grows by at most `accel` a second.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Along {
    pub position: Ned,
    /// Speed along the way to the target, m/s.
    pub speed: f64,
    /// The velocity of the last step (the feed-forward to send), m/s.
    pub velocity: Ned,
    /// The change of speed of the last step along its way (the acceleration
    /// feed-forward), m/s².
    pub acceleration: Ned,
}

impl Along {
    pub fn new(position: Ned, speed: f64) -> Self {
        Self {
            position,
            speed: speed.max(0.0),
            velocity: Ned::default(),
            acceleration: Ned::default(),
        }
    }

    /// Advances `dt` s toward `target` within `lim` (horizontal speed `speed_xy`, the
    /// vertical part within `climb`/`descend`), the speed wanted scaled by `pace` in 0..=1.
    pub fn step(&mut self, dt: f64, target: Ned, lim: &Limits, pace: f64) {
        let d = [
            target.north - self.position.north,
            target.east - self.position.east,
            target.down - self.position.down,
        ];
        let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if dist < 1e-6 {
            self.position = target;
            self.speed = 0.0;
            self.velocity = Ned::default();
            self.acceleration = Ned::default();
            return;
        }
        let u = [d[0] / dist, d[1] / dist, d[2] / dist];
        // A new direction keeps only the speed already going that way (a corner is taken
        // from what is left of the way along it, not at full speed sideways).
        let v = self.velocity;
        if v.north != 0.0 || v.east != 0.0 || v.down != 0.0 {
            let along = v.north * u[0] + v.east * u[1] + v.down * u[2];
            self.speed = self.speed.min(along.max(0.0));
        }
        // The fastest speed along `u` that keeps each axis within its limit.
        let horizontal = u[0].hypot(u[1]);
        let vertical_limit = if u[2] < 0.0 { lim.climb } else { lim.descend };
        let cruise = (lim.speed_xy / horizontal.max(1e-9)).min(vertical_limit / u[2].abs().max(1e-9));
        let wanted = approach_speed(dist, cruise, lim.accel) * pace.clamp(0.0, 1.0);
        let before = self.speed;
        self.speed = wanted
            .clamp(self.speed - lim.accel * dt, self.speed + lim.accel * dt)
            .max(0.0);
        let dv = (self.speed - before) / dt;
        self.acceleration = Ned::new(u[0] * dv, u[1] * dv, u[2] * dv);
        let step = (self.speed * dt).min(dist);
        self.position = Ned::new(
            self.position.north + u[0] * step,
            self.position.east + u[1] * step,
            self.position.down + u[2] * step,
        );
        self.velocity = Ned::new(u[0] * self.speed, u[1] * self.speed, u[2] * self.speed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fly(a: &mut Along, target: Ned, lim: &Limits, pace: f64, seconds: f64) -> (f64, f64) {
        let dt = 0.05;
        let (mut max_speed, mut max_change) = (0.0f64, 0.0f64);
        for _ in 0..(seconds / dt) as usize {
            let before = a.speed;
            a.step(dt, target, lim, pace);
            max_speed = max_speed.max(a.velocity.north.hypot(a.velocity.east));
            max_change = max_change.max((a.speed - before).abs() / dt);
        }
        (max_speed, max_change)
    }

    #[test]
    fn along_cruises_at_its_speed_and_stops_on_the_target() {
        let lim = Limits::px4_auto(5.0);
        let mut a = Along::new(Ned::new(0.0, 0.0, -40.0), 0.0);
        let target = Ned::new(100.0, 50.0, -40.0);
        let (max_speed, max_change) = fly(&mut a, target, &lim, 1.0, 40.0);
        assert_eq!(a.position, target);
        assert_eq!(a.speed, 0.0);
        assert!(max_speed <= 5.0 + 1e-9 && max_speed > 4.99, "{max_speed}");
        assert!(max_change <= 3.0 + 1e-9, "{max_change}");
    }

    #[test]
    fn along_keeps_to_the_segment_when_the_target_turns() {
        let lim = Limits::px4_auto(5.0);
        let mut a = Along::new(Ned::new(0.0, 0.0, -40.0), 5.0);
        a.step(0.05, Ned::new(500.0, 0.0, -40.0), &lim, 1.0);
        assert_eq!(a.velocity.north, 5.0);
        // Cruising north at 5 m/s, the target becomes a point due east: the point turns at
        // once, never goes north of where it was (a fence could be there), and takes the
        // corner from rest (none of its speed went east).
        let (north, target) = (a.position.north, Ned::new(a.position.north, 50.0, -40.0));
        a.step(0.05, target, &lim, 1.0);
        assert!(a.speed <= lim.accel * 0.05 + 1e-9, "{a:?}");
        for _ in 0..400 {
            a.step(0.05, target, &lim, 1.0);
            assert!((a.position.north - north).abs() < 1e-9, "{:?}", a.position);
        }
        assert_eq!(a.position, target);
    }

    #[test]
    fn along_climbs_no_faster_than_its_climb_rate() {
        let lim = Limits::px4_auto(5.0);
        let mut a = Along::new(Ned::new(0.0, 0.0, -10.0), 0.0);
        let target = Ned::new(10.0, 0.0, -40.0);
        for _ in 0..100 {
            a.step(0.05, target, &lim, 1.0);
            assert!(-a.velocity.down <= lim.climb + 1e-9, "{:?}", a.velocity);
        }
    }

    #[test]
    fn a_zero_pace_brakes_to_a_stop_at_the_acceleration_limit() {
        let lim = Limits::px4_auto(5.0);
        let mut a = Along::new(Ned::default(), 5.0);
        let (_, max_change) = fly(&mut a, Ned::new(500.0, 0.0, 0.0), &lim, 0.0, 2.0);
        assert_eq!(a.speed, 0.0);
        assert!(max_change <= 3.0 + 1e-9);
        // 5 m/s at 3 m/s² stops in 5/3 s: about 25/6 m.
        assert!((a.position.north - 25.0 / 6.0).abs() < 0.3, "{:?}", a.position);
    }
}
