//! Point-mass multicopter with speed and acceleration limits, a position controller of the
//! kind PX4 and ArduPilot use (square-root braking curve, linear near the target), and a
//! battery that drains with time and speed.
//!
//! Invariants: speed never exceeds the horizontal/vertical limits, acceleration never
//! exceeds `accel_max`, and the body never goes below the ground (down = 0 at home height).

use sar_interfaces::messages::{Ned, Quaternion};
use sar_interfaces::scenario::BatteryModel;

const G: f64 = 9.81;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Horizontal cruise speed, m/s.
    pub speed_xy: f64,
    /// Climb rate, m/s (PX4 MPC_Z_VEL_MAX_UP: 3).
    pub climb: f64,
    /// Descent rate, m/s (PX4 MPC_Z_VEL_MAX_DN: 1.5).
    pub descend: f64,
    /// Acceleration limit, m/s² (PX4 MPC_ACC_HOR: 3).
    pub accel_max: f64,
    /// Yaw rate limit, rad/s (PX4 MPC_YAWRAUTO_MAX: 45 deg/s).
    pub yaw_rate_max: f64,
}

impl Limits {
    pub fn new(speed_xy: f64) -> Self {
        Self {
            speed_xy,
            climb: 3.0,
            descend: 1.5,
            accel_max: 3.0,
            yaw_rate_max: 45f64.to_radians(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    pub position: Ned,
    pub velocity: Ned,
    pub yaw_rad: f64,
    /// Last commanded acceleration (for the attitude), m/s².
    accel: [f64; 3],
}

impl Default for Body {
    fn default() -> Self {
        Self {
            position: Ned::default(),
            velocity: Ned::default(),
            yaw_rad: 0.0,
            accel: [0.0; 3],
        }
    }
}

/// Desired speed toward a target `dist` away: cruise, braking so as to stop at the
/// target with `accel`, linear in the last metres.
fn approach_speed(dist: f64, cruise: f64, accel: f64) -> f64 {
    cruise.min((2.0 * accel * 0.8 * dist).sqrt()).min(1.5 * dist)
}

impl Body {
    /// At rest at `position`.
    pub fn at(position: Ned) -> Self {
        Self {
            position,
            ..Default::default()
        }
    }

    pub fn on_ground(&self) -> bool {
        self.position.down >= -0.05
    }

    /// Advances `dt` seconds flying toward `target` (or braking to a stop with `None`),
    /// yawing to `yaw` if given, else along the velocity.
    pub fn step(&mut self, dt: f64, target: Option<Ned>, yaw: Option<f64>, lim: &Limits) {
        let p = self.position;
        let v = self.velocity;
        let desired = match target {
            Some(t) => {
                let (dn, de) = (t.north - p.north, t.east - p.east);
                let dxy = dn.hypot(de);
                let sxy = approach_speed(dxy, lim.speed_xy, lim.accel_max);
                let (vn, ve) = if dxy > 1e-6 {
                    (dn / dxy * sxy, de / dxy * sxy)
                } else {
                    (0.0, 0.0)
                };
                let dz = t.down - p.down;
                let vz_limit = if dz < 0.0 { lim.climb } else { lim.descend };
                let vz = dz.signum() * approach_speed(dz.abs(), vz_limit, lim.accel_max);
                [vn, ve, vz]
            }
            None => [0.0; 3],
        };
        let mut a = [
            (desired[0] - v.north) / dt,
            (desired[1] - v.east) / dt,
            (desired[2] - v.down) / dt,
        ];
        let ah = a[0].hypot(a[1]);
        if ah > lim.accel_max {
            a[0] *= lim.accel_max / ah;
            a[1] *= lim.accel_max / ah;
        }
        a[2] = a[2].clamp(-lim.accel_max, lim.accel_max);
        self.accel = a;
        self.velocity = Ned::new(v.north + a[0] * dt, v.east + a[1] * dt, v.down + a[2] * dt);
        self.position = Ned::new(
            p.north + self.velocity.north * dt,
            p.east + self.velocity.east * dt,
            p.down + self.velocity.down * dt,
        );
        if self.position.down > 0.0 {
            self.position.down = 0.0;
            self.velocity.down = self.velocity.down.min(0.0);
            if self.on_ground() {
                self.velocity.north *= 0.5;
                self.velocity.east *= 0.5;
            }
        }
        let speed = self.velocity.north.hypot(self.velocity.east);
        let wanted = match yaw {
            Some(y) => Some(y),
            None if speed > 1.0 => Some(self.velocity.east.atan2(self.velocity.north)),
            None => None,
        };
        if let Some(y) = wanted {
            // Turn the short way round, no faster than the yaw-rate limit.
            let err = (y - self.yaw_rad + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            let max = lim.yaw_rate_max * dt;
            self.yaw_rad = (self.yaw_rad + err.clamp(-max, max)).rem_euclid(std::f64::consts::TAU);
        }
    }

    /// Attitude from the acceleration the rotors must produce (small-angle multicopter:
    /// tilt into the acceleration) and the heading.
    pub fn attitude(&self) -> Quaternion {
        let (s, c) = self.yaw_rad.sin_cos();
        // Acceleration in the heading frame (forward, right).
        let fwd = c * self.accel[0] + s * self.accel[1];
        let right = -s * self.accel[0] + c * self.accel[1];
        let pitch = (-fwd / G).atan();
        let roll = (right / G).atan();
        euler_to_quaternion(roll, pitch, self.yaw_rad)
    }
}

/// Roll, pitch, yaw (ZYX, aerospace) to a unit quaternion, w first.
pub fn euler_to_quaternion(roll: f64, pitch: f64, yaw: f64) -> Quaternion {
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (yaw / 2.0).sin_cos();
    Quaternion {
        w: cr * cp * cy + sr * sp * sy,
        x: sr * cp * cy - cr * sp * sy,
        y: cr * sp * cy + sr * cp * sy,
        z: cr * cp * sy - sr * sp * cy,
    }
}

/// Charge left, drained per the scenario's model while armed.
#[derive(Debug, Clone)]
pub struct Battery {
    pub percent: f64,
    model: BatteryModel,
}

impl Battery {
    pub fn new(model: &BatteryModel) -> Self {
        Self {
            percent: model.initial_percent,
            model: model.clone(),
        }
    }

    pub fn drain(&mut self, dt: f64, horizontal_speed: f64) {
        let per_min = self.model.hover_drain_pct_per_min
            + self.model.speed_drain_pct_per_min_per_m_s * horizontal_speed;
        self.percent = (self.percent - per_min * dt / 60.0).max(0.0);
    }

    pub fn lose(&mut self, percent: f64) {
        self.percent = (self.percent - percent).max(0.0);
    }

    /// Pack voltage: 3.5 V a cell empty to 4.2 V full, linear (good enough for a display).
    pub fn voltage(&self) -> f64 {
        self.model.cells as f64 * (3.5 + 0.7 * self.percent / 100.0)
    }

    pub fn cell_mv(&self) -> u16 {
        ((3.5 + 0.7 * self.percent / 100.0) * 1000.0) as u16
    }

    pub fn cells(&self) -> u32 {
        self.model.cells
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fly(body: &mut Body, target: Ned, seconds: f64, lim: &Limits) -> (f64, f64) {
        let dt = 0.01;
        let (mut max_speed, mut max_accel) = (0.0f64, 0.0f64);
        let mut prev = body.velocity;
        for _ in 0..(seconds / dt) as usize {
            body.step(dt, Some(target), None, lim);
            let v = body.velocity;
            max_speed = max_speed.max(v.north.hypot(v.east));
            max_accel = max_accel.max(((v.north - prev.north) / dt).hypot((v.east - prev.east) / dt));
            prev = v;
        }
        (max_speed, max_accel)
    }

    #[test]
    fn reaches_a_target_within_limits_and_stops_on_it() {
        let lim = Limits::new(5.0);
        let mut b = Body {
            position: Ned::new(0.0, 0.0, -40.0),
            ..Default::default()
        };
        let target = Ned::new(100.0, 50.0, -40.0);
        // 112 m at 5 m/s is 22.4 s; allow the acceleration and braking.
        let (max_speed, max_accel) = fly(&mut b, target, 30.0, &lim);
        assert!(b.position.horizontal_distance(&target) < 0.2, "{:?}", b.position);
        assert!(max_speed <= 5.0 + 1e-9, "{max_speed}");
        assert!(max_accel <= 3.0 + 1e-6, "{max_accel}");
        assert!(b.velocity.north.hypot(b.velocity.east) < 0.2);
    }

    #[test]
    fn climbs_at_the_climb_rate_and_never_sinks_below_ground() {
        let lim = Limits::new(5.0);
        let mut b = Body::default();
        for _ in 0..500 {
            b.step(0.01, Some(Ned::new(0.0, 0.0, -40.0)), None, &lim);
            assert!(-b.velocity.down <= 3.0 + 1e-9);
        }
        assert!((-b.position.down - 12.0).abs() < 2.0, "{:?}", b.position);
        for _ in 0..10_000 {
            b.step(0.01, Some(Ned::new(0.0, 0.0, 10.0)), None, &lim);
            assert!(b.position.down <= 0.0);
        }
        assert!(b.on_ground());
    }

    #[test]
    fn level_flight_attitude_is_the_heading() {
        let q = euler_to_quaternion(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        assert!((q.w - 0.5f64.sqrt()).abs() < 1e-12 && (q.z - 0.5f64.sqrt()).abs() < 1e-12);
        let norm = |q: Quaternion| (q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z).sqrt();
        assert!((norm(euler_to_quaternion(0.3, -0.2, 1.0)) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn battery_drains_faster_when_moving() {
        let model = BatteryModel::default();
        let (mut hover, mut cruise) = (Battery::new(&model), Battery::new(&model));
        hover.drain(60.0, 0.0);
        cruise.drain(60.0, 5.0);
        assert!((hover.percent - 97.0).abs() < 1e-9);
        assert!((cruise.percent - 96.0).abs() < 1e-9);
        assert!(cruise.voltage() < Battery::new(&model).voltage());
    }
}
