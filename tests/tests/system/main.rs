//! The system tests, one binary: every module spawns real processes (the release binaries,
//! Python peers) and checks what crosses the bus, the sockets and the files. One binary,
//! not one per file: each of the thirteen linked the whole stack again (about 40 s of a
//! cold test build apiece), and the test threads now run every file's tests back to back
//! with no wait between files. `cargo test --release -p sar-system-tests --test system
//! telemetry::` runs one module.

mod at_rest;
mod authority;
mod config;
mod failsafe;
mod flight;
mod inference;
mod ipc;
mod mission;
mod recording;
mod supervisor;
mod telemetry;
mod tracker;
mod vehicle;
