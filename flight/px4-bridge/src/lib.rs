//! The PX4 bridge's logic (the wire itself is `sar-mavlink`): which autopilot it listens
//! to and what it asks it to stream ([`admission`]), PX4's messages folded into the
//! vehicle state ([`vehicle_state`]), the command protocol with acknowledgements and retries
//! ([`commands`]), the failsafe parameter check ([`params`]), who holds the vehicle
//! ([`control`]), and the bridge itself
//! ([`bridge`]): a pure state machine fed with MAVLink messages, bus messages and the
//! time, returning what to send.

pub mod admission;
pub mod bridge;
pub mod commands;
pub mod control;
pub mod gcs;
pub mod params;
pub mod rc;
pub mod vehicle_state;
