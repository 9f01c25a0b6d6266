//! The planner's logic: fence geometry ([`fence`]), the lawn-mower sweep ([`coverage`]),
//! the routers ([`route`]), who drives ([`control`]), the mission executive ([`mission`]) and
//! the benchmark that compares the routers ([`bench`]).

pub mod bench;
pub mod control;
pub mod coverage;
pub mod fence;
pub mod mission;
pub mod route;
