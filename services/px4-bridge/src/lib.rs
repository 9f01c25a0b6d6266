//! The PX4 bridge's logic: MAVLink framing ([`codec`]), links ([`link`]), PX4's modes and
//! parameters ([`px4`]), telemetry folded into the vehicle state ([`telemetry`]), the
//! command protocol with acknowledgements and retries ([`commands`]), the failsafe
//! parameter check ([`params`]), and the bridge itself ([`bridge`]): a pure state machine
//! fed with MAVLink messages, bus messages and the time, returning what to send.

pub mod bridge;
pub mod codec;
pub mod commands;
pub mod link;
pub mod params;
pub mod px4;
pub mod telemetry;
