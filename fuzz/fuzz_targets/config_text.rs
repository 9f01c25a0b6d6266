//! Any bytes as `sar.toml`: parsed and validated as at start, an error or a config.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(cfg) = sar_interfaces::config::SarConfig::parse(text, std::path::Path::new("fuzz.toml")) {
            let _ = cfg.scenario();
        }
    }
});
