//! `[camera]`: the camera service.

use super::section::{Section, section, within};
use serde::{Deserialize, Serialize};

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
    /// A V4L2 device (`camera.device`): USB UVC cameras. MJPEG or YUYV, converted to RGB8.
    V4l,
    /// A Pi camera module (CSI) through libcamera: `camera.libcamera_command` (by default
    /// Raspberry Pi OS's `rpicam-vid`) streams I420 to the service, converted to RGB8.
    Libcamera,
}

impl FrameSourceKind {
    /// A real camera (V4L2 or libcamera): it can be unplugged or stall, and is opened
    /// again; the others are generated and cannot fail that way.
    pub fn is_camera(self) -> bool {
        matches!(self, FrameSourceKind::V4l | FrameSourceKind::Libcamera)
    }
}

section! {
    /// `[camera]`: the camera service.
    pub struct CameraConfig {
        /// Frame source: `pattern`, `synthetic`, `v4l` or `libcamera`.
        pub source: FrameSourceKind = FrameSourceKind::Pattern,
        /// Frame width in pixels.
        pub width: u32 = 640,
        /// Frame height in pixels.
        pub height: u32 = 480,
        /// Frames per second.
        pub fps: f64 = 10.0,
        /// Camera id carried in frame headers.
        pub camera_id: u32 = 0,
        /// V4L2 device for `source = "v4l"`.
        pub device: String = "/dev/video0".into(),
        /// The libcamera app for `source = "libcamera"`, writing raw I420 frames to its
        /// stdout; `{width}`, `{height}` and `{fps}` are replaced by the values above.
        pub libcamera_command: Vec<String> = [
            "rpicam-vid", "--nopreview", "--timeout", "0", "--codec", "yuv420", "--width", "{width}",
            "--height", "{height}", "--framerate", "{fps}", "--flush", "--output", "-",
        ]
        .map(String::from)
        .into(),
    }
}

impl Section for CameraConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        within("width", f64::from(self.width), 16.0, 8192.0)?;
        within("height", f64::from(self.height), 16.0, 8192.0)?;
        if !(self.fps > 0.0 && self.fps <= 240.0) {
            return Err((
                "fps".into(),
                format!("{} is out of range: use more than 0 and at most 240", self.fps),
            ));
        }
        if self.source == FrameSourceKind::Libcamera && self.libcamera_command.is_empty() {
            return Err((
                "libcamera_command".into(),
                "is empty: give the libcamera app and its arguments, e.g. [\"rpicam-vid\", ...]".into(),
            ));
        }
        Ok(())
    }
}
