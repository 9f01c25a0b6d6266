//! Any bytes as a launch manifest (`deploy/launch.toml`): an error or a manifest.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = sar_supervisor::manifest::Manifest::parse(text);
    }
});
