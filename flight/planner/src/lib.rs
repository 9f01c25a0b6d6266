//! The planner's logic: fence geometry ([`fence`]), the lawn-mower sweep ([`coverage`]),
//! the routers ([`route`]), who drives ([`control`]), the mission executive ([`mission`])
//! and what a search area's sweep costs before the flight ([`plan`]).

pub mod control;
pub mod coverage;
pub mod fence;
pub mod mission;
pub mod plan;
pub mod route;
