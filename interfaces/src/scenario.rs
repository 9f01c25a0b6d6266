//! The scenario file (TOML): the world a simulated mission flies in, and the mission's
//! area and flight parameters (geofence, home, altitude, speed) that the planner and
//! failsafe use on the real vehicle too.
//!
//! Invariant: a scenario that loads has a valid fence containing home, positive flight
//! parameters, victims inside the fence, and faults with ordered times. Victims drawn
//! from a seed are the same on every machine (ChaCha8).

use crate::geo::{LocalFrame, Point2, Polygon};
use crate::messages::GeoPoint;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    /// Seeds everything random in the world (victims, textures).
    #[serde(default = "default_seed")]
    pub seed: u64,
    pub home: GeoPoint,
    pub geofence: Geofence,
    #[serde(default)]
    pub flight: Flight,
    #[serde(default)]
    pub camera: ScenarioCamera,
    #[serde(default)]
    pub battery: BatteryModel,
    #[serde(default)]
    pub victims: Victims,
    #[serde(default, rename = "fault")]
    pub faults: Vec<Fault>,
    #[serde(default)]
    pub autopilot_clock: AutopilotClock,
    #[serde(default)]
    pub autopilot: AutopilotModel,
    #[serde(default)]
    pub ground_station: GroundStation,
}

/// The simulated ground station, heard by PX4 over its radio and forwarded to the
/// companion as PX4 forwards a GCS's MAVLink.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GroundStation {
    /// Heartbeats a second; 0: no ground station. Default 4 (the telemetry link's rate).
    pub heartbeat_hz: f64,
}

impl Default for GroundStation {
    fn default() -> Self {
        Self { heartbeat_hz: 4.0 }
    }
}

/// The simulated autopilot's boot clock: PX4 counts from its own boot, not from the
/// companion's; the bridge has to find the offset (and follow the drift) by TIMESYNC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotClock {
    /// The autopilot's boot clock at simulated time 0, s. Default 42.
    pub boot_offset_s: f64,
    /// How much faster the autopilot's clock runs, parts per million (PX4 SITL's SIH ran
    /// about -10,000 on a busy machine: its loop sleeps after its own work). Default 0.
    pub drift_ppm: f64,
    /// How far the rate wanders about `drift_ppm`, ppm (SIH's rate moves with the load):
    /// two slow swings, of 37 s and 113 s. Default 0.
    pub wander_ppm: f64,
}

impl Default for AutopilotClock {
    fn default() -> Self {
        Self {
            boot_offset_s: 42.0,
            drift_ppm: 0.0,
            wander_ppm: 0.0,
        }
    }
}

impl AutopilotClock {
    /// The boot clock, ns, at simulated time `t` s: the integral of the rate
    /// `1 + (drift + wander (sin(2 pi t / 37) + sin(2 pi t / 113)) / 2) 1e-6`.
    pub fn boot_ns(&self, t: f64) -> u64 {
        use std::f64::consts::TAU;
        let swing = |period: f64| period / TAU * (1.0 - (TAU * t / period).cos());
        let wander = self.wander_ppm * 0.5 * (swing(37.0) + swing(113.0));
        ((self.boot_offset_s + t + (self.drift_ppm * t + wander) * 1e-6) * 1e9).max(0.0) as u64
    }
}

/// What the simulated autopilot is like beyond its clock: where it stands, how its
/// position estimate wanders at rest, when GNSS starts, and the parameters an operator
/// set on it before this flight (PX4's defaults otherwise).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotModel {
    /// Where the vehicle stands before take-off (PX4 sets home there when it arms), when it
    /// is not the mission's home: a vehicle on the wrong field, a SITL at its default place.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vehicle_home: Option<GeoPoint>,
    /// How far PX4's position estimate wanders on the ground, m (GNSS at rest: about
    /// ±0.7 m on PX4 SITL). Default 0.7.
    pub gnss_wander_m: f64,
    /// Seconds after boot before PX4 reports GNSS at all (no GPS message, no home, until
    /// the receiver has a fix). Default 2.
    pub gnss_start_s: f64,
    /// Where PX4's estimator has the origin of its local frame, m north, east, down from
    /// where the vehicle stands: PX4 takes it at its first fix and its height estimate
    /// drifts (barometer) before take-off, so home, set at arming, is not at the origin.
    /// PX4 SITL here reported home 1.5 m below it: default (0, 0, -1.5).
    pub estimator_origin_m: [f64; 3],
    /// PX4 parameters as an operator left them (name = value), over PX4's defaults.
    pub params: std::collections::BTreeMap<String, f64>,
}

impl Default for AutopilotModel {
    fn default() -> Self {
        Self {
            vehicle_home: None,
            gnss_wander_m: 0.7,
            gnss_start_s: 2.0,
            estimator_origin_m: [0.0, 0.0, -1.5],
            params: Default::default(),
        }
    }
}

/// The most victims a scenario may place (each is drawn, rendered and scored).
pub const MAX_VICTIMS: usize = 10_000;

/// A place on Earth: latitude and longitude in range, a finite altitude between the Dead
/// Sea shore and above Everest.
fn geo_range(name: &str, p: &GeoPoint) -> Result<(), String> {
    for (what, v, lo, hi) in [
        ("lat_deg", p.lat_deg, -90.0, 90.0),
        ("lon_deg", p.lon_deg, -180.0, 180.0),
        ("alt_m", p.alt_m, -500.0, 9000.0),
    ] {
        crate::config::within(&format!("{name}.{what}"), v, lo, hi).map_err(|(f, m)| format!("{f}: {m}"))?;
    }
    Ok(())
}

fn default_seed() -> u64 {
    1
}

/// The fence, in local metres about home (`polygon`, (north, east) pairs) or in degrees
/// (`latlon`, (lat, lon) pairs). Exactly one of the two.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geofence {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polygon: Option<Vec<Point2>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latlon: Option<Vec<Point2>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Flight {
    /// Mission altitude above home, m. Default 40.
    pub altitude_m: f64,
    /// Cruise speed, m/s. Default 5 (the paper's).
    pub speed_m_s: f64,
    /// Altitude above home for the way back, m. Default 50.
    pub rtl_altitude_m: f64,
}

impl Default for Flight {
    fn default() -> Self {
        Self {
            altitude_m: 40.0,
            speed_m_s: 5.0,
            rtl_altitude_m: 50.0,
        }
    }
}

/// The camera as the world sees it: optics and mount.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioCamera {
    /// Horizontal field of view, degrees. Default 69 (Raspberry Pi Camera Module 3 wide-ish).
    pub hfov_deg: f64,
    /// Mount pitch below the horizon, degrees; -90 looks straight down. Default -90.
    pub mount_pitch_deg: f64,
    /// Overlap between neighbouring sweep legs' footprints, 0..1. Default 0.2.
    pub side_overlap: f64,
}

impl Default for ScenarioCamera {
    fn default() -> Self {
        Self {
            hfov_deg: 69.0,
            mount_pitch_deg: -90.0,
            side_overlap: 0.2,
        }
    }
}

/// A simple battery: drains with time and faster with speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatteryModel {
    /// Charge at take-off, %. Default 100.
    pub initial_percent: f64,
    /// Drain while hovering, % per minute. Default 3 (about 30 min endurance).
    pub hover_drain_pct_per_min: f64,
    /// Extra drain per m/s of horizontal speed, % per minute. Default 0.2.
    pub speed_drain_pct_per_min_per_m_s: f64,
    /// Cell count of the pack (voltage model). Default 4.
    pub cells: u32,
}

impl BatteryModel {
    /// Drain at `horizontal_speed_m_s`, % per second.
    pub fn drain_percent_per_s(&self, horizontal_speed_m_s: f64) -> f64 {
        (self.hover_drain_pct_per_min + self.speed_drain_pct_per_min_per_m_s * horizontal_speed_m_s) / 60.0
    }
}

impl Default for BatteryModel {
    fn default() -> Self {
        Self {
            initial_percent: 100.0,
            hover_drain_pct_per_min: 3.0,
            speed_drain_pct_per_min_per_m_s: 0.2,
            cells: 4,
        }
    }
}

/// Victims: drawn at random inside the fence (`count` with the scenario seed), or given.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Victims {
    pub count: usize,
    /// Explicit positions (north, east) in metres; added to the random ones.
    pub at: Vec<Point2>,
}

/// An injected fault, at scenario times in seconds from the start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum Fault {
    /// No MAVLink traffic either way between `start_s` and `end_s` (companion ↔ PX4).
    LinkLoss { start_s: f64, end_s: f64 },
    /// The ground station is not heard (radio out of range) between `start_s` and `end_s`;
    /// with `period_s`, it flaps: lost for the first half of every period.
    GroundLinkLoss {
        start_s: f64,
        end_s: f64,
        #[serde(default)]
        period_s: f64,
    },
    /// Wind the position controller does not see pushes the vehicle, m/s.
    Wind {
        start_s: f64,
        end_s: f64,
        north_m_s: f64,
        east_m_s: f64,
    },
    /// The battery loses `percent` at once at `at_s`.
    BatteryDrain { at_s: f64, percent: f64 },
    /// No GNSS fix between `start_s` and `end_s`.
    GpsLoss { start_s: f64, end_s: f64 },
    /// The vehicle flies to every offboard setpoint offset by this much, m (a position
    /// estimate that drifted, a controller bias).
    SetpointBias {
        start_s: f64,
        end_s: f64,
        north_m: f64,
        east_m: f64,
    },
    /// The pilot (RC switch) or QGroundControl changes PX4's mode at `at_s`.
    ModeSwitch { at_s: f64, mode: PilotMode },
    /// The supervisor's test harness SIGKILLs `service` at `at_s`.
    ProcessKill { at_s: f64, service: String },
    /// The pilot moves an RC switch: `channel` (1 to 18) reads `pwm` µs from `at_s`. A
    /// scenario with one has a bound radio (PX4 reports `RC_CHANNELS` from the start,
    /// sticks centred, switches low).
    RcSwitch { at_s: f64, channel: u8, pwm: u16 },
    /// An operator sets PX4 parameter `name` to `value` from a ground station over PX4's
    /// radio at `at_s` (PX4 tells the companion's link only now and then: see the
    /// simulated vehicle's parameter server).
    ParamSet { at_s: f64, name: String, value: f64 },
}

impl Fault {
    /// Whether an interval fault of this kind is active at scenario time `t`.
    pub fn active(&self, t: f64) -> bool {
        let Some((start_s, end_s)) = self.window() else {
            return false;
        };
        let flapping = match *self {
            Fault::GroundLinkLoss { period_s, .. } if period_s > 0.0 => {
                (t - start_s) % period_s >= period_s / 2.0
            }
            _ => false,
        };
        t >= start_s && t < end_s && !flapping
    }

    /// An interval fault's `(start_s, end_s)`; `None` for one-shots.
    pub fn window(&self) -> Option<(f64, f64)> {
        match *self {
            Fault::LinkLoss { start_s, end_s }
            | Fault::GpsLoss { start_s, end_s }
            | Fault::GroundLinkLoss { start_s, end_s, .. }
            | Fault::Wind { start_s, end_s, .. }
            | Fault::SetpointBias { start_s, end_s, .. } => Some((start_s, end_s)),
            Fault::BatteryDrain { .. }
            | Fault::ModeSwitch { .. }
            | Fault::ProcessKill { .. }
            | Fault::RcSwitch { .. }
            | Fault::ParamSet { .. } => None,
        }
    }
}

/// A mode a pilot can switch PX4 to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PilotMode {
    Hold,
    ReturnToLaunch,
    Land,
}

/// A victim in the world.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Victim {
    pub id: u32,
    pub position: Point2,
    /// Heading of the body, radians (for rendering).
    pub heading_rad: f64,
    /// Lying (true) or standing.
    pub lying: bool,
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, String> {
        let text =
            std::fs::read_to_string(path).map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
        Self::parse(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    pub fn parse(text: &str) -> Result<Self, String> {
        let de = toml::de::Deserializer::parse(text).map_err(|e| e.to_string())?;
        let s: Scenario = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            format!("{path}: {}", e.into_inner().message())
        })?;
        s.validate()?;
        Ok(s)
    }

    /// The paper's scenario, built in (also shipped as `deploy/scenarios/paper.toml`).
    pub fn paper_default() -> Self {
        Self::parse(include_str!("../../deploy/scenarios/paper.toml")).expect("the shipped scenario is valid")
    }

    pub fn frame(&self) -> LocalFrame {
        LocalFrame::new(self.home)
    }

    /// The fence in the local frame.
    pub fn fence(&self) -> Polygon {
        match (&self.geofence.polygon, &self.geofence.latlon) {
            (Some(p), _) => Polygon::new(p.clone()),
            (None, Some(ll)) => {
                let f = self.frame();
                Polygon::new(
                    ll.iter()
                        .map(|[lat, lon]| {
                            let n = f.to_ned(&GeoPoint {
                                lat_deg: *lat,
                                lon_deg: *lon,
                                alt_m: self.home.alt_m,
                            });
                            [n.north, n.east]
                        })
                        .collect(),
                )
            }
            (None, None) => Polygon::new(vec![]),
        }
    }

    fn validate(&self) -> Result<(), String> {
        match (&self.geofence.polygon, &self.geofence.latlon) {
            (Some(_), Some(_)) => return Err("geofence: give `polygon` or `latlon`, not both".into()),
            (None, None) => return Err("geofence: give `polygon` (metres) or `latlon` (degrees)".into()),
            _ => {}
        }
        let range = |name: &str, v: f64, lo: f64, hi: f64| {
            crate::config::within(name, v, lo, hi).map_err(|(f, m)| format!("{f}: {m}"))
        };
        geo_range("home", &self.home)?;
        if let Some(ll) = &self.geofence.latlon {
            for (i, [lat, lon]) in ll.iter().enumerate() {
                range(&format!("geofence.latlon[{i}] latitude"), *lat, -90.0, 90.0)?;
                range(&format!("geofence.latlon[{i}] longitude"), *lon, -180.0, 180.0)?;
            }
        }
        let fence = self.fence();
        fence.validate().map_err(|e| format!("geofence: {e}"))?;
        if !fence.contains([0.0, 0.0]) {
            return Err("geofence: home (0, 0) is outside the fence".into());
        }
        let f = &self.flight;
        range("flight.altitude_m", f.altitude_m, 2.0, 1000.0)?;
        range("flight.speed_m_s", f.speed_m_s, 0.1, 30.0)?;
        range("flight.rtl_altitude_m", f.rtl_altitude_m, 1.0, 1000.0)?;
        if f.rtl_altitude_m < f.altitude_m * 0.5 {
            return Err("flight.rtl_altitude_m: must be at least half the mission altitude".into());
        }
        let c = &self.camera;
        if !(c.hfov_deg > 1.0 && c.hfov_deg < 179.0) {
            return Err(format!(
                "camera.hfov_deg: {} is out of range (1..179)",
                c.hfov_deg
            ));
        }
        if !(0.0..0.95).contains(&c.side_overlap) {
            return Err(format!(
                "camera.side_overlap: {} is out of range (0..0.95)",
                c.side_overlap
            ));
        }
        range("camera.mount_pitch_deg", c.mount_pitch_deg, -90.0, 0.0)?;
        let b = &self.battery;
        range("battery.initial_percent", b.initial_percent, 1.0, 100.0)?;
        range(
            "battery.hover_drain_pct_per_min",
            b.hover_drain_pct_per_min,
            0.0,
            100.0,
        )?;
        range(
            "battery.speed_drain_pct_per_min_per_m_s",
            b.speed_drain_pct_per_min_per_m_s,
            0.0,
            100.0,
        )?;
        if !(1..=14).contains(&b.cells) {
            return Err(format!("battery.cells: {} is out of range (1 to 14)", b.cells));
        }
        // Each victim is drawn, rendered and scored: a count in the millions would fill the
        // memory before the mission starts.
        if self.victims.count > MAX_VICTIMS || self.victims.at.len() > MAX_VICTIMS {
            return Err(format!(
                "victims.count: {} (and {} given) is out of range (0 to {MAX_VICTIMS})",
                self.victims.count,
                self.victims.at.len()
            ));
        }
        range(
            "ground_station.heartbeat_hz",
            self.ground_station.heartbeat_hz,
            0.0,
            100.0,
        )?;
        range(
            "autopilot_clock.boot_offset_s",
            self.autopilot_clock.boot_offset_s,
            0.0,
            1e7,
        )?;
        if let Some(h) = &self.autopilot.vehicle_home {
            geo_range("autopilot.vehicle_home", h)?;
        }
        for (i, p) in self.victims.at.iter().enumerate() {
            if !fence.contains(*p) {
                return Err(format!(
                    "victims.at[{i}]: ({}, {}) is outside the fence",
                    p[0], p[1]
                ));
            }
        }
        let a = &self.autopilot;
        if !(a.gnss_wander_m.is_finite() && (0.0..=10.0).contains(&a.gnss_wander_m)) {
            return Err(format!(
                "autopilot.gnss_wander_m: {} is out of range (0..10)",
                a.gnss_wander_m
            ));
        }
        if !a
            .estimator_origin_m
            .iter()
            .all(|v| v.is_finite() && v.abs() <= 1000.0)
        {
            return Err(format!(
                "autopilot.estimator_origin_m: {:?} must be finite and within 1000 m",
                a.estimator_origin_m
            ));
        }
        if !(a.gnss_start_s.is_finite() && (0.0..=600.0).contains(&a.gnss_start_s)) {
            return Err(format!(
                "autopilot.gnss_start_s: {} is out of range (0..600)",
                a.gnss_start_s
            ));
        }
        if let Some((name, v)) = a.params.iter().find(|(_, v)| !v.is_finite()) {
            return Err(format!("autopilot.params.{name}: {v} is not a number"));
        }
        let c = &self.autopilot_clock;
        for (name, v, max) in [
            ("autopilot_clock.drift_ppm", c.drift_ppm, 50_000.0),
            ("autopilot_clock.wander_ppm", c.wander_ppm, 50_000.0),
        ] {
            if !(v.is_finite() && v.abs() <= max) {
                return Err(format!("{name}: {v} is out of range (-{max}..{max})"));
            }
        }
        for (i, fault) in self.faults.iter().enumerate() {
            if let Some((start_s, end_s)) = fault.window()
                && !(start_s >= 0.0 && end_s > start_s && end_s.is_finite())
            {
                return Err(format!("fault[{i}]: needs 0 <= start_s < end_s (finite)"));
            }
            let name = |field: &str| format!("fault[{i}].{field}");
            match *fault {
                Fault::Wind {
                    north_m_s, east_m_s, ..
                } => {
                    range(&name("north_m_s"), north_m_s, -50.0, 50.0)?;
                    range(&name("east_m_s"), east_m_s, -50.0, 50.0)?;
                }
                Fault::BatteryDrain { percent, .. } => range(&name("percent"), percent, 0.0, 100.0)?,
                Fault::SetpointBias { north_m, east_m, .. } => {
                    range(&name("north_m"), north_m, -1000.0, 1000.0)?;
                    range(&name("east_m"), east_m, -1000.0, 1000.0)?;
                }
                Fault::GroundLinkLoss { period_s, .. } => range(&name("period_s"), period_s, 0.0, 3600.0)?,
                Fault::ParamSet { value, .. } if !value.is_finite() => {
                    return Err(format!("{}: {value} is not a number", name("value")));
                }
                _ => {}
            }
            if let Fault::BatteryDrain { at_s, .. }
            | Fault::ModeSwitch { at_s, .. }
            | Fault::ProcessKill { at_s, .. }
            | Fault::RcSwitch { at_s, .. }
            | Fault::ParamSet { at_s, .. } = *fault
            {
                range(&name("at_s"), at_s, 0.0, 1e7)?;
            }
            if let Fault::RcSwitch { channel, pwm, .. } = *fault
                && !((1..=18).contains(&channel) && (800..=2200).contains(&pwm))
            {
                return Err(format!(
                    "fault[{i}]: an RC switch needs channel 1 to 18 and pwm 800 to 2200 µs"
                ));
            }
        }
        Ok(())
    }

    /// Every victim: the explicit ones, then `count` drawn uniformly inside the fence.
    pub fn victims(&self) -> Vec<Victim> {
        let fence = self.fence();
        let (lo, hi) = fence.bounds();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed);
        let mut out: Vec<Victim> = Vec::new();
        let next = |position: Point2, rng: &mut rand_chacha::ChaCha8Rng| Victim {
            id: 0,
            position,
            heading_rad: rng.random_range(0.0..std::f64::consts::TAU),
            lying: rng.random_bool(0.7),
        };
        for p in &self.victims.at {
            out.push(next(*p, &mut rng));
        }
        while out.len() < self.victims.at.len() + self.victims.count {
            let p = [rng.random_range(lo[0]..hi[0]), rng.random_range(lo[1]..hi[1])];
            if fence.contains(p) {
                out.push(next(p, &mut rng));
            }
        }
        for (i, v) in out.iter_mut().enumerate() {
            v.id = i as u32 + 1;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_scenario_loads_with_its_numbers() {
        let s = Scenario::paper_default();
        let (lo, hi) = s.fence().bounds();
        assert_eq!((hi[0] - lo[0], hi[1] - lo[1]), (400.0, 600.0));
        assert_eq!(s.flight.speed_m_s, 5.0);
        let v = s.victims();
        assert_eq!(v.len(), 25);
        assert!(v.iter().all(|v| s.fence().contains(v.position)));
        assert_eq!(v, s.victims(), "victims are deterministic");
    }

    #[test]
    fn bad_scenarios_are_refused_with_the_field_named() {
        let base = "name = \"x\"\nhome = { lat_deg = 47.0, lon_deg = 8.0, alt_m = 400.0 }\n";
        let e =
            Scenario::parse(&format!("{base}[geofence]\npolygon = [[0.0,0.0],[0.0,10.0]]\n")).unwrap_err();
        assert!(e.contains("geofence") && e.contains("3 vertices"), "{e}");
        let e = Scenario::parse(&format!(
            "{base}[geofence]\npolygon = [[1.0,1.0],[1.0,10.0],[10.0,10.0]]\n"
        ))
        .unwrap_err();
        assert!(e.contains("home"), "{e}");
        let fence = "[geofence]\npolygon = [[0.0,0.0],[0.0,100.0],[100.0,100.0],[100.0,0.0]]\n";
        let e = Scenario::parse(&format!("{base}{fence}[flight]\nspeed = 3\n")).unwrap_err();
        assert!(e.contains("flight.speed"), "{e}");
        let e = Scenario::parse(&format!(
            "{base}{fence}[[fault]]\nkind = \"link_loss\"\nstart_s = 5.0\nend_s = 2.0\n"
        ))
        .unwrap_err();
        assert!(e.contains("fault[0]"), "{e}");
        let ok = Scenario::parse(&format!(
            "{base}{fence}[victims]\nat = [[50.0, 50.0]]\n[[fault]]\nkind = \"battery_drain\"\nat_s = 3.0\npercent = 40.0\n"
        ))
        .unwrap();
        assert_eq!(ok.victims().len(), 1);
    }

    #[test]
    fn latlon_fence_is_converted_to_local_metres() {
        let s = Scenario::parse(
            "name = \"ll\"\nhome = { lat_deg = 47.0, lon_deg = 8.0, alt_m = 400.0 }\n[geofence]\n\
             latlon = [[46.999, 7.999], [46.999, 8.001], [47.001, 8.001], [47.001, 7.999]]\n",
        )
        .unwrap();
        let (lo, hi) = s.fence().bounds();
        assert!((hi[0] - lo[0] - 222.4).abs() < 1.0, "{lo:?} {hi:?}");
        assert!((hi[1] - lo[1] - 151.7).abs() < 1.0, "{lo:?} {hi:?}");
    }
}
