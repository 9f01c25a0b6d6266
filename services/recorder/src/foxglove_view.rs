//! The bus seen through Foxglove's well-known schemas: camera frames as
//! `foxglove.CompressedImage`, detections as `foxglove.ImageAnnotations`, the vehicle's
//! position as `foxglove.LocationFix`, failsafe and flight-mode changes as `foxglove.Log`.
//! Foxglove and Lichtblick display these without a plug-in; the JSON channels beside them
//! keep every field.
//!
//! Invariant: pure conversions; timestamps are the mission clock (as the MCAP log times).

use foxglove::schemas::{
    Color, CompressedImage, ImageAnnotations, LocationFix, Log, Point2, PointsAnnotation, TextAnnotation,
    Timestamp, location_fix, log, points_annotation,
};
use sar_interfaces::messages::{Detections, FrameHeader, PixelFormat, VehicleState};

/// The Foxglove topics the recorder adds beside the bus's own.
pub const CAMERA_JPEG: &str = "foxglove/camera/image";
pub const DETECTION_BOXES: &str = "foxglove/camera/detections";
pub const LOCATION: &str = "foxglove/vehicle/location";
pub const EVENTS: &str = "foxglove/log";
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
    fn mission_time_is_split_into_seconds_and_nanoseconds() {
        let t = timestamp(61_250_000_000);
        assert_eq!((t.sec(), t.nsec()), (61, 250_000_000));
    }
}
