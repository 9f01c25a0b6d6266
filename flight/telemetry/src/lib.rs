//! The telemetry policy ([`downlink`]): which bus messages go to the ground, under which Zenoh key, how
//! often, and which are events a ground station must never miss.
//!
//! Keys are `sar/<vehicle_id>/…`: `state` (at most `state_hz`, newest wins), `detections`
//! (at most `detections_hz`), `rois` and `route` (on every change), `planner`, `failsafe`,
//! `link`, `health` (on change and at `status_hz`), `statustext` (PX4's words, every one),
//! and `events/<seq>`: ROIs confirmed
//! and failsafe transitions, numbered from 1, kept (the last `event_backlog`) so a station
//! that reconnects asks (`events/*?since=N`) for the ones after the last it has and gets
//! them in order.
//!
//! Commands come the other way ([`uplink`]) as queries on `sar/<vehicle_id>/cmd/<name>` (`hold`,
//! `resume`, `return_home`, `land`): [`GroundCommand`] names them, the failsafe's priority
//! is checked first, and [`PendingCommands`] matches the planner's or the bridge's answer
//! to the query that asked, so every command is answered: accepted, refused with why, or
//! timed out.
//!
//! Invariant: pure (no Zenoh, no bus): messages in, what to send out; the newest of every
//! key is kept for late joiners' queries, the JSON the same serde types as the bus.

pub mod downlink;
pub mod ground;
pub mod thumbs;
pub mod uplink;

pub use downlink::*;
pub use uplink::*;
