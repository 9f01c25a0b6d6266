//! Checks PX4's own failsafe parameters against the mission's policy at start, and with
//! `set_failsafe_params` writes them. PX4 must agree with the companion: if the Pi dies,
//! PX4's parameters are what keeps the vehicle safe.
//!
//! Invariant: every parameter of the policy ends in one report: it matches, it differs
//! (with what PX4 has and what we want), it was set, or PX4 never answered.

use mavlink::dialects::common::{MavMessage, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA, PARAM_VALUE_DATA};
use sar_interfaces::config::FailsafePolicy;
use sar_mavlink::px4::{ParamValue, param_id, param_name};

/// One parameter the policy fixes.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    pub name: &'static str,
    pub want: ParamValue,
    pub meaning: String,
}

/// PX4's parameters behind the paper's fail-safes.
pub fn policy_params(p: &FailsafePolicy) -> Vec<ParamSpec> {
    vec![
        ParamSpec {
            name: "GF_ACTION",
            want: ParamValue::Int(3),
            meaning: "return home on a geofence breach".into(),
        },
        ParamSpec {
            name: "NAV_DLL_ACT",
            want: ParamValue::Int(2),
            meaning: "return home on data-link loss".into(),
        },
        ParamSpec {
            name: "COM_DL_LOSS_T",
            want: ParamValue::Int(p.link_rth_s.round() as i32),
            meaning: format!("data-link loss declared after {} s", p.link_rth_s),
        },
        ParamSpec {
            name: "BAT_LOW_THR",
            want: ParamValue::Float((p.battery_warn_percent / 100.0) as f32),
            meaning: format!("battery warning at {} %", p.battery_warn_percent),
        },
        ParamSpec {
            name: "BAT_CRIT_THR",
            want: ParamValue::Float((p.battery_land_percent / 100.0) as f32),
            meaning: format!("battery critical (land) at {} %", p.battery_land_percent),
        },
        ParamSpec {
            name: "COM_OF_LOSS_T",
            want: ParamValue::Float(p.offboard_loss_s as f32),
            meaning: format!("offboard loss after {} s without setpoints", p.offboard_loss_s),
        },
    ]
}

#[derive(Debug, Clone, PartialEq)]
pub enum ParamReport {
    Matches {
        name: String,
        value: ParamValue,
    },
    Differs {
        name: String,
        have: ParamValue,
        want: ParamValue,
        meaning: String,
    },
    Set {
        name: String,
        value: ParamValue,
    },
    NoAnswer {
        name: String,
    },
}

impl std::fmt::Display for ParamReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ParamReport::Matches { name, value } => {
                write!(f, "PX4 {name} = {value} matches the mission policy")
            }
            ParamReport::Differs {
                name,
                have,
                want,
                meaning,
            } => write!(
                f,
                "PX4 {name} = {have} differs from the mission policy {want} ({meaning}); \
                 set px4_bridge.set_failsafe_params = true to write it"
            ),
            ParamReport::Set { name, value } => write!(f, "PX4 {name} set to {value}"),
            ParamReport::NoAnswer { name } => write!(f, "PX4 never answered for {name}"),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Status {
    Unread { attempts: u32 },
    Setting { attempts: u32 },
    Done,
}

#[derive(Debug)]
pub struct ParamCheck {
    specs: Vec<ParamSpec>,
    status: Vec<Status>,
    set: bool,
    next_ns: u64,
    target_system: u8,
    target_component: u8,
}

const RETRY_NS: u64 = 1_000_000_000;
const MAX_ATTEMPTS: u32 = 5;

fn same(a: ParamValue, b: ParamValue) -> bool {
    match (a, b) {
        (ParamValue::Int(x), ParamValue::Int(y)) => x == y,
        _ => (a.as_f64() - b.as_f64()).abs() < 1e-4,
    }
}

impl ParamCheck {
    pub fn new(specs: Vec<ParamSpec>, set: bool, target_system: u8, target_component: u8) -> Self {
        let status = specs.iter().map(|_| Status::Unread { attempts: 0 }).collect();
        Self {
            specs,
            status,
            set,
            next_ns: 0,
            target_system,
            target_component,
        }
    }

    pub fn finished(&self) -> bool {
        self.status.iter().all(|s| *s == Status::Done)
    }

    /// Requests (or writes) what is still open, at most once a second per parameter.
    pub fn poll(&mut self, now_ns: u64) -> (Vec<MavMessage>, Vec<ParamReport>) {
        let (mut out, mut reports) = (Vec::new(), Vec::new());
        if now_ns < self.next_ns || self.finished() {
            return (out, reports);
        }
        self.next_ns = now_ns + RETRY_NS;
        for (spec, status) in self.specs.iter().zip(self.status.iter_mut()) {
            match status {
                Status::Unread { attempts } | Status::Setting { attempts } if *attempts >= MAX_ATTEMPTS => {
                    reports.push(ParamReport::NoAnswer {
                        name: spec.name.into(),
                    });
                    *status = Status::Done;
                }
                Status::Unread { attempts } => {
                    *attempts += 1;
                    out.push(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                        param_index: -1,
                        target_system: self.target_system,
                        target_component: self.target_component,
                        param_id: param_id(spec.name),
                    }));
                }
                Status::Setting { attempts } => {
                    *attempts += 1;
                    let (param_value, param_type) = spec.want.to_wire();
                    out.push(MavMessage::PARAM_SET(PARAM_SET_DATA {
                        param_value,
                        target_system: self.target_system,
                        target_component: self.target_component,
                        param_id: param_id(spec.name),
                        param_type,
                    }));
                }
                Status::Done => {}
            }
        }
        (out, reports)
    }

    /// Handles a PARAM_VALUE; returns a report when it settles one of ours.
    pub fn on_value(&mut self, v: &PARAM_VALUE_DATA, now_ns: u64) -> Option<ParamReport> {
        let name = param_name(&v.param_id);
        let i = self.specs.iter().position(|s| s.name == name)?;
        let spec = &self.specs[i];
        let have = ParamValue::from_wire(v.param_value, v.param_type);
        let report = match (&self.status[i], same(have, spec.want)) {
            (Status::Done, _) => return None,
            (Status::Setting { .. }, true) => ParamReport::Set { name, value: have },
            (_, true) => ParamReport::Matches { name, value: have },
            (Status::Unread { .. }, false) if self.set => {
                self.status[i] = Status::Setting { attempts: 0 };
                self.next_ns = now_ns; // write at the next poll
                return Some(ParamReport::Differs {
                    name,
                    have,
                    want: spec.want,
                    meaning: spec.meaning.clone(),
                });
            }
            (Status::Setting { .. }, false) => return None, // an old value still in flight
            (_, false) => ParamReport::Differs {
                name,
                have,
                want: spec.want,
                meaning: spec.meaning.clone(),
            },
        };
        self.status[i] = Status::Done;
        Some(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::MavParamType;

    fn value(name: &str, v: ParamValue) -> PARAM_VALUE_DATA {
        let (param_value, param_type) = v.to_wire();
        PARAM_VALUE_DATA {
            param_value,
            param_count: 6,
            param_index: 0,
            param_id: param_id(name),
            param_type,
        }
    }

    #[test]
    fn policy_matches_the_paper() {
        let specs = policy_params(&FailsafePolicy::default());
        let get = |n: &str| specs.iter().find(|s| s.name == n).unwrap().want;
        assert_eq!(get("COM_DL_LOSS_T"), ParamValue::Int(10));
        assert_eq!(get("BAT_LOW_THR"), ParamValue::Float(0.20));
        assert_eq!(get("BAT_CRIT_THR"), ParamValue::Float(0.15));
        assert_eq!(get("GF_ACTION"), ParamValue::Int(3));
    }

    #[test]
    fn reads_reports_differences_and_gives_up_on_silence() {
        let mut c = ParamCheck::new(policy_params(&FailsafePolicy::default()), false, 1, 1);
        let (msgs, _) = c.poll(0);
        assert_eq!(msgs.len(), 6);
        assert!(c.poll(1).0.is_empty(), "rate limited");
        assert!(matches!(
            c.on_value(&value("GF_ACTION", ParamValue::Int(3)), 2),
            Some(ParamReport::Matches { .. })
        ));
        let d = c.on_value(&value("NAV_DLL_ACT", ParamValue::Int(0)), 2).unwrap();
        assert!(
            d.to_string().contains("NAV_DLL_ACT = 0 differs") && d.to_string().contains("2"),
            "{d}"
        );
        assert!(
            c.on_value(&value("NAV_DLL_ACT", ParamValue::Int(0)), 3).is_none(),
            "reported once"
        );
        let mut no_answer = 0;
        for k in 1..=6 {
            let (_, reports) = c.poll(k * RETRY_NS);
            no_answer += reports
                .iter()
                .filter(|r| matches!(r, ParamReport::NoAnswer { .. }))
                .count();
        }
        assert_eq!(no_answer, 4);
        assert!(c.finished());
    }

    #[test]
    fn writes_differing_values_when_asked_and_confirms_them() {
        let mut c = ParamCheck::new(policy_params(&FailsafePolicy::default()), true, 1, 1);
        c.poll(0);
        let r = c
            .on_value(&value("BAT_LOW_THR", ParamValue::Float(0.15)), 5)
            .unwrap();
        assert!(matches!(r, ParamReport::Differs { .. }));
        let (msgs, _) = c.poll(5);
        let set = msgs.iter().find_map(|m| match m {
            MavMessage::PARAM_SET(s) if param_name(&s.param_id) == "BAT_LOW_THR" => Some(s.clone()),
            _ => None,
        });
        let set = set.expect("a PARAM_SET for BAT_LOW_THR");
        assert_eq!(set.param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
        assert_eq!(set.param_value, 0.20);
        let r = c
            .on_value(&value("BAT_LOW_THR", ParamValue::Float(0.20)), 6)
            .unwrap();
        assert_eq!(
            r,
            ParamReport::Set {
                name: "BAT_LOW_THR".into(),
                value: ParamValue::Float(0.20)
            }
        );
    }
}
