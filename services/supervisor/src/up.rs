//! `sar up`: the supervisor process.

use sar_supervisor::manifest::Manifest;
use sar_supervisor::run::{FinalState, run};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// A flag set by SIGINT or SIGTERM (SIGHUP too: a closed terminal should stop cleanly).
pub fn install_stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        signal_hook::flag::register(sig, stop.clone())?;
    }
    Ok(stop)
}

pub fn up(manifest_path: &Path) -> anyhow::Result<()> {
    let manifest = Manifest::load(manifest_path)?;
    let stop = install_stop_flag()?;
    tracing::info!(manifest = %manifest_path.display(), services = manifest.services.len(), pid = std::process::id(), "supervisor up");
    let reports = run(&manifest, stop);
    let gave_up: Vec<&str> = reports
        .iter()
        .filter(|r| matches!(r.final_state, FinalState::GaveUp(_)))
        .map(|r| r.name.as_str())
        .collect();
    for r in &reports {
        tracing::info!(service = %r.name, starts = r.starts, crashes = r.crashes, "final: {:?}", r.final_state);
    }
    if !gave_up.is_empty() {
        anyhow::bail!("gave up on: {}", gave_up.join(", "));
    }
    Ok(())
}
