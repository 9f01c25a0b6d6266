//! The pilot's mission switch: an RC channel PX4 reports (`RC_CHANNELS`) that starts the
//! mission when moved from low to high.
//!
//! Invariant: only a movement starts anything. A switch already high when the bridge
//! first hears the radio (left up at power-on, or a bridge restarted in flight) asks for
//! nothing until it has been seen low; a radio that stops reporting asks for nothing.

use mavlink::dialects::common::RC_CHANNELS_DATA;

/// PX4's value for a channel it has no reading of.
const UNUSED: u16 = u16::MAX;

#[derive(Debug, Clone)]
pub struct MissionSwitch {
    channel: u8,
    high_pwm: u16,
    /// The last reading: `None` until a valid one, then whether it was high.
    was_high: Option<bool>,
    /// Seen low at least once: a high after that is a movement.
    armed_by_low: bool,
}

impl MissionSwitch {
    /// `channel` 1 to 18; 0 is no switch (never fires).
    pub fn new(channel: u8, high_pwm: u16) -> Self {
        Self {
            channel,
            high_pwm,
            was_high: None,
            armed_by_low: false,
        }
    }

    fn raw(&self, rc: &RC_CHANNELS_DATA) -> Option<u16> {
        let raws = [
            rc.chan1_raw,
            rc.chan2_raw,
            rc.chan3_raw,
            rc.chan4_raw,
            rc.chan5_raw,
            rc.chan6_raw,
            rc.chan7_raw,
            rc.chan8_raw,
            rc.chan9_raw,
            rc.chan10_raw,
            rc.chan11_raw,
            rc.chan12_raw,
            rc.chan13_raw,
            rc.chan14_raw,
            rc.chan15_raw,
            rc.chan16_raw,
            rc.chan17_raw,
            rc.chan18_raw,
        ];
        let i = usize::from(self.channel).checked_sub(1)?;
        let v = *raws.get(i)?;
        (self.channel <= rc.chancount && v != UNUSED && v != 0).then_some(v)
    }

    /// Takes one RC report; true when the switch has just been moved to high.
    pub fn on_rc(&mut self, rc: &RC_CHANNELS_DATA) -> bool {
        let Some(pwm) = self.raw(rc) else {
            return false;
        };
        let high = pwm >= self.high_pwm;
        let moved_up = high && self.was_high == Some(false) && self.armed_by_low;
        if !high {
            self.armed_by_low = true;
        }
        self.was_high = Some(high);
        moved_up
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rc(chan7: u16) -> RC_CHANNELS_DATA {
        RC_CHANNELS_DATA {
            chancount: 8,
            chan7_raw: chan7,
            ..Default::default()
        }
    }

    #[test]
    fn a_movement_from_low_to_high_starts_once() {
        let mut s = MissionSwitch::new(7, 1700);
        assert!(!s.on_rc(&rc(1000)));
        assert!(s.on_rc(&rc(1900)), "moved up");
        assert!(!s.on_rc(&rc(1900)), "held high: once");
        assert!(!s.on_rc(&rc(1000)));
        assert!(s.on_rc(&rc(2000)), "moved up again");
    }

    #[test]
    fn a_switch_left_high_at_power_on_starts_nothing_until_seen_low() {
        let mut s = MissionSwitch::new(7, 1700);
        for _ in 0..5 {
            assert!(!s.on_rc(&rc(1900)));
        }
        assert!(!s.on_rc(&rc(1000)));
        assert!(s.on_rc(&rc(1900)));
    }

    #[test]
    fn missing_channels_and_no_switch_never_fire() {
        let mut off = MissionSwitch::new(0, 1700);
        let mut absent = MissionSwitch::new(12, 1700); // beyond chancount 8
        let mut unused = MissionSwitch::new(7, 1700);
        for v in [1000, 1900, 1000, 1900] {
            assert!(!off.on_rc(&rc(v)));
            assert!(!absent.on_rc(&rc(v)));
        }
        assert!(!unused.on_rc(&rc(1000)));
        assert!(!unused.on_rc(&rc(UNUSED)), "no reading is no movement");
        assert!(unused.on_rc(&rc(1900)), "the reading before the gap was low");
    }
}
