//! `sar dataset`: writes rendered frames with YOLO labels (see `sar_eval::dataset`) or
//! test-pattern negatives, for training and evaluating the detector.

use sar_interfaces::config::SarConfig;
use std::path::Path;

/// What to write; the fields are the command line's.
pub struct DatasetArgs<'a> {
    pub out: &'a Path,
    pub n: usize,
    pub seed: u64,
    pub world_seed: Option<u64>,
    pub crop: Option<u32>,
    pub varied: bool,
    pub pattern: Option<usize>,
}

pub fn run(config: Option<&Path>, a: &DatasetArgs) -> anyhow::Result<()> {
    let c = SarConfig::load_or_default(config)?;
    if let Some(count) = a.pattern {
        let images =
            sar_eval::dataset::export_pattern(a.out, count, c.camera.width, c.camera.height, a.seed)?;
        println!(
            "wrote {images} test-pattern images (no labels) to {}",
            a.out.display()
        );
        return Ok(());
    }
    let mut scenario = c.scenario().map_err(anyhow::Error::msg)?;
    if let Some(w) = a.world_seed {
        scenario.seed = w;
    }
    let spec = sar_eval::dataset::DatasetSpec {
        n: a.n,
        width: c.camera.width,
        height: c.camera.height,
        seed: a.seed,
        crop: a.crop,
        varied: a.varied,
    };
    let (images, labels) = sar_eval::dataset::export(&scenario, a.out, &spec)?;
    println!(
        "wrote {images} images with {labels} labels to {}",
        a.out.display()
    );
    Ok(())
}
