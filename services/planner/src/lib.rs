//! The planner's logic: fence geometry ([`fence`]), the lawn-mower sweep ([`coverage`]),
//! the routers ([`route`]) and the benchmark that compares them ([`bench`]).

pub mod bench;
pub mod coverage;
pub mod fence;
pub mod mission;
pub mod route;
