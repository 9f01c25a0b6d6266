//! A recording as Rerun sees it: what a user wants of a flight, on one timeline
//! (`mission_time`, the recording's mission clock in seconds):
//!
//! - `camera/image` (the JPEG frames) with `camera/image/detections` (boxes, class and
//!   score);
//! - a top-down map, east right and north up: `map/fence`, `map/victims` (simulated runs),
//!   `map/sweep` (the lawn-mower route as first planned), `map/track` (flown so far),
//!   `map/vehicle`, `map/rois` (ids and confidences) with `map/rois/extent` (2-σ
//!   ellipses), `map/route` (the pending route);
//! - plots: `plots/altitude_m`, `plots/speed_m_s`, `plots/battery_percent`,
//!   `plots/detector_ms`, `plots/replan_us`;
//! - `events`: failsafe transitions, flight-mode and planner-mode changes, as text.
//!
//! Invariant: everything logged comes from the recording (the scenario from its
//! metadata); a message that does not parse is counted and skipped, never guessed at.

use re_sdk::RecordingStream;
use re_sdk_types::archetypes::{Boxes2D, EncodedImage, LineStrips2D, Points2D, Scalars, TextLog};
use re_sdk_types::components::{Color, TextLogLevel};
use sar_interfaces::messages::*;
use sar_interfaces::scenario::Scenario;
use sar_interfaces::topics;
use sar_recorder::foxglove_view::CAMERA_JPEG;
use sar_recorder::read::compressed_image;
use std::collections::BTreeMap;

/// The entities a converted recording holds (the README lists them too).
pub const ENTITIES: &[&str] = &[
    "camera/image",
    "camera/image/detections",
    "map/fence",
    "map/victims",
    "map/sweep",
    "map/track",
    "map/vehicle",
    "map/rois",
    "map/rois/extent",
    "map/route",
    "plots/altitude_m",
    "plots/speed_m_s",
    "plots/battery_percent",
    "plots/detector_ms",
    "plots/replan_us",
    "events",
];

pub const TIMELINE: &str = "mission_time";

/// What a conversion logged.
#[derive(Debug, Default)]
pub struct Converted {
    /// Log calls per entity.
    pub logged: BTreeMap<&'static str, u64>,
    /// Messages that did not parse.
    pub skipped: u64,
    pub span_s: f64,
}

/// A point of the map: east to the right, north up (Rerun's 2-D y axis points down).
fn xy(north: f64, east: f64) -> [f32; 2] {
    [east as f32, -north as f32]
}

/// The 2-σ ellipse of an ROI as a closed line.
fn ellipse(roi: &Roi) -> Vec<[f32; 2]> {
    let (major, minor, angle) = roi.two_sigma_ellipse();
    let (major, minor) = (major.max(0.3), minor.max(0.3));
    let (n0, e0) = (roi.position_ned.north, roi.position_ned.east);
    (0..=32)
        .map(|i| {
            let t = i as f64 / 32.0 * std::f64::consts::TAU;
            // Along the major axis (angle from north towards east) and across it.
            let (a, b) = (major * t.cos(), minor * t.sin());
            let north = n0 + a * angle.cos() - b * angle.sin();
            let east = e0 + a * angle.sin() + b * angle.cos();
            xy(north, east)
        })
        .collect()
}

struct Logger<'a> {
    rec: &'a RecordingStream,
    out: Converted,
}

impl Logger<'_> {
    fn log(&mut self, entity: &'static str, what: &impl re_sdk::AsComponents) -> anyhow::Result<()> {
        self.rec.log(entity, what)?;
        *self.out.logged.entry(entity).or_default() += 1;
        Ok(())
    }

    fn log_static(&mut self, entity: &'static str, what: &impl re_sdk::AsComponents) -> anyhow::Result<()> {
        self.rec.log_static(entity, what)?;
        *self.out.logged.entry(entity).or_default() += 1;
        Ok(())
    }

    fn event(&mut self, text: String, level: &str) -> anyhow::Result<()> {
        self.log(
            "events",
            &TextLog::new(text).with_level(TextLogLevel::from(level)),
        )
    }
}

fn parse<T: serde::de::DeserializeOwned>(m: &mcap::Message<'_>) -> Option<T> {
    serde_json::from_slice(&m.data).ok()
}

/// Logs `messages` (a recording in file order, with its `sar` metadata) to `rec`;
/// `progress` hears the fraction done now and then.
pub fn convert(
    messages: &[mcap::Message<'_>],
    metadata: &BTreeMap<String, String>,
    rec: &RecordingStream,
    mut progress: impl FnMut(f64),
) -> anyhow::Result<Converted> {
    let mut l = Logger {
        rec,
        out: Converted::default(),
    };
    let class_names: Vec<String> = metadata
        .get("config_toml")
        .and_then(|t| sar_interfaces::config::SarConfig::parse(t, std::path::Path::new("<recorded>")).ok())
        .and_then(|c| c.inference.class_names)
        .unwrap_or_default();
    if let Some(s) = metadata
        .get("scenario_toml")
        .and_then(|t| Scenario::parse(t).ok())
    {
        let mut fence: Vec<[f32; 2]> = s.fence().vertices.iter().map(|p| xy(p[0], p[1])).collect();
        if let Some(&first) = fence.first() {
            fence.push(first);
        }
        l.log_static(
            "map/fence",
            &LineStrips2D::new([fence]).with_colors([Color::from_rgb(230, 50, 50)]),
        )?;
        let victims = s.victims();
        l.log_static(
            "map/victims",
            &Points2D::new(victims.iter().map(|v| xy(v.position[0], v.position[1])))
                .with_labels(victims.iter().map(|v| format!("victim {}", v.id)))
                .with_colors([Color::from_rgb(160, 160, 160)])
                .with_radii([1.5]),
        )?;
    }
    let t0 = messages.iter().map(|m| m.log_time).min().unwrap_or(0);
    let t_last = messages.iter().map(|m| m.log_time).max().unwrap_or(0);
    l.out.span_s = (t_last - t0) as f64 / 1e9;
    let mut track: Vec<[f32; 2]> = Vec::new();
    let (mut last_track_log, mut last_vehicle_log) = (None::<u64>, None::<u64>);
    let mut last_mode: Option<FlightMode> = None;
    let mut last_planner: Option<PlannerMode> = None;
    let mut last_failsafe: Option<(FailsafeAction, FailsafeReason)> = None;
    let mut last_route: Vec<GroundPoint> = Vec::new();
    let mut sweep_logged = false;
    let mut last_replan = 0.0f32;
    for (i, m) in messages.iter().enumerate() {
        if i % 4096 == 0 {
            progress(i as f64 / messages.len().max(1) as f64);
        }
        rec.set_duration_secs(TIMELINE, (m.log_time - t0) as f64 / 1e9);
        match m.channel.topic.as_str() {
            CAMERA_JPEG => match compressed_image(&m.data) {
                Some((_, jpeg)) => l.log("camera/image", &EncodedImage::from_file_contents(jpeg))?,
                None => l.out.skipped += 1,
            },
            topics::DETECTIONS => {
                let Some(d) = parse::<Detections>(m) else {
                    l.out.skipped += 1;
                    continue;
                };
                let boxes: Vec<_> = d.items.iter().collect();
                l.log(
                    "camera/image/detections",
                    &Boxes2D::from_mins_and_sizes(
                        boxes.iter().map(|b| [b.bbox.x1, b.bbox.y1]),
                        boxes
                            .iter()
                            .map(|b| [b.bbox.x2 - b.bbox.x1, b.bbox.y2 - b.bbox.y1]),
                    )
                    .with_labels(boxes.iter().map(|b| {
                        let name = class_names
                            .get(b.class_id as usize)
                            .cloned()
                            .unwrap_or_else(|| format!("class {}", b.class_id));
                        format!("{name} {:.2}", b.score)
                    }))
                    .with_colors([Color::from_rgb(255, 140, 0)]),
                )?;
                l.log(
                    "plots/detector_ms",
                    &Scalars::single(d.timings.forward_us as f64 / 1e3),
                )?;
            }
            topics::VEHICLE_STATE => {
                let Some(v) = parse::<VehicleState>(m) else {
                    l.out.skipped += 1;
                    continue;
                };
                if last_mode != Some(v.flight_mode) {
                    l.event(format!("flight mode {:?}", v.flight_mode), TextLogLevel::INFO)?;
                    last_mode = Some(v.flight_mode);
                }
                if !v.home_valid {
                    continue;
                }
                // Plots and the vehicle at 2 Hz, the track every 2 s: enough to see, a
                // fraction of the bytes.
                if last_vehicle_log.is_none_or(|t| m.log_time >= t + 500_000_000) {
                    last_vehicle_log = Some(m.log_time);
                    let p = v.position_ned;
                    track.push(xy(p.north, p.east));
                    l.log(
                        "map/vehicle",
                        &Points2D::new([xy(p.north, p.east)])
                            .with_radii([2.0])
                            .with_colors([Color::from_rgb(40, 120, 255)]),
                    )?;
                    l.log("plots/altitude_m", &Scalars::single(-p.down))?;
                    let vel = v.velocity_ned;
                    l.log(
                        "plots/speed_m_s",
                        &Scalars::single(vel.north.hypot(vel.east).hypot(vel.down)),
                    )?;
                    l.log(
                        "plots/battery_percent",
                        &Scalars::single(v.battery_percent as f64),
                    )?;
                }
                if track.len() >= 2 && last_track_log.is_none_or(|t| m.log_time >= t + 2_000_000_000) {
                    last_track_log = Some(m.log_time);
                    l.log(
                        "map/track",
                        &LineStrips2D::new([track.clone()]).with_colors([Color::from_rgb(40, 120, 255)]),
                    )?;
                }
            }
            topics::ROIS => {
                let Some(r) = parse::<RoiArray>(m) else {
                    l.out.skipped += 1;
                    continue;
                };
                let items: Vec<&Roi> = r.items.iter().collect();
                let color = |roi: &Roi| match roi.state {
                    RoiState::Tentative => Color::from_rgb(230, 230, 50),
                    RoiState::Confirmed => Color::from_rgb(255, 128, 0),
                    RoiState::Visited => Color::from_rgb(50, 230, 80),
                };
                l.log(
                    "map/rois",
                    &Points2D::new(
                        items
                            .iter()
                            .map(|r| xy(r.position_ned.north, r.position_ned.east)),
                    )
                    .with_labels(
                        items
                            .iter()
                            .map(|r| format!("ROI {} ({:.2})", r.id, r.confidence)),
                    )
                    .with_colors(items.iter().map(|r| color(r)))
                    .with_radii([1.0]),
                )?;
                l.log(
                    "map/rois/extent",
                    &LineStrips2D::new(items.iter().map(|r| ellipse(r)))
                        .with_colors(items.iter().map(|r| color(r))),
                )?;
            }
            topics::PLANNER_STATUS => {
                let Some(s) = parse::<PlannerStatus>(m) else {
                    l.out.skipped += 1;
                    continue;
                };
                if last_planner != Some(s.mode) {
                    l.event(format!("planner {:?}", s.mode), TextLogLevel::INFO)?;
                    last_planner = Some(s.mode);
                }
                let route: Vec<GroundPoint> = s.route.iter().copied().collect();
                if route != last_route {
                    let line: Vec<[f32; 2]> =
                        route.iter().map(|p| xy(p.north as f64, p.east as f64)).collect();
                    if s.mode == PlannerMode::Sweep && !sweep_logged && line.len() >= 2 {
                        sweep_logged = true;
                        l.log(
                            "map/sweep",
                            &LineStrips2D::new([line.clone()]).with_colors([Color::from_rgb(120, 120, 120)]),
                        )?;
                    }
                    l.log(
                        "map/route",
                        &LineStrips2D::new([line]).with_colors([Color::from_rgb(60, 200, 255)]),
                    )?;
                    last_route = route;
                }
                if s.replan_us != last_replan {
                    last_replan = s.replan_us;
                    l.log("plots/replan_us", &Scalars::single(s.replan_us as f64))?;
                }
            }
            topics::FAILSAFE_STATE => {
                let Some(f) = parse::<FailsafeState>(m) else {
                    l.out.skipped += 1;
                    continue;
                };
                if last_failsafe != Some((f.action, f.reason)) {
                    let level = if f.action == FailsafeAction::None {
                        TextLogLevel::INFO
                    } else {
                        TextLogLevel::WARN
                    };
                    l.event(format!("failsafe {:?} ({:?})", f.action, f.reason), level)?;
                    last_failsafe = Some((f.action, f.reason));
                }
            }
            _ => {}
        }
    }
    progress(1.0);
    Ok(l.out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_rois_extent_is_its_two_sigma_ellipse_on_the_north_up_map() {
        let roi = Roi {
            position_ned: Ned {
                north: 10.0,
                east: 20.0,
                down: 0.0,
            },
            // 4 m² north, 1 m² east: 4 m north and 2 m east at 2 σ.
            covariance: [4.0, 0.0, 0.0, 1.0],
            ..Default::default()
        };
        let e = ellipse(&roi);
        assert_eq!(e.len(), 33);
        assert_eq!(e[0], e[32], "closed");
        let close = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).abs() < 1e-4 && (a[1] - b[1]).abs() < 1e-4;
        assert!(close(e[0], xy(14.0, 20.0)), "{:?}", e[0]);
        assert!(close(e[8], xy(10.0, 22.0)), "{:?}", e[8]);
        // North is up: a point further north is higher on screen (smaller y).
        assert!(xy(14.0, 0.0)[1] < xy(10.0, 0.0)[1]);
    }
}
