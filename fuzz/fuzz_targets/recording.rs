//! A recording as `sar replay` and `sar record info` read it (another version's, or cut
//! by a power cut): the messages up to the damage, never a panic. Also the tracker's
//! JSONL recordings its golden tests replay.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (messages, _damage) = sar_recorder::read::messages(data);
    let _ = sar_recorder::read::frames(&messages);
    let _ = sar_recorder::read::scan(data);
    let _ = sar_recorder::read::metadata(data);
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = sar_tracker::recording::read(text);
    }
});
