//! `sar record info|recover`: what a recording holds, and a whole copy of one cut short.

use anyhow::Context;
use sar_recorder::read::{Scan, recover as recover_file, scan_file};
use std::path::{Path, PathBuf};

fn seconds(ns: u64) -> f64 {
    ns as f64 / 1e9
}

fn print_scan(path: &Path, s: &Scan) {
    println!(
        "{}: {:.1} MB, {} messages",
        path.display(),
        s.file_bytes as f64 / 1e6,
        s.messages
    );
    if let Some(v) = s.metadata.get("format_version") {
        let scenario = s.metadata.get("scenario").map(String::as_str).unwrap_or("?");
        let mission = s.metadata.get("mission_id").map(String::as_str).unwrap_or("?");
        println!("  sar recording format {v}, scenario {scenario}, mission {mission}");
    }
    if let (Some(a), Some(b)) = (s.first_ns(), s.last_ns()) {
        println!(
            "  mission time {:.2} s to {:.2} s ({:.1} s)",
            seconds(a),
            seconds(b),
            seconds(b - a)
        );
    }
    println!(
        "  {:<34} {:<30} {:>8} {:>10}",
        "channel", "schema", "messages", "kB"
    );
    for c in s.channels.values() {
        println!(
            "  {:<34} {:<30} {:>8} {:>10.1}",
            c.topic,
            c.schema,
            c.messages,
            c.bytes as f64 / 1e3
        );
    }
    match (&s.damage, s.complete) {
        (None, true) => println!("  complete: closed cleanly, with summary and index"),
        (None, false) => {
            println!("  not closed (no summary): every message was read; `sar record recover` indexes it")
        }
        (Some(why), _) => println!(
            "  DAMAGED: read up to the damage ({} messages recovered): {why}; `sar record recover` writes a clean copy",
            s.messages
        ),
    }
}

pub fn info(path: &Path, json: bool) -> anyhow::Result<()> {
    let s = scan_file(path)?;
    if json {
        let channels: Vec<_> = s
            .channels
            .values()
            .map(|c| {
                serde_json::json!({
                    "topic": c.topic, "schema": c.schema, "encoding": c.message_encoding,
                    "messages": c.messages, "bytes": c.bytes, "first_ns": c.first_ns, "last_ns": c.last_ns,
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({
                "file": path, "bytes": s.file_bytes, "messages": s.messages, "complete": s.complete,
                "damage": s.damage, "channels": channels,
                "format_version": s.metadata.get("format_version"),
            })
        );
    } else {
        print_scan(path, &s);
    }
    Ok(())
}

fn default_output(path: &Path) -> PathBuf {
    let name = path.display().to_string();
    match name.strip_suffix(".tmp") {
        Some(base) if !Path::new(base).exists() => PathBuf::from(base),
        _ => PathBuf::from(format!(
            "{}.recovered.mcap",
            name.trim_end_matches(".tmp").trim_end_matches(".mcap")
        )),
    }
}

pub fn recover(path: &Path, output: Option<PathBuf>) -> anyhow::Result<()> {
    let out = output.unwrap_or_else(|| default_output(path));
    anyhow::ensure!(
        out != path,
        "the clean copy would overwrite {}: give --output",
        path.display()
    );
    let (n, damage) = recover_file(path, &out).with_context(|| format!("recovering {}", path.display()))?;
    match damage {
        Some(why) => println!(
            "{}: {n} messages recovered up to the damage ({why})",
            out.display()
        ),
        None => println!("{}: all {n} messages, now indexed", out.display()),
    }
    print_scan(&out, &scan_file(&out)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clean_copy_takes_the_name_the_file_would_have_had() {
        let dir = std::env::temp_dir().join(format!("sar-record-name-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let tmp = dir.join("run.mcap.tmp");
        assert_eq!(default_output(&tmp), dir.join("run.mcap"));
        std::fs::write(dir.join("run.mcap"), b"x").unwrap();
        assert_eq!(default_output(&tmp), dir.join("run.recovered.mcap"));
        assert_eq!(default_output(&dir.join("a.mcap")), dir.join("a.recovered.mcap"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
