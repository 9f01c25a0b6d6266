//! `sar dataset`: writes rendered frames with YOLO labels (see `sar_eval::dataset`) or
//! test-pattern negatives, for training and evaluating the detector.

use sar_interfaces::config::SarConfig;
use std::path::{Path, PathBuf};

/// What to write: `sar dataset`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct DatasetArgs {
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 200)]
    pub n: usize,
    /// Seed of the poses.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Render another world (terrain, victims) than the scenario's by replacing its
    /// seed: held-out evaluation sets use worlds the detector was not trained on.
    #[arg(long)]
    pub world_seed: Option<u64>,
    /// Write `N x N` tiles of the frames at full resolution instead of whole frames.
    #[arg(long, value_name = "N")]
    pub crop: Option<u32>,
    /// Vary the look (palette, sun, clothes), the pose and the camera (exposure,
    /// noise, blur) per image: for training sets.
    #[arg(long)]
    pub varied: bool,
    /// Write N frames of the test pattern with empty labels instead (negatives).
    #[arg(long, value_name = "N", conflicts_with_all = ["crop", "varied", "world_seed"])]
    pub pattern: Option<usize>,
}

pub fn run(config: Option<&Path>, a: &DatasetArgs) -> anyhow::Result<()> {
    let c = SarConfig::load_or_default(config)?;
    if let Some(count) = a.pattern {
        let images =
            sar_eval::dataset::export_pattern(&a.out, count, c.camera.width, c.camera.height, a.seed)?;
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
    let (images, labels) = sar_eval::dataset::export(&scenario, &a.out, &spec)?;
    println!(
        "wrote {images} images with {labels} labels to {}",
        a.out.display()
    );
    Ok(())
}
