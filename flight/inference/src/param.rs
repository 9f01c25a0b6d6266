//! Our check of an NCNN param/bin pair before NCNN's C++ loader sees it, so a truncated,
//! corrupted or foreign model is refused with a reason that names the line (or the layer
//! and byte) at fault, rather than whatever the C++ side makes of it.
//!
//! Invariant: a pair that passes declares exactly the layers and blobs it has, every
//! layer type is one this NCNN build registers, every bottom blob is the top of an earlier
//! layer, every parameter is a well-formed `id=value` (or array) with finite numbers, and,
//! when every weight-carrying layer is one whose reads we know, the bin is exactly as long
//! as NCNN's `ModelBin` reads it, layer by layer, with no NaN or infinity among its floats.

use std::collections::{BTreeMap, HashSet};

/// NCNN's limits (`net.cpp`'s `max_net_count`, `paramdict.h`'s `NCNN_MAX_PARAM_COUNT`).
const MAX_NET_COUNT: usize = 1_000_000;
const MAX_PARAM_ID: i32 = 32;
/// `-23300 - id` marks an array parameter.
const ARRAY_BASE: i32 = -23300;
const MAGIC: &str = "7767517";

/// What was wrong, where: `line` of the param file, or `layer` and `offset` in the bin.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelFileError {
    #[error("param line {line}: {message}")]
    Param { line: usize, message: String },
    #[error("weights of layer `{layer}` at byte {offset}: {message}")]
    Weights {
        layer: String,
        offset: u64,
        message: String,
    },
    #[error("{0}")]
    Length(String),
}

/// A parameter value: a number or an array of them.
#[derive(Debug, Clone, PartialEq)]
enum Value {
    Int(i64),
    Float(f64),
    Array(Vec<f64>),
}

impl Value {
    fn int(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            Value::Float(f) if f.fract() == 0.0 => Some(*f as i64),
            _ => None,
        }
    }
}

/// One layer line as NCNN reads it.
#[derive(Debug, Clone)]
struct Layer {
    kind: String,
    name: String,
    line: usize,
    params: BTreeMap<i32, Value>,
}

impl Layer {
    fn get(&self, id: i32, default: i64) -> Result<i64, ModelFileError> {
        match self.params.get(&id) {
            None => Ok(default),
            Some(v) => v.int().ok_or_else(|| ModelFileError::Param {
                line: self.line,
                message: format!("layer `{}`: parameter {id} must be an integer", self.name),
            }),
        }
    }
}

/// What a checked pair holds.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelShape {
    pub layers: usize,
    pub blobs: usize,
    /// The bin's length as the layers read it; `None` when a layer's reads are not known
    /// here (then the bin is only checked up to that layer).
    pub weight_bytes: Option<u64>,
}

/// Checks `param` (the text) against `bin` (the weights). `registered` says whether this
/// NCNN build has a layer type.
pub fn check(
    param: &[u8],
    bin: &[u8],
    registered: &dyn Fn(&str) -> bool,
) -> Result<ModelShape, ModelFileError> {
    let layers = parse(param, registered)?;
    let blobs = layers.1;
    let weight_bytes = walk_weights(&layers.0, bin)?;
    Ok(ModelShape {
        layers: layers.0.len(),
        blobs,
        weight_bytes,
    })
}

/// The param file's words, each with its line: NCNN scans words regardless of lines.
struct Words<'a> {
    words: Vec<(usize, &'a str)>,
    at: usize,
    last_line: usize,
}

impl<'a> Words<'a> {
    fn new(text: &'a str) -> Self {
        Self {
            words: text
                .lines()
                .enumerate()
                .flat_map(|(i, l)| l.split_whitespace().map(move |w| (i + 1, w)))
                .collect(),
            at: 0,
            last_line: text.lines().count().max(1),
        }
    }

    fn peek(&self) -> Option<(usize, &'a str)> {
        self.words.get(self.at).copied()
    }

    fn advance(&mut self) {
        self.at += 1;
    }

    fn next(&mut self, what: &str) -> Result<(usize, &'a str), ModelFileError> {
        let w = self.peek().ok_or_else(|| {
            param_err(
                self.last_line,
                format!("the file ends where {what} should be (cut short?)"),
            )
        })?;
        self.advance();
        Ok(w)
    }
}

fn param_err(line: usize, message: impl Into<String>) -> ModelFileError {
    ModelFileError::Param {
        line,
        message: message.into(),
    }
}

fn parse(param: &[u8], registered: &dyn Fn(&str) -> bool) -> Result<(Vec<Layer>, usize), ModelFileError> {
    let text = std::str::from_utf8(param).map_err(|e| {
        let line = param[..e.valid_up_to()].iter().filter(|&&b| b == b'\n').count() + 1;
        param_err(line, "not text (invalid UTF-8)")
    })?;
    let mut words = Words::new(text);
    let (line, magic) = words.next("the magic number")?;
    if magic != MAGIC {
        return Err(param_err(
            line,
            format!(
                "not an NCNN param file: it starts with `{}`, not the magic {MAGIC}",
                short(magic)
            ),
        ));
    }
    let count = |words: &mut Words, what: &str, max: usize| -> Result<(usize, usize), ModelFileError> {
        let (line, w) = words.next(what)?;
        match w.parse::<usize>() {
            Ok(n) if n <= max => Ok((line, n)),
            _ => Err(param_err(
                line,
                format!("{what} `{}` is not a count from 0 to {max}", short(w)),
            )),
        }
    };
    let (line, layer_count) = count(&mut words, "the layer count", MAX_NET_COUNT)?;
    let (_, blob_count) = count(&mut words, "the blob count", MAX_NET_COUNT)?;
    if layer_count == 0 || blob_count == 0 {
        return Err(param_err(line, "a model needs at least one layer and one blob"));
    }
    let mut layers = Vec::with_capacity(layer_count.min(4096));
    let mut tops: HashSet<String> = HashSet::new();
    for i in 0..layer_count {
        let what = format!("layer {} of {layer_count}", i + 1);
        let (line, kind) = words.next(&what)?;
        if !registered(kind) {
            return Err(param_err(
                line,
                format!(
                    "layer type `{}` is not one this NCNN build has (a corrupt or foreign model)",
                    short(kind)
                ),
            ));
        }
        let (_, name) = words.next(&what)?;
        let (_, bottoms) = count(
            &mut words,
            &format!("the bottom count of `{}`", short(name)),
            1024,
        )?;
        let (_, top_count) = count(&mut words, &format!("the top count of `{}`", short(name)), 1024)?;
        for _ in 0..bottoms {
            let (line, b) = words.next(&format!("a bottom blob of `{}`", short(name)))?;
            if !tops.contains(b) {
                return Err(param_err(
                    line,
                    format!(
                        "layer `{}` reads blob `{}`, which no earlier layer writes",
                        short(name),
                        short(b)
                    ),
                ));
            }
        }
        for _ in 0..top_count {
            let (line, t) = words.next(&format!("a top blob of `{}`", short(name)))?;
            if tops.len() == blob_count {
                return Err(param_err(
                    line,
                    format!("more blobs than the {blob_count} declared"),
                ));
            }
            if !tops.insert(t.to_string()) {
                return Err(param_err(line, format!("blob `{}` is written twice", short(t))));
            }
        }
        let mut params = BTreeMap::new();
        while let Some((pline, w)) = words.peek() {
            let Some((id, value)) = w.split_once('=') else {
                break;
            };
            let Ok(id) = id.parse::<i32>() else { break };
            words.advance();
            let (key, value) = parse_value(id, value)
                .map_err(|m| param_err(pline, format!("layer `{}`: {m}", short(name))))?;
            if params.insert(key, value).is_some() {
                return Err(param_err(
                    pline,
                    format!("layer `{}`: parameter {key} given twice", short(name)),
                ));
            }
        }
        layers.push(Layer {
            kind: kind.to_string(),
            name: name.to_string(),
            line,
            params,
        });
    }
    if let Some((line, w)) = words.peek() {
        return Err(param_err(
            line,
            format!(
                "`{}` after the {layer_count} layers declared (the layer count is wrong)",
                short(w)
            ),
        ));
    }
    if tops.len() != blob_count {
        return Err(param_err(
            2,
            format!("{blob_count} blobs declared, the layers write {}", tops.len()),
        ));
    }
    Ok((layers, blob_count))
}

/// `id=value`: a number, or for `-23300-k` an array `n,v1,..,vn`.
fn parse_value(id: i32, value: &str) -> Result<(i32, Value), String> {
    let number = |s: &str| -> Result<Value, String> {
        let looks_float = s.contains(['.', 'e', 'E']);
        let v = if looks_float {
            s.parse::<f64>().map(Value::Float).map_err(|_| ())
        } else {
            s.parse::<i64>().map(Value::Int).map_err(|_| ())
        };
        match v {
            Ok(Value::Float(f)) if !f.is_finite() => Err(format!("`{}` is not a finite number", short(s))),
            Ok(Value::Int(i)) if i32::try_from(i).is_err() => {
                Err(format!("`{}` does not fit a 32-bit integer", short(s)))
            }
            Ok(v) => Ok(v),
            Err(()) => Err(format!("`{}` is not a number", short(s))),
        }
    };
    if id <= ARRAY_BASE {
        let key = ARRAY_BASE - id;
        if key >= MAX_PARAM_ID {
            return Err(format!("array parameter id {key} is not below {MAX_PARAM_ID}"));
        }
        let mut parts = value.split(',');
        let n = parts
            .next()
            .and_then(|n| n.parse::<usize>().ok())
            .ok_or_else(|| format!("array parameter {key} does not start with its length"))?;
        let items: Vec<&str> = parts.collect();
        if items.len() != n {
            return Err(format!(
                "array parameter {key} says {n} values and has {}",
                items.len()
            ));
        }
        let values = items
            .iter()
            .map(|s| match number(s)? {
                Value::Int(i) => Ok(i as f64),
                Value::Float(f) => Ok(f),
                Value::Array(_) => unreachable!("a number is not an array"),
            })
            .collect::<Result<Vec<f64>, String>>()?;
        return Ok((key, Value::Array(values)));
    }
    if !(0..MAX_PARAM_ID).contains(&id) {
        return Err(format!("parameter id {id} is not from 0 to {}", MAX_PARAM_ID - 1));
    }
    Ok((id, number(value)?))
}

/// How a layer reads the bin: `(elements, tagged)` per read, in order (`tagged`: NCNN's
/// type-0 load, a 4-byte storage tag first). `None` for a layer whose reads are not
/// known here.
fn reads(layer: &Layer) -> Result<Option<Vec<(i64, bool)>>, ModelFileError> {
    let l = layer;
    let int8 = |id: i32| -> Result<(), ModelFileError> {
        if l.get(id, 0)? != 0 {
            return Err(param_err(
                l.line,
                format!(
                    "layer `{}` is INT8-quantised; this NCNN build has no INT8",
                    l.name
                ),
            ));
        }
        Ok(())
    };
    let r = match l.kind.as_str() {
        "Convolution" | "ConvolutionDepthWise" | "Deconvolution" | "DeconvolutionDepthWise" => {
            int8(8)?;
            if l.get(19, 0)? != 0 {
                vec![]
            } else {
                let mut r = vec![(l.get(6, 0)?, true)];
                if l.get(5, 0)? != 0 {
                    r.push((l.get(0, 0)?, false));
                }
                r
            }
        }
        "InnerProduct" => {
            int8(8)?;
            let mut r = vec![(l.get(2, 0)?, true)];
            if l.get(1, 0)? != 0 {
                r.push((l.get(0, 0)?, false));
            }
            r
        }
        "MemoryData" => {
            let dims = [l.get(0, 0)?, l.get(1, 0)?, l.get(11, 0)?, l.get(2, 0)?];
            let n = dims
                .iter()
                .filter(|&&d| d != 0)
                .try_fold(1i64, |acc, &d| acc.checked_mul(d))
                .unwrap_or(-1);
            if dims.iter().all(|&d| d == 0) {
                vec![]
            } else {
                vec![(n, l.get(21, 1)? == 0)]
            }
        }
        "Scale" => {
            let n = l.get(0, 0)?;
            match (n, l.get(1, 0)? != 0) {
                (-233, _) => vec![],
                (n, true) => vec![(n, false), (n, false)],
                (n, false) => vec![(n, false)],
            }
        }
        "Bias" => vec![(l.get(0, 0)?, false)],
        "Padding" => match l.get(6, 0)? {
            0 => vec![],
            n => vec![(n, false)],
        },
        "Reshape" => {
            // NCNN takes -233 (absent), -1 (inferred), 0 (the input's) or a size, and makes
            // a Mat of any other negative size, which its copy then reads with a negative
            // length (fuzz/regressions/model_load: `0=-2` crashed the detector's warm-up).
            for id in [0, 1, 11, 2] {
                let d = l.get(id, -233)?;
                if d < -1 && d != -233 {
                    return Err(param_err(
                        l.line,
                        format!(
                            "layer `{}`: reshape to {d} along parameter {id} is no size",
                            l.name
                        ),
                    ));
                }
            }
            vec![]
        }
        "Input" | "Pooling" | "Swish" | "Sigmoid" | "ReLU" | "Split" | "Concat" | "Slice" | "Crop"
        | "Interp" | "Permute" | "Flatten" | "Softmax" | "BinaryOp" | "UnaryOp" | "Eltwise" | "Noop"
        | "Cast" | "Packing" => vec![],
        _ => return Ok(None),
    };
    Ok(Some(r))
}

/// NCNN's storage tags of a type-0 load (`modelbin.cpp`).
const TAG_FP16: u32 = 0x0130_6B47;
const TAG_BF16: u32 = 0x0134_8B83;
const TAG_INT8: u32 = 0x000D_4B38;
const TAG_FP32_RAW: u32 = 0x0002_C056;

fn align4(n: u64) -> u64 {
    n.div_ceil(4) * 4
}

/// Walks the bin as NCNN's `ModelBin` reads it; the length read, or `None` when a layer
/// whose reads are not known comes first (the bin is then checked up to it).
fn walk_weights(layers: &[Layer], bin: &[u8]) -> Result<Option<u64>, ModelFileError> {
    let len = bin.len() as u64;
    let mut at = 0u64;
    for layer in layers {
        let Some(reads) = reads(layer)? else {
            return Ok(None);
        };
        for (n, tagged) in reads {
            let err = |offset: u64, message: String| ModelFileError::Weights {
                layer: layer.name.clone(),
                offset,
                message,
            };
            if n <= 0 || n as u64 > len {
                return Err(param_err(
                    layer.line,
                    format!(
                        "layer `{}` declares {n} weights (the bin has {len} bytes)",
                        layer.name
                    ),
                ));
            }
            let n = n as u64;
            let start = at;
            let (data_at, bytes, floats) = if tagged {
                let tag_bytes = bin
                    .get(at as usize..at as usize + 4)
                    .ok_or_else(|| err(at, "the bin ends before this layer's weights (cut short?)".into()))?;
                let tag = u32::from_le_bytes(tag_bytes.try_into().expect("four bytes"));
                at += 4;
                match tag {
                    TAG_FP16 | TAG_BF16 => (at, align4(n * 2), Storage::Half(tag == TAG_BF16)),
                    TAG_INT8 => (at, align4(n), Storage::Bytes),
                    TAG_FP32_RAW | 0 => (at, n * 4, Storage::F32),
                    _ => {
                        // A nonzero tag of no known kind is NCNN's 256-entry lookup table.
                        (at, 1024 + align4(n), Storage::Table)
                    }
                }
            } else {
                (at, n * 4, Storage::F32)
            };
            let end = data_at.checked_add(bytes).filter(|&e| e <= len).ok_or_else(|| {
                err(
                    start,
                    format!(
                        "{n} weights need {bytes} bytes, the bin has {} left (cut short, or another model's)",
                        len - data_at.min(len)
                    ),
                )
            })?;
            let data = &bin[data_at as usize..end as usize];
            if let Some(i) = floats.first_non_finite(data, n as usize) {
                return Err(err(
                    data_at + i as u64,
                    "a NaN or infinity among the weights (the file is corrupted)".into(),
                ));
            }
            at = end;
        }
    }
    if at != len {
        return Err(ModelFileError::Length(format!(
            "the bin is {len} bytes, the param's layers read {at} (another model's weights, or a damaged file)"
        )));
    }
    Ok(Some(at))
}

#[derive(Debug, Clone, Copy)]
enum Storage {
    F32,
    /// fp16, or bf16 when true.
    Half(bool),
    Bytes,
    Table,
}

impl Storage {
    /// The byte offset (in `data`) of the first stored float that is not finite.
    fn first_non_finite(self, data: &[u8], n: usize) -> Option<usize> {
        match self {
            Storage::F32 => data
                .chunks_exact(4)
                .position(|c| !f32::from_le_bytes(c.try_into().expect("four bytes")).is_finite())
                .map(|i| i * 4),
            Storage::Half(bf16) => data[..n * 2]
                .chunks_exact(2)
                .position(|c| {
                    let h = u16::from_le_bytes([c[0], c[1]]);
                    if bf16 {
                        h & 0x7F80 == 0x7F80
                    } else {
                        h & 0x7C00 == 0x7C00
                    }
                })
                .map(|i| i * 2),
            Storage::Table => Storage::F32.first_non_finite(&data[..1024], 256),
            Storage::Bytes => None,
        }
    }
}

/// A word cut to a readable length for a message.
fn short(w: &str) -> String {
    const MAX: usize = 40;
    if w.chars().count() <= MAX {
        w.to_string()
    } else {
        format!("{}…", w.chars().take(MAX).collect::<String>())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn any(_: &str) -> bool {
        true
    }

    /// A two-layer model: an input and a 1x1 convolution of 2 -> 3 channels with bias.
    fn tiny() -> (String, Vec<u8>) {
        let param = "7767517\n2 2\nInput in0 0 1 in0\nConvolution conv 1 1 in0 out0 0=3 1=1 5=1 6=6\n";
        let mut bin = vec![0u8; 4];
        for v in 0..9 {
            bin.extend_from_slice(&(v as f32 * 0.1).to_le_bytes());
        }
        (param.to_string(), bin)
    }

    #[test]
    fn a_well_formed_pair_passes_with_its_shape() {
        let (p, b) = tiny();
        assert_eq!(
            check(p.as_bytes(), &b, &any).unwrap(),
            ModelShape {
                layers: 2,
                blobs: 2,
                weight_bytes: Some(40)
            }
        );
    }

    #[test]
    fn each_kind_of_damage_is_named() {
        let (p, b) = tiny();
        let err = |p: &str, b: &[u8]| check(p.as_bytes(), b, &any).unwrap_err().to_string();
        assert!(err("7767518\n", &b).contains("not the magic"));
        assert!(err(&p.replace("2 2", "3 2"), &b).contains("cut short"));
        assert!(err(&p.replace("2 2", "1 2"), &b).contains("after the 1 layers"));
        assert!(err(&p.replace("2 2", "2 3"), &b).contains("3 blobs declared"));
        assert!(err(&p.replace("1 1 in0 out0", "1 1 inX out0"), &b).contains("no earlier layer writes"));
        assert!(err(&p.replace("6=6", "6=6.5e999"), &b).contains("finite"));
        assert!(err(&p.replace("6=6", "40=6"), &b).contains("parameter id 40"));
        assert!(err(&p.replace("6=6", "6=60"), &b).contains("declares 60 weights"));
        assert!(err(&p.replace("6=6", "6=9"), &b).contains("need 12 bytes, the bin has 0 left"));
        assert!(
            err(&p.replace("6=6", "6=5"), &b).contains("the bin is 40 bytes, the param's layers read 36")
        );
        assert!(err(&p, &b[..20]).contains("cut short"));
        let mut nan = b.clone();
        nan[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
        assert_eq!(
            err(&p, &nan),
            "weights of layer `conv` at byte 8: a NaN or infinity among the weights (the file is corrupted)"
        );
        let unknown = check(p.as_bytes(), &b, &|t| t != "Convolution").unwrap_err();
        assert_eq!(
            unknown,
            param_err(
                4,
                "layer type `Convolution` is not one this NCNN build has (a corrupt or foreign model)"
            )
        );
        assert!(err(&p.replace("5=1", "5=1 8=1"), &b).contains("INT8"));
        assert!(err(&p.replace("0=3", "-23300=2,1"), &b).contains("says 2 values and has 1"));
        assert!(
            check(&[0xff, 0xfe], &b, &any)
                .unwrap_err()
                .to_string()
                .contains("not text")
        );
    }

    #[test]
    fn a_reshape_to_a_negative_size_is_refused_and_the_fuzzers_find_is_one() {
        let p = |dims: &str| format!("7767517\n2 2\nInput in0 0 1 in0\nReshape flat 1 1 in0 out0 {dims}\n");
        for good in ["0=-1 1=6", "0=8400 1=16 2=4", "0=0 1=-1", ""] {
            assert!(check(p(good).as_bytes(), &[], &any).is_ok(), "{good}");
        }
        for bad in ["0=-2 1=6", "1=-7", "11=-234"] {
            let e = check(p(bad).as_bytes(), &[], &any).unwrap_err().to_string();
            assert!(e.contains("is no size"), "{bad}: {e}");
        }
        // What the fuzzer found (fuzz/regressions/model_load), split as the target splits it.
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/model_load");
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let data = std::fs::read(entry.unwrap().path()).unwrap();
            let (param, _, bin) = sar_fuzz_inputs::model_parts(&data).unwrap();
            let e = check(param, bin, &any).unwrap_err().to_string();
            assert!(e.contains("is no size"), "{e}");
            seen += 1;
        }
        assert!(seen > 0, "no regression inputs in {}", dir.display());
    }

    #[test]
    fn a_layer_whose_reads_are_unknown_stops_the_length_check_there() {
        let p = "7767517\n2 2\nInput in0 0 1 in0\nGemm g 1 1 in0 out0 0=1\n";
        assert_eq!(check(p.as_bytes(), &[1, 2, 3], &any).unwrap().weight_bytes, None);
    }

    #[test]
    fn the_committed_models_pass_and_read_their_whole_bin() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        for dir in ["models/yolov8n-sar", "tests/fixtures/casualty_ncnn_model"] {
            let d = root.join(dir);
            let p = std::fs::read(d.join("model.ncnn.param")).unwrap();
            let b = std::fs::read(d.join("model.ncnn.bin")).unwrap();
            let shape = check(&p, &b, &any).unwrap_or_else(|e| panic!("{dir}: {e}"));
            assert_eq!(shape.weight_bytes, Some(b.len() as u64), "{dir}");
            assert!(
                shape.layers > 100 && shape.blobs > shape.layers,
                "{dir}: {shape:?}"
            );
        }
    }
}
