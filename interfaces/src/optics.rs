//! The camera's geometry, shared by the renderer that makes frames, the tracker that
//! locates detections in them and the synthetic detector: a pinhole camera on a mount,
//! the vehicle pose, rays from pixels to the ground and ground points to pixels.
//!
//! Frames: body is FRD (x forward, y right, z down); the camera is OpenCV-style (x right,
//! y down, z along the optical axis), mounted `mount_pitch_deg` below the horizon (-90:
//! straight down, image top towards the nose). Invariant: `project(pixel_of(p)) == p` for a
//! ground point p in view.

use crate::messages::{BoundingBox, Ned, VehicleState};
use crate::scenario::Victim;
use nalgebra::{UnitQuaternion, Vector3};

/// The height of the ground under a point; a seam for a terrain model.
pub trait Terrain {
    /// Down coordinate (NED about home) of the ground at (north, east).
    fn ground_down(&self, north: f64, east: f64) -> f64;
}

/// Flat ground at home's altitude.
pub struct FlatGround;

impl Terrain for FlatGround {
    fn ground_down(&self, _: f64, _: f64) -> f64 {
        0.0
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub width: f64,
    pub height: f64,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Camera axes in the body frame (columns: image x, image y, optical axis).
    r_body_cam: nalgebra::Matrix3<f64>,
}

impl Camera {
    /// A pinhole camera of `width` x `height` pixels with horizontal field of view
    /// `hfov_deg`, square pixels, principal point at the centre.
    pub fn new(width: u32, height: u32, hfov_deg: f64, mount_pitch_deg: f64) -> Self {
        let fx = (width as f64 / 2.0) / (hfov_deg.to_radians() / 2.0).tan();
        let a = (-mount_pitch_deg).to_radians();
        let z = Vector3::new(a.cos(), 0.0, a.sin());
        let x = Vector3::new(0.0, 1.0, 0.0);
        let y = z.cross(&x);
        Self {
            width: width as f64,
            height: height as f64,
            fx,
            fy: fx,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            r_body_cam: nalgebra::Matrix3::from_columns(&[x, y, z]),
        }
    }
}

/// Where the camera is and how it is turned at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position: Vector3<f64>,
    /// Body to NED.
    pub attitude: UnitQuaternion<f64>,
}

impl Pose {
    pub fn from_state(s: &VehicleState) -> Self {
        let q = s.attitude;
        Self {
            position: Vector3::new(s.position_ned.north, s.position_ned.east, s.position_ned.down),
            attitude: UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z)),
        }
    }
}

/// The ground point seen at pixel (u, v), or `None` when the ray does not meet the
/// ground ahead (above the horizon), or when any input is not finite (a NaN pose must
/// never become a NaN ROI).
pub fn project(cam: &Camera, pose: &Pose, u: f64, v: f64, terrain: &dyn Terrain) -> Option<[f64; 2]> {
    let q = pose.attitude.quaternion();
    let finite = [u, v, q.w, q.i, q.j, q.k]
        .iter()
        .chain(pose.position.iter())
        .all(|x| x.is_finite());
    if !finite {
        return None;
    }
    let d_cam = Vector3::new((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0);
    let d = pose.attitude * (cam.r_body_cam * d_cam);
    if d.z <= 1e-6 {
        return None;
    }
    // Intersect with the terrain: a few fixed-point steps (one for flat ground).
    let mut ground = terrain.ground_down(pose.position.x, pose.position.y);
    let mut p = pose.position;
    for _ in 0..4 {
        let t = (ground - pose.position.z) / d.z;
        if t <= 0.0 {
            return None;
        }
        p = pose.position + d * t;
        let g = terrain.ground_down(p.x, p.y);
        if (g - ground).abs() < 0.01 {
            break;
        }
        ground = g;
    }
    (p.x.is_finite() && p.y.is_finite()).then_some([p.x, p.y])
}

/// The pixel where ground point `p` appears, if in front of the camera.
pub fn pixel_of(cam: &Camera, pose: &Pose, p: Ned) -> Option<[f64; 2]> {
    let world = Vector3::new(p.north, p.east, p.down) - pose.position;
    let c = cam.r_body_cam.transpose() * (pose.attitude.inverse() * world);
    if c.z <= 1e-6 {
        return None;
    }
    Some([cam.cx + cam.fx * c.x / c.z, cam.cy + cam.fy * c.y / c.z])
}

/// Whether pixel (u, v) is inside the image.
pub fn in_image(cam: &Camera, px: [f64; 2]) -> bool {
    px[0] >= 0.0 && px[0] < cam.width && px[1] >= 0.0 && px[1] < cam.height
}

impl Camera {
    /// The ray through pixel (u, v) in NED (not normalised; its down part is 1 for a
    /// nadir camera at the image centre).
    pub fn ray(&self, pose: &Pose, u: f64, v: f64) -> Vector3<f64> {
        let d_cam = Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0);
        pose.attitude * (self.r_body_cam * d_cam)
    }
}

/// The box a victim's body makes in the image, with its class (0 lying, 1 standing), if
/// all of it is in view: the outline the renderer draws on the ground, a 1.8 m x 0.5 m
/// body lying, head and shoulders (0.3 m x 0.56 m) standing, seen from above (the flat
/// world has no height, so the box centre is the ground contact for both).
pub fn victim_box(cam: &Camera, pose: &Pose, v: &Victim) -> Option<(BoundingBox, u32)> {
    let (s, c) = v.heading_rad.sin_cos();
    let (n, e) = (v.position[0], v.position[1]);
    let (len, wid) = if v.lying { (0.9, 0.25) } else { (0.15, 0.28) };
    let mut pts = Vec::new();
    for (a, b) in [(len, wid), (len, -wid), (-len, wid), (-len, -wid)] {
        pts.push(Ned::new(n + a * c - b * s, e + a * s + b * c, 0.0));
    }
    let px: Vec<[f64; 2]> = pts
        .iter()
        .map(|p| pixel_of(cam, pose, *p))
        .collect::<Option<_>>()?;
    if !px.iter().all(|p| in_image(cam, *p)) {
        return None;
    }
    let (mut x1, mut y1, mut x2, mut y2) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &px {
        x1 = x1.min(p[0]);
        y1 = y1.min(p[1]);
        x2 = x2.max(p[0]);
        y2 = y2.max(p[1]);
    }
    Some((
        BoundingBox {
            x1: x1 as f32,
            y1: y1 as f32,
            x2: x2 as f32,
            y2: y2 as f32,
        },
        if v.lying { 0 } else { 1 },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nadir(at: Vector3<f64>) -> Pose {
        Pose {
            position: at,
            attitude: UnitQuaternion::identity(),
        }
    }

    #[test]
    fn non_finite_input_projects_to_nothing() {
        let cam = Camera::new(640, 480, 69.0, -90.0);
        let ok = nadir(Vector3::new(10.0, 20.0, -40.0));
        let centre = project(&cam, &ok, 320.0, 240.0, &FlatGround).unwrap();
        assert!(
            (centre[0] - 10.0).abs() < 1e-9 && (centre[1] - 20.0).abs() < 1e-9,
            "{centre:?}"
        );
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(project(&cam, &ok, bad, 240.0, &FlatGround), None);
            assert_eq!(project(&cam, &ok, 320.0, bad, &FlatGround), None);
            assert_eq!(
                project(
                    &cam,
                    &nadir(Vector3::new(bad, 0.0, -40.0)),
                    320.0,
                    240.0,
                    &FlatGround
                ),
                None
            );
            assert_eq!(
                project(
                    &cam,
                    &nadir(Vector3::new(0.0, 0.0, bad)),
                    320.0,
                    240.0,
                    &FlatGround
                ),
                None
            );
            let q = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(bad, 0.0, 0.0, 0.0));
            let pose = Pose {
                position: ok.position,
                attitude: q,
            };
            assert_eq!(project(&cam, &pose, 320.0, 240.0, &FlatGround), None);
        }
    }
}
