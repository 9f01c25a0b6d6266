//! The frame verifier of `sar sim`: what arrived through shared memory, whether the pixels
//! are what the camera should have produced (test pattern regenerated, rendered frames
//! re-rendered from their state), sequence gaps and hop latency.

#[derive(Debug, Default)]
pub struct FrameCheck {
    pub received: u64,
    pub rendered_checked: u64,
    /// Rendered frames whose vehicle state never arrived here (not counted either way).
    pub unverified: u64,
    pub intact: u64,
    pub corrupt: u64,
    pub gaps: u64,
    pub latencies_us: Vec<f64>,
    pub last_seq: Option<u64>,
}

impl FrameCheck {
    pub fn tally(&mut self, intact: bool) {
        if intact {
            self.intact += 1;
        } else {
            self.corrupt += 1;
        }
    }
}
