//! `[camera]`: the camera service.

use super::section::{Section, positive, section};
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
    /// A V4L2 device (`camera.device`): USB UVC cameras, Pi CSI cameras via libcamera's
    /// V4L2 compatibility. MJPEG or YUYV, converted to RGB8.
    V4l,
}

section! {
    /// `[camera]`: the camera service.
    pub struct CameraConfig {
        /// Frame source: `pattern`, `synthetic` or `v4l`.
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
    }
}

impl Section for CameraConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        positive("width", self.width as f64)?;
        positive("height", self.height as f64)?;
        if !(self.fps > 0.0 && self.fps <= 240.0) {
            return Err((
                "fps".into(),
                format!("{} is out of range: use more than 0 and at most 240", self.fps),
            ));
        }
        Ok(())
    }
}
