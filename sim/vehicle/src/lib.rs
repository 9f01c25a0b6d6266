//! The simulated vehicle's logic: point-mass dynamics and battery ([`dynamics`]) and a
//! PX4-like autopilot around them ([`autopilot`]), plus the scenario's faults over time
//! ([`faults`]). `main.rs` puts it behind a UDP socket on PX4 SITL's ports.

pub mod autopilot;
pub mod dynamics;

/// Scenario faults at a sim time.
pub mod faults {
    use sar_interfaces::scenario::{Fault, PilotMode};

    /// Tracks which one-shot faults have fired.
    #[derive(Debug, Clone)]
    pub struct FaultClock {
        faults: Vec<Fault>,
        fired: Vec<bool>,
    }

    impl FaultClock {
        pub fn new(faults: &[Fault]) -> Self {
            Self {
                faults: faults.to_vec(),
                fired: vec![false; faults.len()],
            }
        }

        fn any_active(&self, t: f64, kind: impl Fn(&Fault) -> bool) -> bool {
            self.faults.iter().any(|f| kind(f) && f.active(t))
        }

        /// The sum of the (north, east) vectors `pick` reads off the faults active at `t`.
        fn sum_active(&self, t: f64, pick: impl Fn(&Fault) -> Option<[f64; 2]>) -> [f64; 2] {
            self.faults
                .iter()
                .filter(|f| f.active(t))
                .filter_map(pick)
                .fold([0.0, 0.0], |a, v| [a[0] + v[0], a[1] + v[1]])
        }

        /// The one-shot faults `pick` takes (its time and what it does) that became due by
        /// `t`, each returned once.
        fn fire_due<T>(&mut self, t: f64, pick: impl Fn(&Fault) -> Option<(f64, T)>) -> Vec<T> {
            let mut out = Vec::new();
            for (f, fired) in self.faults.iter().zip(self.fired.iter_mut()) {
                if let Some((at_s, what)) = pick(f)
                    && !*fired
                    && t >= at_s
                {
                    *fired = true;
                    out.push(what);
                }
            }
            out
        }

        pub fn link_down(&self, t: f64) -> bool {
            self.any_active(t, |f| matches!(f, Fault::LinkLoss { .. }))
        }

        pub fn ground_link_down(&self, t: f64) -> bool {
            self.any_active(t, |f| matches!(f, Fault::GroundLinkLoss { .. }))
        }

        pub fn gps_lost(&self, t: f64) -> bool {
            self.any_active(t, |f| matches!(f, Fault::GpsLoss { .. }))
        }

        /// The wind blowing at `t`, (north, east) m/s.
        pub fn wind(&self, t: f64) -> [f64; 2] {
            self.sum_active(t, |f| match *f {
                Fault::Wind {
                    north_m_s, east_m_s, ..
                } => Some([north_m_s, east_m_s]),
                _ => None,
            })
        }

        /// The offset every offboard setpoint is flown with at `t`, (north, east) m.
        pub fn setpoint_bias(&self, t: f64) -> [f64; 2] {
            self.sum_active(t, |f| match *f {
                Fault::SetpointBias { north_m, east_m, .. } => Some([north_m, east_m]),
                _ => None,
            })
        }

        /// Pilot mode switches that became due by `t`, each returned once.
        pub fn mode_switches(&mut self, t: f64) -> Vec<PilotMode> {
            self.fire_due(t, |f| match *f {
                Fault::ModeSwitch { at_s, mode } => Some((at_s, mode)),
                _ => None,
            })
        }

        /// Whether the pilot has a radio bound (the scenario moves an RC switch).
        pub fn has_radio(&self) -> bool {
            self.faults.iter().any(|f| matches!(f, Fault::RcSwitch { .. }))
        }

        /// RC switch movements (channel, pulse width) that became due by `t`, each once.
        pub fn rc_switches(&mut self, t: f64) -> Vec<(u8, u16)> {
            self.fire_due(t, |f| match *f {
                Fault::RcSwitch { at_s, channel, pwm } => Some((at_s, (channel, pwm))),
                _ => None,
            })
        }

        /// Parameters an operator set from the ground that became due by `t`, each once.
        pub fn param_sets(&mut self, t: f64) -> Vec<(String, f64)> {
            self.fire_due(t, |f| match f {
                Fault::ParamSet { at_s, name, value } => Some((*at_s, (name.clone(), *value))),
                _ => None,
            })
        }

        /// Battery drops that became due by `t`, each returned once.
        pub fn battery_drops(&mut self, t: f64) -> Vec<f64> {
            self.fire_due(t, |f| match *f {
                Fault::BatteryDrain { at_s, percent } => Some((at_s, percent)),
                _ => None,
            })
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn windows_and_one_shots() {
            let mut c = FaultClock::new(&[
                Fault::LinkLoss {
                    start_s: 2.0,
                    end_s: 4.0,
                },
                Fault::BatteryDrain {
                    at_s: 3.0,
                    percent: 30.0,
                },
            ]);
            assert!(!c.link_down(1.9) && c.link_down(2.0) && c.link_down(3.9) && !c.link_down(4.0));
            assert!(c.battery_drops(2.9).is_empty());
            assert_eq!(c.battery_drops(3.5), vec![30.0]);
            assert!(c.battery_drops(10.0).is_empty());
            assert!(!c.gps_lost(3.0));
        }

        #[test]
        fn a_flapping_ground_link_and_wind() {
            let c = FaultClock::new(&[
                Fault::GroundLinkLoss {
                    start_s: 10.0,
                    end_s: 20.0,
                    period_s: 1.0,
                },
                Fault::Wind {
                    start_s: 5.0,
                    end_s: 6.0,
                    north_m_s: 2.0,
                    east_m_s: -1.0,
                },
            ]);
            assert!(!c.ground_link_down(9.9) && c.ground_link_down(10.2) && !c.ground_link_down(10.7));
            assert!(c.ground_link_down(19.4) && !c.ground_link_down(20.1));
            assert_eq!(c.wind(5.5), [2.0, -1.0]);
            assert_eq!(c.wind(6.5), [0.0, 0.0]);
        }
    }
}
