//! The deployment configuration: one TOML file (`deploy/sar.toml`), one section per service.
//!
//! Invariant: a file that loads is complete and valid. Unknown sections or fields, wrong
//! types and out-of-range values are refused at start with the file, line, column and
//! dotted field named; anything left out takes the default written beside its field here
//! (`sar config --defaults` prints them all).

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
}

/// `[inference]`: the detector. Any Ultralytics YOLOv8 NCNN export works: the input size
/// and class names come from the export's `metadata.yaml` unless given here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InferenceConfig {
    /// The NCNN param file. Default `models/yolov8n-sar/model.ncnn.param`.
    pub model: PathBuf,
    /// The weights. Default: `model.ncnn.bin` beside the param file.
    pub weights: Option<PathBuf>,
    /// Ultralytics' metadata (imgsz, names). Default: `metadata.yaml` beside the param file,
    /// when present.
    pub metadata: Option<PathBuf>,
    /// Blob names of the export. Defaults `in0` and `out0` (Ultralytics' NCNN export).
    pub input_blob: String,
    pub output_blob: String,
    /// Square network input, px. Default: from the metadata, else 640.
    pub imgsz: Option<u32>,
    /// Class names in id order. Default: from the metadata.
    pub class_names: Option<Vec<String>>,
    /// NCNN threads. Default 2.
    pub threads: u32,
    /// Boxes scoring below this are dropped before NMS. Default 0.25.
    pub score_threshold: f32,
    /// NMS overlap (IoU) above which the weaker box of a class is dropped. Default 0.45.
    pub nms_iou: f32,
}

impl InferenceConfig {
    /// Another export in place of the configured one: its weights and metadata are looked
    /// for beside it, not taken from the configured model.
    pub fn with_model(mut self, param: PathBuf) -> Self {
        self.model = param;
        self.weights = None;
        self.metadata = None;
        self
    }
}

impl Default for InferenceConfig {
    fn default() -> Self {
        Self {
            model: PathBuf::from("models/yolov8n-sar/model.ncnn.param"),
            weights: None,
            metadata: None,
            input_blob: "in0".into(),
            output_blob: "out0".into(),
            imgsz: None,
            class_names: None,
            threads: 2,
            score_threshold: 0.25,
            nms_iou: 0.45,
        }
    }
}

/// `[tracker]`: detections to ROIs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// A track is confirmed after `confirm_hits` detections within `confirm_window` frames
    /// in which it was in view. Defaults 3 and 5.
    pub confirm_hits: u32,
    pub confirm_window: u32,
    /// Mahalanobis gate (squared) for associating a detection with an ROI. Default 9.21
    /// (chi-square, 2 degrees of freedom, 99 %).
    pub gate: f64,
    /// No new ROI is created closer than this to an existing one, m. Default 4.
    pub min_separation_m: f64,
    /// Detections below this score are ignored. Default 0.25.
    pub min_score: f32,
    /// Classes whose ground contact is the box centre: anyone seen from above (a downward
    /// camera sees a standing person's head and shoulders over the feet) and people lying
    /// down. Other classes touch the ground at the box's bottom centre, as a standing
    /// person does for a forward-looking camera. Default [0, 1].
    pub centre_contact_class_ids: Vec<u32>,
    /// Pixel noise of a box's contact point, px. Default 3.
    pub pixel_sigma: f64,
    /// Attitude error, degrees (roll/pitch, yaw). Defaults 1 and 2.
    pub tilt_sigma_deg: f64,
    pub yaw_sigma_deg: f64,
    /// Position error of the vehicle, m (horizontal, vertical). Defaults 1 and 0.5.
    pub position_sigma_m: f64,
    pub altitude_sigma_m: f64,
    /// Where the tracker journals its confirmed ROIs. Default `$SAR_STATE_DIR/tracker.json`.
    pub journal_path: Option<PathBuf>,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            confirm_hits: 3,
            confirm_window: 5,
            gate: 9.21,
            min_separation_m: 4.0,
            min_score: 0.25,
            centre_contact_class_ids: vec![0, 1],
            pixel_sigma: 3.0,
            tilt_sigma_deg: 1.0,
            yaw_sigma_deg: 2.0,
            position_sigma_m: 1.0,
            altitude_sigma_m: 0.5,
            journal_path: None,
        }
    }
}

/// `[mission]`: what area to search, shared by the planner, failsafe and camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionConfig {
    /// Scenario file with the geofence, home, altitude, speed and camera (and, in
    /// simulation, the world). Relative paths are from the working directory.
    /// Default `deploy/scenarios/paper.toml`.
    pub scenario: PathBuf,
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            scenario: PathBuf::from("deploy/scenarios/paper.toml"),
        }
    }
}

/// Which router services ROIs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RouterKind {
    /// Nearest neighbour.
    Nn,
    /// The paper's LIG (Algorithm 1).
    Lig,
    /// Incremental insertion plus local search (near-optimal).
    #[default]
    Ours,
}

/// `[planner]`: the planner service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Default `ours`.
    pub router: RouterKind,
    /// A waypoint or ROI counts as reached within this horizontal distance, m. Default 2.
    pub acceptance_radius_m: f64,
    /// Sweep legs stop this far short of the fence, m. Default 2.
    pub fence_margin_m: f64,
    /// Arm, take off and start the sweep by itself once the vehicle is ready. Default true.
    pub auto_start: bool,
    /// Where the planner keeps its progress (sweep index, serviced ROIs) across restarts.
    /// Default: `$SAR_STATE_DIR/planner.json`, `$SAR_STATE_DIR` defaulting to a
    /// per-namespace folder under the system's temporary directory.
    pub state_path: Option<PathBuf>,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            router: RouterKind::Ours,
            acceptance_radius_m: 2.0,
            fence_margin_m: 2.0,
            auto_start: true,
            state_path: None,
        }
    }
}

/// Where services keep state that must survive their own restart.
pub fn state_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("SAR_STATE_DIR") {
        return PathBuf::from(d);
    }
    let ns = std::env::var(crate::ipc::NAMESPACE_ENV).unwrap_or_default();
    std::env::temp_dir().join(if ns.is_empty() {
        "sar-state".to_string()
    } else {
        format!("sar-state-{ns}")
    })
}

/// Where camera frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameSourceKind {
    /// A moving test pattern with the frame number burnt in: checks the transport and
    /// everything downstream of it without a camera.
    #[default]
    Pattern,
    /// Rendered from the vehicle's pose over the scenario's world (`[mission] scenario`).
    Synthetic,
    /// A V4L2 device (`camera.device`): USB UVC cameras, Pi CSI cameras via libcamera's
    /// V4L2 compatibility. MJPEG or YUYV, converted to RGB8.
    V4l,
}

/// `[camera]`: the camera service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Frame source: `pattern`, `synthetic` or `v4l`. Default `pattern`.
    pub source: FrameSourceKind,
    /// Frame width in pixels. Default 640.
    pub width: u32,
    /// Frame height in pixels. Default 480.
    pub height: u32,
    /// Frames per second. Default 10.
    pub fps: f64,
    /// Camera id carried in frame headers. Default 0.
    pub camera_id: u32,
    /// V4L2 device for `source = "v4l"`. Default `/dev/video0`.
    pub device: String,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            source: FrameSourceKind::Pattern,
            width: 640,
            height: 480,
            fps: 10.0,
            camera_id: 0,
            device: "/dev/video0".into(),
        }
    }
}

/// `[px4_bridge]`: the link to the autopilot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Px4BridgeConfig {
    /// `udpin:HOST:PORT` (PX4 SITL: `udpin:0.0.0.0:14540`), `udpout:HOST:PORT`,
    /// `udp:BIND->PEER` or `serial:/dev/ttyAMA0:921600`. Default `udpin:0.0.0.0:14540`.
    pub link: String,
    /// Our MAVLink system id. Default 1 (the vehicle's own system, as a companion).
    pub system_id: u8,
    /// Our component id. Default 191 (MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// The autopilot's system id. Default 1.
    pub target_system: u8,
    /// The autopilot's component id. Default 1.
    pub target_component: u8,
    /// Offboard setpoint stream rate, Hz (PX4 needs at least 2). Default 20.
    pub setpoint_rate_hz: f64,
    /// Setpoints streamed before asking for offboard, s. Default 0.5.
    pub offboard_priming_s: f64,
    /// No frame from the autopilot for this long means the link is lost, s. Default 0.6.
    pub link_timeout_s: f64,
    /// Wait for a COMMAND_ACK this long before retrying, s. Default 0.5.
    pub command_timeout_s: f64,
    /// Retries after the first attempt. Default 3.
    pub command_retries: u32,
    /// Forward the raw MAVLink stream to a ground station, e.g. `udpout:127.0.0.1:14550`
    /// for QGroundControl. Default: off.
    pub gcs_forward: Option<String>,
    /// Write the failsafe parameters of `[failsafe]` to PX4 at start. Default false
    /// (only read and report differences).
    pub set_failsafe_params: bool,
}

impl Default for Px4BridgeConfig {
    fn default() -> Self {
        Self {
            link: "udpin:0.0.0.0:14540".into(),
            system_id: 1,
            component_id: 191,
            target_system: 1,
            target_component: 1,
            setpoint_rate_hz: 20.0,
            offboard_priming_s: 0.5,
            link_timeout_s: 0.6,
            command_timeout_s: 0.5,
            command_retries: 3,
            gcs_forward: None,
            set_failsafe_params: false,
        }
    }
}

/// `[failsafe]`: the mission's safety policy (the paper's section 3.2). The bridge also
/// checks PX4's own failsafe parameters against it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafePolicy {
    /// After losing the link, hold this long, then return home, s. Default 10.
    pub link_loss_rth_after_s: f64,
    /// Battery warning, %. Default 20.
    pub battery_warn_percent: f64,
    /// Battery auto-land, %. Default 15.
    pub battery_land_percent: f64,
    /// Offboard setpoints may stop this long before PX4 leaves offboard, s. Default 1.
    pub offboard_loss_s: f64,
}

impl Default for FailsafePolicy {
    fn default() -> Self {
        Self {
            link_loss_rth_after_s: 10.0,
            battery_warn_percent: 20.0,
            battery_land_percent: 15.0,
            offboard_loss_s: 1.0,
        }
    }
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

    /// Range checks serde cannot express; returns the dotted field and what is wrong.
    fn validate(&self) -> Result<(), (String, String)> {
        let c = &self.camera;
        positive("camera.width", c.width as f64)?;
        positive("camera.height", c.height as f64)?;
        if !(c.fps > 0.0 && c.fps <= 240.0) {
            return Err((
                "camera.fps".into(),
                format!("{} is out of range: use more than 0 and at most 240", c.fps),
            ));
        }
        let b = &self.px4_bridge;
        if let Err(e) = validate_link(&b.link) {
            return Err(("px4_bridge.link".into(), e));
        }
        if let Some(fwd) = &b.gcs_forward
            && let Err(e) = validate_link(fwd)
        {
            return Err(("px4_bridge.gcs_forward".into(), e));
        }
        if !(b.setpoint_rate_hz >= 2.0 && b.setpoint_rate_hz <= 100.0) {
            return Err((
                "px4_bridge.setpoint_rate_hz".into(),
                "use 2 to 100 Hz (PX4 needs at least 2)".into(),
            ));
        }
        positive("px4_bridge.link_timeout_s", b.link_timeout_s)?;
        positive("px4_bridge.command_timeout_s", b.command_timeout_s)?;
        let t = &self.tracker;
        if t.confirm_hits == 0 || t.confirm_window < t.confirm_hits {
            return Err((
                "tracker.confirm_window".into(),
                "needs 1 <= confirm_hits <= confirm_window".into(),
            ));
        }
        positive("tracker.gate", t.gate)?;
        positive("tracker.pixel_sigma", t.pixel_sigma)?;
        let i = &self.inference;
        if !(1..=64).contains(&i.threads) {
            return Err((
                "inference.threads".into(),
                format!("{} is out of range: use 1 to 64", i.threads),
            ));
        }
        if let Some(sz) = i.imgsz
            && (sz < 32 || sz % 32 != 0)
        {
            return Err((
                "inference.imgsz".into(),
                format!("{sz}: use a multiple of 32 (YOLOv8's largest stride), at least 32"),
            ));
        }
        if !(0.0..1.0).contains(&i.score_threshold) {
            return Err(("inference.score_threshold".into(), "use 0 to below 1".into()));
        }
        if !(i.nms_iou > 0.0 && i.nms_iou <= 1.0) {
            return Err(("inference.nms_iou".into(), "use more than 0 and at most 1".into()));
        }
        let p = &self.planner;
        positive("planner.acceptance_radius_m", p.acceptance_radius_m)?;
        if !(p.fence_margin_m >= 0.0 && p.fence_margin_m < 50.0) {
            return Err(("planner.fence_margin_m".into(), "use 0 to 50 m".into()));
        }
        let f = &self.failsafe;
        positive("failsafe.link_loss_rth_after_s", f.link_loss_rth_after_s)?;
        positive("failsafe.offboard_loss_s", f.offboard_loss_s)?;
        if !(0.0 < f.battery_land_percent
            && f.battery_land_percent < f.battery_warn_percent
            && f.battery_warn_percent < 100.0)
        {
            return Err((
                "failsafe.battery_land_percent".into(),
                "needs 0 < battery_land_percent < battery_warn_percent < 100".into(),
            ));
        }
        Ok(())
    }

    /// The mission's scenario (`[mission] scenario`), with the field named on failure.
    pub fn scenario(&self) -> Result<crate::scenario::Scenario, String> {
        crate::scenario::Scenario::load(&self.mission.scenario).map_err(|e| format!("mission.scenario: {e}"))
    }

    /// The defaults as TOML, every section written out.
    pub fn defaults_toml() -> String {
        toml::to_string_pretty(&SarConfig::default()).expect("defaults serialise")
    }
}

/// Checks the form of a link address (the bridge parses it fully).
fn validate_link(s: &str) -> Result<(), String> {
    match s.split_once(':') {
        Some(("udpin" | "udpout" | "udp" | "serial", rest)) if !rest.is_empty() => Ok(()),
        _ => Err(format!(
            "`{s}` is no link address: use udpin:HOST:PORT, udpout:HOST:PORT, udp:BIND->PEER or serial:PATH:BAUD"
        )),
    }
}

fn positive(field: &str, v: f64) -> Result<(), (String, String)> {
    if v > 0.0 {
        Ok(())
    } else {
        Err((field.into(), format!("{v} must be greater than 0")))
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
    fn syntax_error_has_a_line() {
        let e = parse("[camera\nwidth = 1\n").unwrap_err();
        assert!(e.to_string().starts_with("test.toml:1:"), "{e}");
    }
}
