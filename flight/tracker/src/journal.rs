//! The tracker's state on disk: the confirmed ROIs (the journal) and, apart from it, the
//! ROI ids handed out. Invariant: an id is never given to a second place within a mission,
//! even after the journal was damaged and set aside; storage that fails (a full disk, a
//! folder in the way) costs the persistence, never the tracking.

use crate::pipeline::Pipeline;
use crate::tracks::Track;
use sar_interfaces::state::{self, Persistence, StateFile};
use std::path::Path;

/// Ids reserved on disk at a time: the ids file is written about once per block.
pub const ID_BLOCK: u32 = 64;

#[derive(Debug)]
pub struct Journal {
    tracks: StateFile,
    ids: StateFile,
    /// Every id below this may have been handed out (and published).
    reserved: u32,
}

/// Journalled tracks that make no sense (id 0, a position that is no number).
fn check(tracks: &[Track]) -> Result<(), String> {
    match tracks
        .iter()
        .find(|t| t.id == 0 || !t.position.iter().chain(&t.covariance).all(|c| c.is_finite()))
    {
        Some(t) => Err(format!("track {} has no valid id or no finite position", t.id)),
        None => Ok(()),
    }
}

impl Journal {
    /// Restores into `pipeline` what `path` (and its ids file beside it) hold for `mission`;
    /// returns the journal and how many tracks came back.
    pub fn open(path: &Path, mission: &str, pipeline: &mut Pipeline) -> (Self, usize) {
        let tracks: Vec<Track> = state::load_checked(path, mission, |t: &Vec<Track>| check(t))
            .into_state()
            .unwrap_or_default();
        let restored = tracks.len();
        pipeline.restore(tracks);
        let ids_path = path.with_extension("ids.json");
        let reserved: u32 = state::load(&ids_path, mission).into_state().unwrap_or(1);
        pipeline.tracker.skip_ids_to(reserved);
        let journal = Self {
            tracks: StateFile::new(path.to_owned(), mission),
            ids: StateFile::new(ids_path, mission),
            reserved,
        };
        (journal, restored)
    }

    /// Reserves the ids `pipeline` may hand out next. Call before publishing what it made.
    pub fn reserve_ids(&mut self, pipeline: &Pipeline) {
        if pipeline.tracker.next_id() >= self.reserved {
            self.reserved = pipeline.tracker.next_id() + ID_BLOCK;
            Persistence::log(self.ids.save(&self.reserved), "ROI ids");
        }
    }

    /// Saves the confirmed ROIs.
    pub fn save(&mut self, pipeline: &Pipeline) {
        Persistence::log(self.tracks.save(&pipeline.journal()), "the ROI journal");
    }

    /// Why the state is not being kept, if it is not.
    pub fn failing(&self) -> Option<&str> {
        self.tracks.failing().or(self.ids.failing())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::config::TrackerConfig;

    fn pipeline() -> Pipeline {
        Pipeline::new(TrackerConfig::default(), &["person_lying".into()], 69.0, -90.0)
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("sar-journal-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn ids_are_not_reused_after_the_journal_is_damaged() {
        let dir = scratch("ids");
        let path = dir.join("tracker.json");
        let mut p = pipeline();
        let (mut j, restored) = Journal::open(&path, "m", &mut p);
        assert_eq!((restored, p.tracker.next_id()), (0, 1));
        // Ids 1 to 5 handed out.
        p.tracker.skip_ids_to(6);
        j.reserve_ids(&p);
        j.save(&p);
        std::fs::write(&path, b"{\"mission_id\":\"m\",\"sta").unwrap();
        let mut again = pipeline();
        let (_, restored) = Journal::open(&path, "m", &mut again);
        assert_eq!(restored, 0, "the damaged journal is set aside");
        assert!(path.with_extension("bad").exists());
        assert!(
            again.tracker.next_id() >= 6,
            "id {} reused",
            again.tracker.next_id()
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_folder_in_the_way_costs_the_journal_not_the_tracker() {
        let dir = scratch("folder");
        let path = dir.join("tracker.json");
        std::fs::create_dir_all(&path).unwrap();
        let mut p = pipeline();
        let (mut j, _) = Journal::open(&path, "m", &mut p);
        j.save(&p);
        assert!(j.failing().is_some_and(|w| w.contains("working from memory")));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
