//! Pixels to ground points with their uncertainty: the vehicle pose at a frame's capture
//! time (interpolated from the vehicle-state history, never the latest sample) and the
//! covariance of a projected point. The camera geometry itself is shared, in
//! `sar_interfaces::optics`.

use nalgebra::{Matrix2, SMatrix, UnitQuaternion, Vector3};
use sar_interfaces::messages::VehicleState;
pub use sar_interfaces::optics::{Camera, FlatGround, Pose, Terrain, in_image, pixel_of, project};
use std::collections::VecDeque;

/// Recent vehicle positions and attitudes, each as its own time series (PX4 measures them
/// at different instants), for the pose at any capture time.
///
/// Invariant: a pose is only ever interpolated between two samples around the time asked
/// for, in each series; never extrapolated, never "the latest, close enough".
#[derive(Debug, Default)]
pub struct PoseHistory {
    positions: VecDeque<(u64, Vector3<f64>)>,
    attitudes: VecDeque<(u64, UnitQuaternion<f64>)>,
}

/// Samples kept per series: 10 s at 50 Hz.
const HISTORY: usize = 500;

/// Appends `(t, v)` unless older than the newest sample; the same instant again replaces
/// it (a fresher fold of the same measurement).
fn push_sample<T>(series: &mut VecDeque<(u64, T)>, t: u64, v: T) {
    match series.back_mut() {
        Some((last, _)) if *last > t => return,
        Some((last, x)) if *last == t => {
            *x = v;
            return;
        }
        _ => {}
    }
    series.push_back((t, v));
    if series.len() > HISTORY {
        series.pop_front();
    }
}

/// The two samples around `t` and the fraction of the way from the first to the second.
fn around<T: Copy>(series: &VecDeque<(u64, T)>, t: u64) -> Option<(T, T, f64)> {
    let i = series.partition_point(|(s, _)| *s <= t);
    let (t0, v0) = *series.get(i.checked_sub(1)?)?;
    if t0 == t {
        return Some((v0, v0, 0.0));
    }
    let (t1, v1) = *series.get(i)?;
    Some((v0, v1, (t - t0) as f64 / (t1 - t0) as f64))
}

impl PoseHistory {
    pub fn push(&mut self, s: &VehicleState) {
        let p = Pose::from_state(s);
        push_sample(&mut self.positions, s.position_time_ns(), p.position);
        push_sample(&mut self.attitudes, s.attitude_time_ns(), p.attitude);
    }

    /// The pose at `t_ns`: linear in position, spherical-linear in attitude, each between
    /// its two samples around `t_ns`; `None` if either series does not reach `t_ns` yet or
    /// no longer goes back that far.
    pub fn at(&self, t_ns: u64) -> Option<Pose> {
        let (p0, p1, fp) = around(&self.positions, t_ns)?;
        let (a0, a1, fa) = around(&self.attitudes, t_ns)?;
        Some(Pose {
            position: p0.lerp(&p1, fp),
            attitude: a0.slerp(&a1, fa),
        })
    }

    /// Whether both series have a sample at or after `t_ns` (a pose at `t_ns` can be told
    /// now, or never will).
    pub fn reaches(&self, t_ns: u64) -> bool {
        self.positions.back().is_some_and(|(t, _)| *t >= t_ns)
            && self.attitudes.back().is_some_and(|(t, _)| *t >= t_ns)
    }
}

/// One-sigma errors of the inputs of a projection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectionNoise {
    pub pixel: f64,
    pub tilt_rad: f64,
    pub yaw_rad: f64,
    pub horizontal_m: f64,
    pub vertical_m: f64,
}

/// The ground point and its 2x2 covariance: first-order propagation of pixel, attitude and
/// position errors through the projection (numerical Jacobian). The error grows with
/// altitude (a pixel spans more ground, a degree of tilt moves the point further) and with
/// range off nadir.
pub fn project_with_covariance(
    cam: &Camera,
    pose: &Pose,
    u: f64,
    v: f64,
    noise: &ProjectionNoise,
    terrain: &dyn Terrain,
) -> Option<([f64; 2], Matrix2<f64>)> {
    let p0 = project(cam, pose, u, v, terrain)?;
    let sig = [
        noise.pixel,
        noise.pixel,
        noise.tilt_rad,
        noise.tilt_rad,
        noise.yaw_rad,
        noise.horizontal_m,
        noise.horizontal_m,
        noise.vertical_m,
    ];
    let mut j = SMatrix::<f64, 2, 8>::zeros();
    for (k, &s) in sig.iter().enumerate() {
        let h = s.max(1e-9);
        let (mut uu, mut vv, mut pose1) = (u, v, *pose);
        match k {
            0 => uu += h,
            1 => vv += h,
            // Small rotations about the body axes (roll, pitch) and the vertical (yaw).
            2 => pose1.attitude *= UnitQuaternion::from_euler_angles(h, 0.0, 0.0),
            3 => pose1.attitude *= UnitQuaternion::from_euler_angles(0.0, h, 0.0),
            4 => pose1.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, h) * pose1.attitude,
            5 => pose1.position.x += h,
            6 => pose1.position.y += h,
            _ => pose1.position.z += h,
        }
        let p1 = project(cam, &pose1, uu, vv, terrain)?;
        // Column k scaled by sigma_k: J diag(sigma) directly.
        j[(0, k)] = (p1[0] - p0[0]) / h * s;
        j[(1, k)] = (p1[1] - p0[1]) / h * s;
    }
    Some((p0, j * j.transpose()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::messages::Ned;

    fn level(n: f64, e: f64, alt: f64, yaw: f64) -> Pose {
        Pose {
            position: Vector3::new(n, e, -alt),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        }
    }

    fn noise() -> ProjectionNoise {
        ProjectionNoise {
            pixel: 3.0,
            tilt_rad: 1f64.to_radians(),
            yaw_rad: 2f64.to_radians(),
            horizontal_m: 1.0,
            vertical_m: 0.5,
        }
    }

    #[test]
    fn nadir_centre_pixel_is_straight_below() {
        let cam = Camera::new(640, 480, 69.0, -90.0);
        let p = project(&cam, &level(10.0, 20.0, 40.0, 0.3), 320.0, 240.0, &FlatGround).unwrap();
        assert!((p[0] - 10.0).abs() < 1e-9 && (p[1] - 20.0).abs() < 1e-9, "{p:?}");
    }

    #[test]
    fn nadir_image_right_edge_is_half_the_footprint_to_the_right() {
        let cam = Camera::new(640, 480, 69.0, -90.0);
        // Heading north: image right is east, image top is north.
        let half = 40.0 * 34.5f64.to_radians().tan();
        let p = project(&cam, &level(0.0, 0.0, 40.0, 0.0), 640.0, 240.0, &FlatGround).unwrap();
        assert!((p[0]).abs() < 1e-9 && (p[1] - half).abs() < 1e-9, "{p:?}");
        let top = project(&cam, &level(0.0, 0.0, 40.0, 0.0), 320.0, 0.0, &FlatGround).unwrap();
        assert!(
            top[0] > 20.0 && top[1].abs() < 1e-9,
            "image top is ahead: {top:?}"
        );
        // Heading east (yaw 90 deg): image right is south.
        let p = project(
            &cam,
            &level(0.0, 0.0, 40.0, std::f64::consts::FRAC_PI_2),
            640.0,
            240.0,
            &FlatGround,
        )
        .unwrap();
        assert!((p[0] + half).abs() < 1e-9 && p[1].abs() < 1e-9, "{p:?}");
    }

    #[test]
    fn pitched_camera_with_roll_pitch_yaw_hits_the_known_point() {
        // Camera 45 deg below the horizon: the centre ray from 40 m meets the ground 40 m ahead.
        let cam = Camera::new(640, 480, 69.0, -45.0);
        let p = project(&cam, &level(0.0, 0.0, 40.0, 0.0), 320.0, 240.0, &FlatGround).unwrap();
        assert!((p[0] - 40.0).abs() < 1e-9 && p[1].abs() < 1e-9, "{p:?}");
        // Pitch the vehicle 15 deg nose down: the ray is now 60 deg down: 40 / tan 60 ahead.
        let pose = Pose {
            position: Vector3::new(0.0, 0.0, -40.0),
            attitude: UnitQuaternion::from_euler_angles(0.0, (-15f64).to_radians(), 0.0),
        };
        let p = project(&cam, &pose, 320.0, 240.0, &FlatGround).unwrap();
        assert!((p[0] - 40.0 / 60f64.to_radians().tan()).abs() < 1e-9, "{p:?}");
    }

    /// Roll and yaw against numbers worked by hand from the conventions (NED world, FRD
    /// body, roll right wing down, image top ahead for a nadir camera), not from `optics`:
    /// the golden recording is made with the same `optics` the tracker inverts, so a
    /// convention error there would cancel out.
    #[test]
    fn roll_and_yaw_move_the_ground_point_where_worked_out_by_hand() {
        let nadir = Camera::new(640, 480, 69.0, -90.0);
        let roll = 10f64.to_radians();
        let at = |roll: f64, yaw: f64| Pose {
            position: Vector3::new(0.0, 0.0, -40.0),
            attitude: UnitQuaternion::from_euler_angles(roll, 0.0, yaw),
        };
        let close = |p: [f64; 2], n: f64, e: f64| (p[0] - n).abs() < 1e-6 && (p[1] - e).abs() < 1e-6;
        // Heading north, right wing down: the belly faces west, the centre ray lands
        // 40 tan 10° = 7.053 m west.
        let p = project(&nadir, &at(roll, 0.0), 320.0, 240.0, &FlatGround).unwrap();
        assert!(close(p, 0.0, -7.053_079_2), "{p:?}");
        // The image's right edge is 34.5° right of the belly: 24.5° east of vertical,
        // 40 tan 24.5° = 18.229 m east.
        let p = project(&nadir, &at(roll, 0.0), 640.0, 240.0, &FlatGround).unwrap();
        assert!(close(p, 0.0, 18.229_050_2), "{p:?}");
        // Heading east, right wing (south) down: the belly faces north.
        let p = project(
            &nadir,
            &at(roll, std::f64::consts::FRAC_PI_2),
            320.0,
            240.0,
            &FlatGround,
        )
        .unwrap();
        assert!(close(p, 7.053_079_2, 0.0), "{p:?}");
        // Camera 45° down, heading east, level: the centre ray lands 40 m east. The image's
        // right edge adds tan 34.5° of the camera's x axis (body right: south) to its unit
        // axis; the ray meets the ground at 40 / sin 45° along it: 40 tan 34.5° / sin 45°
        // = 38.878 m south, still 40 m east.
        let forward = Camera::new(640, 480, 69.0, -45.0);
        let east = at(0.0, std::f64::consts::FRAC_PI_2);
        let p = project(&forward, &east, 320.0, 240.0, &FlatGround).unwrap();
        assert!(close(p, 0.0, 40.0), "{p:?}");
        let right = project(&forward, &east, 640.0, 240.0, &FlatGround).unwrap();
        assert!(close(right, -38.878_482_1, 40.0), "{right:?}");
    }

    #[test]
    fn covariance_grows_with_altitude() {
        let cam = Camera::new(640, 480, 69.0, -90.0);
        let trace = |alt: f64| {
            let (_, c) = project_with_covariance(
                &cam,
                &level(0.0, 0.0, alt, 0.0),
                400.0,
                300.0,
                &noise(),
                &FlatGround,
            )
            .unwrap();
            c.trace()
        };
        assert!(
            trace(20.0) < trace(40.0) && trace(40.0) < trace(80.0),
            "{} {} {}",
            trace(20.0),
            trace(40.0),
            trace(80.0)
        );
        // And with range off nadir (the corner pixel against the centre).
        let (_, centre) = project_with_covariance(
            &cam,
            &level(0.0, 0.0, 40.0, 0.0),
            320.0,
            240.0,
            &noise(),
            &FlatGround,
        )
        .unwrap();
        let (_, corner) =
            project_with_covariance(&cam, &level(0.0, 0.0, 40.0, 0.0), 0.0, 0.0, &noise(), &FlatGround)
                .unwrap();
        assert!(corner.trace() > centre.trace());
    }

    #[test]
    fn pose_is_interpolated_at_capture_time() {
        let mut h = PoseHistory::default();
        let mut s = VehicleState {
            stamp_ns: 1_000_000_000,
            position_ned: Ned::new(0.0, 0.0, -40.0),
            ..Default::default()
        };
        h.push(&s);
        s.stamp_ns = 1_100_000_000;
        s.position_ned = Ned::new(1.0, 0.0, -40.0);
        h.push(&s);
        let p = h.at(1_025_000_000).unwrap();
        assert!((p.position.x - 0.25).abs() < 1e-12);
        assert!(h.at(900_000_000).is_none(), "before the history");
        // Past the newest state: never extrapolated, however close.
        assert!(h.at(1_100_000_001).is_none() && !h.reaches(1_100_000_001));
        assert!(h.at(1_100_000_000).is_some() && h.reaches(1_100_000_000));
    }

    #[test]
    fn position_and_attitude_are_interpolated_on_their_own_stamps() {
        // PX4 sends attitude at 50 Hz and position at 30 Hz: one state carries both, each
        // measured at its own instant.
        let mut h = PoseHistory::default();
        let yaw = |deg: f64| {
            let q = UnitQuaternion::from_euler_angles(0.0, 0.0, deg.to_radians());
            sar_interfaces::messages::Quaternion {
                w: q.w,
                x: q.i,
                y: q.j,
                z: q.k,
            }
        };
        let state = |stamp, pos_t, n, att_t, deg| VehicleState {
            stamp_ns: stamp,
            position_stamp_ns: pos_t,
            position_ned: Ned::new(n, 0.0, -40.0),
            attitude_stamp_ns: att_t,
            attitude: yaw(deg),
            ..Default::default()
        };
        h.push(&state(100, 100, 0.0, 80, 0.0));
        h.push(&state(120, 100, 0.0, 120, 40.0)); // a new attitude, the same position
        assert!(!h.reaches(110), "no position after 110 yet");
        h.push(&state(140, 140, 4.0, 120, 40.0)); // a new position
        let p = h.at(110).unwrap();
        // Position: a quarter of the way from 100 to 140; attitude: 3/4 of the way 80 -> 120.
        assert!((p.position.x - 1.0).abs() < 1e-12, "{:?}", p.position);
        let (_, _, y) = p.attitude.euler_angles();
        assert!((y.to_degrees() - 30.0).abs() < 1e-9, "{}", y.to_degrees());
    }
}
