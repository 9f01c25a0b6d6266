//! `sar-rerun FILE.mcap [-o run.rrd]` (also `sar rerun`): a recording as a Rerun file,
//! with progress and a short summary. A damaged recording is converted up to the damage.

use anyhow::Context;
use clap::Parser;
use std::io::Write;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "sar-rerun",
    about = "Converts a recording (MCAP) to a Rerun file (.rrd)"
)]
struct Args {
    file: PathBuf,
    /// Where to write (default: beside the recording, `.rrd` for `.mcap`).
    #[arg(short, long)]
    output: Option<PathBuf>,
}

fn main() {
    sar_interfaces::logging::run_service("rerun", || run(Args::parse()));
}

fn run(args: Args) -> anyhow::Result<()> {
    let output = args.output.unwrap_or_else(|| args.file.with_extension("rrd"));
    let bytes = std::fs::read(&args.file).with_context(|| format!("reading {}", args.file.display()))?;
    let (messages, damage) = sar_recorder::read::messages(&bytes);
    if let Some(why) = &damage {
        eprintln!(
            "sar rerun: {} is damaged; converting the {} messages before: {why}",
            args.file.display(),
            messages.len()
        );
    }
    let metadata = sar_recorder::read::metadata(&bytes);
    let mission = metadata.get("mission_id").cloned().unwrap_or_default();
    let rec = re_sdk::RecordingStreamBuilder::new("sar")
        .recording_name(format!(
            "{} {mission}",
            metadata.get("scenario").cloned().unwrap_or_default()
        ))
        .save(&output)
        .with_context(|| format!("creating {}", output.display()))?;
    let mut shown = -1i64;
    let converted = sar_rerun::convert(&messages, &metadata, &rec, |f| {
        let pct = (f * 100.0) as i64;
        if pct / 10 != shown / 10 {
            shown = pct;
            eprint!("\rsar rerun: {pct:3} %");
            let _ = std::io::stderr().flush();
        }
    })?;
    eprintln!();
    rec.flush_blocking()?;
    drop(rec);
    let size = std::fs::metadata(&output).map(|m| m.len()).unwrap_or(0);
    println!(
        "rerun: {} ({:.1} MB, {:.0} s of mission time, {} entities, {} log calls{}); open it with `rerun {}`",
        output.display(),
        size as f64 / 1e6,
        converted.span_s,
        converted.logged.len(),
        converted.logged.values().sum::<u64>(),
        if converted.skipped > 0 {
            format!(", {} unreadable messages skipped", converted.skipped)
        } else {
            String::new()
        },
        output.display()
    );
    Ok(())
}
