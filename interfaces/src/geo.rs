//! Geodesy and plane geometry every service shares: WGS84 ↔ local NED about home, and
//! polygons (the geofence) in the local frame.
//!
//! The local frame is the one PX4 flies in: its `MapProjection` (`src/lib/geo/geo.cpp`),
//! an azimuthal equidistant projection on a sphere of 6,371,000 m about the reference
//! point, with down the height below it. Setpoints go to PX4 in its local frame while
//! positions come as latitude and longitude, so the two conversions must be PX4's own: the
//! WGS84 tangent plane is 0.29 % longer east at 47° N, and flown against a real PX4 it put
//! the vehicle 1.8 m east of where the stack thought, 600 m from home (0.6 m outside the
//! fence). Invariant: `to_geo(to_ned(p))` returns `p` to well under a millimetre anywhere
//! within the mission area.

use crate::messages::{GeoPoint, Ned};
use serde::{Deserialize, Serialize};

/// PX4's `CONSTANTS_RADIUS_OF_EARTH`, m.
const PX4_EARTH_RADIUS_M: f64 = 6_371_000.0;

/// The local North-East-Down frame with its origin at `home`, as PX4 projects it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFrame {
    pub home: GeoPoint,
}

impl LocalFrame {
    pub fn new(home: GeoPoint) -> Self {
        Self { home }
    }

    /// PX4's `MapProjection::project`, with down from the altitudes.
    pub fn to_ned(&self, p: &GeoPoint) -> Ned {
        let (ref_lat, ref_lon) = (self.home.lat_deg.to_radians(), self.home.lon_deg.to_radians());
        let (lat, lon) = (p.lat_deg.to_radians(), p.lon_deg.to_radians());
        let cos_d_lon = (lon - ref_lon).cos();
        let arg = (ref_lat.sin() * lat.sin() + ref_lat.cos() * lat.cos() * cos_d_lon).clamp(-1.0, 1.0);
        let c = arg.acos();
        let k = if c.abs() > 0.0 { c / c.sin() } else { 1.0 };
        Ned::new(
            k * (ref_lat.cos() * lat.sin() - ref_lat.sin() * lat.cos() * cos_d_lon) * PX4_EARTH_RADIUS_M,
            k * lat.cos() * (lon - ref_lon).sin() * PX4_EARTH_RADIUS_M,
            self.home.alt_m - p.alt_m,
        )
    }

    /// PX4's `MapProjection::reproject`, with the altitude from down.
    pub fn to_geo(&self, p: &Ned) -> GeoPoint {
        let (ref_lat, ref_lon) = (self.home.lat_deg.to_radians(), self.home.lon_deg.to_radians());
        let (x, y) = (p.north / PX4_EARTH_RADIUS_M, p.east / PX4_EARTH_RADIUS_M);
        let c = x.hypot(y);
        let (lat, lon) = if c.abs() > 0.0 {
            let (sin_c, cos_c) = c.sin_cos();
            (
                (cos_c * ref_lat.sin() + x * sin_c * ref_lat.cos() / c).asin(),
                ref_lon + (y * sin_c).atan2(c * ref_lat.cos() * cos_c - x * ref_lat.sin() * sin_c),
            )
        } else {
            (ref_lat, ref_lon)
        };
        GeoPoint {
            lat_deg: lat.to_degrees(),
            lon_deg: lon.to_degrees(),
            alt_m: self.home.alt_m - p.down,
        }
    }
}

/// A point in the horizontal plane of the local frame: north and east, metres.
pub type Point2 = [f64; 2];

/// A simple polygon (no self-intersections) in the local frame, vertices in order,
/// not repeated at the end. The geofence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Polygon {
    pub vertices: Vec<Point2>,
}

impl Polygon {
    pub fn new(vertices: Vec<Point2>) -> Self {
        Self { vertices }
    }

    /// Checks the polygon is usable as a fence: at least 3 vertices, finite, non-zero
    /// area, no two edges crossing.
    pub fn validate(&self) -> Result<(), String> {
        let v = &self.vertices;
        if v.len() < 3 {
            return Err(format!(
                "a polygon needs at least 3 vertices, this one has {}",
                v.len()
            ));
        }
        if v.iter().flatten().any(|c| !c.is_finite()) {
            return Err("a vertex is not a finite number".into());
        }
        if self.area().abs() < 1.0 {
            return Err("the polygon encloses no area".into());
        }
        let n = v.len();
        for i in 0..n {
            for j in i + 1..n {
                let adjacent = j == i + 1 || (i == 0 && j == n - 1);
                if !adjacent && segments_cross(v[i], v[(i + 1) % n], v[j], v[(j + 1) % n]) {
                    return Err(format!("edges {i} and {j} cross each other"));
                }
            }
        }
        Ok(())
    }

    /// Signed area (positive when the vertices run anticlockwise in (north, east)).
    pub fn area(&self) -> f64 {
        let v = &self.vertices;
        (0..v.len())
            .map(|i| {
                let (a, b) = (v[i], v[(i + 1) % v.len()]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum::<f64>()
            / 2.0
    }

    /// Whether `p` is inside or on the boundary (within 1 mm).
    pub fn contains(&self, p: Point2) -> bool {
        if self.distance_to_boundary(p) < 1e-3 {
            return true;
        }
        let v = &self.vertices;
        let mut inside = false;
        let mut j = v.len() - 1;
        for i in 0..v.len() {
            let (a, b) = (v[i], v[j]);
            if (a[1] > p[1]) != (b[1] > p[1]) && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0] {
                inside = !inside;
            }
            j = i;
        }
        inside
    }

    /// Distance from `p` to the nearest edge.
    pub fn distance_to_boundary(&self, p: Point2) -> f64 {
        let v = &self.vertices;
        (0..v.len())
            .map(|i| point_segment_distance(p, v[i], v[(i + 1) % v.len()]))
            .fold(f64::INFINITY, f64::min)
    }

    /// The point of the boundary nearest to `p`.
    pub fn closest_boundary_point(&self, p: Point2) -> Point2 {
        let v = &self.vertices;
        (0..v.len())
            .map(|i| closest_on_segment(p, v[i], v[(i + 1) % v.len()]))
            .min_by(|a, b| dist2(*a, p).total_cmp(&dist2(*b, p)))
            .unwrap_or(p)
    }

    /// The axis-aligned bounding box: (min north, min east), (max north, max east).
    pub fn bounds(&self) -> (Point2, Point2) {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in &self.vertices {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo, hi)
    }
}

fn dist2(a: Point2, b: Point2) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

/// The point of the segment `a`–`b` nearest to `p`.
/// The distance between two places over the Earth's surface (haversine on WGS84's mean
/// radius), m: what "how far is PX4's home from the mission's" means at any range.
pub fn surface_distance_m(a: &GeoPoint, b: &GeoPoint) -> f64 {
    const R: f64 = 6_371_008.8;
    let (la, lb) = (a.lat_deg.to_radians(), b.lat_deg.to_radians());
    let dlat = lb - la;
    let dlon = (b.lon_deg - a.lon_deg).to_radians();
    let h = (dlat / 2.0).sin().powi(2) + la.cos() * lb.cos() * (dlon / 2.0).sin().powi(2);
    2.0 * R * h.sqrt().min(1.0).asin()
}

pub fn closest_on_segment(p: Point2, a: Point2, b: Point2) -> Point2 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    [a[0] + t * dx, a[1] + t * dy]
}

/// Distance from `p` to the segment `a`–`b`.
pub fn point_segment_distance(p: Point2, a: Point2, b: Point2) -> f64 {
    dist2(p, closest_on_segment(p, a, b)).sqrt()
}

fn orient(a: Point2, b: Point2, c: Point2) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Whether segments `p1`–`p2` and `q1`–`q2` properly cross (touching at an end point, or
/// running along each other, does not count). Orientations within a micrometre-scale
/// tolerance count as touching, so points computed onto an edge are not "across" it.
pub fn segments_cross(p1: Point2, p2: Point2, q1: Point2, q2: Point2) -> bool {
    let side = |d: f64, len: f64| {
        if d.abs() <= 1e-9 * len.max(1.0) {
            0
        } else {
            d.signum() as i32
        }
    };
    let lq = (q2[0] - q1[0]).hypot(q2[1] - q1[1]);
    let lp = (p2[0] - p1[0]).hypot(p2[1] - p1[1]);
    let d1 = side(orient(q1, q2, p1), lq * lp);
    let d2 = side(orient(q1, q2, p2), lq * lp);
    let d3 = side(orient(p1, p2, q1), lq * lp);
    let d4 = side(orient(p1, p2, q2), lq * lp);
    d1 * d2 < 0 && d3 * d4 < 0
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOME: GeoPoint = GeoPoint {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };

    #[test]
    fn the_surface_distance_is_the_local_frames_near_and_the_great_circle_far() {
        let near = LocalFrame::new(HOME).to_geo(&Ned::new(30.0, 40.0, 0.0));
        // A sphere against the ellipsoid: within half a percent.
        assert!((surface_distance_m(&HOME, &near) - 50.0).abs() < 0.25);
        // Zurich to Montreal (PX4 SIH's default place): about 6,000 km.
        let montreal = GeoPoint {
            lat_deg: 45.467,
            lon_deg: -73.758,
            alt_m: 30.0,
        };
        let d = surface_distance_m(&HOME, &montreal);
        assert!((5.95e6..6.05e6).contains(&d), "{d}");
    }

    #[test]
    fn round_trip_is_exact_far_from_home() {
        let f = LocalFrame::new(HOME);
        for ned in [
            Ned::new(0.0, 0.0, 0.0),
            Ned::new(400.0, 600.0, -40.0),
            Ned::new(-5000.0, 3000.0, -120.0),
        ] {
            let back = f.to_ned(&f.to_geo(&ned));
            assert!(
                (back.north - ned.north).abs() < 1e-6 && (back.east - ned.east).abs() < 1e-6,
                "{back:?}"
            );
            assert!((back.down - ned.down).abs() < 1e-6);
        }
    }

    // Reference values below were computed independently (Python, a transcription of PX4's
    // MapProjection::project/reproject in src/lib/geo/geo.cpp), not with this code.

    #[test]
    fn one_degree_of_latitude_is_px4s_radius_times_the_angle() {
        let f = LocalFrame::new(GeoPoint {
            lat_deg: 47.0,
            lon_deg: 8.0,
            alt_m: 0.0,
        });
        let n = f.to_ned(&GeoPoint {
            lat_deg: 48.0,
            lon_deg: 8.0,
            alt_m: 40.0,
        });
        assert!((n.north - 111_194.926_644).abs() < 1e-3, "{n:?}");
        assert!(n.east.abs() < 1e-6);
        // PX4's z is the height below the reference, no curvature drop.
        assert_eq!(n.down, -40.0);
    }

    #[test]
    fn a_kilometre_east_of_home_lands_where_px4_reprojects_it() {
        let f = LocalFrame::new(HOME);
        let g = f.to_geo(&Ned::new(0.0, 1000.0, -40.0));
        // The WGS84 tangent plane puts this point at 8.558839820899, 3.0 m further west:
        // the frame a real PX4 flew 1.8 m off at 600 m.
        assert!((g.lat_deg - 47.397_741_232_516).abs() < 1e-9, "{g:?}");
        assert!((g.lon_deg - 8.558_879_787_901).abs() < 1e-9, "{g:?}");
        assert!((g.alt_m - 528.0).abs() < 1e-9, "{g:?}");
        let g = f.to_geo(&Ned::new(400.0, 600.0, 0.0));
        assert!((g.lat_deg - 47.401_339_010_105).abs() < 1e-9, "{g:?}");
        assert!((g.lon_deg - 8.553_566_017_068).abs() < 1e-9, "{g:?}");
    }

    #[test]
    fn the_position_a_real_px4_reported_is_where_its_local_frame_had_it() {
        // Flown against PX4 SITL: GLOBAL_POSITION_INT and PX4's home; its own local frame
        // (the ULog's vehicle_local_position less the home's x, y) said 598.5 m east.
        let px4_home = GeoPoint {
            lat_deg: 47.397_742_3,
            lon_deg: 8.545_596_1,
            alt_m: 31.566,
        };
        let p = LocalFrame::new(px4_home).to_ned(&GeoPoint {
            lat_deg: 47.398_249_2,
            lon_deg: 8.553_548_1,
            alt_m: 71.548,
        });
        assert!(
            (p.north - 56.395).abs() < 0.01 && (p.east - 598.529).abs() < 0.01,
            "{p:?}"
        );
    }

    #[test]
    fn polygon_containment_and_validation() {
        let square = Polygon::new(vec![[0.0, 0.0], [0.0, 10.0], [10.0, 10.0], [10.0, 0.0]]);
        square.validate().unwrap();
        assert!(square.contains([5.0, 5.0]));
        assert!(square.contains([0.0, 0.0]));
        assert!(!square.contains([10.5, 5.0]));
        assert_eq!(square.area().abs(), 100.0);
        // An L-shape: the notch is outside.
        let l = Polygon::new(vec![
            [0.0, 0.0],
            [0.0, 10.0],
            [5.0, 10.0],
            [5.0, 5.0],
            [10.0, 5.0],
            [10.0, 0.0],
        ]);
        l.validate().unwrap();
        assert!(!l.contains([8.0, 8.0]));
        assert!(l.contains([8.0, 2.0]));
        let bow_tie = Polygon::new(vec![[0.0, 0.0], [10.0, 20.0], [10.0, 0.0], [0.0, 10.0]]);
        assert!(bow_tie.validate().unwrap_err().contains("cross"));
        assert!(Polygon::new(vec![[0.0, 0.0], [1.0, 1.0]]).validate().is_err());
    }
}
