//! The tracker's recorded input: vehicle states and detections in time order, one JSON
//! object a line, after a header naming the world they were made in.

use sar_interfaces::messages::{Detections, RoiArray, VehicleState};
use sar_interfaces::scenario::Victim;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Header {
    pub scenario: String,
    pub victims: Vec<Victim>,
    pub width: u32,
    pub height: u32,
    pub hfov_deg: f64,
    pub mount_pitch_deg: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Entry {
    VehicleState(Box<VehicleState>),
    Detections(Box<Detections>),
}

pub fn read(text: &str) -> Result<(Header, Vec<Entry>), String> {
    let mut lines = text.lines().enumerate();
    let (_, first) = lines.next().ok_or("empty recording")?;
    let header: Header = serde_json::from_str(first).map_err(|e| format!("line 1: {e}"))?;
    let mut entries = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str(line) {
            Ok(e) => entries.push(e),
            // A truncated last line (a recording cut short) is read up to the damage.
            Err(e) if i + 1 == text.lines().count() => {
                eprintln!("recording: line {} is damaged ({e}); read up to it", i + 1);
                break;
            }
            Err(e) => return Err(format!("line {}: {e}", i + 1)),
        }
    }
    Ok((header, entries))
}

/// The golden recording and its expected output, relative to the repository's root.
pub const GOLDEN_RECORDING: &str = "recordings/tracker/sweep-40m.jsonl";
pub const GOLDEN_EXPECTED: &str = "recordings/tracker/sweep-40m.expected.json";

/// An ROI as the golden file keeps it: id, position to the centimetre, hits.
#[derive(Debug, Serialize, Deserialize, PartialEq)]
pub struct GoldenRoi {
    pub id: u32,
    pub north: f64,
    pub east: f64,
    pub hits: u32,
}

impl GoldenRoi {
    /// A snapshot's ROIs as the golden file keeps them.
    pub fn of(rois: &RoiArray) -> Vec<Self> {
        rois.items
            .iter()
            .map(|r| Self {
                id: r.id,
                north: (r.position_ned.north * 100.0).round() / 100.0,
                east: (r.position_ned.east * 100.0).round() / 100.0,
                hits: r.hits,
            })
            .collect()
    }
}
