//! `[px4_bridge]`: the link to the autopilot.

use super::section::{Section, section, within};

section! {
    /// `[px4_bridge]`: the link to the autopilot.
    pub struct Px4BridgeConfig {
        /// `udp:BIND->PEER` (PX4 SITL: bound to 14540, PX4 sending from 14580: only that
        /// address is heard), `serial:/dev/ttyAMA0:921600` (a Pixhawk on the Pi's UART),
        /// `udpin:HOST:PORT` (one interface: the first autopilot heartbeat heard there
        /// owns the link) or `udpout:HOST:PORT`. `udpin` on every interface is refused:
        /// anyone who reaches the port first would be taken for the autopilot.
        pub link: String = "udp:127.0.0.1:14540->127.0.0.1:14580".into(),
        /// Our MAVLink system id (the vehicle's own system, as a companion).
        pub system_id: u8 = 1,
        /// Our component id (MAV_COMP_ID_ONBOARD_COMPUTER).
        pub component_id: u8 = 191,
        /// The autopilot's system id.
        pub target_system: u8 = 1,
        /// The autopilot's component id.
        pub target_component: u8 = 1,
        /// Offboard setpoint stream rate, Hz (PX4 needs at least 2).
        pub setpoint_rate_hz: f64 = 20.0,
        /// PX4 flies a far offboard position setpoint at MPC_XY_VEL_MAX (12 m/s), so the
        /// bridge streams a point moving toward the planner's target at the planner's speed,
        /// with its velocity as feed-forward; the point speeds up and slows down at this,
        /// m/s² (PX4's auto modes: MPC_ACC_HOR, 3).
        pub offboard_accel_m_s2: f64 = 2.0,
        /// The speed of a setpoint that names none, m/s (PX4's MPC_XY_CRUISE).
        pub offboard_default_speed_m_s: f64 = 5.0,
        /// The moving point waits for a vehicle that lags it (a headwind, a slow vehicle):
        /// it slows from half this lead on and stops from this lead on, m.
        pub offboard_max_lead_m: f64 = 8.0,
        /// PX4 streams its texts (STATUSTEXT: why it refused, what it did) only to links on
        /// which it hears a ground station (`is_gcs_connected`): while the stack hears one
        /// (through PX4, the GCS forward or Zenoh), the bridge also heartbeats for it on
        /// the autopilot link (MAV_TYPE_GCS, component 190). PX4's data-link-loss failsafe
        /// then fires when the stack has lost the ground, not only PX4's radio.
        pub relay_ground_heartbeat: bool = true,
        /// While disarmed, read PX4's failsafe parameters back this often, s (PX4 announces
        /// changes made elsewhere unreliably); 0: read once at start.
        pub param_recheck_s: f64 = 2.0,
        /// Setpoints streamed before asking for offboard, s.
        pub offboard_priming_s: f64 = 0.5,
        /// No HEARTBEAT from the autopilot for this long means the link is lost, s. PX4
        /// and ArduPilot beat at 1 Hz; three periods, as MAVSDK's default, ride out a
        /// lost heartbeat or two without flapping.
        pub link_timeout_s: f64 = 3.0,
        /// Wait for a COMMAND_ACK this long before retrying, s.
        pub command_timeout_s: f64 = 0.5,
        /// Retries after the first attempt.
        pub command_retries: u32 = 3,
        /// MAVLink TIMESYNC requests a second (the autopilot's clock against ours; PX4
        /// asks at 10 Hz on an onboard link too). 10: a clock whose rate wanders within
        /// seconds (PX4 SITL) is followed to about 10 ms.
        pub timesync_hz: f64 = 10.0,
        /// Time-sync samples with a longer round trip are not used, ms (PX4's limit).
        pub timesync_max_rtt_ms: f64 = 10.0,
        /// Forward the raw MAVLink stream to a ground station, e.g.
        /// `udpout:127.0.0.1:14550` for QGroundControl, or `udp:BIND->PEER` to choose the
        /// local address too; only that peer is heard. Unset: off.
        pub gcs_forward: Option<String> = None,
        /// Let the forwarded ground station command and configure the autopilot (commands,
        /// parameter and mission writes, manual control; each logged). Off: it only reads
        /// (heartbeats, parameter and mission reads, message requests, log download).
        pub gcs_control: bool = false,
        /// MAVLink 2 signing on the autopilot link: a file of 64 hex digits, the 32-byte key
        /// PX4 was given (SETUP_SIGNING). Every frame sent is signed; frames not signed with
        /// it are counted and dropped. Unset: no signing.
        pub signing_key_file: Option<std::path::PathBuf> = None,
        /// With signing, take unsigned frames too (while moving a fleet to signing).
        pub signing_accept_unsigned: bool = false,
        /// Write the failsafe parameters of `[failsafe]` to PX4 at start (else only read
        /// them and report differences).
        pub set_failsafe_params: bool = false,
        /// The RC channel (1 to 18) of a switch that starts the mission: moved from low
        /// to high, it asks the planner for a start (the pre-flight checks still decide).
        /// 0: no switch.
        pub mission_switch_channel: u8 = 0,
        /// The switch counts as high at or above this pulse width, µs.
        pub mission_switch_pwm: u16 = 1700,
    }
}

impl Section for Px4BridgeConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        validate_link(&self.link).map_err(|e| ("link".to_string(), e))?;
        if let Some(addr) = self.link.strip_prefix("udpin:")
            && super::listens_everywhere(addr)
        {
            return Err((
                "link".into(),
                format!(
                    "`{}` would take the first sender on any interface for the autopilot: use udp:BIND->PEER (PX4 SITL: udp:127.0.0.1:14540->127.0.0.1:14580), serial:PATH:BAUD, or udpin on one interface's address",
                    self.link
                ),
            ));
        }
        if let Some(fwd) = &self.gcs_forward {
            validate_link(fwd).map_err(|e| ("gcs_forward".to_string(), e))?;
            if fwd.starts_with("udpin:") {
                return Err((
                    "gcs_forward".into(),
                    "udpin would take a ground station from anyone who sends first: use udpout:HOST:PORT or udp:BIND->PEER".into(),
                ));
            }
        }
        if !(self.setpoint_rate_hz >= 2.0 && self.setpoint_rate_hz <= 100.0) {
            return Err((
                "setpoint_rate_hz".into(),
                "use 2 to 100 Hz (PX4 needs at least 2)".into(),
            ));
        }
        if !(1.5..=60.0).contains(&self.link_timeout_s) {
            return Err((
                "link_timeout_s".into(),
                format!(
                    "{} is out of range: use 1.5 to 60 s (the autopilot's heartbeat comes once a second)",
                    self.link_timeout_s
                ),
            ));
        }
        if !(self.timesync_hz > 0.0 && self.timesync_hz <= 50.0) {
            return Err(("timesync_hz".into(), "use more than 0 and at most 50 Hz".into()));
        }
        within("timesync_max_rtt_ms", self.timesync_max_rtt_ms, 0.1, 1000.0)?;
        within("offboard_priming_s", self.offboard_priming_s, 0.0, 10.0)?;
        if self.command_retries > 20 {
            return Err(("command_retries".into(), "use 0 to 20".into()));
        }
        within("offboard_accel_m_s2", self.offboard_accel_m_s2, 0.1, 10.0)?;
        within(
            "offboard_default_speed_m_s",
            self.offboard_default_speed_m_s,
            0.5,
            20.0,
        )?;
        within("offboard_max_lead_m", self.offboard_max_lead_m, 2.0, 50.0)?;
        within("param_recheck_s", self.param_recheck_s, 0.0, 3600.0)?;
        if self.mission_switch_channel > 18 {
            return Err((
                "mission_switch_channel".into(),
                "use 1 to 18, or 0 for none".into(),
            ));
        }
        if !(1100..=1900).contains(&self.mission_switch_pwm) {
            return Err(("mission_switch_pwm".into(), "use 1100 to 1900 µs".into()));
        }
        within("command_timeout_s", self.command_timeout_s, 0.05, 30.0)
    }
}

/// Checks the form of a link address (the bridge parses it fully).
fn validate_link(s: &str) -> Result<(), String> {
    match s.split_once(':') {
        Some(("udpin" | "udpout" | "udp" | "serial", rest)) if !rest.is_empty() => Ok(()),
        _ => Err(format!(
            "`{s}` is no link address: use udpin:HOST:PORT, udpout:HOST:PORT, udp:BIND->PEER or serial:PATH:BAUD"
        )),
    }
}
