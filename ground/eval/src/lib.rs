//! What trains and judges the stack on the ground, never on the vehicle: rendered,
//! labelled sets for the detector ([`dataset`]), the detector's evaluation on such a set
//! ([`detector`]) and the benchmark that compares the routers ([`planner`]).

pub mod dataset;
pub mod detector;
pub mod planner;
