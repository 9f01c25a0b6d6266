//! `sar up`: the supervisor process, and the choice it makes at start between a new
//! mission and resuming the last one.
//!
//! Invariant: every service it starts carries the same mission id (`SAR_MISSION_ID`), so
//! saved state is resumed by restarts within the mission and never by a later mission.

use crate::manifest::Manifest;
use crate::run::{FinalState, run};
use sar_interfaces::state::{MISSION_ENV, MISSION_FILE, new_mission_id, state_dir, write_durably};
use serde::{Deserialize, Serialize};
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

/// New mission or the last one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissionStart {
    /// A fresh mission id: no service resumes saved state.
    New,
    /// The mission recorded in the state folder by the last `sar up`; refused if none.
    Resume,
}

#[derive(Serialize, Deserialize)]
struct MissionRecord {
    mission_id: String,
}

/// Decides the mission id for this run and records it in `dir` (for a later `--resume`).
pub fn choose_mission(dir: &Path, start: MissionStart) -> anyhow::Result<String> {
    let path = dir.join(MISSION_FILE);
    let id = match start {
        MissionStart::New => new_mission_id(),
        MissionStart::Resume => {
            let text = std::fs::read_to_string(&path).map_err(|e| {
                anyhow::anyhow!(
                    "--resume: no mission to resume in {} ({e}); start a new one without --resume",
                    dir.display()
                )
            })?;
            let record: MissionRecord = serde_json::from_str(&text).map_err(|e| {
                anyhow::anyhow!(
                    "--resume: {} is damaged ({e}); start a new mission without --resume",
                    path.display()
                )
            })?;
            record.mission_id
        }
    };
    let bytes = serde_json::to_vec(&MissionRecord {
        mission_id: id.clone(),
    })?;
    write_durably(&path, &bytes).map_err(anyhow::Error::msg)?;
    Ok(id)
}

/// Sets the mission id for the children. Must run before any thread starts.
pub fn enter_mission(start: MissionStart) -> anyhow::Result<String> {
    let id = choose_mission(&state_dir(), start)?;
    // SAFETY: called at the start of the supervisor, before it starts any thread.
    unsafe { std::env::set_var(MISSION_ENV, &id) };
    Ok(id)
}

pub fn up(manifest_path: &Path, start: MissionStart) -> anyhow::Result<()> {
    let manifest = Manifest::load(manifest_path)?;
    let mission = enter_mission(start)?;
    let stop = install_stop_flag()?;
    tracing::info!(
        manifest = %manifest_path.display(),
        services = manifest.services.len(),
        pid = std::process::id(),
        mission = %mission,
        resumed = start == MissionStart::Resume,
        state = %state_dir().display(),
        "supervisor up"
    );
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_mission_gets_a_new_id_and_resume_takes_the_last_one() {
        let dir = std::env::temp_dir().join(format!("sar-up-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let e = choose_mission(&dir, MissionStart::Resume).unwrap_err();
        assert!(e.to_string().contains("no mission to resume"), "{e}");
        let first = choose_mission(&dir, MissionStart::New).unwrap();
        assert_eq!(choose_mission(&dir, MissionStart::Resume).unwrap(), first);
        std::fs::write(dir.join(MISSION_FILE), "{").unwrap();
        let e = choose_mission(&dir, MissionStart::Resume).unwrap_err();
        assert!(e.to_string().contains("damaged"), "{e}");
        let second = choose_mission(&dir, MissionStart::New).unwrap();
        assert_eq!(choose_mission(&dir, MissionStart::Resume).unwrap(), second);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
