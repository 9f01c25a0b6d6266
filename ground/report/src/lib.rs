//! A picture of a recorded mission (`sar report FILE.mcap -o report.png`, and every
//! `sar sim`): on the left the map, north up and to scale, with the fence, the sweep as
//! first planned, the flown track, the victims (simulated runs: found in green, missed
//! in red, hidden under trees in grey) and the ROIs; on the right altitude and battery
//! over mission time, with the failsafe's interventions marked.
//!
//! Invariant: drawn from the recording alone (the scenario from its metadata); text
//! needs a TrueType font (DejaVu Sans, Debian's `fonts-dejavu-core`, or `$SAR_FONT`).

use anyhow::Context;
use plotters::prelude::*;
use sar_interfaces::messages::*;
use sar_interfaces::scenario::Scenario;
use sar_interfaces::topics;
use sar_sim_world::score::{MATCH_RADIUS_M, score};
use std::collections::BTreeMap;
use std::path::Path;

const BLUE_LINE: RGBColor = RGBColor(40, 110, 230);
const GREEN_LINE: RGBColor = RGBColor(30, 170, 60);

/// Where the font is looked for, in order (`$SAR_FONT` first).
const FONTS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// The mission as the picture shows it, gathered from the recording.
#[derive(Debug, Default)]
pub struct Mission {
    pub name: String,
    pub fence: Vec<[f64; 2]>,
    /// No-fly zones inside the fence, each a ring (north, east).
    pub exclusions: Vec<Vec<[f64; 2]>>,
    pub victims: Vec<[f64; 2]>,
    /// Per victim: found by an ROI (`Some(true)`), missed (`Some(false)`); `None` when it
    /// lies hidden under a tree (not expected to be found).
    pub found: Vec<Option<bool>>,
    pub sweep: Vec<[f64; 2]>,
    /// Flown, (north, east), while home was known.
    pub track: Vec<[f64; 2]>,
    pub rois: Vec<([f64; 2], u32)>,
    /// (mission s, altitude m, battery %).
    pub series: Vec<(f64, f64, f64)>,
    /// (mission s, what) for every failsafe intervention.
    pub failsafe: Vec<(f64, String)>,
    pub span_s: f64,
}

/// Gathers the mission of `messages` (a recording) and its metadata.
pub fn mission(messages: &[mcap::Message<'_>], metadata: &BTreeMap<String, String>) -> Mission {
    let mut m = Mission::default();
    let scenario = metadata
        .get("scenario_toml")
        .and_then(|t| Scenario::parse(t).ok());
    let t0 = messages.iter().map(|m| m.log_time).min().unwrap_or(0);
    let mut last_rois = RoiArray::default();
    let mut last_sample = None::<u64>;
    let mut last_failsafe = FailsafeAction::None;
    for msg in messages {
        let at = (msg.log_time - t0) as f64 / 1e9;
        m.span_s = m.span_s.max(at);
        match msg.channel.topic.as_str() {
            topics::VEHICLE_STATE => {
                let Ok(v) = serde_json::from_slice::<VehicleState>(&msg.data) else {
                    continue;
                };
                if v.home_valid && last_sample.is_none_or(|t| msg.log_time >= t + 500_000_000) {
                    last_sample = Some(msg.log_time);
                    m.track.push([v.position_ned.north, v.position_ned.east]);
                    m.series
                        .push((at, -v.position_ned.down, v.battery_percent as f64));
                }
            }
            topics::ROIS => {
                if let Ok(r) = serde_json::from_slice::<RoiArray>(&msg.data) {
                    last_rois = r;
                }
            }
            topics::PLANNER_STATUS => {
                if m.sweep.is_empty()
                    && let Ok(s) = serde_json::from_slice::<PlannerStatus>(&msg.data)
                    && s.mode == PlannerMode::Sweep
                    && s.route.len() >= 2
                {
                    m.sweep = s.route.iter().map(|p| [p.north as f64, p.east as f64]).collect();
                }
            }
            topics::FAILSAFE_STATE => {
                if let Ok(f) = serde_json::from_slice::<FailsafeState>(&msg.data)
                    && f.action != last_failsafe
                {
                    if f.action.overrides_planner() {
                        m.failsafe.push((at, format!("{:?} ({:?})", f.action, f.reason)));
                    }
                    last_failsafe = f.action;
                }
            }
            _ => {}
        }
    }
    m.rois = last_rois
        .items
        .iter()
        .map(|r| ([r.position_ned.north, r.position_ned.east], r.id))
        .collect();
    if let Some(s) = scenario {
        m.name = s.name.clone();
        m.fence = s.fence().vertices.clone();
        let victims = s.victims();
        let matched = score(&victims, last_rois.items.iter(), MATCH_RADIUS_M);
        // Hidden as `sar sim` judges it: too little of the body visible from above.
        let world = sar_sim_world::render::World::new(&s);
        m.victims = victims.iter().map(|v| v.position).collect();
        m.found = matched
            .per_victim
            .iter()
            .enumerate()
            .map(|(i, ids)| {
                match (
                    ids.is_empty(),
                    world.visible_fraction(&victims[i]) < sar_sim_world::render::MIN_VISIBLE,
                ) {
                    (false, _) => Some(true),
                    (true, true) => None,
                    (true, false) => Some(false),
                }
            })
            .collect();
    }
    m
}

fn load_font() -> anyhow::Result<()> {
    let candidates: Vec<String> = std::env::var("SAR_FONT")
        .ok()
        .into_iter()
        .chain(FONTS.iter().map(|s| s.to_string()))
        .collect();
    let (path, bytes) = candidates
        .iter()
        .find_map(|p| std::fs::read(p).ok().map(|b| (p, b)))
        .with_context(|| {
            format!(
                "no font for the report's text: install Debian's fonts-dejavu-core, or set SAR_FONT to a .ttf (looked at {})",
                candidates.join(", ")
            )
        })?;
    // plotters keeps the font for the process's life.
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
        .map_err(|_| anyhow::anyhow!("{path}: not a TrueType font"))?;
    Ok(())
}

/// Draws `m` into a PNG at `out`, `width` x `height` pixels.
pub fn draw(m: &Mission, out: &Path, (width, height): (u32, u32)) -> anyhow::Result<()> {
    load_font()?;
    let e = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("drawing {}: {e}", out.display());
    let root = BitMapBackend::new(out, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (map_area, plots) = root.split_horizontally(height.min(width * 5 / 8));
    let found = m.found.iter().filter(|f| **f == Some(true)).count();
    let expected = m.found.iter().filter(|f| f.is_some()).count();
    let caption = format!(
        "{}: {} of {} victims found, {} ROIs",
        if m.name.is_empty() { "mission" } else { &m.name },
        found,
        expected,
        m.rois.len()
    );
    draw_map(&map_area, m, caption, out)?;
    let (blue, green) = (BLUE_LINE, GREEN_LINE);
    // Altitude and battery over mission time.
    let (alt_area, batt_area) = plots.split_vertically(height / 2);
    let span = m.span_s.max(1.0);
    let strip = |area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
                 title: &str,
                 unit: &str,
                 values: Vec<(f64, f64)>,
                 color: RGBColor,
                 y_max: f64|
     -> anyhow::Result<()> {
        let mut c = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 18))
            .margin(15)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(0.0..span, 0.0..y_max)
            .map_err(e)?;
        c.configure_mesh()
            .x_desc("mission time, s")
            .y_desc(unit)
            .light_line_style(WHITE)
            .draw()
            .map_err(e)?;
        c.draw_series(LineSeries::new(values, color.stroke_width(2)))
            .map_err(e)?;
        for (t, what) in &m.failsafe {
            c.draw_series(LineSeries::new([(*t, 0.0), (*t, y_max)], RED.stroke_width(1)))
                .map_err(e)?;
            c.draw_series(std::iter::once(Text::new(
                what.clone(),
                (*t + span * 0.01, y_max * 0.92),
                ("sans-serif", 13).into_font().color(&RED),
            )))
            .map_err(e)?;
        }
        Ok(())
    };
    let alt_max = m.series.iter().map(|s| s.1).fold(10.0, f64::max) * 1.15;
    strip(
        &alt_area,
        "altitude above home",
        "m",
        m.series.iter().map(|s| (s.0, s.1)).collect(),
        blue,
        alt_max,
    )?;
    strip(
        &batt_area,
        "battery",
        "%",
        m.series.iter().map(|s| (s.0, s.2)).collect(),
        green,
        105.0,
    )?;
    root.present().map_err(e)?;
    Ok(())
}

/// The map of `m` into `area`: north up and to scale, under `caption`.
fn draw_map(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    m: &Mission,
    caption: String,
    out: &Path,
) -> anyhow::Result<()> {
    let e = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("drawing {}: {e}", out.display());
    // The map to scale: the same metres a pixel across and up.
    let mut pts: Vec<[f64; 2]> = m
        .fence
        .iter()
        .chain(&m.track)
        .chain(&m.victims)
        .copied()
        .collect();
    pts.push([0.0, 0.0]);
    let (mut n0, mut n1, mut e0, mut e1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in &pts {
        (n0, n1, e0, e1) = (n0.min(p[0]), n1.max(p[0]), e0.min(p[1]), e1.max(p[1]));
    }
    let side = (n1 - n0).max(e1 - e0).max(10.0) * 1.08;
    let (nc, ec) = ((n0 + n1) / 2.0, (e0 + e1) / 2.0);
    let mut map = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(
            (ec - side / 2.0)..(ec + side / 2.0),
            (nc - side / 2.0)..(nc + side / 2.0),
        )
        .map_err(e)?;
    map.configure_mesh()
        .x_desc("east of home, m")
        .y_desc("north of home, m")
        .light_line_style(WHITE)
        .draw()
        .map_err(e)?;
    let ne = |p: &[f64; 2]| (p[1], p[0]);
    if !m.fence.is_empty() {
        let mut fence: Vec<(f64, f64)> = m.fence.iter().map(ne).collect();
        fence.push(fence[0]);
        map.draw_series(LineSeries::new(fence, RED.stroke_width(3)))
            .map_err(e)?
            .label("fence")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(3)));
    }
    let dark_red = RGBColor(140, 0, 0);
    for (i, zone) in m.exclusions.iter().filter(|z| !z.is_empty()).enumerate() {
        let mut ring: Vec<(f64, f64)> = zone.iter().map(ne).collect();
        ring.push(ring[0]);
        let drawn = map
            .draw_series(std::iter::once(Polygon::new(
                ring.clone(),
                dark_red.mix(0.25).filled(),
            )))
            .map_err(e)?;
        if i == 0 {
            drawn.label("exclusion zone").legend(move |(x, y)| {
                Rectangle::new([(x, y - 5), (x + 20, y + 5)], dark_red.mix(0.25).filled())
            });
        }
        map.draw_series(LineSeries::new(ring, dark_red.stroke_width(2)))
            .map_err(e)?;
    }
    let grey = RGBColor(150, 150, 150);
    if !m.sweep.is_empty() {
        map.draw_series(LineSeries::new(m.sweep.iter().map(ne), grey.stroke_width(1)))
            .map_err(e)?
            .label("sweep (as planned)")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], grey));
    }
    if !m.track.is_empty() {
        map.draw_series(LineSeries::new(m.track.iter().map(ne), BLUE_LINE.stroke_width(2)))
            .map_err(e)?
            .label("flown")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE_LINE.stroke_width(2)));
    }
    let green = GREEN_LINE;
    for (label, want, style) in [
        ("victim found", Some(true), green.filled()),
        ("victim MISSED", Some(false), RED.filled()),
        ("victim under a tree", None, grey.filled()),
    ] {
        let these: Vec<(f64, f64)> = m
            .victims
            .iter()
            .zip(&m.found)
            .filter(|(_, f)| **f == want)
            .map(|(p, _)| ne(p))
            .collect();
        if these.is_empty() {
            continue;
        }
        map.draw_series(these.into_iter().map(|p| Circle::new(p, 7, style)))
            .map_err(e)?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, style));
    }
    let orange = RGBColor(255, 130, 0);
    if !m.rois.is_empty() {
        map.draw_series(
            m.rois
                .iter()
                .map(|(p, _)| Cross::new(ne(p), 6, orange.stroke_width(2))),
        )
        .map_err(e)?
        .label("ROI")
        .legend(move |(x, y)| Cross::new((x + 10, y), 5, orange.stroke_width(2)));
    }
    map.draw_series(m.rois.iter().map(|(p, id)| {
        Text::new(
            format!("{id}"),
            (p[1] + side * 0.01, p[0] + side * 0.01),
            ("sans-serif", 14),
        )
    }))
    .map_err(e)?;
    map.draw_series(std::iter::once(TriangleMarker::new(
        (0.0, 0.0),
        8,
        BLACK.filled(),
    )))
    .map_err(e)?
    .label("home")
    .legend(|(x, y)| TriangleMarker::new((x + 10, y), 5, BLACK.filled()));
    map.configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(e)?;

    Ok(())
}

/// Draws the map of `m` alone (a planned sweep: fence and sweep) into a PNG at `out`.
pub fn draw_map_file(
    m: &Mission,
    caption: String,
    out: &Path,
    (width, height): (u32, u32),
) -> anyhow::Result<()> {
    load_font()?;
    let e = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("drawing {}: {e}", out.display());
    let root = BitMapBackend::new(out, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    draw_map(&root, m, caption, out)?;
    root.present().map_err(e)?;
    Ok(())
}

/// Reads `file`, draws its report to `out`; the mission as drawn.
pub fn report_file(file: &Path, out: &Path) -> anyhow::Result<Mission> {
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let (messages, _) = sar_recorder::read::messages(&bytes);
    let m = mission(&messages, &sar_recorder::read::metadata(&bytes));
    draw(&m, out, (1600, 1000))?;
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::Vector;
    use std::borrow::Cow;
    use std::sync::Arc;

    fn message<T: serde::Serialize>(topic: &str, t_s: f64, m: &T) -> mcap::Message<'static> {
        mcap::Message {
            channel: Arc::new(mcap::Channel {
                id: 1,
                topic: topic.into(),
                schema: None,
                message_encoding: "json".into(),
                metadata: Default::default(),
            }),
            sequence: 0,
            log_time: (t_s * 1e9) as u64,
            publish_time: 0,
            data: Cow::Owned(serde_json::to_vec(m).unwrap()),
        }
    }

    #[test]
    fn victims_with_an_roi_on_them_are_found_the_rest_missed_and_the_track_is_sampled() {
        let scenario = r#"
name = "two"
home = { lat_deg = 47.4, lon_deg = 8.5, alt_m = 488.0 }
[geofence]
polygon = [[0.0, 0.0], [0.0, 100.0], [100.0, 100.0], [100.0, 0.0]]
[flight]
altitude_m = 40.0
speed_m_s = 5.0
rtl_altitude_m = 45.0
[victims]
at = [[20.0, 30.0], [80.0, 10.0]]
"#;
        let s = Scenario::parse(scenario).unwrap();
        let metadata = BTreeMap::from([("scenario_toml".to_string(), toml_of(&s))]);
        let mut rois = RoiArray::default();
        rois.items
            .push(Roi {
                id: 7,
                position_ned: Ned {
                    north: 20.5,
                    east: 30.0,
                    down: 0.0,
                },
                ..Default::default()
            })
            .unwrap();
        let state = |t: f64| VehicleState {
            home_valid: true,
            position_ned: Ned {
                north: t,
                east: 0.0,
                down: -40.0,
            },
            battery_percent: 90.0,
            ..Default::default()
        };
        let mut messages: Vec<_> = (0..40)
            .map(|i| message(topics::VEHICLE_STATE, i as f64 * 0.1, &state(i as f64)))
            .collect();
        messages.push(message(topics::ROIS, 4.0, &rois));
        let m = mission(&messages, &metadata);
        assert_eq!(m.name, "two");
        assert_eq!(m.found, vec![Some(true), Some(false)]);
        assert_eq!(m.rois, vec![([20.5, 30.0], 7)]);
        // States 0.1 s apart, sampled every 0.5 s: 0, 0.5, …, 3.5.
        assert_eq!(m.track.len(), 8);
        assert_eq!(m.series[1], (0.5, 40.0, 90.0));
    }

    fn toml_of(s: &Scenario) -> String {
        toml::to_string(s).unwrap()
    }
}
