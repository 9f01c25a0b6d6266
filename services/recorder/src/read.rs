//! Reading a recording back, whole or cut short: every message up to the first damage,
//! counted per channel (`sar record info`), and rewritten whole (`sar record recover`).
//!
//! Invariant: a damaged file is never an error by itself: what precedes the damage is
//! returned, and the damage is described beside it.

use anyhow::Context;
use mcap::read::{MessageStream, Options};
use mcap::records::Record;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::Path;

/// One channel's share of a recording.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChannelSummary {
    pub topic: String,
    pub schema: String,
    pub message_encoding: String,
    pub messages: u64,
    pub bytes: u64,
    pub first_ns: u64,
    pub last_ns: u64,
}

/// What a file holds, as far as it could be read.
#[derive(Debug, Clone, Default)]
pub struct Scan {
    pub channels: BTreeMap<u16, ChannelSummary>,
    pub messages: u64,
    /// The `sar` metadata record (format version, configuration, scenario).
    pub metadata: BTreeMap<String, String>,
    /// The file ends with its summary and closing magic (it was closed cleanly).
    pub complete: bool,
    /// Why reading stopped early, if it did.
    pub damage: Option<String>,
    pub file_bytes: u64,
}

impl Scan {
    pub fn first_ns(&self) -> Option<u64> {
        self.channels.values().map(|c| c.first_ns).min()
    }

    pub fn last_ns(&self) -> Option<u64> {
        self.channels.values().map(|c| c.last_ns).max()
    }

    /// The messages of `topic`.
    pub fn count(&self, topic: &str) -> u64 {
        self.channels
            .values()
            .filter(|c| c.topic == topic)
            .map(|c| c.messages)
            .sum()
    }
}

/// Every message of `bytes` in file order, up to the first damage, and the damage.
pub fn messages(bytes: &[u8]) -> (Vec<mcap::Message<'static>>, Option<String>) {
    let mut out = Vec::new();
    let stream = match MessageStream::new_with_options(bytes, Options::IgnoreEndMagic.into()) {
        Ok(s) => s,
        Err(e) => return (out, Some(format!("not an MCAP file: {e}"))),
    };
    for m in stream {
        match m {
            Ok(m) => out.push(m),
            Err(e) => return (out, Some(damage(e))),
        }
    }
    (out, None)
}

fn damage(e: mcap::McapError) -> String {
    match e {
        mcap::McapError::UnexpectedEof => {
            "the file ends inside a record (cut short: a crash or a power cut)".into()
        }
        e => e.to_string(),
    }
}

/// The metadata records of `bytes` (read linearly, so a cut file has them too).
fn metadata(bytes: &[u8]) -> BTreeMap<String, String> {
    let Ok(reader) = mcap::read::LinearReader::new_with_options(bytes, Options::IgnoreEndMagic.into()) else {
        return BTreeMap::new();
    };
    for r in reader {
        match r {
            Ok(Record::Metadata(m)) if m.name == "sar" => return m.metadata,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    BTreeMap::new()
}

/// Reads `bytes` as far as it goes.
pub fn scan(bytes: &[u8]) -> Scan {
    let (messages, damage) = messages(bytes);
    let mut s = Scan {
        metadata: metadata(bytes),
        damage,
        file_bytes: bytes.len() as u64,
        complete: mcap::read::footer(bytes).is_ok() && bytes.ends_with(mcap::MAGIC),
        ..Default::default()
    };
    for m in &messages {
        let c = s.channels.entry(m.channel.id).or_insert_with(|| ChannelSummary {
            topic: m.channel.topic.clone(),
            schema: m
                .channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            message_encoding: m.channel.message_encoding.clone(),
            first_ns: m.log_time,
            ..Default::default()
        });
        c.messages += 1;
        c.bytes += m.data.len() as u64;
        c.first_ns = c.first_ns.min(m.log_time);
        c.last_ns = c.last_ns.max(m.log_time);
        s.messages += 1;
    }
    s
}

/// Reads `path` (whole into memory: recordings rotate at `rotate_mb`).
pub fn scan_file(path: &Path) -> anyhow::Result<Scan> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(scan(&bytes))
}

/// Writes what `input` holds up to its damage to `output` as a whole, indexed MCAP file
/// (schemas, channels, messages and metadata as recorded). Returns the messages written.
pub fn recover(input: &Path, output: &Path) -> anyhow::Result<(u64, Option<String>)> {
    let bytes = std::fs::read(input).with_context(|| format!("reading {}", input.display()))?;
    let (messages, damage) = messages(&bytes);
    let file = std::fs::File::create(output).with_context(|| format!("creating {}", output.display()))?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("sar")
        .create(std::io::BufWriter::new(file))?;
    let meta = metadata(&bytes);
    if !meta.is_empty() {
        w.write_metadata(&mcap::records::Metadata {
            name: "sar".into(),
            metadata: meta,
        })?;
    }
    for m in &messages {
        w.write(&mcap::Message {
            channel: m.channel.clone(),
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
            data: Cow::Borrowed(&m.data),
        })?;
    }
    w.finish()?;
    Ok((messages.len() as u64, damage))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Recording, RunInfo, temporary_path};

    #[test]
    fn what_was_flushed_survives_a_cut_and_a_closed_file_is_complete() {
        let dir = std::env::temp_dir().join(format!("sar-recorder-unit-{}", std::process::id()));
        let path = dir.join("run.mcap");
        let mut rec = Recording::create(&path, &RunInfo::default(), 100).unwrap();
        for i in 0..50u64 {
            let t = i * 10_000_000; // 10 ms apart: a flush every 10 messages
            rec.message("t/v1", "sar::Test.v1", t, t, &i).unwrap();
            rec.flush_if_due(t).unwrap();
        }
        // Before closing: the .tmp holds every flushed message (all but the open chunk).
        let partial = scan_file(&temporary_path(&path)).unwrap();
        assert!(!partial.complete);
        assert!((40..50).contains(&partial.messages), "{}", partial.messages);
        let closed = rec.close().unwrap();
        let whole = scan_file(&closed).unwrap();
        assert!(whole.complete && whole.damage.is_none());
        assert_eq!(whole.count("t/v1"), 50);
        assert_eq!(whole.metadata["format_version"], "1");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
