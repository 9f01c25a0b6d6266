//! Checks PX4's own failsafe parameters against the mission's policy at start, and with
//! `set_failsafe_params` writes them. PX4 must agree with the companion: if the Pi dies,
//! PX4's parameters are what keeps the vehicle safe.
//!
//! PX4 tells other links of a change made in QGroundControl only by an announcement sweep
//! that loses quick successive changes (`MavlinkParametersManager::send_untransmitted`),
//! so the verdict is never left to announcements: while disarmed every parameter is read
//! back (PARAM_REQUEST_READ) every `recheck`, and the verdict of the last read stands
//! meanwhile.
//!
//! Invariant: every parameter of the policy ends in one report: it matches, it differs
//! (with what PX4 has and what we want), it was set, or PX4 never answered.

use mavlink::dialects::common::{MavMessage, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA, PARAM_VALUE_DATA};
use sar_interfaces::config::FailsafePolicy;
use sar_interfaces::messages::{PX4_FAILSAFE_PARAMS, Px4ParamCheck};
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
        ParamSpec {
            name: "COM_OBL_RC_ACT",
            want: ParamValue::Int(5),
            meaning: "hold where the companion's setpoints stopped (PX4's default 0 switches to \
                      Position mode, which hovers with no one on the sticks)"
                .into(),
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
    Unread {
        attempts: u32,
    },
    Setting {
        attempts: u32,
    },
    /// Being read back; the last verdict stands until the answer.
    Rereading {
        attempts: u32,
    },
    Done,
}

#[derive(Debug)]
pub struct ParamCheck {
    specs: Vec<ParamSpec>,
    status: Vec<Status>,
    /// The last report of each parameter (what the bus is told).
    outcome: Vec<Option<ParamReport>>,
    set: bool,
    next_ns: u64,
    /// While disarmed, every parameter is read back this often.
    recheck_ns: u64,
    next_recheck_ns: u64,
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
    pub fn new(
        specs: Vec<ParamSpec>,
        set: bool,
        recheck_s: f64,
        target_system: u8,
        target_component: u8,
    ) -> Self {
        let status = specs.iter().map(|_| Status::Unread { attempts: 0 }).collect();
        let recheck_ns = (recheck_s * 1e9) as u64;
        Self {
            outcome: vec![None; specs.len()],
            specs,
            status,
            set,
            next_ns: 0,
            recheck_ns,
            next_recheck_ns: recheck_ns,
            target_system,
            target_component,
        }
    }

    /// Every parameter has a verdict and none is being read or written.
    pub fn finished(&self) -> bool {
        self.status.iter().all(|s| *s == Status::Done)
    }

    /// Where the check stands, and the parameters (bits over [`PX4_FAILSAFE_PARAMS`]) that
    /// differ from the policy or never answered: what the planner's pre-flight check reads.
    pub fn summary(&self) -> (Px4ParamCheck, u32) {
        let (mut differs, mut silent) = (0u32, 0u32);
        for (spec, outcome) in self.specs.iter().zip(&self.outcome) {
            let bit = PX4_FAILSAFE_PARAMS
                .iter()
                .position(|n| *n == spec.name)
                .map_or(0, |i| 1 << i);
            match outcome {
                Some(ParamReport::Differs { .. }) => differs |= bit,
                Some(ParamReport::NoAnswer { .. }) => silent |= bit,
                _ => {}
            }
        }
        let settled = self
            .status
            .iter()
            .zip(&self.outcome)
            .all(|(s, o)| matches!(s, Status::Done | Status::Rereading { .. }) && o.is_some());
        let state = if differs != 0 {
            Px4ParamCheck::Differs
        } else if silent != 0 {
            Px4ParamCheck::NoAnswer
        } else if settled {
            Px4ParamCheck::Consistent
        } else {
            Px4ParamCheck::Checking
        };
        (state, differs | silent)
    }

    /// Requests (or writes) what is still open, at most once a second per parameter;
    /// while `disarmed`, starts a read-back of them all every `recheck`.
    pub fn poll(&mut self, now_ns: u64, disarmed: bool) -> (Vec<MavMessage>, Vec<ParamReport>) {
        let (mut out, mut reports) = (Vec::new(), Vec::new());
        if disarmed && self.recheck_ns > 0 && self.finished() && now_ns >= self.next_recheck_ns {
            self.next_recheck_ns = now_ns + self.recheck_ns;
            self.next_ns = now_ns;
            for s in &mut self.status {
                *s = Status::Rereading { attempts: 0 };
            }
        }
        if now_ns < self.next_ns || self.finished() {
            return (out, reports);
        }
        self.next_ns = now_ns + RETRY_NS;
        for ((spec, status), outcome) in self
            .specs
            .iter()
            .zip(self.status.iter_mut())
            .zip(&mut self.outcome)
        {
            match status {
                Status::Unread { attempts }
                | Status::Setting { attempts }
                | Status::Rereading { attempts }
                    if *attempts >= MAX_ATTEMPTS =>
                {
                    let report = ParamReport::NoAnswer {
                        name: spec.name.into(),
                    };
                    reports.push(report.clone());
                    *outcome = Some(report);
                    *status = Status::Done;
                }
                Status::Unread { attempts } | Status::Rereading { attempts } => {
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

    /// Handles a PARAM_VALUE; returns a report when it settles one of ours, or when one
    /// settled changes its verdict (PX4 announces a parameter an operator set from
    /// QGroundControl: fixing it there clears the difference without a restart).
    pub fn on_value(&mut self, v: &PARAM_VALUE_DATA, now_ns: u64) -> Option<ParamReport> {
        let name = param_name(&v.param_id);
        let i = self.specs.iter().position(|s| s.name == name)?;
        let spec = &self.specs[i];
        let have = ParamValue::from_wire(v.param_value, v.param_type);
        let report = match (&self.status[i], same(have, spec.want)) {
            // Ours to write: found different at the first read or a read-back.
            (Status::Unread { .. } | Status::Rereading { .. }, false) if self.set => {
                self.status[i] = Status::Setting { attempts: 0 };
                self.next_ns = now_ns; // write at the next poll
                // Being written is no difference: the check stands at "checking".
                return Some(ParamReport::Differs {
                    name,
                    have,
                    want: spec.want,
                    meaning: spec.meaning.clone(),
                });
            }
            (Status::Done | Status::Rereading { .. }, matches) => {
                self.status[i] = Status::Done;
                let was = matches!(
                    self.outcome[i],
                    Some(ParamReport::Matches { .. } | ParamReport::Set { .. })
                );
                if was == matches {
                    return None;
                }
                if matches {
                    ParamReport::Matches { name, value: have }
                } else {
                    ParamReport::Differs {
                        name,
                        have,
                        want: spec.want,
                        meaning: spec.meaning.clone(),
                    }
                }
            }
            (Status::Setting { .. }, true) => ParamReport::Set { name, value: have },
            (_, true) => ParamReport::Matches { name, value: have },
            (Status::Setting { .. }, false) => return None, // an old value still in flight
            (_, false) => ParamReport::Differs {
                name,
                have,
                want: spec.want,
                meaning: spec.meaning.clone(),
            },
        };
        self.status[i] = Status::Done;
        self.outcome[i] = Some(report.clone());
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
        let mut c = ParamCheck::new(policy_params(&FailsafePolicy::default()), false, 0.0, 1, 1);
        let (msgs, _) = c.poll(0, true);
        assert_eq!(msgs.len(), 7);
        assert!(c.poll(1, true).0.is_empty(), "rate limited");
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
        // An operator fixes it in QGroundControl; PX4 announces the new value.
        assert!(matches!(
            c.on_value(&value("NAV_DLL_ACT", ParamValue::Int(2)), 3),
            Some(ParamReport::Matches { .. })
        ));
        assert!(c.on_value(&value("NAV_DLL_ACT", ParamValue::Int(2)), 3).is_none());
        assert!(matches!(
            c.on_value(&value("NAV_DLL_ACT", ParamValue::Int(1)), 3),
            Some(ParamReport::Differs { .. })
        ));
        let mut no_answer = 0;
        for k in 1..=6 {
            let (_, reports) = c.poll(k * RETRY_NS, true);
            no_answer += reports
                .iter()
                .filter(|r| matches!(r, ParamReport::NoAnswer { .. }))
                .count();
        }
        assert_eq!(no_answer, 5);
        assert!(c.finished());
        let (state, bad) = c.summary();
        assert_eq!(state, Px4ParamCheck::Differs, "a difference outranks silence");
        let names = sar_interfaces::messages::px4_param_names(bad);
        assert_eq!(
            names,
            [
                "NAV_DLL_ACT",
                "COM_DL_LOSS_T",
                "BAT_LOW_THR",
                "BAT_CRIT_THR",
                "COM_OF_LOSS_T",
                "COM_OBL_RC_ACT"
            ]
        );
    }

    /// Answers every request in `msgs` with PX4's value of it.
    fn answer(
        c: &mut ParamCheck,
        msgs: &[MavMessage],
        px4: &dyn Fn(&str) -> ParamValue,
        at: u64,
    ) -> Vec<ParamReport> {
        msgs.iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_REQUEST_READ(r) => {
                    let n = param_name(&r.param_id);
                    c.on_value(&value(&n, px4(&n)), at)
                }
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_change_px4_never_announced_is_found_by_the_read_back_while_disarmed() {
        let policy = policy_params(&FailsafePolicy::default());
        let want = |n: &str| policy.iter().find(|s| s.name == n).unwrap().want;
        let mut c = ParamCheck::new(policy.clone(), false, 2.0, 1, 1);
        // PX4 has the defaults but NAV_DLL_ACT.
        let (msgs, _) = c.poll(0, true);
        answer(
            &mut c,
            &msgs,
            &|n| {
                if n == "NAV_DLL_ACT" {
                    ParamValue::Int(0)
                } else {
                    want(n)
                }
            },
            1,
        );
        assert_eq!(c.summary().0, Px4ParamCheck::Differs);
        // The operator fixes it in QGroundControl; PX4's sweep never tells our link.
        let mut fixed_at = None;
        for t in (1..=5).map(|k| k * RETRY_NS) {
            let (msgs, _) = c.poll(t, true);
            // The verdict of the last read stands while the read-back is under way.
            assert_ne!(c.summary().0, Px4ParamCheck::Checking, "at {t}");
            answer(&mut c, &msgs, &want, t);
            if c.summary() == (Px4ParamCheck::Consistent, 0) {
                fixed_at.get_or_insert(t);
            }
        }
        assert_eq!(
            fixed_at,
            Some(2 * RETRY_NS),
            "read back 2 s after the first check"
        );
        // Armed, nothing is read back: the check the start passed stands.
        let (msgs, _) = c.poll(10 * RETRY_NS, false);
        assert!(msgs.is_empty());
    }

    #[test]
    fn the_policy_names_the_parameters_the_bus_knows_in_their_order() {
        let specs = policy_params(&FailsafePolicy::default());
        let names: Vec<&str> = specs.iter().map(|s| s.name).collect();
        assert_eq!(names, PX4_FAILSAFE_PARAMS);
    }

    #[test]
    fn writes_differing_values_when_asked_and_confirms_them() {
        let mut c = ParamCheck::new(policy_params(&FailsafePolicy::default()), true, 0.0, 1, 1);
        c.poll(0, true);
        let r = c
            .on_value(&value("BAT_LOW_THR", ParamValue::Float(0.15)), 5)
            .unwrap();
        assert!(matches!(r, ParamReport::Differs { .. }));
        let (msgs, _) = c.poll(5, true);
        let set = msgs.iter().find_map(|m| match m {
            MavMessage::PARAM_SET(s) if param_name(&s.param_id) == "BAT_LOW_THR" => Some(s.clone()),
            _ => None,
        });
        let set = set.expect("a PARAM_SET for BAT_LOW_THR");
        assert_eq!(
            c.summary(),
            (Px4ParamCheck::Checking, 0),
            "being written is no difference"
        );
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
        let policy = policy_params(&FailsafePolicy::default());
        for spec in policy.iter().filter(|s| s.name != "BAT_LOW_THR") {
            c.on_value(&value(spec.name, spec.want), 7);
        }
        assert_eq!(c.summary(), (Px4ParamCheck::Consistent, 0));
    }
}
