//! Any bytes as a scenario file: an error or a scenario whose world can be built.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(s) = sar_interfaces::scenario::Scenario::parse(text) {
            let fence = s.fence();
            let _ = fence.validate();
        }
    }
});
