//! The parameter server: PX4's defaults for the parameters the bridge checks, read by
//! name or index, listed, and set (typed as the parameter is, whatever the wire type).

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
        ("MIS_TAKEOFF_ALT", ParamValue::Float(2.5)),
        ("RTL_RETURN_ALT", ParamValue::Float(60.0)),
        ("MPC_XY_CRUISE", ParamValue::Float(5.0)),
    ])
}

impl Autopilot {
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
                let value = match current {
                    ParamValue::Int(_) => {
                        ParamValue::Int(ParamValue::from_wire(s.param_value, s.param_type).as_f64() as i32)
                    }
                    ParamValue::Float(_) => {
                        ParamValue::Float(ParamValue::from_wire(s.param_value, s.param_type).as_f64() as f32)
                    }
                };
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
