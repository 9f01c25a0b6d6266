//! The supervisor: the launch manifest ([`manifest`]), restart decisions ([`restart`],
//! pure and unit-tested), the process runner ([`run`]) and `sar up` itself ([`up`]).
//!
//! Invariant: this crate links no service's logic (only `sar-interfaces`), so the process
//! systemd keeps alive on the vehicle is small and cannot be taken down by a detector or
//! planner bug.

pub mod manifest;
pub mod restart;
pub mod run;
pub mod up;
