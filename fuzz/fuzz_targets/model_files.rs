//! A model's param text, its bin and its `metadata.yaml` as `sar-inference` checks them
//! before NCNN reads anything (the layer types are this NCNN build's): an error with a
//! reason, or a pair whose walk read the whole bin. `model_load` goes on into NCNN.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((param, meta, bin)) = sar_fuzz_inputs::model_parts(data) else {
        return;
    };
    if let Ok(shape) = sar_inference::param::check(param, bin, &sar_inference::ncnn::has_layer) {
        if let Some(read) = shape.weight_bytes {
            assert_eq!(read, bin.len() as u64);
        }
    }
    if let Ok(text) = std::str::from_utf8(meta) {
        let _ = sar_inference::model::Metadata::parse(text);
    }
});
