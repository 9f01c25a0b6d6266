//! `sar detect`: the service's detection path on image files, for users checking a model
//! of their own. Boxes are in pixels of the original image; `--json` prints one object.

use sar_inference::agreement::ImageBoxes;
use sar_interfaces::config::InferenceConfig;
use std::path::{Path, PathBuf};

pub fn detect(
    cfg: &InferenceConfig,
    model: Option<&Path>,
    images: &[PathBuf],
    json: bool,
) -> anyhow::Result<()> {
    let mut cfg = match model {
        Some(m) => cfg.clone().with_model(m.to_owned()),
        None => cfg.clone(),
    };
    // Every class is reported here, people or not: a user checks a model of their own
    // before naming its person classes in the config.
    cfg.person_classes.clear();
    let mut detector = sar_inference::load(&cfg)?;
    let mut results = Vec::new();
    for path in images {
        let img = sar_inference::image::load_rgb(path)?;
        let found = detector.detect(&img.pixels, img.width, img.height, img.width * 3)?;
        if !json {
            println!(
                "{}: {}x{}, {} detection(s) in {:.1} ms (pre {:.1}, forward {:.1}, post {:.1})",
                path.display(),
                img.width,
                img.height,
                found.detections.len(),
                (found.preprocess_us + found.forward_us + found.postprocess_us) / 1e3,
                found.preprocess_us / 1e3,
                found.forward_us / 1e3,
                found.postprocess_us / 1e3
            );
            for d in &found.detections {
                println!(
                    "  {:<16} {:.2}  [{:.0}, {:.0}, {:.0}, {:.0}]",
                    detector.class_name(d.class_id),
                    d.score,
                    d.x1,
                    d.y1,
                    d.x2,
                    d.y2
                );
            }
        }
        results.push(ImageBoxes {
            path: path.display().to_string(),
            detections: detector.labelled(&found.detections),
        });
    }
    if json {
        println!("{}", serde_json::json!({ "images": results }));
    }
    Ok(())
}
