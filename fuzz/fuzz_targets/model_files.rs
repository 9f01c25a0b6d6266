//! A model's param text, its bin and its `metadata.yaml` as `sar-inference` checks them
//! before NCNN reads anything: an error with a reason, or a pair whose walk read the
//! whole bin.
#![no_main]
use libfuzzer_sys::fuzz_target;

/// The layer types of the NCNN build (`tools/build-ncnn.sh`), without linking NCNN here.
const LAYERS: &[&str] = &[
    "Input",
    "Convolution",
    "ConvolutionDepthWise",
    "Pooling",
    "Swish",
    "Sigmoid",
    "ReLU",
    "Split",
    "Concat",
    "Slice",
    "Crop",
    "Interp",
    "Reshape",
    "Permute",
    "Flatten",
    "Softmax",
    "BinaryOp",
    "UnaryOp",
    "Eltwise",
    "MemoryData",
    "Scale",
    "Bias",
    "Padding",
    "Noop",
    "Cast",
    "Packing",
    "Gemm",
    "InnerProduct",
];

fuzz_target!(|data: &[u8]| {
    // [param length: 2 bytes][param][metadata length: 1 byte][metadata][bin]
    if data.len() < 3 {
        return;
    }
    let n = (u16::from_le_bytes([data[0], data[1]]) as usize).min(data.len() - 2);
    let (param, rest) = data[2..].split_at(n);
    let (meta, bin) = match rest.split_first() {
        Some((&m, rest)) => rest.split_at((m as usize).min(rest.len())),
        None => (&[][..], &[][..]),
    };
    if let Ok(shape) = sar_inference::param::check(param, bin, &|t| LAYERS.contains(&t)) {
        if let Some(read) = shape.weight_bytes {
            assert_eq!(read, bin.len() as u64);
        }
    }
    if let Ok(text) = std::str::from_utf8(meta) {
        let _ = sar_inference::model::Metadata::parse(text);
    }
});
