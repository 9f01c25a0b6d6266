//! MAVLink as both ends of the autopilot link speak it: the PX4 bridge on the companion
//! and the simulated vehicle that stands in for PX4. Framing with garbage accounting
//! ([`codec`]), the UDP and serial links ([`link`]), PX4's conventions on top of the common
//! dialect: custom modes and the bytewise parameter encoding ([`px4`]), and how PX4 moves
//! a vehicle to a target ([`motion`]).
//!
//! Invariant: nothing here knows which side it runs on, so the bridge and the simulator
//! can never disagree about the wire.

pub mod codec;
pub mod link;
pub mod motion;
pub mod px4;
pub mod timesync;
