//! `[recorder]`: what a run's MCAP recording keeps, and how often it is made safe.

use super::section::{Section, section, within};
use std::path::PathBuf;

section! {
    /// `[recorder]`: every bus topic to MCAP.
    pub struct RecorderConfig {
        /// Where recordings go: each run in its own `<UTC time>-<scenario>/` folder.
        pub dir: PathBuf = PathBuf::from("recordings/runs"),
        /// The open chunk is closed and flushed to the file at least this often (mission
        /// clock): a SIGKILL or a power cut loses at most this much, ms.
        pub flush_ms: u64 = 500,
        /// Camera frames recorded per second (JPEG), 0 for none: raw 640x480 RGB at
        /// 10 FPS would be 9 MB/s, too much for an SD card.
        pub frame_rate_hz: f64 = 2.0,
        /// JPEG quality of recorded frames, 1 to 100.
        pub jpeg_quality: u8 = 80,
        /// Record frames raw (as published) beside the JPEG: for the detector's
        /// training and replay bit for bit; large.
        pub raw_frames: bool = false,
        /// A file is closed and the next begun past this size, MB.
        pub rotate_mb: u64 = 1024,
        /// ... or past this much mission time, minutes.
        pub rotate_minutes: f64 = 30.0,
        /// Below this much free space on the recording's disk, frames stop being recorded
        /// (messages and events go on), MB.
        pub min_free_mb: u64 = 200,
    }
}

impl Section for RecorderConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        if !(10..=60_000).contains(&self.flush_ms) {
            return Err(("flush_ms".into(), "use 10 to 60000 ms".into()));
        }
        if !(self.frame_rate_hz >= 0.0 && self.frame_rate_hz <= 60.0) {
            return Err(("frame_rate_hz".into(), "use 0 to 60".into()));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(("jpeg_quality".into(), "use 1 to 100".into()));
        }
        if !(1..=1_000_000).contains(&self.rotate_mb) {
            return Err(("rotate_mb".into(), "use 1 to 1000000".into()));
        }
        within("rotate_minutes", self.rotate_minutes, 0.1, 1440.0)
    }
}
