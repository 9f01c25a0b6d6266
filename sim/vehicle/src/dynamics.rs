//! Point-mass multicopter under PX4's two kinds of position control, and a battery that
//! drains with time and speed. In PX4's auto modes (takeoff, Hold, Return, Land) the body
//! flies a smoothed path at cruise speed ([`Body::step`], [`sar_mavlink::motion`]); in
//! offboard it is PX4's position controller with nothing in front of it
//! ([`Body::step_offboard`], `PositionControl.cpp`): velocity = feed-forward + MPC_XY_P x
//! position error up to MPC_XY_VEL_MAX (12 m/s), acceleration = feed-forward +
//! MPC_XY_VEL_P_ACC x velocity error up to the tilt limit (MPC_TILTMAX_AIR, 45 degrees). A far position-only
//! setpoint is flown at 12 m/s, as PX4 flies it, not at the plan's speed.
//!
//! Invariants: in auto modes speed never exceeds the limits and acceleration never exceeds
//! `accel`; in offboard the horizontal acceleration never exceeds g tan(tilt max); the body
//! never goes below the ground (down = 0 at home height).

use sar_interfaces::messages::{Ned, Quaternion};
use sar_interfaces::scenario::BatteryModel;
use sar_mavlink::motion;

const G: f64 = 9.81;

/// PX4's multicopter position controller in offboard (its parameters' defaults, v1.15).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4PositionControl {
    /// MPC_XY_P, MPC_Z_P: position error to velocity, 1/s.
    pub xy_p: f64,
    pub z_p: f64,
    /// MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC: velocity error to acceleration, 1/s.
    pub xy_vel_p: f64,
    pub z_vel_p: f64,
    /// MPC_XY_VEL_MAX, m/s.
    pub xy_vel_max: f64,
    /// MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN, m/s.
    pub z_vel_max_up: f64,
    pub z_vel_max_dn: f64,
    /// MPC_TILTMAX_AIR, degrees: the horizontal acceleration is at most g tan of it.
    pub tilt_max_deg: f64,
    /// How fast the airframe reaches a commanded acceleration (tilting takes time: the
    /// attitude loop and the motors), s: what makes a real vehicle trail its setpoint.
    pub response_s: f64,
}

impl Default for Px4PositionControl {
    fn default() -> Self {
        Self {
            xy_p: 0.95,
            z_p: 1.0,
            xy_vel_p: 1.8,
            z_vel_p: 4.0,
            xy_vel_max: 12.0,
            z_vel_max_up: 3.0,
            z_vel_max_dn: 1.5,
            tilt_max_deg: 45.0,
            response_s: 0.15,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// How the auto modes fly (MPC_XY_CRUISE, MPC_Z_V_AUTO_UP/DN, MPC_ACC_HOR).
    pub auto: motion::Limits,
    /// How offboard setpoints are flown.
    pub offboard: Px4PositionControl,
    /// Yaw rate limit, rad/s (PX4 MPC_YAWRAUTO_MAX: 45 deg/s).
    pub yaw_rate_max: f64,
}

impl Limits {
    /// PX4's defaults with auto-mode cruise speed `speed_xy`.
    pub fn new(speed_xy: f64) -> Self {
        Self {
            auto: motion::Limits::px4_auto(speed_xy),
            offboard: Px4PositionControl::default(),
            yaw_rate_max: 45f64.to_radians(),
        }
    }
}

/// An offboard setpoint as PX4 reads SET_POSITION_TARGET_LOCAL_NED: each part absent when
/// its type-mask bits say ignore.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OffboardTarget {
    pub position: Option<Ned>,
    /// Velocity feed-forward, m/s.
    pub velocity: Option<Ned>,
    /// Acceleration feed-forward, m/s².
    pub acceleration: Option<Ned>,
    pub yaw: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    pub position: Ned,
    /// Velocity through the air, m/s.
    pub velocity: Ned,
    pub yaw_rad: f64,
    /// The wind, (north, east) m/s: it carries the body while it is off the ground, and the
    /// controllers feed back the velocity over the ground (PX4's estimate is GNSS-aided),
    /// so they reject it after a transient.
    pub wind: [f64; 2],
    /// Last commanded acceleration (for the attitude), m/s².
    accel: [f64; 3],
}

impl Default for Body {
    fn default() -> Self {
        Self {
            position: Ned::default(),
            velocity: Ned::default(),
            yaw_rad: 0.0,
            wind: [0.0, 0.0],
            accel: [0.0; 3],
        }
    }
}

/// PX4's `ControlMath::constrainXY`: `v0 + v1` limited to `max`, keeping as much of `v0`
/// (the position controller's part) as fits and filling up with `v1` (the feed-forward).
fn constrain_xy(v0: [f64; 2], v1: [f64; 2], max: f64) -> [f64; 2] {
    let sum = [v0[0] + v1[0], v0[1] + v1[1]];
    if sum[0].hypot(sum[1]) <= max {
        return sum;
    }
    let n0 = v0[0].hypot(v0[1]);
    if n0 >= max {
        return [v0[0] / n0 * max, v0[1] / n0 * max];
    }
    // |v0 + s v1| = max for the s in [0, 1] that solves the quadratic.
    let (a, b, c) = (
        v1[0] * v1[0] + v1[1] * v1[1],
        2.0 * (v0[0] * v1[0] + v0[1] * v1[1]),
        n0 * n0 - max * max,
    );
    let s = ((-b + (b * b - 4.0 * a * c).max(0.0).sqrt()) / (2.0 * a)).clamp(0.0, 1.0);
    [v0[0] + s * v1[0], v0[1] + s * v1[1]]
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

    /// The velocity over the ground (what GNSS and PX4's estimate report), m/s.
    pub fn ground_velocity(&self) -> Ned {
        let mut v = self.velocity;
        if !self.on_ground() {
            v.north += self.wind[0];
            v.east += self.wind[1];
        }
        v
    }

    /// Advances `dt` seconds as PX4's auto modes fly: toward `target` at cruise speed (or
    /// braking to a stop with `None`), yawing to `yaw` if given, else along the velocity.
    pub fn step(&mut self, dt: f64, target: Option<Ned>, yaw: Option<f64>, lim: &Limits) {
        let wanted = match target {
            Some(t) => motion::approach_velocity(self.position, t, &lim.auto),
            None => Ned::default(),
        };
        let a = motion::limited_accel(self.ground_velocity(), wanted, dt, lim.auto.accel);
        self.integrate(dt, a, yaw, lim);
    }

    /// Advances `dt` seconds as PX4's position controller flies an offboard setpoint.
    pub fn step_offboard(&mut self, dt: f64, sp: &OffboardTarget, lim: &Limits) {
        let c = &lim.offboard;
        let (p, v) = (self.position, self.ground_velocity());
        let from_position = sp.position.map_or([0.0; 3], |t| {
            [
                (t.north - p.north) * c.xy_p,
                (t.east - p.east) * c.xy_p,
                (t.down - p.down) * c.z_p,
            ]
        });
        let ff = sp.velocity.unwrap_or_default();
        let xy = constrain_xy(
            [from_position[0], from_position[1]],
            [ff.north, ff.east],
            c.xy_vel_max,
        );
        let vz = (from_position[2] + ff.down).clamp(-c.z_vel_max_up, c.z_vel_max_dn);
        let aff = sp.acceleration.unwrap_or_default();
        let mut a = [
            aff.north + (xy[0] - v.north) * c.xy_vel_p,
            aff.east + (xy[1] - v.east) * c.xy_vel_p,
            aff.down + (vz - v.down) * c.z_vel_p,
        ];
        let ah = a[0].hypot(a[1]);
        let a_max = G * c.tilt_max_deg.to_radians().tan();
        if ah > a_max {
            a[0] *= a_max / ah;
            a[1] *= a_max / ah;
        }
        a[2] = a[2].clamp(-0.5 * G, 0.5 * G);
        let k = (dt / c.response_s).min(1.0);
        let reached = std::array::from_fn(|i| self.accel[i] + (a[i] - self.accel[i]) * k);
        self.integrate(dt, reached, sp.yaw, lim);
    }

    fn integrate(&mut self, dt: f64, a: [f64; 3], yaw: Option<f64>, lim: &Limits) {
        let (p, v) = (self.position, self.velocity);
        self.accel = a;
        self.velocity = Ned::new(v.north + a[0] * dt, v.east + a[1] * dt, v.down + a[2] * dt);
        let g = self.ground_velocity();
        self.position = Ned::new(p.north + g.north * dt, p.east + g.east * dt, p.down + g.down * dt);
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
        self.percent = (self.percent - self.model.drain_percent_per_s(horizontal_speed) * dt).max(0.0);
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
