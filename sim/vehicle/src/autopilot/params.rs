//! The parameter server: PX4's defaults for the parameters the bridge checks, read by
//! name or index, listed, and set (a set of the wrong wire type is ignored, as PX4 does).
//! A change made on another link (the ground station over PX4's radio) reaches the
//! companion's link only by PX4's announcement sweep (`MavlinkParametersManager::
//! send_untransmitted`), which loses quick successive changes: here, a change within a
//! second of the last sweep is never announced. The companion must read back.

use super::Autopilot;
use mavlink::dialects::common::*;
use sar_mavlink::px4::{ParamValue, param_id, param_name};
use std::collections::BTreeMap;

/// PX4's defaults for the parameters the bridge checks (v1.14).
pub(super) fn default_params() -> BTreeMap<&'static str, ParamValue> {
    BTreeMap::from([
        ("GF_ACTION", ParamValue::Int(2)),
        ("NAV_DLL_ACT", ParamValue::Int(0)),
        ("COM_DL_LOSS_T", ParamValue::Int(10)),
        ("BAT_LOW_THR", ParamValue::Float(0.15)),
        ("BAT_CRIT_THR", ParamValue::Float(0.07)),
        ("COM_OF_LOSS_T", ParamValue::Float(1.0)),
        // 0: Position mode (PX4's default); 5: Hold.
        ("COM_OBL_RC_ACT", ParamValue::Int(0)),
        ("MIS_TAKEOFF_ALT", ParamValue::Float(2.5)),
        ("RTL_RETURN_ALT", ParamValue::Float(60.0)),
        ("MPC_XY_CRUISE", ParamValue::Float(5.0)),
    ])
}

/// PX4's announcements to the companion's link of changes made on other links.
#[derive(Debug, Default)]
pub(super) struct Announcements {
    /// The sweep scheduled: when it goes, and what it carries.
    pending: Option<(f64, Vec<&'static str>)>,
    /// When the last sweep went.
    last_sweep: Option<f64>,
}

/// PX4 starts its sweep this long after a change (`_param_update_time + 5 ms`).
const SWEEP_DELAY_S: f64 = 0.005;
/// A change this soon after a sweep is lost.
const SWEEP_DEAF_S: f64 = 1.0;

impl Autopilot {
    /// An operator sets a parameter from the ground station (over PX4's radio): PX4
    /// answers that link, and maybe announces it on the companion's.
    pub fn ground_param_set(&mut self, name: &str, value: f64) {
        let Some((&key, current)) = self.params.get_key_value(name) else {
            self.events
                .push(format!("ground station set unknown parameter {name}: ignored"));
            return;
        };
        let v = current.with_value(value);
        self.params.insert(key, v);
        self.events.push(format!("ground station set {key} to {v}"));
        let t = self.t;
        let a = &mut self.announcements;
        match &mut a.pending {
            Some((_, names)) => names.push(key),
            None if a.last_sweep.is_none_or(|s| t - s >= SWEEP_DEAF_S) => {
                a.pending = Some((t + SWEEP_DELAY_S, vec![key]));
            }
            None => self.events.push(format!(
                "{key}'s change is not announced to the companion (a sweep just went)"
            )),
        }
    }

    /// The announcement sweep, when due.
    pub(super) fn due_announcements(&mut self) -> Vec<MavMessage> {
        let t = self.t;
        let Some((due, _)) = self.announcements.pending else {
            return vec![];
        };
        if t < due {
            return vec![];
        }
        let (_, names) = self.announcements.pending.take().unwrap_or_default();
        self.announcements.last_sweep = Some(t);
        names
            .into_iter()
            .filter_map(|n| self.params.get(n).map(|v| self.param_value(n, *v)))
            .collect()
    }

    /// Answers a parameter message; `None` for any other message.
    pub(super) fn handle_param(&mut self, msg: &MavMessage) -> Option<Vec<MavMessage>> {
        Some(match msg {
            MavMessage::PARAM_REQUEST_READ(r) => {
                let name = param_name(&r.param_id);
                let found = if r.param_index >= 0 {
                    self.params
                        .iter()
                        .nth(r.param_index as usize)
                        .map(|(k, v)| (*k, *v))
                } else {
                    self.params.get_key_value(name.as_str()).map(|(k, v)| (*k, *v))
                };
                found
                    .map(|(k, v)| vec![self.param_value(k, v)])
                    .unwrap_or_default()
            }
            MavMessage::PARAM_REQUEST_LIST(_) => {
                self.params.iter().map(|(k, v)| self.param_value(k, *v)).collect()
            }
            MavMessage::PARAM_SET(s) => {
                let name = param_name(&s.param_id);
                let Some((&key, current)) = self.params.get_key_value(name.as_str()) else {
                    return Some(vec![]);
                };
                if !current.wire_type_matches(s.param_type) {
                    self.events
                        .push(format!("PARAM_SET {key}: param types mismatch, ignored"));
                    return Some(vec![]);
                }
                let value = ParamValue::from_wire(s.param_value, s.param_type);
                self.params.insert(key, value);
                self.events.push(format!("param {key} set to {value}"));
                vec![self.param_value(key, value)]
            }
            _ => return None,
        })
    }

    fn param_value(&self, name: &str, v: ParamValue) -> MavMessage {
        let (param_value, param_type) = v.to_wire();
        let index = self.params.keys().position(|k| *k == name).unwrap_or(0);
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value,
            param_count: self.params.len() as u16,
            param_index: index as u16,
            param_id: param_id(name),
            param_type,
        })
    }
}
