//! State a service keeps on disk to survive its own restart (planner progress, tracker
//! journal). Invariant: a file is replaced whole (write a temporary, then rename), so a
//! crash mid-write leaves the previous state, never half a file.

use serde::{Serialize, de::DeserializeOwned};
use std::path::Path;

/// Reads `path` as JSON; a missing file is the default (a first run), a damaged one an
/// error naming the file.
pub fn load_json<T: DeserializeOwned + Default>(path: &Path) -> Result<T, String> {
    match std::fs::read_to_string(path) {
        Ok(text) => serde_json::from_str(&text)
            .map_err(|e| format!("{}: saved state is damaged: {e}", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(T::default()),
        Err(e) => Err(format!("{}: cannot read: {e}", path.display())),
    }
}

/// Writes `value` to `path` as JSON, atomically.
pub fn save_json<T: Serialize>(path: &Path, value: &T) -> Result<(), String> {
    let fail = |e: &dyn std::fmt::Display| format!("{}: cannot write: {e}", path.display());
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| fail(&e))?;
    }
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_vec(value).map_err(|e| fail(&e))?).map_err(|e| fail(&e))?;
    std::fs::rename(&tmp, path).map_err(|e| fail(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_missing_and_damaged() {
        let dir = std::env::temp_dir().join(format!("sar-state-test-{}", std::process::id()));
        let path = dir.join("x.json");
        let _ = std::fs::remove_file(&path);
        assert_eq!(load_json::<Vec<u32>>(&path).unwrap(), Vec::<u32>::new());
        save_json(&path, &vec![1u32, 2]).unwrap();
        assert_eq!(load_json::<Vec<u32>>(&path).unwrap(), vec![1, 2]);
        std::fs::write(&path, "[1, 2").unwrap();
        assert!(load_json::<Vec<u32>>(&path).unwrap_err().contains("damaged"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
