//! The PX4 bridge's logic (the wire itself is `sar-mavlink`): telemetry folded into the
//! vehicle state ([`telemetry`]), the command protocol with acknowledgements and retries
//! ([`commands`]), the failsafe parameter check ([`params`]), who holds the vehicle
//! ([`control`]), and the bridge itself
//! ([`bridge`]): a pure state machine fed with MAVLink messages, bus messages and the
//! time, returning what to send.

pub mod autopilot;
pub mod bridge;
pub mod commands;
pub mod control;
pub mod gcs;
pub mod params;
pub mod rc;
pub mod telemetry;
