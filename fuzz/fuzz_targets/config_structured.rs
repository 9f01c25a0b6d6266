//! Structured TOML past the parser: the shipped `sar.toml` with values swapped, keys
//! dropped and added as the fuzzer's choices say, then loaded as at start. A config that
//! loads must give a scenario or a clear error, never a panic.
#![no_main]
use arbitrary::{Arbitrary, Unstructured};
use libfuzzer_sys::fuzz_target;
use toml::{Table, Value};

const SHIPPED: &str = include_str!("../../deploy/sar.toml");

#[derive(Arbitrary, Debug)]
enum Leaf {
    Int(i64),
    Float(f64),
    Bool(bool),
    Text(String),
    Ints(Vec<i32>),
    Floats(Vec<f32>),
    Texts(Vec<String>),
    Pairs(Vec<(f64, f64)>),
}

impl Leaf {
    fn value(self) -> Value {
        match self {
            Leaf::Int(i) => Value::Integer(i),
            Leaf::Float(f) => Value::Float(f),
            Leaf::Bool(b) => Value::Boolean(b),
            Leaf::Text(s) => Value::String(s),
            Leaf::Ints(v) => Value::Array(v.into_iter().map(|i| Value::Integer(i as i64)).collect()),
            Leaf::Floats(v) => Value::Array(v.into_iter().map(|f| Value::Float(f as f64)).collect()),
            Leaf::Texts(v) => Value::Array(v.into_iter().map(Value::String).collect()),
            Leaf::Pairs(v) => Value::Array(
                v.into_iter()
                    .map(|(a, b)| Value::Array(vec![Value::Float(a), Value::Float(b)]))
                    .collect(),
            ),
        }
    }
}

#[derive(Arbitrary, Debug)]
enum Edit {
    Replace { section: u8, key: u8, leaf: Leaf },
    Remove { section: u8, key: u8 },
    Add { section: u8, key: String, leaf: Leaf },
}

fn pick<'a>(table: &'a mut Table, section: u8) -> Option<&'a mut Table> {
    let n = table.len();
    if n == 0 {
        return None;
    }
    let name = table.keys().nth(section as usize % n)?.clone();
    table.get_mut(&name)?.as_table_mut()
}

fuzz_target!(|data: &[u8]| {
    let mut u = Unstructured::new(data);
    let Ok(edits) = Vec::<Edit>::arbitrary(&mut u) else {
        return;
    };
    // Parsed once: the edits, the config's own parse and its scenario are what is fuzzed.
    static DOC: std::sync::OnceLock<Table> = std::sync::OnceLock::new();
    let mut doc = DOC
        .get_or_init(|| SHIPPED.parse().expect("the shipped config parses"))
        .clone();
    for edit in edits.into_iter().take(16) {
        match edit {
            Edit::Replace { section, key, leaf } => {
                if let Some(t) = pick(&mut doc, section) {
                    if let Some(k) = t.keys().nth(key as usize % t.len().max(1)).cloned() {
                        t.insert(k, leaf.value());
                    }
                }
            }
            Edit::Remove { section, key } => {
                if let Some(t) = pick(&mut doc, section) {
                    if let Some(k) = t.keys().nth(key as usize % t.len().max(1)).cloned() {
                        t.remove(&k);
                    }
                }
            }
            Edit::Add { section, key, leaf } => {
                if let Some(t) = pick(&mut doc, section) {
                    t.insert(key, leaf.value());
                }
            }
        }
    }
    let Ok(text) = toml::to_string(&doc) else { return };
    if let Ok(cfg) = sar_interfaces::config::SarConfig::parse(&text, std::path::Path::new("fuzz.toml")) {
        let _ = cfg.scenario();
    }
});
