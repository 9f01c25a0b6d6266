//! Which model to load and how to read it: the param/bin pair (given as the export's
//! directory, as Ultralytics users pass it, or as the param file), blob names, input size,
//! class names and which of them are people, from `[inference]` and the export's
//! `metadata.yaml` (config wins). Every missing or inconsistent piece is refused here
//! with the field and path named.

use sar_interfaces::config::{InferenceConfig, check_imgsz};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Everything needed to load and run one export.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSpec {
    pub param: PathBuf,
    pub weights: PathBuf,
    pub input_blob: String,
    pub output_blob: String,
    /// Network input, px: square (`imgsz`) or, for an export made with
    /// `imgsz=[h, w]`, the rectangle its metadata gives.
    pub input_w: u32,
    pub input_h: u32,
    pub class_names: Vec<String>,
    /// The model's class id of each of `inference.person_classes`, in that order: the bus
    /// class id of a detection is its index here.
    pub person_class_ids: Vec<u32>,
}

impl ModelSpec {
    /// The bus class id of a model class: its index in `person_classes`, or `None` for a
    /// class that is not a person to look for.
    pub fn person_class(&self, model_class: u32) -> Option<u32> {
        self.person_class_ids
            .iter()
            .position(|&c| c == model_class)
            .map(|i| i as u32)
    }
}

/// The part of Ultralytics' `metadata.yaml` we read.
#[derive(Debug, Deserialize)]
pub struct Metadata {
    pub imgsz: Option<Vec<u32>>,
    pub names: Option<BTreeMap<u32, String>>,
}

impl Metadata {
    /// `metadata.yaml`'s text; the YAML error if it is not one.
    pub fn parse(text: &str) -> Result<Metadata, String> {
        serde_yaml_ng::from_str(text).map_err(|e| e.to_string())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(
        "inference.model: {0}: no such file (train one with tools/train-detector.sh, or point inference.model at a YOLOv8 NCNN export)"
    )]
    MissingParam(PathBuf),
    #[error("inference.weights: {0}: no such file (an NCNN export is a .param and a .bin)")]
    MissingWeights(PathBuf),
    #[error("inference.metadata: {path}: {message}")]
    Metadata { path: PathBuf, message: String },
    #[error("inference.class_names: none given and no metadata.yaml beside {0} to read them from")]
    NoClassNames(PathBuf),
    #[error("inference.metadata: imgsz {0:?}: give one size or [height, width]")]
    BadImgsz(Vec<u32>),
    #[error(
        "inference.model: {dir}: {found} (an NCNN export directory, as `yolo export format=ncnn` writes it, holds model.ncnn.param, model.ncnn.bin and metadata.yaml)"
    )]
    ExportDir { dir: PathBuf, found: String },
    #[error("inference.person_classes: `{name}` is not a class of {model} (its classes: {classes})")]
    UnknownClass {
        name: String,
        model: PathBuf,
        classes: String,
    },
}

/// The param file of an export given as its directory: `model.ncnn.param`, else the one
/// `.param` file there.
fn param_in_dir(dir: &Path) -> Result<PathBuf, ModelError> {
    let standard = dir.join("model.ncnn.param");
    if standard.is_file() {
        return Ok(standard);
    }
    let listing = std::fs::read_dir(dir).map_err(|e| ModelError::ExportDir {
        dir: dir.to_owned(),
        found: e.to_string(),
    })?;
    let mut params: Vec<PathBuf> = listing
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "param") && p.is_file())
        .collect();
    params.sort();
    match params.len() {
        1 => Ok(params.remove(0)),
        0 => Err(ModelError::ExportDir {
            dir: dir.to_owned(),
            found: "no .param file in it".into(),
        }),
        _ => Err(ModelError::ExportDir {
            dir: dir.to_owned(),
            found: format!(
                "{} .param files and no model.ncnn.param: name one ({})",
                params.len(),
                params
                    .iter()
                    .filter_map(|p| p.file_name())
                    .map(|n| n.to_string_lossy())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }),
    }
}

impl ModelSpec {
    /// Resolves the config against the files on disk.
    pub fn resolve(cfg: &InferenceConfig) -> Result<ModelSpec, ModelError> {
        let param = if cfg.model.is_dir() {
            param_in_dir(&cfg.model)?
        } else {
            cfg.model.clone()
        };
        if !param.is_file() {
            return Err(ModelError::MissingParam(param));
        }
        let dir = param.parent().unwrap_or(Path::new("."));
        let weights = cfg.weights.clone().unwrap_or_else(|| param.with_extension("bin"));
        if !weights.is_file() {
            return Err(ModelError::MissingWeights(weights));
        }
        let meta_path = cfg.metadata.clone().unwrap_or_else(|| dir.join("metadata.yaml"));
        let meta = if meta_path.is_file() {
            let text = std::fs::read_to_string(&meta_path).map_err(|e| ModelError::Metadata {
                path: meta_path.clone(),
                message: e.to_string(),
            })?;
            Some(Metadata::parse(&text).map_err(|message| ModelError::Metadata {
                path: meta_path.clone(),
                message,
            })?)
        } else if cfg.metadata.is_some() {
            return Err(ModelError::Metadata {
                path: meta_path,
                message: "no such file".into(),
            });
        } else {
            None
        };
        // Ultralytics writes imgsz as [height, width].
        let (input_w, input_h) = match (cfg.imgsz, meta.as_ref().and_then(|m| m.imgsz.clone())) {
            (Some(s), _) => (s, s),
            (None, Some(v)) if v.len() == 2 => (v[1], v[0]),
            (None, Some(v)) if v.len() == 1 => (v[0], v[0]),
            (None, Some(v)) => return Err(ModelError::BadImgsz(v)),
            (None, None) => (640, 640),
        };
        // The same range as `[inference] imgsz`, wherever the size came from.
        for side in [input_w, input_h] {
            check_imgsz(side).map_err(|message| ModelError::Metadata {
                path: meta_path.clone(),
                message: format!("imgsz {message}"),
            })?;
        }
        let class_names = match (&cfg.class_names, meta.as_ref().and_then(|m| m.names.clone())) {
            (Some(n), _) => n.clone(),
            (None, Some(names)) => {
                // Ids must run 0..n: the head has one row per id.
                let n: Vec<String> = names.values().cloned().collect();
                if names.keys().copied().ne(0..n.len() as u32) {
                    return Err(ModelError::Metadata {
                        path: meta_path,
                        message: format!(
                            "class ids {:?} do not run 0..{}",
                            names.keys().collect::<Vec<_>>(),
                            n.len()
                        ),
                    });
                }
                n
            }
            (None, None) => return Err(ModelError::NoClassNames(param)),
        };
        // None named (`sar detect`, which reports every class): all of them.
        let every: Vec<String>;
        let people = if cfg.person_classes.is_empty() {
            every = class_names.clone();
            &every
        } else {
            &cfg.person_classes
        };
        let person_class_ids = people
            .iter()
            .map(|name| {
                class_names
                    .iter()
                    .position(|c| c == name)
                    .map(|i| i as u32)
                    .ok_or_else(|| ModelError::UnknownClass {
                        name: name.clone(),
                        model: param.clone(),
                        classes: class_names.join(", "),
                    })
            })
            .collect::<Result<Vec<u32>, ModelError>>()?;
        Ok(ModelSpec {
            param,
            weights,
            input_blob: cfg.input_blob.clone(),
            output_blob: cfg.output_blob.clone(),
            input_w,
            input_h,
            class_names,
            person_class_ids,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn export_dir(tag: &str, metadata: Option<&str>) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("sar-model-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("model.ncnn.param"), "7767517\n").unwrap();
        std::fs::write(dir.join("model.ncnn.bin"), [0u8; 4]).unwrap();
        if let Some(m) = metadata {
            std::fs::write(dir.join("metadata.yaml"), m).unwrap();
        }
        dir
    }

    fn cfg(dir: &Path) -> InferenceConfig {
        InferenceConfig {
            model: dir.join("model.ncnn.param"),
            ..InferenceConfig::default()
        }
    }

    #[test]
    fn reads_size_and_names_from_ultralytics_metadata() {
        let dir = export_dir(
            "meta",
            Some(
                "description: x\nstride: 32\ntask: detect\nbatch: 1\nimgsz:\n- 320\n- 320\nnames:\n  0: person_lying\n  1: person_standing\nargs:\n  half: false\n",
            ),
        );
        let spec = ModelSpec::resolve(&cfg(&dir)).unwrap();
        assert_eq!((spec.input_w, spec.input_h), (320, 320));
        assert_eq!(spec.class_names, ["person_lying", "person_standing"]);
        assert_eq!(spec.weights, dir.join("model.ncnn.bin"));
        // The config wins over the metadata.
        let spec = ModelSpec::resolve(&InferenceConfig {
            imgsz: Some(416),
            class_names: Some(vec!["victim".into()]),
            person_classes: vec!["victim".into()],
            ..cfg(&dir)
        })
        .unwrap();
        assert_eq!(
            (spec.input_w, spec.input_h, spec.class_names.len()),
            (416, 416, 1)
        );
        // A rectangular export: Ultralytics' [height, width].
        std::fs::write(
            dir.join("metadata.yaml"),
            "imgsz: [480, 640]\nnames: {0: person_lying, 1: person_standing}\n",
        )
        .unwrap();
        let spec = ModelSpec::resolve(&cfg(&dir)).unwrap();
        assert_eq!((spec.input_w, spec.input_h), (640, 480));
    }

    #[test]
    fn an_export_directory_is_a_model_and_people_are_classes_by_name() {
        let dir = export_dir(
            "dir",
            Some("imgsz: [640, 640]\nnames:\n  0: vehicle\n  1: casualty\n  2: dog\n"),
        );
        let c = InferenceConfig {
            model: dir.clone(),
            person_classes: vec!["casualty".into()],
            ..InferenceConfig::default()
        };
        let spec = ModelSpec::resolve(&c).unwrap();
        assert_eq!(spec.param, dir.join("model.ncnn.param"));
        assert_eq!(spec.person_class_ids, [1]);
        assert_eq!(
            (spec.person_class(1), spec.person_class(0), spec.person_class(2)),
            (Some(0), None, None)
        );
        // The default names are not this model's: refused with its classes listed.
        let e = ModelSpec::resolve(&InferenceConfig {
            model: dir.clone(),
            ..InferenceConfig::default()
        })
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("inference.person_classes: `person_lying`") && e.contains("vehicle, casualty, dog"),
            "{e}"
        );
        // Another name for the param file is found when it is the only one.
        std::fs::rename(dir.join("model.ncnn.param"), dir.join("best.param")).unwrap();
        std::fs::rename(dir.join("model.ncnn.bin"), dir.join("best.bin")).unwrap();
        assert_eq!(ModelSpec::resolve(&c).unwrap().weights, dir.join("best.bin"));
        std::fs::write(dir.join("other.param"), "7767517\n").unwrap();
        let e = ModelSpec::resolve(&c).unwrap_err().to_string();
        assert!(
            e.contains("2 .param files") && e.contains("best.param, other.param"),
            "{e}"
        );
        let empty = export_dir("empty-dir", None);
        std::fs::remove_file(empty.join("model.ncnn.param")).unwrap();
        let e = ModelSpec::resolve(&InferenceConfig {
            model: empty,
            ..InferenceConfig::default()
        })
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("inference.model:") && e.contains("no .param file"),
            "{e}"
        );
    }

    #[test]
    fn missing_files_and_bad_metadata_are_named() {
        let dir = export_dir("missing", None);
        let mut c = cfg(&dir);
        c.model = dir.join("nope.param");
        let e = ModelSpec::resolve(&c).unwrap_err().to_string();
        assert!(
            e.starts_with("inference.model:") && e.contains("nope.param"),
            "{e}"
        );
        std::fs::remove_file(dir.join("model.ncnn.bin")).unwrap();
        let e = ModelSpec::resolve(&cfg(&dir)).unwrap_err().to_string();
        assert!(
            e.starts_with("inference.weights:") && e.contains("model.ncnn.bin"),
            "{e}"
        );
        std::fs::write(dir.join("model.ncnn.bin"), [0u8; 4]).unwrap();
        let e = ModelSpec::resolve(&cfg(&dir)).unwrap_err().to_string();
        assert!(e.starts_with("inference.class_names:"), "{e}");
        std::fs::write(dir.join("metadata.yaml"), "imgsz: [320, 256, 3]\nnames: {0: a}\n").unwrap();
        let e = ModelSpec::resolve(&cfg(&dir)).unwrap_err().to_string();
        assert!(e.contains("[height, width]"), "{e}");
        for bad in ["[0, 0]", "[300, 300]", "[100000]", "[31, 31]"] {
            std::fs::write(
                dir.join("metadata.yaml"),
                format!("imgsz: {bad}\nnames: {{0: a}}\n"),
            )
            .unwrap();
            let e = ModelSpec::resolve(&cfg(&dir)).unwrap_err().to_string();
            assert!(
                e.starts_with("inference.metadata:") && e.contains("imgsz") && e.contains("multiple of 32"),
                "imgsz {bad}: {e}"
            );
        }
        std::fs::write(dir.join("metadata.yaml"), "names: {0: a, 2: b}\n").unwrap();
        let e = ModelSpec::resolve(&cfg(&dir)).unwrap_err().to_string();
        assert!(e.contains("do not run 0..2"), "{e}");
        std::fs::write(dir.join("metadata.yaml"), "names: [unclosed\n").unwrap();
        let e = ModelSpec::resolve(&cfg(&dir)).unwrap_err().to_string();
        assert!(
            e.starts_with("inference.metadata:") && e.contains("metadata.yaml"),
            "{e}"
        );
    }
}
