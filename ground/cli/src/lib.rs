//! The `sar` tool's subcommands that are not a service of their own: bus introspection
//! (`topics`, `echo`, `pub`), the detector on files (`detect`), the detector's data
//! (`dataset`), the search area's plan (`mission plan`) and the benchmarks. Kept as a library so they can be tested and reused;
//! `main.rs` only parses the command line.

pub mod bench_inference;
pub mod bench_ipc;
pub mod bench_mission;
pub mod bench_planner;
pub mod dataset;
pub mod detect;
pub mod introspect;
pub mod plan;
pub mod record;
pub mod replay;
