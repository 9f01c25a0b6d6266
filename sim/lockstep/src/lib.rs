//! The simulated-mission harness behind `sar sim`: it runs the simulation manifest under
//! the supervisor in a fresh IPC namespace, state folder and mission, watches the bus from
//! outside (vehicle, ROIs, planner, frames, detections), plays the synthetic detector when
//! asked, verifies frames ([`frames`]) and scores the ROIs against the scenario's victims
//! (`sar_sim_world::score`, the scoring the tracker tests share). In lock-step it is the
//! conductor ([`conductor`]) that moves simulated time; [`replay`] conducts a recording's
//! inputs through live services the same way; [`effectiveness`] is `sar bench mission`.

pub mod conductor;
pub mod digest;
pub mod effectiveness;
pub mod frames;
pub mod replay;
mod run;

pub use run::{DetectorChoice, Kill, SimOptions, Timing, sim};
