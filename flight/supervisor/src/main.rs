//! `sar-supervisor`: the process systemd keeps alive on the vehicle (the same as `sar up`,
//! without the rest of the `sar` tool linked in).

use clap::Parser;
use sar_supervisor::up::{MissionStart, up};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "sar-supervisor",
    version,
    about = "Launch, watch and restart the services of a manifest"
)]
struct Args {
    #[arg(long, default_value = "deploy/launch.toml")]
    manifest: PathBuf,
    /// Continue the last mission (its sweep and ROIs) instead of starting a new one.
    #[arg(long)]
    resume: bool,
}

fn main() {
    sar_interfaces::logging::init("supervisor");
    let args = Args::parse();
    let start = if args.resume {
        MissionStart::Resume
    } else {
        MissionStart::New
    };
    if let Err(e) = up(&args.manifest, start) {
        eprintln!("sar-supervisor: error: {e:#}");
        std::process::exit(1);
    }
}
