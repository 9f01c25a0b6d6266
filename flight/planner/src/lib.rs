//! The planner's logic: fence geometry ([`fence`]), the lawn-mower sweep ([`coverage`]),
//! the routers ([`route`]), who drives ([`control`]) and the mission executive ([`mission`]).

pub mod control;
pub mod coverage;
pub mod fence;
pub mod mission;
pub mod route;
