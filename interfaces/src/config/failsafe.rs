//! `[failsafe]`: the mission's safety policy (the paper's section 3.2). The bridge also
//! checks PX4's own failsafe parameters against it.

use super::section::{Section, positive, section};

section! {
    /// `[failsafe]`: the mission's safety policy.
    pub struct FailsafePolicy {
        /// After losing the link, hold this long, then return home, s.
        pub link_loss_rth_after_s: f64 = 10.0,
        /// Battery warning, %.
        pub battery_warn_percent: f64 = 20.0,
        /// Battery auto-land, %.
        pub battery_land_percent: f64 = 15.0,
        /// Offboard setpoints may stop this long before PX4 leaves offboard, s.
        pub offboard_loss_s: f64 = 1.0,
    }
}

impl Section for FailsafePolicy {
    fn validate(&self) -> Result<(), (String, String)> {
        positive("link_loss_rth_after_s", self.link_loss_rth_after_s)?;
        positive("offboard_loss_s", self.offboard_loss_s)?;
        if !(0.0 < self.battery_land_percent
            && self.battery_land_percent < self.battery_warn_percent
            && self.battery_warn_percent < 100.0)
        {
            return Err((
                "battery_land_percent".into(),
                "needs 0 < battery_land_percent < battery_warn_percent < 100".into(),
            ));
        }
        Ok(())
    }
}
