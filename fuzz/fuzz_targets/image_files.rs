//! A PNG or JPEG file as `sar detect` decodes it: an error, or RGB8 of the size it says.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    sar_fuzz::let_caught_panics_be();
    if let Ok(img) = sar_inference::image::decode_rgb(data) {
        assert_eq!(img.pixels.len(), img.width as usize * img.height as usize * 3);
    }
});
