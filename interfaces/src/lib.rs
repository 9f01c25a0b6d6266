//! The interfaces every SAR service shares: message types ([`messages`]), topic names
//! and delivery settings ([`topics`]), the iceoryx2 transport ([`ipc`]), the deployment
//! configuration ([`config`]), the dataflow graph ([`graph`]) and process plumbing ([`logging`], [`time`]).
//!
//! This is the only crate all services depend on; nothing here knows any service's logic.

pub mod authority;
pub mod clock;
pub mod config;
pub mod geo;
pub mod graph;
pub mod ipc;
pub mod logging;
pub mod messages;
pub mod node;
pub mod optics;
pub mod rate;
pub mod scenario;
pub mod state;
pub mod stats;
pub mod time;
pub mod topics;

pub use iceoryx2_bb_container::vector::{StaticVec, Vector};
