//! `sar mission plan AREA`: a search area as a team draws it (a QGroundControl `.plan`,
//! GeoJSON or KML, in latitude and longitude) planned as the vehicle would fly it: the
//! sweep, its length and time and the battery it needs, drawn to a PNG; an area the
//! battery cannot cover is refused, saying how much of it it can.
//!
//! Invariant: the sweep printed is the planner's own (`sar_planner::plan`), over the
//! area projected about the given home (PX4 sets home where it arms).

use anyhow::{Context, bail};
use sar_interfaces::config::SarConfig;
use sar_interfaces::messages::GeoPoint;
use sar_planner::plan::{SweepPlan, plan_sweep};
use std::path::Path;

/// Parses `LAT,LON` in degrees.
pub fn parse_home(text: &str) -> Result<GeoPoint, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [lat, lon] = parts[..] else {
        return Err(format!("--home {text:?}: expected LAT,LON in degrees"));
    };
    let number = |s: &str, what: &str, limit: f64| -> Result<f64, String> {
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() && v.abs() <= limit => Ok(v),
            _ => Err(format!(
                "--home {text:?}: the {what} {s:?} is not a number within ±{limit}"
            )),
        }
    };
    Ok(GeoPoint {
        lat_deg: number(lat, "latitude", 90.0)?,
        lon_deg: number(lon, "longitude", 180.0)?,
        alt_m: 0.0,
    })
}

/// Plans `area_file` for the vehicle of `config` from `home` (default: the mean of the
/// first inclusion zone's vertices), prints the plan, draws it to `png` if given; an
/// error if the area is refused or the battery does not cover it.
pub fn run(
    area_file: &Path,
    home: Option<GeoPoint>,
    config: Option<&Path>,
    png: Option<&Path>,
) -> anyhow::Result<SweepPlan> {
    plan_file(area_file, home, &SarConfig::load_or_default(config)?, png)
}

/// As [`run`], with the configuration loaded.
pub fn plan_file(
    area_file: &Path,
    home: Option<GeoPoint>,
    cfg: &SarConfig,
    png: Option<&Path>,
) -> anyhow::Result<SweepPlan> {
    let scenario = cfg.scenario().map_err(anyhow::Error::msg)?;
    let area = sar_area::read(area_file)?;
    if area.include.len() > 1 {
        bail!(
            "{}: {} inclusion zones ({}): a mission sweeps one; split the area into one file each",
            area_file.display(),
            area.include.len(),
            area.include
                .iter()
                .map(|z| z.source.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let home = home.unwrap_or_else(|| {
        let ring = &area.include[0].ring;
        let n = ring.len() as f64;
        GeoPoint {
            lat_deg: ring.iter().map(|p| p[0]).sum::<f64>() / n,
            lon_deg: ring.iter().map(|p| p[1]).sum::<f64>() / n,
            alt_m: 0.0,
        }
    });
    let local = area.local(home);
    let plan = plan_sweep(
        &local.include[0],
        &local.exclude,
        &scenario,
        &cfg.planner,
        &cfg.failsafe,
    )
    .with_context(|| {
        format!(
            "{} from home {:.6}, {:.6}",
            area_file.display(),
            home.lat_deg,
            home.lon_deg
        )
    })?;
    println!(
        "{} ({}): home {:.6}, {:.6}; {} m up at {} m/s",
        area_file.display(),
        area.include[0].source,
        home.lat_deg,
        home.lon_deg,
        scenario.flight.altitude_m,
        scenario.flight.speed_m_s
    );
    println!("{plan}");
    if let Some(png) = png {
        let m = sar_report::Mission {
            name: area_file.display().to_string(),
            fence: local.include[0].vertices.clone(),
            exclusions: local.exclude.iter().map(|z| z.vertices.clone()).collect(),
            sweep: plan.sweep.waypoints.clone(),
            ..Default::default()
        };
        let caption = format!(
            "{:.1} ha: {:.1} km, {:.0} min, {:.0} % of {:.0} %",
            plan.area_m2 / 1e4,
            plan.sweep.length() / 1e3,
            plan.flight_s / 60.0,
            plan.needed_percent,
            plan.usable_percent
        );
        sar_report::draw_map_file(&m, caption, png, (1000, 1000))?;
        println!("drawn to {}", png.display());
    }
    if !plan.fits() {
        bail!(
            "{}: the battery does not cover this area: the sweep needs {:.1} % of charge and {:.1} % is usable above the {} % auto-land and {} % reserve; it can cover about {:.2} ha of the {:.2} ha ({:.0} %)",
            area_file.display(),
            plan.needed_percent,
            plan.usable_percent,
            cfg.failsafe.battery_land_percent,
            cfg.failsafe.home_reserve_percent,
            plan.coverable_m2 / 1e4,
            plan.area_m2 / 1e4,
            100.0 * plan.coverable_m2 / plan.area_m2
        );
    }
    Ok(plan)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    /// The built-in defaults, the scenario found from here (the tests' working directory
    /// is the crate's, the defaults' path is the repository root's).
    fn config() -> SarConfig {
        let mut c = SarConfig::default();
        c.mission.scenario = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(&c.mission.scenario);
        c
    }

    fn plan(area_file: &Path, home: Option<GeoPoint>, png: Option<&Path>) -> anyhow::Result<SweepPlan> {
        plan_file(area_file, home, &config(), png)
    }

    fn area(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../tests/fixtures/areas")
            .join(name)
    }

    /// The same area planned from each tool's file: the same sweep, to rounding.
    fn same_sweep(files: [&str; 3], home: GeoPoint) -> Vec<SweepPlan> {
        let plans: Vec<SweepPlan> = files
            .iter()
            .map(|f| plan(&area(f), Some(home), None).unwrap_or_else(|e| panic!("{f}: {e:#}")))
            .collect();
        for p in &plans[1..] {
            assert_eq!(p.sweep.waypoints.len(), plans[0].sweep.waypoints.len());
            for (a, b) in p.sweep.waypoints.iter().zip(&plans[0].sweep.waypoints) {
                assert!(
                    (a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6,
                    "{a:?} against {b:?}"
                );
            }
        }
        plans
    }

    #[test]
    fn a_field_with_a_pond_from_each_tool_is_swept_alike_and_never_over_the_pond() {
        let home = parse_home("47.3977, 8.5456").unwrap();
        let plans = same_sweep(
            [
                "field-with-pond.plan",
                "field-with-pond.geojson",
                "field-with-pond.kml",
            ],
            home,
        );
        let whole = plan(&area("field.geojson"), Some(home), None).unwrap();
        let p = &plans[0];
        // The pond, about 56 m by 60 m, is off the area; rows through it split in two.
        let pond_m2 = whole.area_m2 - p.area_m2;
        assert!((3_000.0..3_700.0).contains(&pond_m2), "{pond_m2}");
        assert!(p.sweep.legs.len() > whole.sweep.legs.len(), "{p}");
        let local = sar_area::read(&area("field-with-pond.kml")).unwrap().local(home);
        let fence =
            sar_planner::fence::Fence::with_holes(local.include[0].clone(), local.exclude.clone(), 0.0);
        for w in p.sweep.waypoints.windows(2) {
            assert!(
                fence.visible(w[0], w[1]),
                "{:?} to {:?} crosses the pond",
                w[0],
                w[1]
            );
        }
    }

    #[test]
    fn the_same_field_from_qgroundcontrol_geojson_and_kml_gives_the_same_sweep() {
        let home = parse_home("47.3977, 8.5456").unwrap();
        let plans = same_sweep(["field.plan", "field.geojson", "field.kml"], home);
        let first = &plans[0];
        assert!(first.fits() && first.sweep.legs.len() > 3, "{first}");
        // About 400 m by 300 m.
        assert!((first.area_m2 / 1.2e5 - 1.0).abs() < 0.05, "{first}");
        // Drawn: a PNG file.
        let png = std::env::temp_dir().join(format!("sar-plan-{}.png", std::process::id()));
        plan(&area("field.kml"), Some(home), Some(&png)).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        std::fs::remove_file(&png).ok();
        assert_eq!(&bytes[1..4], b"PNG");
    }

    #[test]
    fn an_area_the_battery_cannot_cover_is_refused_naming_what_it_can_cover() {
        let e = format!("{:#}", plan(&area("valley.geojson"), None, None).unwrap_err());
        assert!(e.contains("the battery does not cover this area"), "{e}");
        assert!(e.contains("it can cover about"), "{e}");
    }

    #[test]
    fn home_outside_the_area_or_in_a_pond_and_a_bad_home_are_refused() {
        let away = parse_home("47.40, 8.60").unwrap();
        let e = format!(
            "{:#}",
            plan(&area("field.geojson"), Some(away), None).unwrap_err()
        );
        assert!(e.contains("home is outside"), "{e}");
        assert!(parse_home("47.39").unwrap_err().contains("LAT,LON"));
        assert!(parse_home("91, 8").unwrap_err().contains("latitude"));
        assert!(parse_home("47, inf").unwrap_err().contains("longitude"));
        // Home in the pond.
        let wet = parse_home("47.39825, 8.5464").unwrap();
        let e = format!(
            "{:#}",
            plan(&area("field-with-pond.geojson"), Some(wet), None).unwrap_err()
        );
        assert!(e.contains("in an exclusion zone"), "{e}");
    }
}
