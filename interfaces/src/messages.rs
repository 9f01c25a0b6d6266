//! Every message the pipeline carries between processes.
//!
//! Invariant: each type is `#[repr(C)]`, fixed-size and pointer-free, so it can live in
//! iceoryx2 shared memory as it is; the same types derive serde for JSON (`sar echo`),
//! MCAP and Zenoh. Variable-length lists are `StaticVec`s with a fixed capacity (serde
//! writes only the used part). Pixel data is not here: frames are a `[u8]` slice carried
//! with a [`FrameHeader`]. Type names carry a version (`.v1`); changing a layout means a
//! new version, so an old and a new process never read each other's bytes by mistake.
//!
//! Times (`*_ns`) are nanoseconds of the mission clock: the simulator's clock in
//! simulation, `CLOCK_MONOTONIC` on the vehicle. Algorithms read them from messages,
//! never from the wall clock, so a lock-step replay reproduces a run.

use iceoryx2::prelude::{PlacementDefault, ZeroCopySend};
use iceoryx2_bb_container::string::StaticString;
use iceoryx2_bb_container::vector::StaticVec;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Most detections one frame can carry (YOLO after NMS rarely passes 20 on our scenes).
pub const MAX_DETECTIONS: usize = 64;
/// Most ROIs one snapshot can carry; the tracker refuses to create more and says so.
pub const MAX_ROIS: usize = 128;
/// Most points of the pending route a planner status carries (the rest is summarised).
pub const MAX_ROUTE_POINTS: usize = 64;

/// Implements `PlacementDefault` by writing `Default::default()`: for small types where
/// constructing the value on the stack is free, and for enums, which the derive refuses.
macro_rules! placement_via_default {
    ($($t:ty),+ $(,)?) => {$(
        impl PlacementDefault for $t {
            unsafe fn placement_default(ptr: *mut Self) {
                // SAFETY: the caller hands us valid, aligned, writable memory for one Self.
                unsafe { ptr.write(Self::default()) }
            }
        }
    )+};
}

/// A C-layout enum usable in shared memory, serialised by variant name in snake_case.
macro_rules! shm_enum {
    ($(#[$meta:meta])* $name:ident : $type_name:literal { $($(#[$vmeta:meta])* $variant:ident = $value:expr),+ $(,)? } default $default:ident) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
        #[serde(rename_all = "snake_case")]
        #[type_name($type_name)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value),+
        }
        impl Default for $name {
            fn default() -> Self {
                Self::$default
            }
        }
        placement_via_default!($name);
    };
}

// ---------------------------------------------------------------------------------------
// Geometry
// ---------------------------------------------------------------------------------------

/// A point or vector in the local North-East-Down frame about home, in metres
/// (or metres per second for velocities).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::Ned.v1")]
pub struct Ned {
    pub north: f64,
    pub east: f64,
    pub down: f64,
}

impl Ned {
    pub const fn new(north: f64, east: f64, down: f64) -> Self {
        Self { north, east, down }
    }

    /// Horizontal distance to `other`, ignoring height.
    pub fn horizontal_distance(&self, other: &Ned) -> f64 {
        (self.north - other.north).hypot(self.east - other.east)
    }
}

impl std::ops::Add for Ned {
    type Output = Ned;
    fn add(self, o: Ned) -> Ned {
        Ned::new(self.north + o.north, self.east + o.east, self.down + o.down)
    }
}

impl std::ops::Sub for Ned {
    type Output = Ned;
    fn sub(self, o: Ned) -> Ned {
        Ned::new(self.north - o.north, self.east - o.east, self.down - o.down)
    }
}

/// A WGS84 position: latitude and longitude in degrees, altitude above mean sea level in m.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::GeoPoint.v1")]
pub struct GeoPoint {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

/// A unit quaternion (Hamilton, w first) rotating body-frame vectors into NED,
/// the convention of MAVLink's ATTITUDE_QUATERNION.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::Quaternion.v1")]
pub struct Quaternion {
    pub w: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            w: 1.0,
            x: 0.0,
            y: 0.0,
            z: 0.0,
        }
    }
}

/// A point on the ground in the local frame (north, east), metres.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::GroundPoint.v1")]
pub struct GroundPoint {
    pub north: f32,
    pub east: f32,
}

placement_via_default!(Ned, GeoPoint, Quaternion, GroundPoint);

// ---------------------------------------------------------------------------------------
// Camera frames
// ---------------------------------------------------------------------------------------

shm_enum! {
    /// Layout of the pixel bytes that follow a [`FrameHeader`].
    PixelFormat: "sar::PixelFormat.v1" {
        Rgb8 = 0,
        Bgr8 = 1,
        Gray8 = 2,
        Yuyv = 3,
    } default Rgb8
}

impl PixelFormat {
    /// Bytes one pixel takes in this format (YUYV packs two pixels in four bytes).
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
            PixelFormat::Gray8 => 1,
            PixelFormat::Yuyv => 2,
        }
    }
}

shm_enum! {
    /// Where a frame's pixels come from, so consumers (recorder, checks) can tell a
    /// rendered frame from a real one.
    FrameOrigin: "sar::FrameOrigin.v1" {
        Unknown = 0,
        TestPattern = 1,
        /// Rendered from the vehicle pose of `capture_time_ns` over the scenario's world.
        Rendered = 2,
        Camera = 3,
    } default Unknown
}

/// The header carried with every frame; the pixels are the sample's `[u8]` payload,
/// `stride * height` bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::FrameHeader.v1")]
pub struct FrameHeader {
    /// Counts frames of one camera from 0; a gap means frames were dropped.
    pub sequence: u64,
    /// Mission-clock time the exposure was taken; the tracker looks up the pose at it.
    pub capture_time_ns: u64,
    /// `CLOCK_MONOTONIC` time the frame was handed to the transport, for latency figures.
    pub publish_time_ns: u64,
    pub width: u32,
    pub height: u32,
    /// Bytes per row, at least `width * bytes_per_pixel`.
    pub stride: u32,
    pub pixel_format: PixelFormat,
    pub camera_id: u32,
    pub origin: FrameOrigin,
}

impl FrameHeader {
    /// Bytes of pixel data this header describes.
    pub fn payload_len(&self) -> usize {
        self.stride as usize * self.height as usize
    }
}

// ---------------------------------------------------------------------------------------
// Detections
// ---------------------------------------------------------------------------------------

/// An axis-aligned box in pixels of the original frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::BoundingBox.v1")]
pub struct BoundingBox {
    pub x1: f32,
    pub y1: f32,
    pub x2: f32,
    pub y2: f32,
}

/// One detected object.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::Detection.v1")]
pub struct Detection {
    pub bbox: BoundingBox,
    pub class_id: u32,
    pub score: f32,
}

/// Where the time of one inference went, in microseconds.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::InferenceTimings.v1")]
pub struct InferenceTimings {
    pub preprocess_us: f32,
    pub forward_us: f32,
    pub postprocess_us: f32,
    /// From the frame's publish time to these detections being published.
    pub end_to_end_us: f32,
}

placement_via_default!(BoundingBox, Detection, InferenceTimings);

/// All detections of one frame.
#[repr(C)]
#[derive(
    Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend, PlacementDefault,
)]
#[type_name("sar::Detections.v2")]
pub struct Detections {
    pub frame_sequence: u64,
    pub capture_time_ns: u64,
    pub camera_id: u32,
    pub image_width: u32,
    pub image_height: u32,
    pub timings: InferenceTimings,
    #[schemars(with = "Vec<Detection>")]
    pub items: StaticVec<Detection, MAX_DETECTIONS>,
    /// The frame's origin, so a pre-flight check can tell a detector looking at the test
    /// pattern from one looking at the world (older recordings lack it: `Unknown`).
    #[serde(default)]
    pub frame_origin: FrameOrigin,
}

// ---------------------------------------------------------------------------------------
// Regions of interest
// ---------------------------------------------------------------------------------------

shm_enum! {
    /// Life of an ROI: seen once (tentative), confirmed after M hits in N frames,
    /// visited when the planner has serviced it.
    RoiState: "sar::RoiState.v1" {
        Tentative = 0,
        Confirmed = 1,
        Visited = 2,
    } default Tentative
}

/// A possible victim on the ground.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::Roi.v1")]
pub struct Roi {
    /// Stable for the life of the mission, never reused, from 1.
    pub id: u32,
    pub state: RoiState,
    pub position_ned: Ned,
    pub position_geo: GeoPoint,
    /// Horizontal position covariance (north, east), m², row-major 2x2.
    pub covariance: [f32; 4],
    /// Fused detector confidence, 0..1.
    pub confidence: f32,
    pub class_id: u32,
    pub hits: u32,
    pub first_seen_ns: u64,
    pub last_seen_ns: u64,
}

placement_via_default!(Roi);

impl Roi {
    /// The ellipse holding the position at 2 σ: semi-axes (major, minor), m, and the major
    /// axis's angle from north towards east, rad (the eigen-decomposition of the
    /// horizontal covariance).
    pub fn two_sigma_ellipse(&self) -> (f64, f64, f64) {
        let [a, b, _, d] = self.covariance.map(f64::from);
        let mean = (a + d) / 2.0;
        let spread = (((a - d) / 2.0).powi(2) + b * b).sqrt();
        let (major, minor) = ((mean + spread).max(0.0), (mean - spread).max(0.0));
        (
            2.0 * major.sqrt(),
            2.0 * minor.sqrt(),
            0.5 * (2.0 * b).atan2(a - d),
        )
    }
}

/// The tracker's full list of ROIs: a snapshot, so a late or restarted subscriber is
/// consistent after one message.
#[repr(C)]
#[derive(
    Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend, PlacementDefault,
)]
#[type_name("sar::RoiArray.v1")]
pub struct RoiArray {
    pub stamp_ns: u64,
    /// Increments with every change; a subscriber can tell a repeat from news.
    pub revision: u64,
    #[schemars(with = "Vec<Roi>")]
    pub items: StaticVec<Roi, MAX_ROIS>,
}

// ---------------------------------------------------------------------------------------
// Vehicle
// ---------------------------------------------------------------------------------------

shm_enum! {
    /// The autopilot's flight mode, decoded from PX4's custom mode.
    FlightMode: "sar::FlightMode.v1" {
        Unknown = 0,
        Manual = 1,
        Altitude = 2,
        Position = 3,
        Hold = 4,
        Mission = 5,
        ReturnToLaunch = 6,
        Land = 7,
        Takeoff = 8,
        Offboard = 9,
    } default Unknown
}

shm_enum! {
    /// Whether the vehicle is on the ground or flying (MAVLink's MAV_LANDED_STATE).
    LandedState: "sar::LandedState.v1" {
        Unknown = 0,
        OnGround = 1,
        InAir = 2,
        Takeoff = 3,
        Landing = 4,
    } default Unknown
}

shm_enum! {
    /// GNSS fix quality (MAVLink's GPS_FIX_TYPE, folded); `Unknown` until the autopilot
    /// has said (a bridge restarted in flight hears PX4's state before its GPS message).
    GpsFix: "sar::GpsFix.v1" {
        NoFix = 0,
        Fix2d = 1,
        Fix3d = 2,
        Dgps = 3,
        RtkFloat = 4,
        RtkFixed = 5,
        Unknown = 6,
    } default Unknown
}

impl GpsFix {
    /// A 3-D fix or better: what flying needs.
    pub fn is_3d(self) -> bool {
        !matches!(self, GpsFix::NoFix | GpsFix::Fix2d | GpsFix::Unknown)
    }

    /// Known to be no 3-D fix (not merely not reported yet).
    pub fn is_lost(self) -> bool {
        matches!(self, GpsFix::NoFix | GpsFix::Fix2d)
    }
}

shm_enum! {
    /// State of the MAVLink link to the autopilot as the bridge sees it.
    LinkStatus: "sar::LinkStatus.v1" {
        NeverConnected = 0,
        Connected = 1,
        Lost = 2,
    } default NeverConnected
}

/// Everything the rest of the stack knows about the vehicle, published by the bridge.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::VehicleState.v2")]
pub struct VehicleState {
    pub stamp_ns: u64,
    pub position_ned: Ned,
    pub position_geo: GeoPoint,
    pub velocity_ned: Ned,
    pub attitude: Quaternion,
    pub battery_percent: f32,
    pub battery_voltage: f32,
    pub armed: bool,
    pub home_valid: bool,
    pub satellites: u8,
    pub flight_mode: FlightMode,
    pub landed_state: LandedState,
    pub gps_fix: GpsFix,
    pub home: GeoPoint,
    pub link: LinkStatus,
    /// Mission-clock time of the last heartbeat heard from the autopilot.
    pub last_heartbeat_ns: u64,
    /// When `position_ned`/`position_geo` were measured (mission clock): PX4 sends position
    /// and attitude at different instants, and a pose at a capture time interpolates each
    /// series on its own. 0 in recordings made before the field existed: `stamp_ns` holds.
    #[serde(default)]
    pub position_stamp_ns: u64,
    /// When `attitude` was measured (mission clock); 0: `stamp_ns` holds.
    #[serde(default)]
    pub attitude_stamp_ns: u64,
    /// The stamps are on the mission clock through MAVLink time sync; until it has
    /// converged they are arrival times.
    #[serde(default)]
    pub clock_synced: bool,
    /// Who holds the vehicle, as the bridge saw every mode change and command: carried
    /// with the state it describes, so no reader pairs a mode with another moment's holder.
    #[serde(default)]
    pub control: ControlState,
}

placement_via_default!(VehicleState);

shm_enum! {
    /// Who has the vehicle now (PX4's `user_intended_mode` kept apart from the failsafe's
    /// action, as in PX4's failsafe framework).
    ControlHolder: "sar::ControlHolder.v1" {
        /// On the ground and disarmed, or not heard yet.
        Nobody = 0,
        /// The mission: the planner's launch commands or the offboard stream.
        Planner = 1,
        /// The failsafe's action (`ControlState::action`).
        Failsafe = 2,
        /// The bridge's own fail-closed hold (`ControlState::reason`).
        Watchdog = 3,
        /// An operator's command (a ground station over Zenoh, `sar mission`, a pause).
        Operator = 4,
        /// A mode change nobody in the stack asked for: the pilot's RC switch or a
        /// ground station's mode change straight to PX4.
        Pilot = 5,
        /// PX4 by itself: its own failsafe (it said so), or a mode it took while the
        /// stack's stream could not reach it (offboard loss).
        Px4 = 6,
    } default Nobody
}

/// Who holds the vehicle, published by the bridge with every [`VehicleState`]. Only the
/// holder's own release (`released`) lets the mission take the vehicle back by itself;
/// what a pilot or PX4 took only an operator's resume (or PX4 returning to offboard by
/// itself) gives back.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::ControlState.v1")]
pub struct ControlState {
    pub holder: ControlHolder,
    /// For `Failsafe`: the action it holds with.
    pub action: FailsafeAction,
    /// The holder (the failsafe, the watchdog) has let go: the vehicle stays in the mode
    /// it left until the mission takes it.
    pub released: bool,
    /// PX4 left offboard while the stack's stream could not reach it, and the bridge
    /// streams on: PX4 returns to offboard by itself if it was its offboard-loss fallback
    /// (the pilot chose nothing else meanwhile).
    pub probing: bool,
    /// Mission time the holder took the vehicle.
    pub since_ns: u64,
    /// For `Watchdog`, `Pilot`, `Px4`: why, in words.
    #[schemars(with = "String")]
    pub reason: StaticString<64>,
}

placement_via_default!(ControlState);

impl ControlState {
    /// Whether the mission may drive now (stream setpoints, fly its launch).
    pub fn planner_holds(&self) -> bool {
        self.holder == ControlHolder::Planner
    }
}

impl VehicleState {
    /// When the position was measured.
    pub fn position_time_ns(&self) -> u64 {
        if self.position_stamp_ns > 0 {
            self.position_stamp_ns
        } else {
            self.stamp_ns
        }
    }

    /// When the attitude was measured.
    pub fn attitude_time_ns(&self) -> u64 {
        if self.attitude_stamp_ns > 0 {
            self.attitude_stamp_ns
        } else {
            self.stamp_ns
        }
    }
}

shm_enum! {
    /// What a setpoint is for, so the bridge and the recorder can tell sweep from service.
    SetpointPurpose: "sar::SetpointPurpose.v1" {
        Hold = 0,
        Sweep = 1,
        ServiceRoi = 2,
        ReturnHome = 3,
    } default Hold
}

/// The planner's continuous output: where to fly now. Streamed by the bridge to the
/// autopilot as offboard position setpoints.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::Setpoint.v1")]
pub struct Setpoint {
    pub stamp_ns: u64,
    pub position: Ned,
    pub yaw_rad: f32,
    /// Cruise speed to use on the way, m/s; 0 means the autopilot's default.
    pub speed_m_s: f32,
    pub purpose: SetpointPurpose,
    /// The ROI flown to when `purpose` is `ServiceRoi`, else 0.
    pub roi_id: u32,
}

placement_via_default!(Setpoint);

shm_enum! {
    /// A discrete request to the autopilot.
    CommandKind: "sar::CommandKind.v1" {
        Arm = 0,
        Disarm = 1,
        Takeoff = 2,
        StartOffboard = 3,
        Hold = 4,
        ReturnToLaunch = 5,
        Land = 6,
    } default Hold
}

shm_enum! {
    /// Who asked for a command; the bridge lets the failsafe override everyone.
    CommandSource: "sar::CommandSource.v2" {
        /// The pilot (RC switch) or a local operator.
        Operator = 0,
        Planner = 1,
        Failsafe = 2,
        Supervisor = 3,
        /// A ground station over Zenoh (`sar-telemetry`), numbering its own commands.
        Ground = 4,
        /// The bridge's own fail-closed hold (no failsafe heard, setpoints stale).
        Watchdog = 5,
    } default Operator
}

/// A discrete vehicle command (arm, take off, mode changes).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::VehicleCommand.v1")]
pub struct VehicleCommand {
    pub stamp_ns: u64,
    /// Counts commands of one source, so an acknowledgement can name what it answers.
    pub sequence: u64,
    pub kind: CommandKind,
    pub source: CommandSource,
    /// Takeoff altitude above home, m (for `Takeoff`).
    pub altitude_m: f32,
}

placement_via_default!(VehicleCommand);

shm_enum! {
    /// How the autopilot answered a command.
    CommandOutcome: "sar::CommandOutcome.v1" {
        Accepted = 0,
        /// Refused (MAVLink DENIED, UNSUPPORTED, FAILED or TEMPORARILY_REJECTED).
        Refused = 1,
        /// No acknowledgement after every retry.
        TimedOut = 2,
        /// Replaced by a newer command or by a failsafe before it was answered.
        Superseded = 3,
    } default Accepted
}

/// The answer to one [`VehicleCommand`], published by the bridge.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::CommandResult.v2")]
pub struct CommandResult {
    pub stamp_ns: u64,
    /// The `sequence` of the command answered.
    pub sequence: u64,
    pub kind: CommandKind,
    pub source: CommandSource,
    pub outcome: CommandOutcome,
    /// The raw MAV_RESULT when the autopilot answered, else 255.
    pub mav_result: u8,
    pub attempts: u8,
    /// Why it was refused, when anyone said: the bridge's own reason, or the autopilot's
    /// last STATUSTEXT before its refusal ("Preflight Fail: ..."). Empty otherwise.
    #[schemars(with = "String")]
    pub reason: StaticString<96>,
}

placement_via_default!(CommandResult);

/// PX4's own failsafe parameters the bridge checks against `[failsafe]` (PX4 is the
/// backstop when the companion dies), in the order of the bits of
/// [`LinkReport::px4_params_bad`].
pub const PX4_FAILSAFE_PARAMS: [&str; 7] = [
    "GF_ACTION",
    "NAV_DLL_ACT",
    "COM_DL_LOSS_T",
    "BAT_LOW_THR",
    "BAT_CRIT_THR",
    "COM_OF_LOSS_T",
    "COM_OBL_RC_ACT",
];

/// The names of the parameters set in a [`LinkReport::px4_params_bad`] mask.
pub fn px4_param_names(mask: u32) -> Vec<&'static str> {
    PX4_FAILSAFE_PARAMS
        .iter()
        .enumerate()
        .filter(|(i, _)| mask & (1 << i) != 0)
        .map(|(_, n)| *n)
        .collect()
}

shm_enum! {
    /// Where the check of PX4's failsafe parameters stands.
    Px4ParamCheck: "sar::Px4ParamCheck.v1" {
        /// Not every parameter answered yet (or the autopilot is not linked).
        Checking = 0,
        /// Every parameter matches the policy (or was written to match it).
        Consistent = 1,
        /// At least one differs from the policy (and the bridge may not write it).
        Differs = 2,
        /// None differs, but PX4 never answered for at least one.
        NoAnswer = 3,
    } default Checking
}

/// Health of the link to the autopilot, published by the bridge about once a second and
/// on every change of status.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::LinkReport.v3")]
pub struct LinkReport {
    pub stamp_ns: u64,
    pub status: LinkStatus,
    /// How many times the link was lost since start.
    pub losses: u32,
    pub frames_in: u64,
    pub frames_out: u64,
    pub bytes_in: u64,
    /// Bytes that were not part of a valid, known frame: counted and dropped.
    pub garbage_bytes: u64,
    pub malformed_chunks: u64,
    /// Valid frames dropped for values that are not finite or not plausible (a NaN, a
    /// zero quaternion, a position off the Earth).
    pub implausible_messages: u64,
    /// Milliseconds since the last frame from the autopilot.
    pub silence_ms: u32,
    /// MAVLink time sync: converged, the autopilot's boot clock minus the mission clock,
    /// the newest sample's round trip, and the drift of the autopilot's crystal.
    pub clock_synced: bool,
    pub clock_offset_ns: i64,
    pub clock_rtt_ns: u64,
    pub clock_drift_ppm: f32,
    /// PX4's failsafe parameters against the policy; the bits of `px4_params_bad` (over
    /// [`PX4_FAILSAFE_PARAMS`]) name those that differ or never answered.
    pub px4_params: Px4ParamCheck,
    pub px4_params_bad: u32,
    /// Times the time sync replaced a converged estimate (the autopilot's clock jumped or
    /// turned); 0 in steady state, however the clock drifts.
    #[serde(default)]
    pub clock_resets: u32,
    /// Datagrams dropped because they came from an address other than the autopilot's
    /// (or the ground station's, on the forward).
    pub foreign_datagrams: u64,
    /// Frames dropped because they came from a system or component that is not the
    /// autopilot the bridge locked to, or from an autopilot that is not PX4.
    pub foreign_frames: u64,
    /// Ground-station frames not forwarded to the autopilot (writes and commands while
    /// `gcs_control` is off).
    pub gcs_refused: u64,
    /// Messages the bridge needs that never came although requested (bits over
    /// [`REQUESTED_STREAMS`]).
    pub streams_missing: u32,
    /// Frames dropped because MAVLink 2 signing is on and they were not signed with the
    /// key (or were replayed).
    pub unsigned_frames: u64,
}

placement_via_default!(LinkReport);

/// The autopilot messages the bridge needs, in the order of the bits of
/// [`LinkReport::streams_missing`].
pub const REQUESTED_STREAMS: [&str; 9] = [
    "ATTITUDE_QUATERNION",
    "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED",
    "GPS_RAW_INT",
    "SYS_STATUS",
    "BATTERY_STATUS",
    "EXTENDED_SYS_STATE",
    "HOME_POSITION",
    "RC_CHANNELS",
];

/// A line of text the autopilot sent (MAVLink STATUSTEXT, chunks joined): PX4 says there
/// why it refuses to arm, what its failsafe does, what its estimator thinks.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::AutopilotText.v1")]
pub struct AutopilotText {
    pub stamp_ns: u64,
    /// MAV_SEVERITY: 0 emergency ... 3 error, 4 warning, 6 info, 7 debug.
    pub severity: u8,
    #[schemars(with = "String")]
    pub text: StaticString<200>,
}

placement_via_default!(AutopilotText);

// ---------------------------------------------------------------------------------------
// Simulation clock and lock-step
// ---------------------------------------------------------------------------------------

shm_enum! {
    /// Whose turn a lock-step tick is, in the order a step runs them (each stage sees what
    /// the stages before it published in the same step). `Free` ticks only carry the time
    /// (a real-time simulation: no one waits for anyone).
    LockstepStage: "sar::LockstepStage.v3" {
        Free = 0,
        Vehicle = 1,
        Bridge = 2,
        Camera = 3,
        Inference = 4,
        Tracker = 5,
        Planner = 6,
        Failsafe = 7,
        /// Records what every stage before it published in the step.
        Recorder = 8,
    } default Free
}

/// The simulation's clock: its time, and in lock-step the step and whose turn it is.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::SimClock.v2")]
pub struct SimClock {
    /// Simulated time, ns: the mission clock under simulation.
    pub now_ns: u64,
    pub step: u64,
    pub stage: LockstepStage,
    /// When the conductor issued this tick, on the machine's monotonic clock: anything
    /// published before it is of an earlier turn (how a stage that runs beside another
    /// tells that one's outputs of this step from those of the last).
    pub issued_ns: u64,
}

placement_via_default!(SimClock);

/// A lock-step participant's word that its turn is done: every output of that turn is
/// published (and every MAVLink datagram sent) before this is.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::LockstepAck.v2")]
pub struct LockstepAck {
    pub step: u64,
    pub stage: LockstepStage,
    /// The process that did the turn.
    pub pid: u32,
}

placement_via_default!(LockstepAck);

// ---------------------------------------------------------------------------------------
// Safety and planning
// ---------------------------------------------------------------------------------------

shm_enum! {
    /// What the failsafe demands, by severity (`Ord`: the most severe active rule wins).
    /// `Warn` only tells; `Hold` and above override the planner.
    FailsafeAction: "sar::FailsafeAction.v2" {
        None = 0,
        Warn = 1,
        Hold = 2,
        ReturnToLaunch = 3,
        Land = 4,
    } default None
}

impl PartialOrd for FailsafeAction {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for FailsafeAction {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (*self as u32).cmp(&(*other as u32))
    }
}

impl FailsafeAction {
    /// Whether the action takes the vehicle away from the planner.
    pub fn overrides_planner(self) -> bool {
        self >= FailsafeAction::Hold
    }

    /// How far it goes toward ending the flight, on [`CommandKind::severity`]'s scale.
    pub fn severity(self) -> u8 {
        match self {
            FailsafeAction::None | FailsafeAction::Warn => 0,
            FailsafeAction::Hold => CommandKind::Hold.severity(),
            FailsafeAction::ReturnToLaunch => CommandKind::ReturnToLaunch.severity(),
            FailsafeAction::Land => CommandKind::Land.severity(),
        }
    }

    /// Why a command from anyone but the failsafe may not replace this action: one
    /// milder than it (a Hold over a Land would stop a landing on a flat battery).
    pub fn forbids(self, kind: CommandKind) -> Option<String> {
        let s = kind.severity();
        (s > 0 && s < self.severity()).then(|| format!("failsafe {self:?} is in force"))
    }
}

impl CommandKind {
    /// How far a command goes toward ending the flight: Hold 1 < return 2 < Land 3;
    /// 0 for the others.
    pub fn severity(self) -> u8 {
        match self {
            CommandKind::Hold => 1,
            CommandKind::ReturnToLaunch => 2,
            CommandKind::Land => 3,
            _ => 0,
        }
    }
}

shm_enum! {
    /// Which rule decided; also the bit of [`FailsafeState::active_rules`] (`1 << reason`).
    FailsafeReason: "sar::FailsafeReason.v3" {
        None = 0,
        /// Outside the fence or the ceiling, or about to be.
        Geofence = 1,
        /// No ground-station heartbeat.
        LinkLoss = 2,
        BatteryLow = 3,
        BatteryCritical = 4,
        /// The charge left would not bring the vehicle home with the reserve.
        EnergyToHome = 5,
        /// No fresh setpoint or planner status while the planner should be flying.
        PlannerStale = 6,
        /// The supervisor gave up on the planner.
        ProcessLoss = 7,
        /// Camera, detector or tracker gone, or silent, while sweeping.
        PerceptionLoss = 8,
        /// No 3-D GNSS fix.
        GpsLoss = 9,
        /// The bridge's own fail-closed rules (no failsafe heartbeat, stale setpoints).
        BridgeWatchdog = 10,
        /// The stack does not hear the vehicle: no state from the bridge (is it running?)
        /// or the bridge lost PX4; PX4's offboard-loss action (COM_OBL_RC_ACT) flies it.
        VehicleUnheard = 11,
        /// Hovering in the air with nobody driving (the mission paused, no resume) for
        /// `pause_rth_s`: return home.
        Unattended = 12,
    } default None
}

impl FailsafeReason {
    pub const ALL: [FailsafeReason; 13] = [
        FailsafeReason::None,
        FailsafeReason::Geofence,
        FailsafeReason::LinkLoss,
        FailsafeReason::BatteryLow,
        FailsafeReason::BatteryCritical,
        FailsafeReason::EnergyToHome,
        FailsafeReason::PlannerStale,
        FailsafeReason::ProcessLoss,
        FailsafeReason::PerceptionLoss,
        FailsafeReason::GpsLoss,
        FailsafeReason::BridgeWatchdog,
        FailsafeReason::VehicleUnheard,
        FailsafeReason::Unattended,
    ];

    pub fn bit(self) -> u32 {
        1 << (self as u32)
    }
}

/// The failsafe's decision, published on every change and at `[failsafe] publish_hz`:
/// the bridge treats its absence for `failsafe_heartbeat_s` as a dead failsafe and holds.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::FailsafeState.v2")]
pub struct FailsafeState {
    pub stamp_ns: u64,
    pub action: FailsafeAction,
    /// The rule that chose `action` (the most severe active one).
    pub reason: FailsafeReason,
    /// Mission-clock time the current action was entered.
    pub since_ns: u64,
    /// Every rule active now, `FailsafeReason::bit`s (a Warn beside a Hold is still told).
    pub active_rules: u32,
    /// Counts changes of `action`, so a late joiner can tell it missed one.
    pub transitions: u32,
}

placement_via_default!(FailsafeState);

shm_enum! {
    /// Who heard a ground station.
    GroundLinkVia: "sar::GroundLinkVia.v1" {
        /// MAVLink heartbeats of a GCS (QGroundControl), through PX4 or the forward.
        Mavlink = 0,
        /// A Zenoh ground peer's heartbeat (the telemetry service).
        Zenoh = 1,
    } default Mavlink
}

/// One ground station and when it was last heard.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::GroundPeer.v1")]
pub struct GroundPeer {
    /// MAVLink system id, or a hash of the Zenoh station name.
    pub id: u32,
    /// Mission-clock time of its newest heartbeat.
    pub last_heard_ns: u64,
}

placement_via_default!(GroundPeer);

/// Most ground stations one [`GroundLink`] lists.
pub const MAX_GROUND_PEERS: usize = 8;

/// The ground link as one publisher (bridge or telemetry) hears it: the failsafe's
/// link-loss rule watches the newest heartbeat over every publisher and peer.
#[repr(C)]
#[derive(
    Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend, PlacementDefault,
)]
#[type_name("sar::GroundLink.v1")]
pub struct GroundLink {
    pub stamp_ns: u64,
    pub via: GroundLinkVia,
    #[schemars(with = "Vec<GroundPeer>")]
    pub peers: StaticVec<GroundPeer, MAX_GROUND_PEERS>,
}

impl GroundLink {
    /// The newest heartbeat of any peer, if one was ever heard.
    pub fn last_heard_ns(&self) -> Option<u64> {
        self.peers.iter().map(|p| p.last_heard_ns).max()
    }
}

shm_enum! {
    /// A supervised service's state.
    ServiceRunState: "sar::ServiceRunState.v1" {
        Running = 0,
        /// Died; the supervisor starts it again after a backoff.
        Restarting = 1,
        /// Crashed too often: the supervisor will not start it again.
        GaveUp = 2,
        /// Exited and is not restarted by its policy.
        Finished = 3,
    } default Running
}

/// One supervised service.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::ServiceHealth.v1")]
pub struct ServiceHealth {
    /// The manifest's name for it.
    #[schemars(with = "String")]
    pub name: StaticString<32>,
    pub state: ServiceRunState,
    pub restarts: u32,
    /// Its process while running, else 0.
    pub pid: u32,
}

placement_via_default!(ServiceHealth);

/// `s` in a fixed-capacity string, cut at the last character that fits.
pub fn static_str<const N: usize>(s: &str) -> StaticString<N> {
    let mut end = s.len().min(N);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    StaticString::from_bytes(&s.as_bytes()[..end]).unwrap_or_default()
}

impl ServiceHealth {
    /// `name` is cut to 32 bytes (manifest names are short).
    pub fn new(name: &str, state: ServiceRunState, restarts: u32, pid: u32) -> Self {
        Self {
            name: static_str(name),
            state,
            restarts,
            pid,
        }
    }
}

/// Most services one [`SupervisorHealth`] lists.
pub const MAX_SERVICES: usize = 24;

/// What the supervisor runs, published every second and on every change.
#[repr(C)]
#[derive(
    Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend, PlacementDefault,
)]
#[type_name("sar::SupervisorHealth.v1")]
pub struct SupervisorHealth {
    /// The supervisor's monotonic clock (it does not follow a simulated one).
    pub stamp_ns: u64,
    #[schemars(with = "Vec<ServiceHealth>")]
    pub services: StaticVec<ServiceHealth, MAX_SERVICES>,
}

impl SupervisorHealth {
    pub fn service(&self, name: &str) -> Option<&ServiceHealth> {
        self.services.iter().find(|s| s.name == name)
    }
}

shm_enum! {
    /// An operator's word to the mission (`sar mission start|resume|pause`, or a ground
    /// command): only an explicit one starts or resumes it.
    MissionCommandKind: "sar::MissionCommandKind.v2" {
        /// Run the pre-flight checks and, if they pass, arm, take off and sweep.
        Start = 0,
        /// Take control back after PX4 or the pilot took it (or after a pause).
        Resume = 1,
        /// Stop sending setpoints and hold where it is.
        Pause = 2,
        /// Visit `target` as an ROI (a place the people on the ground want looked at).
        AddRoi = 3,
    } default Start
}

#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::MissionCommand.v2")]
pub struct MissionCommand {
    pub stamp_ns: u64,
    pub sequence: u64,
    pub kind: MissionCommandKind,
    pub source: CommandSource,
    /// For `AddRoi`: where, NED about home (down ignored).
    pub target: Ned,
}

placement_via_default!(MissionCommand);

/// The planner's answer to one [`MissionCommand`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::MissionCommandResult.v1")]
pub struct MissionCommandResult {
    pub stamp_ns: u64,
    /// The `sequence` of the command answered.
    pub sequence: u64,
    pub kind: MissionCommandKind,
    pub source: CommandSource,
    pub accepted: bool,
    /// What the planner made of it ("paused by an operator: holding", "resume ignored:
    /// not paused").
    #[schemars(with = "String")]
    pub note: StaticString<512>,
}

placement_via_default!(MissionCommandResult);

/// The recorder's word on its recording, about once a second and on every change of
/// what it records.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::RecorderStatus.v2")]
pub struct RecorderStatus {
    pub stamp_ns: u64,
    /// The file being written (`….mcap.tmp` until it is closed), relative to the working
    /// directory of the recorder.
    #[schemars(with = "String")]
    pub path: StaticString<240>,
    /// Files begun so far (rotation), counting this one.
    pub files: u32,
    pub messages: u64,
    pub frames: u64,
    /// Bytes written to the current file (flushed chunks).
    pub bytes: u64,
    /// Frames are not recorded because the disk is nearly full (messages still are).
    pub frames_paused_for_disk: bool,
    pub disk_free_mb: u64,
    /// Nothing is recorded any more (a full disk, a write that failed): what it had is
    /// closed, the flight goes on without a record.
    pub stopped: bool,
    #[schemars(with = "String")]
    pub stopped_reason: StaticString<200>,
}

placement_via_default!(RecorderStatus);

impl RecorderStatus {
    /// Sets `path`, cut to what fits.
    pub fn set_path(&mut self, path: &str) {
        self.path = static_str(path);
    }
}

shm_enum! {
    /// What a service keeps on disk.
    StorageKind: "sar::StorageKind.v1" {
        /// State kept across restarts: the planner's progress, the tracker's journal and ids.
        State = 0,
        /// The run's recording.
        Recording = 1,
    } default State
}

/// A service's word that it cannot write what it keeps on disk (a full disk, a folder in
/// the way), or that it can again: sent on every change, never per failed write. The
/// flight does not depend on it; the operator must know that a restart, or the record,
/// would lose it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
#[type_name("sar::StorageStatus.v1")]
pub struct StorageStatus {
    pub stamp_ns: u64,
    /// The service's name (`planner`, `tracker`, `recorder`).
    #[schemars(with = "String")]
    pub service: StaticString<32>,
    pub kind: StorageKind,
    /// It cannot write (`false`: it can again).
    pub lost: bool,
    /// Why, when `lost`.
    #[schemars(with = "String")]
    pub reason: StaticString<200>,
}

placement_via_default!(StorageStatus);

shm_enum! {
    /// The planner's mode (the paper's SWEEP/SERVICE plus the way home).
    PlannerMode: "sar::PlannerMode.v2" {
        Idle = 0,
        Sweep = 1,
        Service = 2,
        Return = 3,
        Done = 4,
        /// PX4 or the pilot took control (a mode change the planner did not ask for), or
        /// an operator paused: no setpoint, no command, until a `Resume`.
        Paused = 5,
        /// The failsafe holds, returns or lands the vehicle; the planner waits.
        Overridden = 6,
        /// Started: arming, taking off, entering offboard.
        Launch = 7,
    } default Idle
}

/// What the planner is doing and intends to do next.
#[repr(C)]
#[derive(
    Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend, PlacementDefault,
)]
#[type_name("sar::PlannerStatus.v2")]
pub struct PlannerStatus {
    pub stamp_ns: u64,
    pub mode: PlannerMode,
    pub target: Ned,
    /// The ROI being flown to in `Service`, else 0.
    pub target_roi_id: u32,
    pub sweep_index: u32,
    pub sweep_total: u32,
    pub pending_rois: u32,
    pub visited_rois: u32,
    /// Time the last re-plan took, µs.
    pub replan_us: f32,
    /// The pending route from the current target on (first `MAX_ROUTE_POINTS` points).
    #[schemars(with = "Vec<GroundPoint>")]
    pub route: StaticVec<GroundPoint, MAX_ROUTE_POINTS>,
    /// Every ROI serviced so far this mission; the tracker marks them visited.
    #[schemars(with = "Vec<u32>")]
    pub serviced_roi_ids: StaticVec<u32, MAX_ROIS>,
}

/// The checksum `sar echo` prints for a frame's pixels and tests compare: CRC-32 (IEEE).
pub fn pixel_checksum(pixels: &[u8]) -> u32 {
    crc32fast::hash(pixels)
}

/// The layout of every message, asserted at compile time: it is the ABI between processes
/// (and recordings), so a change must be deliberate, here, with a new type version.
#[allow(clippy::let_unit_value)]
const _: () = {
    macro_rules! layout {
        ($t:ty, $size:expr, $align:expr) => {
            assert!(std::mem::size_of::<$t>() == $size && std::mem::align_of::<$t>() == $align);
        };
    }
    layout!(Ned, 24, 8);
    layout!(GeoPoint, 24, 8);
    layout!(Quaternion, 32, 8);
    layout!(GroundPoint, 8, 4);
    layout!(PixelFormat, 4, 4);
    layout!(FrameOrigin, 4, 4);
    layout!(FrameHeader, 48, 8);
    layout!(BoundingBox, 16, 4);
    layout!(Detection, 24, 4);
    layout!(InferenceTimings, 16, 4);
    layout!(Detections, 1600, 8);
    layout!(RoiState, 4, 4);
    layout!(Roi, 104, 8);
    layout!(RoiArray, 13336, 8);
    layout!(FlightMode, 4, 4);
    layout!(LandedState, 4, 4);
    layout!(GpsFix, 4, 4);
    layout!(LinkStatus, 4, 4);
    layout!(VehicleState, 304, 8);
    layout!(ControlHolder, 4, 4);
    layout!(ControlState, 104, 8);
    layout!(SetpointPurpose, 4, 4);
    layout!(Setpoint, 48, 8);
    layout!(CommandKind, 4, 4);
    layout!(CommandSource, 4, 4);
    layout!(VehicleCommand, 32, 8);
    layout!(CommandOutcome, 4, 4);
    layout!(CommandResult, 144, 8);
    layout!(LinkReport, 144, 8);
    layout!(AutopilotText, 232, 8);
    layout!(Px4ParamCheck, 4, 4);
    layout!(FailsafeAction, 4, 4);
    layout!(FailsafeReason, 4, 4);
    layout!(FailsafeState, 32, 8);
    layout!(GroundLinkVia, 4, 4);
    layout!(GroundPeer, 16, 8);
    layout!(GroundLink, 152, 8);
    layout!(ServiceRunState, 4, 4);
    layout!(ServiceHealth, 64, 8);
    layout!(SupervisorHealth, 1552, 8);
    layout!(MissionCommandKind, 4, 4);
    layout!(MissionCommand, 48, 8);
    layout!(MissionCommandResult, 560, 8);
    layout!(StorageKind, 4, 4);
    layout!(StorageStatus, 280, 8);
    layout!(PlannerMode, 4, 4);
    layout!(PlannerStatus, 1104, 8);
    layout!(LockstepStage, 4, 4);
    layout!(SimClock, 32, 8);
    layout!(LockstepAck, 16, 8);
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_name_is_cut_at_a_character_boundary() {
        let s: StaticString<4> = static_str("abcé");
        assert_eq!(s.to_string(), "abc", "é is two bytes: it does not fit");
        assert_eq!(static_str::<8>("short").to_string(), "short");
    }

    #[test]
    fn an_rois_two_sigma_ellipse_follows_its_covariance() {
        let roi = |covariance| Roi {
            covariance,
            ..Default::default()
        };
        // 4 m² north, 1 m² east: 4 m and 2 m at 2 σ, the long axis north.
        let (major, minor, angle) = roi([4.0, 0.0, 0.0, 1.0]).two_sigma_ellipse();
        assert!((major - 4.0).abs() < 1e-9 && (minor - 2.0).abs() < 1e-9 && angle.abs() < 1e-9);
        // Correlated equally: the long axis halfway between north and east.
        let (major, minor, angle) = roi([2.0, 1.0, 1.0, 2.0]).two_sigma_ellipse();
        assert!((major - 2.0 * 3f64.sqrt()).abs() < 1e-6 && (minor - 2.0).abs() < 1e-6);
        assert!((angle - std::f64::consts::FRAC_PI_4).abs() < 1e-9);
    }
}
