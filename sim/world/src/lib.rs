//! The simulated world around a scenario: the ground and victims a camera sees
//! ([`render`]), the boxes a detector would report from the true pose ([`detector`]), and
//! how found ROIs score against the victims ([`score`]). None of it flies: the vehicle's
//! camera links the renderer only for its `synthetic` source.
//!
//! Invariant: everything is a pure function of the scenario and its seeds, so a frame, a
//! detection and a score are the same on every machine and in every replay.

pub mod detector;
pub mod render;
pub mod score;
