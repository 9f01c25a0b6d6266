//! Which model to load and how to read it: the param/bin pair, blob names, input size
//! and class names, from `[inference]` and the export's `metadata.yaml` (config wins).
//! Every missing or inconsistent piece is refused here with the field and path named.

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
    pub imgsz: u32,
    pub class_names: Vec<String>,
}

/// The part of Ultralytics' `metadata.yaml` we read.
#[derive(Debug, Deserialize)]
struct Metadata {
    imgsz: Option<Vec<u32>>,
    names: Option<BTreeMap<u32, String>>,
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
    #[error("inference.imgsz: the metadata says {0:?}; only square inputs are supported")]
    NotSquare(Vec<u32>),
}

impl ModelSpec {
    /// Resolves the config against the files on disk.
    pub fn resolve(cfg: &InferenceConfig) -> Result<ModelSpec, ModelError> {
        let param = cfg.model.clone();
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
            Some(
                serde_yaml_ng::from_str::<Metadata>(&text).map_err(|e| ModelError::Metadata {
                    path: meta_path.clone(),
                    message: e.to_string(),
                })?,
            )
        } else if cfg.metadata.is_some() {
            return Err(ModelError::Metadata {
                path: meta_path,
                message: "no such file".into(),
            });
        } else {
            None
        };
        let imgsz = match (cfg.imgsz, meta.as_ref().and_then(|m| m.imgsz.clone())) {
            (Some(s), _) => s,
            (None, Some(v)) if v.len() == 2 && v[0] == v[1] => v[0],
            (None, Some(v)) if v.len() == 1 => v[0],
            (None, Some(v)) => return Err(ModelError::NotSquare(v)),
            (None, None) => 640,
        };
        // The same range as `[inference] imgsz`, wherever the size came from.
        check_imgsz(imgsz).map_err(|message| ModelError::Metadata {
            path: meta_path.clone(),
            message: format!("imgsz {message}"),
        })?;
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
        Ok(ModelSpec {
            param,
            weights,
            input_blob: cfg.input_blob.clone(),
            output_blob: cfg.output_blob.clone(),
            imgsz,
            class_names,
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
        assert_eq!(spec.imgsz, 320);
        assert_eq!(spec.class_names, ["person_lying", "person_standing"]);
        assert_eq!(spec.weights, dir.join("model.ncnn.bin"));
        // The config wins over the metadata.
        let spec = ModelSpec::resolve(&InferenceConfig {
            imgsz: Some(416),
            class_names: Some(vec!["victim".into()]),
            ..cfg(&dir)
        })
        .unwrap();
        assert_eq!((spec.imgsz, spec.class_names.len()), (416, 1));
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
        std::fs::write(dir.join("metadata.yaml"), "imgsz: [320, 256]\nnames: {0: a}\n").unwrap();
        let e = ModelSpec::resolve(&cfg(&dir)).unwrap_err().to_string();
        assert!(e.contains("square"), "{e}");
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
