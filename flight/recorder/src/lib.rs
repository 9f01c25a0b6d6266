//! The recorder's logic: bus messages and camera frames into MCAP, and the reading back of
//! a recording (whole, or cut short by a crash) for `sar record info|recover` and replay.
//!
//! Invariant: what has been flushed stays readable. Messages go into zstd chunks that are
//! closed and flushed at least every `flush_ms` of mission time, so a file cut anywhere
//! (SIGKILL, power cut) reads up to its last closed chunk; a file being written is named
//! `….mcap.tmp` and renamed only once its summary and index are written.
//!
//! `mcap` (the format's reference Rust crate) does the framing, chunking and indexes;
//! `foxglove` gives Foxglove's well-known schemas (protobuf) so the camera, detections,
//! position and log display in Foxglove and Lichtblick without a plug-in; `schemars`
//! generates the JSON Schema of each bus message from its Rust type.

pub mod foxglove_view;
pub mod read;

use anyhow::Context;
use schemars::JsonSchema;
use serde::Serialize;
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// The `sar` metadata record's format version, and the oldest version a reader of this
/// one understands.
pub const FORMAT_VERSION: u32 = 1;
pub const OLDEST_READABLE: u32 = 1;

/// Metadata written at the start of every file: what produced the run.
#[derive(Debug, Clone, Default)]
pub struct RunInfo {
    pub mission_id: String,
    pub scenario_name: String,
    /// The TOML text of the configuration and the scenario, as loaded.
    pub config_toml: String,
    pub scenario_toml: String,
    pub git_revision: String,
}

impl RunInfo {
    fn metadata(&self) -> BTreeMap<String, String> {
        BTreeMap::from([
            ("format_version".into(), FORMAT_VERSION.to_string()),
            ("oldest_readable_version".into(), OLDEST_READABLE.to_string()),
            ("mission_id".into(), self.mission_id.clone()),
            ("scenario".into(), self.scenario_name.clone()),
            ("config_toml".into(), self.config_toml.clone()),
            ("scenario_toml".into(), self.scenario_toml.clone()),
            ("git_revision".into(), self.git_revision.clone()),
        ])
    }
}

/// The `….mcap.tmp` name a file has while it is written.
pub fn temporary_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".tmp");
    PathBuf::from(name)
}

/// One MCAP file being written.
pub struct Recording {
    writer: mcap::Writer<BufWriter<File>>,
    /// The file itself, for its size (the writer owns the buffered handle).
    file: File,
    path: PathBuf,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    sequences: HashMap<u16, u32>,
    flush_ns: u64,
    last_flush_ns: Option<u64>,
    pub started_ns: Option<u64>,
    pub messages: u64,
}

impl Recording {
    /// Begins `path` (written as `path.tmp` until [`Recording::close`]).
    pub fn create(path: &Path, info: &RunInfo, flush_ms: u64) -> anyhow::Result<Self> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let tmp = temporary_path(path);
        let file = File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let size_handle = file.try_clone()?;
        // zstd over lz4: the JSON messages compress about twice as well, and at the
        // recorder's rate (tens of kB/s) its CPU cost is small; JPEG frames gain little
        // from either.
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("sar")
            .library(concat!("sar-recorder ", env!("CARGO_PKG_VERSION")))
            // Chunks close on time (`flush_ms`) far more often than on size.
            .chunk_size(Some(4 << 20))
            .create(BufWriter::new(file))?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "sar".into(),
            metadata: info.metadata(),
        })?;
        Ok(Self {
            writer,
            file: size_handle,
            path: path.to_owned(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequences: HashMap::new(),
            flush_ns: flush_ms * 1_000_000,
            last_flush_ns: None,
            started_ns: None,
            messages: 0,
        })
    }

    /// The name the file will have once closed.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes on disk so far (up to the last flush).
    pub fn bytes(&self) -> u64 {
        self.file.metadata().map(|m| m.len()).unwrap_or(0)
    }

    /// Adds the channel of `topic` (its schema too, once per schema name); callers look
    /// for an existing one first, which costs them nothing when there is.
    fn new_channel(
        &mut self,
        topic: &str,
        schema: (&str, &str, Cow<'_, [u8]>),
        message_encoding: &str,
    ) -> anyhow::Result<u16> {
        let (name, encoding, data) = schema;
        let schema_id = match self.schemas.get(name) {
            Some(id) => *id,
            None => {
                let id = self.writer.add_schema(name, encoding, &data)?;
                self.schemas.insert(name.to_owned(), id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    fn write(&mut self, channel_id: u16, log_ns: u64, publish_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        let sequence = self.sequences.entry(channel_id).or_default();
        *sequence += 1;
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: *sequence,
                log_time: log_ns,
                publish_time: publish_ns,
            },
            data,
        )?;
        self.messages += 1;
        self.started_ns.get_or_insert(log_ns);
        Ok(())
    }

    /// Records a bus message as JSON on the channel `topic`, its schema the JSON Schema of
    /// `T` named `type_name` (the bus's own type name, e.g. `sar::RoiArray.v1`).
    pub fn message<T: Serialize + JsonSchema>(
        &mut self,
        topic: &str,
        type_name: &str,
        log_ns: u64,
        publish_ns: u64,
        value: &T,
    ) -> anyhow::Result<()> {
        let id = match self.channels.get(topic) {
            Some(id) => *id,
            None => {
                let schema = serde_json::to_vec(&schemars::schema_for!(T))?;
                self.new_channel(topic, (type_name, "jsonschema", schema.into()), "json")?
            }
        };
        let json = serde_json::to_vec(value)?;
        self.write(id, log_ns, publish_ns, &json)
    }

    /// Records a message in one of Foxglove's well-known schemas (protobuf).
    pub fn foxglove<T: foxglove::Encode>(
        &mut self,
        topic: &str,
        log_ns: u64,
        value: &T,
    ) -> anyhow::Result<()> {
        let id = match self.channels.get(topic) {
            Some(id) => *id,
            None => {
                let schema = T::get_schema().context("a Foxglove schema")?;
                let encoding = T::get_message_encoding();
                self.new_channel(topic, (&schema.name, &schema.encoding, schema.data), &encoding)?
            }
        };
        let mut buf = Vec::with_capacity(value.encoded_len().unwrap_or(256));
        value
            .encode(&mut buf)
            .map_err(|e| anyhow::anyhow!("encoding for {topic}: {e}"))?;
        self.write(id, log_ns, log_ns, &buf)
    }

    /// Records raw bytes on a channel with no schema (raw frames).
    pub fn raw(
        &mut self,
        topic: &str,
        encoding: &str,
        log_ns: u64,
        publish_ns: u64,
        data: &[u8],
    ) -> anyhow::Result<()> {
        let id = match self.channels.get(topic) {
            Some(id) => *id,
            None => {
                let id = self.writer.add_channel(0, topic, encoding, &BTreeMap::new())?;
                self.channels.insert(topic.to_owned(), id);
                id
            }
        };
        self.write(id, log_ns, publish_ns, data)
    }

    /// Closes the open chunk and flushes it to the file when `flush_ms` has passed since
    /// the last time (mission clock); true when it did.
    pub fn flush_if_due(&mut self, now_ns: u64) -> anyhow::Result<bool> {
        let last = *self.last_flush_ns.get_or_insert(now_ns);
        if now_ns.saturating_sub(last) < self.flush_ns {
            return Ok(false);
        }
        self.writer.flush()?;
        self.last_flush_ns = Some(now_ns);
        Ok(true)
    }

    /// Writes the summary and index and gives the file its final name.
    pub fn close(mut self) -> anyhow::Result<PathBuf> {
        self.writer.finish()?;
        drop(self.writer);
        let tmp = temporary_path(&self.path);
        std::fs::rename(&tmp, &self.path)
            .with_context(|| format!("renaming {} to {}", tmp.display(), self.path.display()))?;
        Ok(self.path)
    }
}
