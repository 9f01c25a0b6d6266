//! State a service keeps on disk to survive its own restart (planner progress, tracker
//! journal), tagged with the mission it belongs to.
//!
//! Invariants: a file is replaced whole and durably (write a temporary, `fsync` it, rename,
//! `fsync` the folder), so a crash or a power cut leaves the previous state or the new one,
//! never half a file; a file that does not parse is set aside (`*.bad`) and the service
//! starts fresh instead of failing on every restart; state of another mission is never
//! resumed.

use serde::{Deserialize, Serialize, de::DeserializeOwned};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The mission the services of one `sar up` belong to, set by the supervisor.
pub const MISSION_ENV: &str = "SAR_MISSION_ID";
/// Where services keep their state (default: a per-namespace folder under the system's
/// temporary directory; the systemd unit sets a persistent one).
pub const STATE_DIR_ENV: &str = "SAR_STATE_DIR";
/// The supervisor's record of the current mission in the state folder, for `--resume`.
pub const MISSION_FILE: &str = "mission.json";

/// Where services keep state that must survive their own restart.
pub fn state_dir() -> PathBuf {
    if let Some(d) = std::env::var_os(STATE_DIR_ENV) {
        return PathBuf::from(d);
    }
    let ns = std::env::var(crate::ipc::NAMESPACE_ENV).unwrap_or_default();
    std::env::temp_dir().join(if ns.is_empty() {
        "sar-state".to_string()
    } else {
        format!("sar-state-{ns}")
    })
}

/// This process's mission: `$SAR_MISSION_ID`, or `standalone` for a service run by hand
/// (its restarts by hand then resume each other, as before missions had ids).
pub fn mission_id() -> String {
    std::env::var(MISSION_ENV)
        .ok()
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "standalone".into())
}

/// A fresh mission id: the UTC start time and the process id, readable in file names.
pub fn new_mission_id() -> String {
    format!("{}-{}", utc_stamp(), std::process::id())
}

/// The UTC time now as `20261215T075434Z` (for file and folder names).
pub fn utc_stamp() -> String {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let (y, mo, d, h, mi, s) = civil_utc(now.as_secs());
    format!("{y:04}{mo:02}{d:02}T{h:02}{mi:02}{s:02}Z")
}

/// Seconds since 1970 as a UTC calendar date and time (Howard Hinnant's days-from-civil,
/// inverted), so no date crate is needed for one file name.
fn civil_utc(secs: u64) -> (i64, u32, u32, u32, u32, u32) {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (
        y,
        m,
        d,
        (rem / 3600) as u32,
        (rem % 3600 / 60) as u32,
        (rem % 60) as u32,
    )
}

/// What is on disk, wrapped with the mission it belongs to.
#[derive(Serialize, Deserialize)]
struct Tagged<T> {
    mission_id: String,
    state: T,
}

/// What [`load`] found.
#[derive(Debug, Clone, PartialEq)]
pub enum Restored<T> {
    /// No file: a first start.
    Fresh,
    /// This mission's state.
    Resumed(T),
    /// The file was of another mission, or damaged and set aside; the reason is logged.
    Discarded(String),
}

impl<T> Restored<T> {
    /// The state, if it was this mission's.
    pub fn into_state(self) -> Option<T> {
        match self {
            Restored::Resumed(t) => Some(t),
            _ => None,
        }
    }
}

/// Reads `path` as this `mission`'s state. A file that does not parse (empty, truncated,
/// garbage) is renamed to `*.bad` and logged; a file of another mission is left as it is
/// (the next save replaces it) and logged. Only an unreadable file (permissions, I/O) is an
/// error, naming the file.
pub fn load<T: DeserializeOwned>(path: &Path, mission: &str) -> Result<Restored<T>, String> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Restored::Fresh),
        Err(e) => return Err(format!("{}: cannot read: {e}", path.display())),
    };
    match decode::<T>(&bytes, mission) {
        Ok(Ok(state)) => Ok(Restored::Resumed(state)),
        Ok(Err(other)) => {
            let why = format!(
                "{}: state of mission {other}, not of this mission {mission}: not resumed",
                path.display(),
            );
            tracing::warn!("{why}");
            Ok(Restored::Discarded(why))
        }
        Err(e) => {
            let aside = path.with_extension("bad");
            let moved = std::fs::rename(path, &aside);
            let why = format!(
                "{}: saved state is damaged ({e}); {}, starting without it",
                path.display(),
                match moved {
                    Ok(()) => format!("set aside as {}", aside.display()),
                    Err(m) => format!("could not set it aside ({m})"),
                }
            );
            tracing::warn!("{why}");
            Ok(Restored::Discarded(why))
        }
    }
}

/// A saved state's bytes: `Ok(state)` if it is this `mission`'s, `Err(its mission)` if
/// another's; the outer error says why the bytes are no saved state.
pub fn decode<T: DeserializeOwned>(bytes: &[u8], mission: &str) -> Result<Result<T, String>, String> {
    let t = serde_json::from_slice::<Tagged<T>>(bytes).map_err(|e| e.to_string())?;
    Ok(if t.mission_id == mission {
        Ok(t.state)
    } else {
        Err(t.mission_id)
    })
}

/// Writes `value` as this `mission`'s state at `path`, atomically and durably.
pub fn save<T: Serialize>(path: &Path, mission: &str, value: &T) -> Result<(), String> {
    let bytes = serde_json::to_vec(&Tagged {
        mission_id: mission.to_string(),
        state: value,
    })
    .map_err(|e| format!("{}: cannot encode: {e}", path.display()))?;
    write_durably(path, &bytes)
}

/// Replaces `path` with `bytes` so that after a power cut it holds either the old or the
/// new content: temporary file, `fsync`, rename, `fsync` of the folder.
pub fn write_durably(path: &Path, bytes: &[u8]) -> Result<(), String> {
    let fail = |e: &dyn std::fmt::Display| format!("{}: cannot write: {e}", path.display());
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| fail(&e))?;
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp).map_err(|e| fail(&e))?;
    f.write_all(bytes).map_err(|e| fail(&e))?;
    f.sync_all().map_err(|e| fail(&e))?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(|e| fail(&e))?;
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| fail(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("sar-state-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn round_trip_and_missing() {
        let dir = scratch("rt");
        let path = dir.join("x.json");
        assert_eq!(load::<Vec<u32>>(&path, "m1").unwrap(), Restored::Fresh);
        save(&path, "m1", &vec![1u32, 2]).unwrap();
        assert_eq!(
            load::<Vec<u32>>(&path, "m1").unwrap(),
            Restored::Resumed(vec![1, 2])
        );
        assert!(!path.with_extension("tmp").exists(), "no temporary left behind");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn damaged_files_are_set_aside_and_the_service_starts_fresh() {
        let dir = scratch("bad");
        let path = dir.join("x.json");
        let good = {
            save(&path, "m1", &vec![1u32, 2, 3]).unwrap();
            std::fs::read(&path).unwrap()
        };
        for damaged in [
            Vec::new(),
            good[..good.len() / 2].to_vec(),
            b"\x00\xff garbage".to_vec(),
            b"[1, 2, 3]".to_vec(),
        ] {
            std::fs::write(&path, &damaged).unwrap();
            let r = load::<Vec<u32>>(&path, "m1").unwrap();
            assert!(
                matches!(&r, Restored::Discarded(why) if why.contains("damaged")),
                "{r:?}"
            );
            assert!(!path.exists(), "the damaged file is moved away");
            assert_eq!(std::fs::read(path.with_extension("bad")).unwrap(), damaged);
            assert_eq!(load::<Vec<u32>>(&path, "m1").unwrap(), Restored::Fresh);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn another_missions_state_is_not_resumed() {
        let dir = scratch("other");
        let path = dir.join("x.json");
        save(&path, "yesterday", &vec![7u32]).unwrap();
        let r = load::<Vec<u32>>(&path, "today").unwrap();
        assert!(
            matches!(&r, Restored::Discarded(why) if why.contains("yesterday")),
            "{r:?}"
        );
        assert_eq!(r.into_state(), None);
        save(&path, "today", &vec![8u32]).unwrap();
        assert_eq!(
            load::<Vec<u32>>(&path, "today").unwrap().into_state(),
            Some(vec![8])
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn mission_ids_are_utc_times() {
        assert_eq!(civil_utc(0), (1970, 1, 1, 0, 0, 0));
        // 2026-12-15 02:25:01 UTC
        assert_eq!(civil_utc(1_797_301_501), (2026, 12, 15, 2, 25, 1));
        assert_eq!(civil_utc(951_782_400), (2000, 2, 29, 0, 0, 0));
        let id = new_mission_id();
        assert!(id.len() > 17 && id.as_bytes()[8] == b'T', "{id}");
    }
}
