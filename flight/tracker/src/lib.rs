//! The tracker's logic: pixels to ground points with their uncertainty ([`projection`]),
//! and located detections to stable ROIs ([`tracks`]); [`pipeline`] puts the two together
//! the way the process (and a replay) runs them.

pub mod journal;
pub mod pipeline;
pub mod projection;
pub mod recording;
pub mod tracks;
