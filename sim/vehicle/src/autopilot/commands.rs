//! COMMAND_LONG as PX4 answers it: arming checks, takeoff, mode changes, RTL, land, each
//! acknowledged (accepted, denied, or unsupported). A denial's reason is a STATUSTEXT, as
//! PX4's is, sent after the COMMAND_ACK (PX4's mavlink loop sends acks before streams).

use super::{Autopilot, Phase};
use mavlink::dialects::common::*;
use sar_interfaces::messages::FlightMode;
use sar_mavlink::px4;

fn ack(command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result })
}

impl Autopilot {
    pub(super) fn command(&mut self, c: &COMMAND_LONG_DATA) -> MavMessage {
        use MavCmd::*;
        use MavResult::*;
        let refuse = |this: &mut Self, why: &str| {
            this.events.push(format!("refused {:?}: {why}", c.command));
            this.say(MavSeverity::MAV_SEVERITY_CRITICAL, why);
            ack(c.command, MAV_RESULT_DENIED)
        };
        match c.command {
            MAV_CMD_COMPONENT_ARM_DISARM if c.param1 >= 0.5 => {
                if self.armed {
                    return ack(c.command, MAV_RESULT_ACCEPTED);
                }
                if !self.gnss_reporting() {
                    return refuse(self, "Preflight Fail: No valid global position");
                }
                if self.battery.percent < self.param_f("BAT_CRIT_THR") * 100.0 {
                    return refuse(self, "Preflight Fail: Battery critical");
                }
                self.armed = true;
                self.landed_since = Some(self.t);
                // PX4 sets home where it arms.
                self.home = Some(self.body.position);
                self.events.push("armed".into());
                self.say(MavSeverity::MAV_SEVERITY_INFO, "Armed by external command");
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_COMPONENT_ARM_DISARM => {
                // 21196 is PX4's force-disarm magic number.
                if self.in_air() && c.param2 != 21196.0 {
                    return refuse(self, "Disarming denied: not landed");
                }
                self.disarm("commanded");
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_NAV_TAKEOFF => {
                if !self.armed {
                    return refuse(self, "Takeoff denied: vehicle not armed");
                }
                let amsl = c.param7 as f64;
                let above_home = if amsl.is_finite() {
                    amsl - self.home_geo().alt_m
                } else {
                    self.param_f("MIS_TAKEOFF_ALT")
                };
                if above_home < 1.0 {
                    return refuse(self, "Takeoff denied: altitude below 1 m above home");
                }
                self.set_phase(Phase::Takeoff { down: -above_home }, "takeoff command");
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_DO_SET_MODE => {
                let main = c.param2 as u8;
                let sub = c.param3 as u8;
                match px4::decode_mode(px4::custom_mode(main, sub)) {
                    FlightMode::Offboard => {
                        if !self.setpoint_fresh(0.5) {
                            return refuse(
                                self,
                                "Switching to Offboard is currently not available: no setpoints",
                            );
                        }
                        self.set_phase(Phase::Offboard, "mode command");
                    }
                    FlightMode::Hold => self.hold_here("mode command"),
                    FlightMode::Position if self.in_air() => {
                        let at = self.body.position;
                        self.set_phase(Phase::Position { at }, "mode command");
                    }
                    FlightMode::ReturnToLaunch => {
                        if !self.in_air() {
                            return refuse(self, "Return denied: landed");
                        }
                        self.set_phase(Phase::RtlClimb, "mode command");
                    }
                    FlightMode::Land => self.set_phase(Phase::Land, "mode command"),
                    other => {
                        self.events.push(format!("unsupported mode {other:?}"));
                        return ack(c.command, MAV_RESULT_UNSUPPORTED);
                    }
                }
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                if !self.in_air() {
                    return refuse(self, "Return denied: landed");
                }
                self.set_phase(Phase::RtlClimb, "RTL command");
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_NAV_LAND => {
                if self.in_air() {
                    self.set_phase(Phase::Land, "land command");
                }
                ack(c.command, MAV_RESULT_ACCEPTED)
            }
            MAV_CMD_REQUEST_MESSAGE | MAV_CMD_SET_MESSAGE_INTERVAL => ack(c.command, MAV_RESULT_ACCEPTED),
            _ => ack(c.command, MAV_RESULT_UNSUPPORTED),
        }
    }
}
