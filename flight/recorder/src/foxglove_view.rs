//! The bus seen through Foxglove's well-known schemas: camera frames as
//! `foxglove.CompressedImage`, detections as `foxglove.ImageAnnotations`, the vehicle's
//! position as `foxglove.LocationFix`, the map (fence, route, ROIs with their 2-σ extent)
//! as `foxglove.SceneUpdate`, failsafe and flight-mode changes as `foxglove.Log`.
//! Foxglove and Lichtblick display these without a plug-in; the JSON channels beside them
//! keep every field.
//!
//! Invariant: pure conversions; timestamps are the mission clock (as the MCAP log times).

use foxglove::schemas::{
    Color, CompressedImage, ImageAnnotations, LinePrimitive, LocationFix, Log, Point2, Point3,
    PointsAnnotation, Pose, SceneEntity, SceneUpdate, SpherePrimitive, TextAnnotation, TextPrimitive,
    Timestamp, Vector3, line_primitive, location_fix, log, points_annotation,
};
use sar_interfaces::geo::Polygon;
use sar_interfaces::messages::{
    Detections, FrameHeader, PixelFormat, PlannerStatus, RoiArray, RoiState, VehicleState,
};

/// The Foxglove topics the recorder adds beside the bus's own.
pub const CAMERA_JPEG: &str = "foxglove/camera/image";
pub const DETECTION_BOXES: &str = "foxglove/camera/detections";
pub const LOCATION: &str = "foxglove/vehicle/location";
pub const EVENTS: &str = "foxglove/log";
pub const MAP: &str = "foxglove/map";
/// Raw frames (on request): the pixels as published, the header on the JSON channel.
pub const CAMERA_RAW: &str = "sar/camera/frames/raw";

pub fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// JPEG of a frame at `quality`; YUYV is not taken (the camera publishes RGB).
pub fn jpeg(h: &FrameHeader, pixels: &[u8], quality: u8) -> Result<Vec<u8>, String> {
    let (color, bpp) = match h.pixel_format {
        PixelFormat::Rgb8 => (jpeg_encoder::ColorType::Rgb, 3),
        PixelFormat::Bgr8 => (jpeg_encoder::ColorType::Bgr, 3),
        PixelFormat::Gray8 => (jpeg_encoder::ColorType::Luma, 1),
        PixelFormat::Yuyv => return Err("YUYV frames are not recorded as JPEG".into()),
    };
    let (w, hgt, stride) = (h.width as usize, h.height as usize, h.stride as usize);
    let row = w * bpp;
    if w == 0 || hgt == 0 || w > u16::MAX as usize || hgt > u16::MAX as usize {
        return Err(format!("a {w}x{hgt} frame cannot be a JPEG"));
    }
    if stride < row || pixels.len() < stride * (hgt - 1) + row {
        return Err(format!(
            "frame {}: {} bytes for {w}x{hgt} at stride {stride}",
            h.sequence,
            pixels.len()
        ));
    }
    let packed: std::borrow::Cow<[u8]> = if stride == row {
        pixels[..row * hgt].into()
    } else {
        pixels
            .chunks(stride)
            .take(hgt)
            .flat_map(|r| &r[..row])
            .copied()
            .collect::<Vec<u8>>()
            .into()
    };
    let mut out = Vec::with_capacity(row * hgt / 8);
    jpeg_encoder::Encoder::new(&mut out, quality)
        .encode(&packed, w as u16, hgt as u16, color)
        .map_err(|e| format!("JPEG encoding: {e}"))?;
    Ok(out)
}

pub fn compressed_image(h: &FrameHeader, jpeg: Vec<u8>) -> CompressedImage {
    CompressedImage {
        timestamp: Some(timestamp(h.capture_time_ns)),
        frame_id: format!("camera{}", h.camera_id),
        data: jpeg.into(),
        format: "jpeg".into(),
    }
}

fn color(r: f64, g: f64, b: f64) -> Color {
    Color { r, g, b, a: 1.0 }
}

/// The detector's boxes as closed outlines with their class and score.
pub fn image_annotations(d: &Detections, class_names: &[String]) -> ImageAnnotations {
    let t = Some(timestamp(d.capture_time_ns));
    let mut a = ImageAnnotations {
        timestamp: t,
        ..Default::default()
    };
    for det in d.items.iter() {
        let b = det.bbox;
        let (x1, y1, x2, y2) = (b.x1 as f64, b.y1 as f64, b.x2 as f64, b.y2 as f64);
        a.points.push(PointsAnnotation {
            timestamp: t,
            r#type: points_annotation::Type::LineLoop as i32,
            points: [(x1, y1), (x2, y1), (x2, y2), (x1, y2)]
                .into_iter()
                .map(|(x, y)| Point2 { x, y })
                .collect(),
            outline_color: Some(color(1.0, 0.3, 0.1)),
            thickness: 2.0,
            ..Default::default()
        });
        let class = class_names
            .get(det.class_id as usize)
            .cloned()
            .unwrap_or_else(|| format!("class {}", det.class_id));
        a.texts.push(TextAnnotation {
            timestamp: t,
            position: Some(Point2 { x: x1, y: y1 - 4.0 }),
            text: format!("{class} {:.2}", det.score),
            font_size: 14.0,
            text_color: Some(color(1.0, 1.0, 1.0)),
            background_color: Some(Color {
                r: 0.0,
                g: 0.0,
                b: 0.0,
                a: 0.6,
            }),
            ..Default::default()
        });
    }
    a
}

pub fn location_fix(v: &VehicleState) -> LocationFix {
    LocationFix {
        timestamp: Some(timestamp(v.stamp_ns)),
        frame_id: "vehicle".into(),
        latitude: v.position_geo.lat_deg,
        longitude: v.position_geo.lon_deg,
        altitude: v.position_geo.alt_m,
        position_covariance_type: location_fix::PositionCovarianceType::Unknown as i32,
        position_covariance: vec![0.0; 9],
        ..Default::default()
    }
}

/// A line for Foxglove's Log panel.
pub fn event(at_ns: u64, warning: bool, source: &str, message: String) -> Log {
    Log {
        timestamp: Some(timestamp(at_ns)),
        level: if warning {
            log::Level::Warning
        } else {
            log::Level::Info
        } as i32,
        message,
        name: source.into(),
        file: String::new(),
        line: 0,
    }
}

/// The map's frame: x east, y north, z up, metres from home (Foxglove's 3D panel is ENU).
const MAP_FRAME: &str = "map";

fn enu(north: f64, east: f64, up: f64) -> Point3 {
    Point3 {
        x: east,
        y: north,
        z: up,
    }
}

fn at(north: f64, east: f64, up: f64) -> Option<Pose> {
    Some(Pose {
        position: Some(Vector3 {
            x: east,
            y: north,
            z: up,
        }),
        orientation: Some(foxglove::schemas::Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    })
}

fn entity(id: &str, now_ns: u64) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(now_ns)),
        frame_id: MAP_FRAME.into(),
        id: id.into(),
        ..Default::default()
    }
}

fn line(kind: line_primitive::Type, points: Vec<Point3>, c: Color, thickness: f64) -> LinePrimitive {
    LinePrimitive {
        r#type: kind as i32,
        pose: at(0.0, 0.0, 0.0),
        thickness,
        scale_invariant: true,
        points,
        color: Some(c),
        ..Default::default()
    }
}

/// The geofence, drawn once.
pub fn fence_scene(fence: &Polygon, now_ns: u64) -> SceneUpdate {
    let mut e = entity("fence", now_ns);
    let points = fence.vertices.iter().map(|p| enu(p[0], p[1], 0.0)).collect();
    e.lines.push(line(
        line_primitive::Type::LineLoop,
        points,
        color(1.0, 0.2, 0.2),
        3.0,
    ));
    SceneUpdate {
        entities: vec![e],
        ..Default::default()
    }
}

/// The planner's pending route from the vehicle's target on.
pub fn route_scene(s: &PlannerStatus, now_ns: u64) -> SceneUpdate {
    let mut e = entity("route", now_ns);
    let points: Vec<Point3> = s
        .route
        .iter()
        .map(|p| enu(p.north as f64, p.east as f64, 0.5))
        .collect();
    if points.len() >= 2 {
        e.lines.push(line(
            line_primitive::Type::LineStrip,
            points,
            color(0.2, 0.6, 1.0),
            2.0,
        ));
    }
    SceneUpdate {
        entities: vec![e],
        ..Default::default()
    }
}

/// Every ROI: a disc of its 2-σ extent (the larger axis of its covariance) and its id.
pub fn rois_scene(r: &RoiArray, now_ns: u64) -> SceneUpdate {
    let mut e = entity("rois", now_ns);
    for roi in r.items.iter() {
        let (n, east) = (roi.position_ned.north, roi.position_ned.east);
        let (two_sigma, _, _) = roi.two_sigma_ellipse();
        let c = match roi.state {
            RoiState::Tentative => color(0.9, 0.9, 0.2),
            RoiState::Confirmed => color(1.0, 0.5, 0.0),
            RoiState::Visited => color(0.2, 0.9, 0.3),
        };
        e.spheres.push(SpherePrimitive {
            pose: at(n, east, 0.0),
            size: Some(Vector3 {
                x: 2.0 * two_sigma.max(0.5),
                y: 2.0 * two_sigma.max(0.5),
                z: 0.2,
            }),
            color: Some(Color { a: 0.6, ..c }),
        });
        e.texts.push(TextPrimitive {
            pose: at(n, east, 2.0),
            billboard: true,
            font_size: 14.0,
            scale_invariant: true,
            color: Some(color(1.0, 1.0, 1.0)),
            text: format!("ROI {}", roi.id),
        });
    }
    SceneUpdate {
        entities: vec![e],
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::Vector;
    use sar_interfaces::messages::{BoundingBox, Detection};

    #[test]
    fn frames_with_padded_rows_encode_and_bad_sizes_are_refused() {
        let h = FrameHeader {
            width: 4,
            height: 2,
            stride: 16,
            pixel_format: PixelFormat::Rgb8,
            ..Default::default()
        };
        let jpg = jpeg(&h, &[200u8; 32], 80).unwrap();
        assert_eq!(&jpg[..2], &[0xFF, 0xD8], "a JPEG start-of-image");
        assert!(jpeg(&h, &[0u8; 20], 80).unwrap_err().contains("20 bytes"));
        let yuyv = FrameHeader {
            pixel_format: PixelFormat::Yuyv,
            ..h
        };
        assert!(jpeg(&yuyv, &[0u8; 32], 80).is_err());
    }

    #[test]
    fn boxes_become_closed_outlines_named_by_class() {
        let mut d = Detections::default();
        let _ = d.items.push(Detection {
            bbox: BoundingBox {
                x1: 10.0,
                y1: 20.0,
                x2: 30.0,
                y2: 60.0,
            },
            class_id: 1,
            score: 0.87,
        });
        let a = image_annotations(&d, &["person_lying".into(), "person_standing".into()]);
        assert_eq!(a.points.len(), 1);
        assert_eq!(a.points[0].points.len(), 4);
        assert_eq!(a.points[0].points[2].x, 30.0);
        assert_eq!(a.texts[0].text, "person_standing 0.87");
    }

    #[test]
    fn rois_are_drawn_where_they_are_with_their_two_sigma_extent() {
        use sar_interfaces::messages::{Ned, Roi};
        let mut r = RoiArray::default();
        let _ = r.items.push(Roi {
            id: 4,
            state: RoiState::Confirmed,
            position_ned: Ned::new(30.0, 10.0, 0.0),
            covariance: [4.0, 0.0, 0.0, 1.0],
            ..Default::default()
        });
        let s = rois_scene(&r, 0);
        let sphere = &s.entities[0].spheres[0];
        let p = sphere.pose.as_ref().unwrap().position.as_ref().unwrap();
        assert_eq!((p.x, p.y), (10.0, 30.0), "east is x, north is y");
        assert_eq!(sphere.size.as_ref().unwrap().x, 8.0, "2 sigma of 2 m, both sides");
        assert_eq!(s.entities[0].texts[0].text, "ROI 4");
    }

    #[test]
    fn mission_time_is_split_into_seconds_and_nanoseconds() {
        let t = timestamp(61_250_000_000);
        assert_eq!((t.sec(), t.nsec()), (61, 250_000_000));
    }
}
