//! `[mission]`: what area to search, shared by the planner, failsafe and camera.

use super::section::{Section, section};
use std::path::PathBuf;

section! {
    /// `[mission]`: what area to search.
    pub struct MissionConfig {
        /// Scenario file with the geofence, home, altitude, speed and camera (and, in
        /// simulation, the world). Relative paths are from the working directory.
        pub scenario: PathBuf = PathBuf::from("deploy/scenarios/paper.toml"),
    }
}

impl Section for MissionConfig {}
