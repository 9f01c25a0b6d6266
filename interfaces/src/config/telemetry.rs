//! `[telemetry]`: how the vehicle reaches the ground over Zenoh, and how much it sends.

use super::section::{Section, section, within};
use std::path::PathBuf;

section! {
    /// `[telemetry]`: the bus to the ground over Zenoh (`sar-telemetry`).
    pub struct TelemetryConfig {
        /// This vehicle's name on the network: its keys are `sar/<vehicle_id>/…`. Letters,
        /// digits, `-` and `_`.
        pub vehicle_id: String = "sar1".to_string(),
        /// Zenoh mode: `client` (to a router at the ground station, over the radio) or
        /// `peer` (a LAN).
        pub mode: String = "client".to_string(),
        /// Endpoints to connect to (the ground station's router), e.g.
        /// `tcp/192.168.10.1:7447`, or `tls/…` with the Zenoh configuration's certificates.
        pub connect: Vec<String> = Vec::new(),
        /// Endpoints to listen on; none by default. Listening on every interface
        /// (`0.0.0.0`, `[::]`) is refused without TLS.
        pub listen: Vec<String> = Vec::new(),
        /// A Zenoh configuration file (JSON5) for everything else: TLS certificates,
        /// user/password authentication, access control. `mode`, `connect` and `listen`
        /// above replace its own.
        pub zenoh_config: Option<PathBuf> = None,
        /// Vehicle states sent at most this often (newest wins, stale ones are dropped), Hz.
        pub state_hz: f64 = 5.0,
        /// Detections sent at most this often, Hz.
        pub detections_hz: f64 = 2.0,
        /// Planner, failsafe, link and health sent at least this often (and on change), Hz.
        pub status_hz: f64 = 1.0,
        /// Events (ROIs confirmed, failsafe transitions) kept for a ground station that
        /// reconnects and asks for what it missed.
        pub event_backlog: usize = 1000,
    }
}

/// Whether `endpoint` (`tcp/0.0.0.0:7447`) listens on every interface.
pub fn listens_everywhere(endpoint: &str) -> bool {
    let addr = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    addr.starts_with("0.0.0.0:") || addr.starts_with("[::]:")
}

impl Section for TelemetryConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        if self.vehicle_id.is_empty()
            || !self
                .vehicle_id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err((
                "vehicle_id".into(),
                format!("`{}`: use letters, digits, `-` and `_`", self.vehicle_id),
            ));
        }
        if !matches!(self.mode.as_str(), "client" | "peer") {
            return Err(("mode".into(), format!("`{}`: use `client` or `peer`", self.mode)));
        }
        for e in self.connect.iter().chain(&self.listen) {
            if !e.contains('/') {
                return Err((
                    "connect".into(),
                    format!("`{e}`: write PROTOCOL/ADDRESS:PORT, e.g. tcp/10.0.0.1:7447"),
                ));
            }
        }
        if let Some(e) = self
            .listen
            .iter()
            .find(|e| listens_everywhere(e) && !e.starts_with("tls/"))
        {
            return Err((
                "listen".into(),
                format!(
                    "`{e}` listens on every interface without TLS: use tls/…, or one interface's address"
                ),
            ));
        }
        if !(1..=1_000_000).contains(&self.event_backlog) {
            return Err(("event_backlog".into(), "use 1 to 1000000".into()));
        }
        within("state_hz", self.state_hz, 0.01, 100.0)?;
        within("detections_hz", self.detections_hz, 0.01, 50.0)?;
        within("status_hz", self.status_hz, 0.01, 50.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn listening_everywhere_without_tls_and_a_bad_vehicle_id_are_refused() {
        assert!(TelemetryConfig::default().validate().is_ok());
        let open = TelemetryConfig {
            listen: vec!["tcp/0.0.0.0:7447".into()],
            ..Default::default()
        };
        assert_eq!(open.validate().unwrap_err().0, "listen");
        let tls = TelemetryConfig {
            listen: vec!["tls/0.0.0.0:7447".into()],
            ..Default::default()
        };
        assert!(tls.validate().is_ok());
        let one = TelemetryConfig {
            listen: vec!["tcp/192.168.10.2:7447".into()],
            ..Default::default()
        };
        assert!(one.validate().is_ok());
        let bad = TelemetryConfig {
            vehicle_id: "sar/1".into(),
            ..Default::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "vehicle_id");
    }
}
