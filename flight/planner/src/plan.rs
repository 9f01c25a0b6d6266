//! What sweeping a search area costs, worked out before the flight (`sar mission plan`):
//! the sweep the planner would fly over it (the same [`lawn_mower`] and fence clearance as
//! [`crate::mission::Mission`]), its length and time, and the charge it takes against what
//! the battery gives above the failsafe's auto-land threshold and reserve.
//!
//! Invariant: a plan that [`SweepPlan::fits`] needs no more charge, by the scenario's
//! battery model, than `initial - battery_land_percent - home_reserve_percent`: climb,
//! the way to the first leg, the sweep, the way home and the landing. The detours to ROIs
//! come on top of it (they depend on what is found).

use crate::coverage::{CoverageParams, LawnMower, lawn_mower};
use crate::fence::{Fence, check_holes};
use sar_interfaces::config::{FailsafePolicy, PlannerConfig};
use sar_interfaces::geo::Polygon;
use sar_interfaces::scenario::Scenario;
use std::fmt;

/// The sweep of one search area and what it costs.
#[derive(Debug, Clone)]
pub struct SweepPlan {
    pub sweep: LawnMower,
    /// The area swept, m².
    pub area_m2: f64,
    /// Home to the sweep's first waypoint and its last back home, inside the fence, m.
    pub transit_m: f64,
    /// The whole flight: climb, transit, sweep, landing, s.
    pub flight_s: f64,
    /// The charge the flight takes, %.
    pub needed_percent: f64,
    /// The charge there is to spend: take-off charge less auto-land threshold and reserve, %.
    pub usable_percent: f64,
    /// The sweep the usable charge pays for, as area (all of it when the plan fits), m².
    pub coverable_m2: f64,
}

impl SweepPlan {
    /// Whether the battery covers the whole sweep.
    pub fn fits(&self) -> bool {
        self.needed_percent <= self.usable_percent
    }
}

impl fmt::Display for SweepPlan {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "area {:.2} ha; sweep {:.0} m in {} legs {:.1} m apart, transit {:.0} m; flight {:.1} min; battery {:.1} % needed of {:.1} % usable",
            self.area_m2 / 1e4,
            self.sweep.length(),
            self.sweep.legs.len(),
            self.sweep.spacing_m,
            self.transit_m,
            self.flight_s / 60.0,
            self.needed_percent,
            self.usable_percent
        )
    }
}

/// Why an area cannot be planned at all.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanError(pub String);

impl fmt::Display for PlanError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for PlanError {}

/// The sweep of `include` less the exclusion zones `exclude` (metres north and east of
/// home, which must be in the area) by
/// `scenario`'s vehicle (altitude, speed, camera, battery model) under the planner's
/// `cfg` and the failsafe's `policy`. Climbing and landing are counted at the policy's
/// `descent_speed_m_s`, the way home at its `return_speed_m_s` (as the energy rule does).
pub fn plan_sweep(
    include: &Polygon,
    exclude: &[Polygon],
    scenario: &Scenario,
    cfg: &PlannerConfig,
    policy: &FailsafePolicy,
) -> Result<SweepPlan, PlanError> {
    include
        .validate()
        .map_err(|e| PlanError(format!("the search area: {e}")))?;
    check_holes(include, exclude).map_err(|e| PlanError(format!("the search area: {e}")))?;
    let fence = Fence::with_holes(include.clone(), exclude.to_vec(), cfg.fence_margin_m);
    if !fence.contains([0.0, 0.0]) {
        return Err(PlanError(
            "home is outside the search area or in an exclusion zone (PX4 sets home where it arms: it must be in the area)".into(),
        ));
    }
    let sweep = lawn_mower(
        &fence,
        &CoverageParams::of(scenario, cfg.fence_margin_m),
        [0.0, 0.0],
    );
    let (Some(&first), Some(&last)) = (sweep.waypoints.first(), sweep.waypoints.last()) else {
        return Err(PlanError(format!(
            "the search area leaves no room for a sweep {} m inside its fence",
            cfg.fence_margin_m
        )));
    };
    let (to_sweep, home) = (
        fence.distance([0.0, 0.0], first),
        fence.distance(last, [0.0, 0.0]),
    );
    let speed = scenario.flight.speed_m_s;
    let vertical_s = 2.0 * scenario.flight.altitude_m / policy.descent_speed_m_s;
    let (to_sweep_s, sweep_s, home_s) = (
        to_sweep / speed,
        sweep.length() / speed,
        home / policy.return_speed_m_s,
    );
    let battery = &scenario.battery;
    let fixed = battery.drain_percent_per_s(0.0) * vertical_s
        + battery.drain_percent_per_s(speed) * to_sweep_s
        + battery.drain_percent_per_s(policy.return_speed_m_s) * home_s;
    let sweeping = battery.drain_percent_per_s(speed) * sweep_s;
    let usable = battery.initial_percent - policy.battery_land_percent - policy.home_reserve_percent;
    let area_m2 = include.area().abs() - exclude.iter().map(|h| h.area().abs()).sum::<f64>();
    // The sweep's length grows with the area it covers: what the charge left after the
    // fixed part pays for, in proportion.
    let coverable_m2 = if sweeping > 0.0 {
        area_m2 * ((usable - fixed) / sweeping).clamp(0.0, 1.0)
    } else {
        area_m2
    };
    Ok(SweepPlan {
        area_m2,
        transit_m: to_sweep + home,
        flight_s: vertical_s + to_sweep_s + sweep_s + home_s,
        needed_percent: fixed + sweeping,
        usable_percent: usable,
        coverable_m2,
        sweep,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(side: f64) -> Polygon {
        Polygon::new(vec![
            [-10.0, -10.0],
            [side - 10.0, -10.0],
            [side - 10.0, side - 10.0],
            [-10.0, side - 10.0],
        ])
    }

    fn plan(side: f64) -> Result<SweepPlan, PlanError> {
        plan_sweep(
            &square(side),
            &[],
            &Scenario::paper_default(),
            &PlannerConfig::default(),
            &FailsafePolicy::default(),
        )
    }

    #[test]
    fn a_small_area_fits_and_a_larger_one_costs_more_in_proportion() {
        let small = plan(200.0).unwrap();
        assert!(small.fits(), "{small}");
        assert_eq!(small.coverable_m2, small.area_m2);
        assert!((small.area_m2 - 40_000.0).abs() < 1e-6);
        let big = plan(400.0).unwrap();
        // Four times the area: about four times the sweep (more legs, each twice as long).
        let ratio = big.sweep.length() / small.sweep.length();
        assert!((3.5..4.5).contains(&ratio), "{ratio}");
        assert!(
            big.needed_percent > 3.0 * small.needed_percent - 1.0,
            "{big} against {small}"
        );
        assert!(big.flight_s > small.flight_s);
    }

    #[test]
    fn an_exclusion_zone_takes_its_area_off_and_the_sweep_keeps_out_of_it() {
        let pond = Polygon::new(vec![[60.0, 60.0], [120.0, 60.0], [120.0, 120.0], [60.0, 120.0]]);
        let (whole, holed) = (
            plan(200.0).unwrap(),
            plan_sweep(
                &square(200.0),
                std::slice::from_ref(&pond),
                &Scenario::paper_default(),
                &PlannerConfig::default(),
                &FailsafePolicy::default(),
            )
            .unwrap(),
        );
        assert!((whole.area_m2 - holed.area_m2 - 3_600.0).abs() < 1e-6);
        let fence = Fence::with_holes(square(200.0), vec![pond.clone()], 2.0);
        for w in holed.sweep.waypoints.windows(2) {
            assert!(
                fence.visible(w[0], w[1]),
                "{:?} to {:?} enters the pond",
                w[0],
                w[1]
            );
        }
        assert!(
            holed
                .sweep
                .waypoints
                .iter()
                .all(|p| pond.distance_to_boundary(*p) >= 1.99 || !pond.contains(*p))
        );
    }

    #[test]
    fn an_area_beyond_the_battery_does_not_fit_and_says_what_it_can_cover() {
        // 2 km a side: hours of sweeping at 5 m/s.
        let p = plan(2_000.0).unwrap();
        assert!(!p.fits(), "{p}");
        assert!(p.needed_percent > p.usable_percent);
        assert!(p.coverable_m2 > 0.0 && p.coverable_m2 < p.area_m2, "{p:?}");
        // What it can cover, planned on its own, about fits (the estimate is proportional).
        let side = p.coverable_m2.sqrt();
        let smaller = plan(side * 0.9).unwrap();
        assert!(smaller.fits(), "{smaller}");
        let usable = FailsafePolicy::default();
        assert_eq!(
            p.usable_percent,
            100.0 - usable.battery_land_percent - usable.home_reserve_percent
        );
    }

    #[test]
    fn home_outside_or_excluded_a_zone_outside_and_a_degenerate_area_are_refused_by_name() {
        let scenario = Scenario::paper_default();
        let (cfg, policy) = (PlannerConfig::default(), FailsafePolicy::default());
        let away = Polygon::new(vec![
            [100.0, 100.0],
            [200.0, 100.0],
            [200.0, 200.0],
            [100.0, 200.0],
        ]);
        let e = plan_sweep(&away, &[], &scenario, &cfg, &policy).unwrap_err();
        assert!(e.0.contains("home is outside"), "{e}");
        let e = plan_sweep(&square(200.0), &[away], &scenario, &cfg, &policy).unwrap_err();
        assert!(
            e.0.contains("exclusion zone 0") && e.0.contains("outside the fence"),
            "{e}"
        );
        let over_home = Polygon::new(vec![[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]]);
        let e = plan_sweep(&square(200.0), &[over_home], &scenario, &cfg, &policy).unwrap_err();
        assert!(e.0.contains("in an exclusion zone"), "{e}");
        let flat = Polygon::new(vec![[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]);
        let e = plan_sweep(&flat, &[], &scenario, &cfg, &policy).unwrap_err();
        assert!(e.0.starts_with("the search area"), "{e}");
    }
}
