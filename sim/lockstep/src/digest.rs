//! A digest of what the stack published, for telling two runs apart: SHA-256 over each
//! message's topic and JSON, with the fields that measure this machine masked
//! (`replan_us`, inference timings): two lock-step runs of one scenario (or two lock-step
//! replays of one recording) give the same digest.
//!
//! Invariant: only mission-clock facts reach the hash; serde_json prints floats in their
//! shortest round-trip form, so the hash is over the bits, in text.

use sar_interfaces::messages::{Detections, InferenceTimings, PlannerStatus};
use sha2::{Digest, Sha256};

pub struct RunDigest {
    hash: Sha256,
    pub messages: u64,
}

impl Default for RunDigest {
    fn default() -> Self {
        Self::new()
    }
}

impl RunDigest {
    pub fn new() -> Self {
        Self {
            hash: Sha256::new(),
            messages: 0,
        }
    }

    pub fn add<T: serde::Serialize>(&mut self, topic: &str, m: &T) {
        self.hash.update(topic.as_bytes());
        self.hash
            .update(serde_json::to_vec(m).expect("messages serialise"));
        self.messages += 1;
    }

    /// The first 8 bytes of the digest so far, in hex.
    pub fn hex(&self) -> String {
        self.hash
            .clone()
            .finalize()
            .iter()
            .take(8)
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

/// A planner status without the time its last re-plan took here.
pub fn masked_status(s: &PlannerStatus) -> PlannerStatus {
    let mut m = s.clone();
    m.replan_us = 0.0;
    m
}

/// Detections without how long this machine took to make them.
pub fn masked_detections(d: &Detections) -> Detections {
    let mut m = d.clone();
    m.timings = InferenceTimings::default();
    m
}
