//! The deployment configuration: one TOML file (`deploy/sar.toml`), one section per service.
//!
//! Invariant: a file that loads is complete and valid. Unknown sections or fields, wrong
//! types and out-of-range values are refused at start with the file, line, column and
//! dotted field named; anything left out takes the default written once, beside its field
//! in the section's file (`sar config defaults` prints them all). One file per section,
//! each with its own range checks ([`section::Section`]).

mod camera;
mod failsafe;
mod inference;
mod mission;
mod planner;
mod px4_bridge;
mod recorder;
mod section;
mod telemetry;
mod tracker;

pub use camera::{CameraConfig, FrameSourceKind};
pub use failsafe::FailsafePolicy;
pub use inference::{InferenceConfig, check_imgsz};
pub use mission::MissionConfig;
pub use planner::{PlannerConfig, RouterKind};
pub use px4_bridge::Px4BridgeConfig;
pub use recorder::RecorderConfig;
pub use section::Section;
pub(crate) use section::within;
pub use telemetry::{TelemetryConfig, listens_everywhere};
pub use tracker::TrackerConfig;

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Where services look for the configuration when not given `--config`.
pub const CONFIG_ENV: &str = "SAR_CONFIG";

/// The whole file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SarConfig {
    pub camera: CameraConfig,
    pub px4_bridge: Px4BridgeConfig,
    pub failsafe: FailsafePolicy,
    pub mission: MissionConfig,
    pub planner: PlannerConfig,
    pub tracker: TrackerConfig,
    pub inference: InferenceConfig,
    pub recorder: RecorderConfig,
    pub telemetry: TelemetryConfig,
}

/// A configuration that could not be used, with where and why.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: cannot read: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}:{column}: {field}: {message}")]
    Invalid {
        path: PathBuf,
        line: usize,
        column: usize,
        field: String,
        message: String,
    },
}

impl ConfigError {
    /// The dotted name of the offending field (`camera.fps`), if the error is about one.
    pub fn field(&self) -> Option<&str> {
        match self {
            ConfigError::Invalid { field, .. } => Some(field),
            ConfigError::Read { .. } => None,
        }
    }
}

impl SarConfig {
    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// The file named by `explicit`, else by `$SAR_CONFIG`, else the defaults.
    pub fn load_or_default(explicit: Option<&Path>) -> Result<Self, ConfigError> {
        match explicit
            .map(Path::to_owned)
            .or_else(|| std::env::var_os(CONFIG_ENV).map(PathBuf::from))
        {
            Some(path) => Self::load(&path),
            None => Ok(Self::default()),
        }
    }

    /// Parses `text` (named `path` in errors) and validates every section.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let located = |span: Option<std::ops::Range<usize>>, field: String, message: String| {
            let (line, column) = span.map(|s| line_column(text, s.start)).unwrap_or((0, 0));
            ConfigError::Invalid {
                path: path.to_owned(),
                line,
                column,
                field,
                message,
            }
        };
        let de = toml::de::Deserializer::parse(text)
            .map_err(|e| located(e.span(), "(syntax)".into(), e.message().trim().to_string()))?;
        let config: SarConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let field = e.path().to_string();
            let inner = e.into_inner();
            located(inner.span(), field, inner.message().trim().to_string())
        })?;
        config
            .validate()
            .map_err(|(field, message)| located(find_key(text, &field), field, message))?;
        Ok(config)
    }

    /// Range checks serde cannot express, section by section; returns the dotted field
    /// and what is wrong.
    fn validate(&self) -> Result<(), (String, String)> {
        let sections: [(&str, &dyn Section); 9] = [
            ("camera", &self.camera),
            ("px4_bridge", &self.px4_bridge),
            ("failsafe", &self.failsafe),
            ("mission", &self.mission),
            ("planner", &self.planner),
            ("tracker", &self.tracker),
            ("inference", &self.inference),
            ("recorder", &self.recorder),
            ("telemetry", &self.telemetry),
        ];
        for (name, s) in sections {
            s.validate()
                .map_err(|(field, message)| (format!("{name}.{field}"), message))?;
        }
        // The tracker names classes the detector publishes.
        if let Some(unknown) = self
            .tracker
            .centre_contact_classes
            .iter()
            .find(|n| !self.inference.person_classes.contains(n))
        {
            return Err((
                "tracker.centre_contact_classes".into(),
                format!(
                    "`{unknown}` is not one of inference.person_classes ({})",
                    self.inference.person_classes.join(", ")
                ),
            ));
        }
        Ok(())
    }

    /// The built-in defaults with the mission's scenario found under `root` (a checkout),
    /// for tests and tools that run from another directory.
    pub fn defaults_under(root: &std::path::Path) -> Self {
        let mut c = Self::default();
        c.mission.scenario = root.join(&c.mission.scenario);
        c
    }

    /// The mission's scenario (`[mission] scenario`), with the field named on failure, and
    /// checked against this configuration: a mission that cannot fly under its safety policy
    /// (an altitude above the ceiling) is refused here, before any service starts on it.
    pub fn scenario(&self) -> Result<crate::scenario::Scenario, String> {
        let s = crate::scenario::Scenario::load(&self.mission.scenario)
            .map_err(|e| format!("mission.scenario: {e}"))?;
        self.check_mission(&s)
            .map_err(|e| format!("mission.scenario: {}: {e}", self.mission.scenario.display()))?;
        Ok(s)
    }

    /// What a scenario that loads on its own can still get wrong with this configuration.
    pub fn check_mission(&self, s: &crate::scenario::Scenario) -> Result<(), String> {
        let ceiling = self.failsafe.ceiling_m;
        for (name, alt) in [
            ("flight.altitude_m", s.flight.altitude_m),
            ("flight.rtl_altitude_m", s.flight.rtl_altitude_m),
        ] {
            if alt > ceiling {
                return Err(format!(
                    "{name}: {alt} m is above failsafe.ceiling_m ({ceiling} m): the failsafe would return the vehicle at once"
                ));
            }
        }
        Ok(())
    }

    /// The defaults as TOML, every section written out.
    pub fn defaults_toml() -> String {
        toml::to_string_pretty(&SarConfig::default()).expect("defaults serialise")
    }
}

fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
    (line, column)
}

/// Where `section.key` is written in `text`, for pointing at a value that parsed but is
/// out of range.
fn find_key(text: &str, dotted: &str) -> Option<std::ops::Range<usize>> {
    let (section, key) = dotted.rsplit_once('.')?;
    let mut in_section = false;
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        let trimmed = line.trim();
        if trimmed.starts_with('[') {
            in_section = trimmed.trim_matches(|c| c == '[' || c == ']').trim() == section;
        } else if in_section && trimmed.split('=').next().map(str::trim) == Some(key) {
            let start = offset + line.find(key).unwrap_or(0);
            return Some(start..start + key.len());
        }
        offset += line.len();
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<SarConfig, ConfigError> {
        SarConfig::parse(text, Path::new("test.toml"))
    }

    #[test]
    fn empty_file_gives_defaults() {
        assert_eq!(parse("").unwrap(), SarConfig::default());
    }

    #[test]
    fn the_shipped_file_loads() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sar.toml");
        SarConfig::load(&path).unwrap();
    }

    #[test]
    fn the_insertion_router_loads_by_its_name_and_by_its_old_one() {
        for name in ["insertion", "ours"] {
            let c = parse(&format!("[planner]\nrouter = \"{name}\"\n")).unwrap();
            assert_eq!(c.planner.router, RouterKind::Insertion, "{name}");
        }
        assert!(SarConfig::defaults_toml().contains("router = \"insertion\""));
    }

    #[test]
    fn defaults_round_trip_through_toml() {
        assert_eq!(parse(&SarConfig::defaults_toml()).unwrap(), SarConfig::default());
    }

    #[test]
    fn unknown_field_is_named_with_its_line() {
        let e = parse("[camera]\nwidth = 320\nfsp = 5\n").unwrap_err();
        let text = e.to_string();
        assert_eq!(e.field(), Some("camera.fsp"), "{text}");
        assert!(text.starts_with("test.toml:3:"), "{text}");
        assert!(text.contains("unknown field"), "{text}");
    }

    #[test]
    fn unknown_section_is_refused() {
        let e = parse("[camra]\nwidth = 320\n").unwrap_err();
        assert!(e.to_string().contains("camra"), "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let e = parse("[camera]\nwidth = \"wide\"\n").unwrap_err();
        assert_eq!(e.field(), Some("camera.width"), "{e}");
        assert!(e.to_string().starts_with("test.toml:2:"), "{e}");
    }

    #[test]
    fn out_of_range_value_points_at_its_line() {
        let e = parse("# comment\n[camera]\nfps = 0\n").unwrap_err();
        assert_eq!(e.field(), Some("camera.fps"));
        assert!(e.to_string().starts_with("test.toml:3:1:"), "{e}");
    }

    #[test]
    fn inference_settings_out_of_range_are_named() {
        for (text, field) in [
            ("[inference]\nimgsz = 300\n", "inference.imgsz"),
            ("[inference]\nthreads = 0\n", "inference.threads"),
            (
                "[inference]\nscore_threshold = 1.5\n",
                "inference.score_threshold",
            ),
            ("[inference]\nnms_iou = 0.0\n", "inference.nms_iou"),
        ] {
            let e = parse(text).unwrap_err();
            assert_eq!(e.field(), Some(field), "{e}");
            assert!(e.to_string().starts_with("test.toml:2:"), "{e}");
        }
        let c = parse("[inference]\nimgsz = 320\nclass_names = [\"victim\"]\n").unwrap();
        assert_eq!(c.inference.imgsz, Some(320));
        let moved = c.inference.with_model("other/m.param".into());
        assert_eq!((moved.weights, moved.metadata), (None, None));
    }

    #[test]
    fn person_classes_are_names_and_the_tracker_names_only_those() {
        let c = parse("[inference]\nperson_classes = [\"casualty\", \"hiker\"]\n[tracker]\ncentre_contact_classes = [\"hiker\"]\n").unwrap();
        assert_eq!(c.tracker.centre_contact_ids(&c.inference.person_classes), [1]);
        let e = parse("[inference]\nperson_classes = [\"casualty\"]\n").unwrap_err();
        assert_eq!(e.field(), Some("tracker.centre_contact_classes"), "{e}");
        assert!(
            e.to_string()
                .contains("`person_lying` is not one of inference.person_classes (casualty)"),
            "{e}"
        );
        for bad in ["[]", "[\"a\", \"a\"]"] {
            let e = parse(&format!("[inference]\nperson_classes = {bad}\n")).unwrap_err();
            assert_eq!(e.field(), Some("inference.person_classes"), "{e}");
        }
    }

    /// Each value an adversarial review found accepted: every one switched a safety rule off,
    /// flew out of the ceiling, or filled the memory.
    #[test]
    fn values_outside_physical_ranges_are_refused_naming_the_field() {
        for (text, field) in [
            ("[failsafe]\nceiling_m = inf\n", "failsafe.ceiling_m"),
            ("[failsafe]\nlink_loss_s = inf\n", "failsafe.link_loss_s"),
            (
                "[failsafe]\nfailsafe_heartbeat_s = inf\n",
                "failsafe.failsafe_heartbeat_s",
            ),
            (
                "[failsafe]\nsetpoint_stale_s = inf\n",
                "failsafe.setpoint_stale_s",
            ),
            ("[failsafe]\nvehicle_stale_s = inf\n", "failsafe.vehicle_stale_s"),
            (
                "[failsafe]\ngeofence_margin_m = 1e300\n",
                "failsafe.geofence_margin_m",
            ),
            (
                "[failsafe]\nperception_rth_s = nan\n",
                "failsafe.perception_rth_s",
            ),
            (
                "[px4_bridge]\nlink_timeout_s = inf\n",
                "px4_bridge.link_timeout_s",
            ),
            (
                "[px4_bridge]\ncommand_timeout_s = inf\n",
                "px4_bridge.command_timeout_s",
            ),
            (
                "[px4_bridge]\noffboard_priming_s = -1\n",
                "px4_bridge.offboard_priming_s",
            ),
            ("[tracker]\npixel_sigma = nan\n", "tracker.pixel_sigma"),
            ("[tracker]\ntilt_sigma_deg = nan\n", "tracker.tilt_sigma_deg"),
            ("[tracker]\nposition_sigma_m = nan\n", "tracker.position_sigma_m"),
            ("[tracker]\nmin_score = nan\n", "tracker.min_score"),
            (
                "[planner]\ncommand_timeout_s = inf\n",
                "planner.command_timeout_s",
            ),
            ("[telemetry]\nstate_hz = inf\n", "telemetry.state_hz"),
            ("[camera]\nwidth = 1000000\n", "camera.width"),
            (
                "[px4_bridge]\nlink = \"udpin:0.0.0.0:14540\"\n",
                "px4_bridge.link",
            ),
        ] {
            let e = parse(text).unwrap_err();
            assert_eq!(e.field(), Some(field), "{text}: {e}");
            let e = e.to_string();
            assert!(e.contains("out of range") || e.contains("first sender"), "{e}");
        }
    }

    /// The paper scenario with `edits` made, loaded under `config`: the error.
    fn scenario_error(config: &str, edits: &[(&str, &str)], appended: &str) -> String {
        let mut text = include_str!("../../../deploy/scenarios/paper.toml").to_string();
        for (from, to) in edits {
            assert!(text.contains(from), "{from}");
            text = text.replacen(from, to, 1);
        }
        text.push_str(appended);
        let c = parse(config).unwrap();
        match crate::scenario::Scenario::parse(&text) {
            Err(e) => e,
            Ok(s) => c.check_mission(&s).expect_err("accepted"),
        }
    }

    #[test]
    fn scenarios_outside_physical_ranges_or_the_ceiling_are_refused_naming_the_field() {
        for (edit, appended, field) in [
            (("lat_deg = 47.397742", "lat_deg = 200.0"), "", "home.lat_deg"),
            (("alt_m = 488.0", "alt_m = nan"), "", "home.alt_m"),
            (
                (
                    "speed_drain_pct_per_min_per_m_s = 0.15",
                    "speed_drain_pct_per_min_per_m_s = -500.0",
                ),
                "",
                "battery.speed_drain_pct_per_min_per_m_s",
            ),
            (("count = 25", "count = 1000000000000"), "", "victims.count"),
            (
                ("", ""),
                "\n[[fault]]\nkind = \"wind\"\nstart_s = 1\nend_s = 2\nnorth_m_s = 1e6\neast_m_s = 0\n",
                "fault[0].north_m_s",
            ),
            (
                ("", ""),
                "\n[[fault]]\nkind = \"battery_drain\"\nat_s = 1\npercent = -500\n",
                "fault[0].percent",
            ),
        ] {
            let e = scenario_error("", &[edit], appended);
            assert!(e.starts_with(field) && e.contains("out of range"), "{field}: {e}");
        }
        // An altitude of 500 m under the default 120 m ceiling is refused; under a ceiling
        // that allows it, the same mission loads.
        let high = [
            ("altitude_m = 40.0", "altitude_m = 500.0"),
            ("rtl_altitude_m = 50.0", "rtl_altitude_m = 500.0"),
        ];
        let e = scenario_error("", &high, "");
        assert!(
            e.starts_with("flight.altitude_m") && e.contains("failsafe.ceiling_m (120 m)"),
            "{e}"
        );
        let mut text = include_str!("../../../deploy/scenarios/paper.toml").to_string();
        for (from, to) in high {
            text = text.replacen(from, to, 1);
        }
        let s = crate::scenario::Scenario::parse(&text).unwrap();
        parse("[failsafe]\nceiling_m = 600\n")
            .unwrap()
            .check_mission(&s)
            .unwrap();
    }

    #[test]
    fn syntax_error_has_a_line() {
        let e = parse("[camera\nwidth = 1\n").unwrap_err();
        assert!(e.to_string().starts_with("test.toml:1:"), "{e}");
    }
}
