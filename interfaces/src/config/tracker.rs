//! `[tracker]`: detections to ROIs.

use super::section::{Section, section, within};
use std::path::PathBuf;

section! {
    /// `[tracker]`: detections to ROIs.
    pub struct TrackerConfig {
        /// A track is confirmed after `confirm_hits` detections within `confirm_window`
        /// frames in which it was in view.
        pub confirm_hits: u32 = 3,
        /// See `confirm_hits`.
        pub confirm_window: u32 = 5,
        /// Mahalanobis gate (squared) for associating a detection with an ROI (chi-square,
        /// 2 degrees of freedom, 99 %).
        pub gate: f64 = 9.21,
        /// No new ROI is created closer than this to an existing one, m.
        pub min_separation_m: f64 = 4.0,
        /// Detections below this score are ignored.
        pub min_score: f32 = 0.25,
        /// Classes (names from `inference.person_classes`) whose ground contact is the box
        /// centre: anyone seen from above (a downward camera sees a standing person's head
        /// and shoulders over the feet) and people lying down. Other classes touch the
        /// ground at the box's bottom centre, as a standing person does for a
        /// forward-looking camera.
        pub centre_contact_classes: Vec<String> = vec!["person_lying".into(), "person_standing".into()],
        /// Pixel noise of a box's contact point, px.
        pub pixel_sigma: f64 = 3.0,
        /// Attitude error (roll and pitch), degrees.
        pub tilt_sigma_deg: f64 = 1.0,
        /// Attitude error (yaw), degrees.
        pub yaw_sigma_deg: f64 = 2.0,
        /// Horizontal position error of the vehicle, m.
        pub position_sigma_m: f64 = 1.0,
        /// Vertical position error of the vehicle, m.
        pub altitude_sigma_m: f64 = 0.5,
        /// A tentative track not detected for this long (it left the view unconfirmed) is
        /// dropped, s.
        pub tentative_expiry_s: f64 = 5.0,
        /// Where the tracker journals its confirmed ROIs; unset: `$SAR_STATE_DIR/tracker.json`.
        pub journal_path: Option<PathBuf> = None,
    }
}

impl TrackerConfig {
    /// The bus class ids (indices in `person_classes`) of `centre_contact_classes`.
    pub fn centre_contact_ids(&self, person_classes: &[String]) -> Vec<u32> {
        person_classes
            .iter()
            .enumerate()
            .filter(|(_, n)| self.centre_contact_classes.contains(n))
            .map(|(i, _)| i as u32)
            .collect()
    }
}

impl Section for TrackerConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        if self.confirm_hits == 0 || self.confirm_window < self.confirm_hits {
            return Err((
                "confirm_window".into(),
                "needs 1 <= confirm_hits <= confirm_window".into(),
            ));
        }
        if self.confirm_window > 1000 {
            return Err(("confirm_window".into(), "use at most 1000 frames".into()));
        }
        // NaN sigmas would make every gate test false: nothing would ever confirm.
        for (name, v, lo, hi) in [
            // A chi-square threshold: tiny gates are legal (replays alter behaviour with one).
            ("gate", self.gate, 1e-6, 1000.0),
            ("min_separation_m", self.min_separation_m, 0.0, 100.0),
            ("min_score", f64::from(self.min_score), 0.0, 1.0),
            ("pixel_sigma", self.pixel_sigma, 0.01, 100.0),
            ("tilt_sigma_deg", self.tilt_sigma_deg, 0.0, 45.0),
            ("yaw_sigma_deg", self.yaw_sigma_deg, 0.0, 180.0),
            ("position_sigma_m", self.position_sigma_m, 0.0, 100.0),
            ("altitude_sigma_m", self.altitude_sigma_m, 0.0, 100.0),
            ("tentative_expiry_s", self.tentative_expiry_s, 0.1, 600.0),
        ] {
            within(name, v, lo, hi)?;
        }
        Ok(())
    }
}
