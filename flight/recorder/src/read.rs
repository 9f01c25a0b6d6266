//! Reading a recording back, whole or cut short: every message up to the first damage,
//! counted per channel (`sar record info`), and rewritten whole (`sar record recover`).
//!
//! Invariant: a damaged file is never an error by itself: what precedes the damage is
//! returned, and the damage is described beside it.

use crate::foxglove_view::{CAMERA_JPEG, CAMERA_RAW};
use anyhow::Context;
use mcap::records::Record;
use sar_interfaces::messages::{FrameHeader, PixelFormat};
use sar_interfaces::topics;
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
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

/// The longest record (or chunk, compressed or not) a recording may hold: the recorder
/// writes 4 MiB chunks. The reader allocates what a record's header says before reading
/// it, so a damaged header would otherwise ask for exabytes and abort the process.
pub const MAX_RECORD_BYTES: usize = 256 << 20;

/// Whether the length-prefixed fields of a Schema, Channel or Metadata record fit in it
/// (the MCAP specification's layouts). The mcap crate allocates what a string's or map's
/// prefix says before reading it, so a damaged prefix would ask for up to 4 GiB.
fn fields_fit(opcode: u8, body: &[u8]) -> bool {
    use mcap::records::op;
    let fits = |f: &mut Fields| -> Option<()> {
        match opcode {
            // id: u16, name, encoding, data.
            op::SCHEMA => {
                f.skip(2)?;
                f.prefixed()?;
                f.prefixed()?;
                f.prefixed()
            }
            // id: u16, schema id: u16, topic, message encoding, metadata.
            op::CHANNEL => {
                f.skip(4)?;
                f.prefixed()?;
                f.prefixed()?;
                f.map()
            }
            // name, metadata.
            op::METADATA => {
                f.prefixed()?;
                f.map()
            }
            _ => Some(()),
        }
    };
    fits(&mut Fields { body, at: 0 }).is_some()
}

/// A cursor over a record's body that never moves past its end: each step is `None` where
/// the field would not fit.
struct Fields<'a> {
    body: &'a [u8],
    at: usize,
}

impl Fields<'_> {
    /// Where `n` more bytes would end, if they fit.
    fn end_after(&self, n: usize) -> Option<usize> {
        self.at.checked_add(n).filter(|&end| end <= self.body.len())
    }

    fn skip(&mut self, n: usize) -> Option<()> {
        self.at = self.end_after(n)?;
        Some(())
    }

    fn length(&mut self) -> Option<usize> {
        let bytes: [u8; 4] = self.body[self.at..self.end_after(4)?].try_into().ok()?;
        self.at += 4;
        Some(u32::from_le_bytes(bytes) as usize)
    }

    /// A string or byte array: its u32 length, then its bytes.
    fn prefixed(&mut self) -> Option<()> {
        let n = self.length()?;
        self.skip(n)
    }

    /// A map of strings: its u32 length in bytes, then key and value pairs that end there.
    fn map(&mut self) -> Option<()> {
        let n = self.length()?;
        let end = self.end_after(n)?;
        while self.at < end {
            self.prefixed()?;
            self.prefixed()?;
        }
        (self.at == end).then_some(())
    }
}

/// Reads `bytes` record by record (chunks unpacked), handing each record we use to `take`;
/// the damage that stopped it, if any. Every record is length-checked against
/// [`MAX_RECORD_BYTES`] and its fields against the record before the mcap crate parses it.
fn each_record(
    bytes: &[u8],
    mut take: impl FnMut(Record<'_>) -> Result<(), mcap::McapError>,
) -> Option<String> {
    use mcap::records::op;
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    if !bytes.starts_with(mcap::MAGIC) {
        return Some("not an MCAP file: no MCAP magic at its start".into());
    }
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_record_length_limit(MAX_RECORD_BYTES),
    );
    let mut rest = bytes;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                if opcode == op::DATA_END {
                    return None;
                }
                if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA) {
                    continue;
                }
                if !fields_fit(opcode, data) {
                    return Some(format!(
                        "a record (opcode {opcode:02x}) holds a field longer than the record (the file is damaged from there)"
                    ));
                }
                if let Err(e) = mcap::parse_record(opcode, data).and_then(&mut take) {
                    return Some(damage(e));
                }
            }
            Err(e) => return Some(damage(e)),
        }
    }
    None
}

/// Every message of `bytes` in file order, up to the first damage, and the damage.
pub fn messages(bytes: &[u8]) -> (Vec<mcap::Message<'static>>, Option<String>) {
    let mut out = Vec::new();
    let mut channels = mcap::read::ChannelAccumulator::default();
    let damage = each_record(bytes, |record| {
        match record {
            Record::Schema { header, data } => {
                channels.add_schema(header, std::borrow::Cow::Owned(data.into_owned()))?
            }
            Record::Channel(c) => channels.add_channel(c)?,
            Record::Message { header, data } => {
                let channel = channels
                    .get(header.channel_id)
                    .ok_or(mcap::McapError::UnknownChannel(
                        header.sequence,
                        header.channel_id,
                    ))?;
                out.push(mcap::Message {
                    channel,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: std::borrow::Cow::Owned(data.into_owned()),
                });
            }
            _ => {}
        }
        Ok(())
    });
    (out, damage)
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
pub fn metadata(bytes: &[u8]) -> BTreeMap<String, String> {
    let mut found = None;
    each_record(bytes, |record| {
        if let Record::Metadata(m) = record
            && m.name == "sar"
            && found.is_none()
        {
            found = Some(m.metadata);
        }
        Ok(())
    });
    found.unwrap_or_default()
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

/// A camera frame of a recording: its header (the JSON channel) and where its pixels are
/// (the raw channel when frames were recorded raw, else the JPEG of Foxglove's view).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedFrame {
    pub log_time: u64,
    pub header: FrameHeader,
    pub pixels: Option<FramePixels>,
}

/// Which message of the recording holds a frame's pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FramePixels {
    /// The bytes as published: replay gives the very frame.
    Raw(usize),
    /// A JPEG: replay gives the frame as the encoding left it.
    Jpeg(usize),
}

/// A `foxglove.CompressedImage` message's capture time (ns) and image bytes.
pub fn compressed_image(data: &[u8]) -> Option<(u64, Vec<u8>)> {
    use foxglove::Decode;
    let img = foxglove::schemas::CompressedImage::decode(data).ok()?;
    let t = img.timestamp?;
    Some((
        t.sec() as u64 * 1_000_000_000 + t.nsec() as u64,
        img.data.to_vec(),
    ))
}

/// The frames of `messages` (in file order), each with its pixels found by capture time.
pub fn frames(messages: &[mcap::Message<'_>]) -> Vec<RecordedFrame> {
    let mut raw = HashMap::new();
    let mut jpeg = HashMap::new();
    for (i, m) in messages.iter().enumerate() {
        match m.channel.topic.as_str() {
            CAMERA_RAW => {
                raw.insert(m.publish_time, i);
            }
            CAMERA_JPEG => {
                if let Some((t, _)) = compressed_image(&m.data) {
                    jpeg.insert(t, i);
                }
            }
            _ => {}
        }
    }
    messages
        .iter()
        .filter(|m| m.channel.topic == topics::FRAMES)
        .filter_map(|m| {
            let header: FrameHeader = serde_json::from_slice(&m.data).ok()?;
            let t = header.capture_time_ns;
            let pixels = raw
                .get(&t)
                .map(|&i| FramePixels::Raw(i))
                .or_else(|| jpeg.get(&t).map(|&i| FramePixels::Jpeg(i)));
            Some(RecordedFrame {
                log_time: m.log_time,
                header,
                pixels,
            })
        })
        .collect()
}

/// A recorded frame's header and pixels as they go back on the bus: raw bytes as they
/// were, a JPEG decoded to the header's pixel format (rows packed, the stride adjusted).
pub fn frame_pixels(
    messages: &[mcap::Message<'_>],
    frame: &RecordedFrame,
) -> Result<(FrameHeader, Vec<u8>), String> {
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    let mut h = frame.header;
    match frame.pixels {
        None => Err(format!("frame {}: its pixels were not recorded", h.sequence)),
        Some(FramePixels::Raw(i)) => {
            let px = messages[i].data.to_vec();
            if px.len() != h.payload_len() {
                return Err(format!(
                    "frame {}: {} raw bytes for {}x{} at stride {}",
                    h.sequence,
                    px.len(),
                    h.width,
                    h.height,
                    h.stride
                ));
            }
            Ok((h, px))
        }
        Some(FramePixels::Jpeg(i)) => {
            let (_, jpeg) = compressed_image(&messages[i].data)
                .ok_or_else(|| format!("frame {}: not a foxglove.CompressedImage", h.sequence))?;
            let (space, bpp) = match h.pixel_format {
                PixelFormat::Rgb8 => (ColorSpace::RGB, 3),
                PixelFormat::Bgr8 => (ColorSpace::BGR, 3),
                PixelFormat::Gray8 => (ColorSpace::Luma, 1),
                PixelFormat::Yuyv => return Err(format!("frame {}: YUYV has no JPEG", h.sequence)),
            };
            let options =
                zune_jpeg::zune_core::options::DecoderOptions::default().jpeg_set_out_colorspace(space);
            let mut dec = zune_jpeg::JpegDecoder::new_with_options(&jpeg[..], options);
            let px = dec
                .decode()
                .map_err(|e| format!("frame {}: JPEG: {e:?}", h.sequence))?;
            let size = dec.info().map(|i| (i.width as u32, i.height as u32));
            if size != Some((h.width, h.height)) || px.len() != (h.width * h.height) as usize * bpp {
                return Err(format!(
                    "frame {}: the JPEG is {size:?}, the header says {}x{}",
                    h.sequence, h.width, h.height
                ));
            }
            h.stride = h.width * bpp as u32;
            Ok((h, px))
        }
    }
}

#[cfg(test)]
mod tests {
    /// Recordings the fuzzer (`tools/fuzz.sh`) found to make the mcap crate allocate
    /// exabytes (a chunk header's uncompressed size): read up to the damage instead.
    #[test]
    fn recordings_the_fuzzer_broke_us_with_are_read_up_to_the_damage() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/recording");
        let mut n = 0;
        for f in std::fs::read_dir(&dir).unwrap() {
            let path = f.unwrap().path();
            let (_, damage) = messages(&std::fs::read(&path).unwrap());
            let damage = damage.unwrap_or_else(|| panic!("{}: no damage reported", path.display()));
            assert!(!damage.is_empty(), "{}", path.display());
            n += 1;
        }
        assert!(n >= 2);
    }

    use super::*;
    use crate::{Recording, RunInfo, temporary_path};

    #[test]
    fn a_records_fields_fit_only_when_every_length_prefix_ends_inside_it() {
        use mcap::records::op;
        let string = |s: &str| [&(s.len() as u32).to_le_bytes()[..], s.as_bytes()].concat();
        let pairs = [string("k"), string("value")].concat();
        let map = [&(pairs.len() as u32).to_le_bytes()[..], &pairs].concat();
        let channel = [&[1, 0, 2, 0][..], &string("/rois"), &string("json"), &map].concat();
        assert!(fields_fit(op::CHANNEL, &channel));
        // Cut anywhere, or a map that claims one byte more than its pairs: refused.
        for cut in 0..channel.len() {
            assert!(!fields_fit(op::CHANNEL, &channel[..cut]), "cut at {cut}");
        }
        let mut long_map = channel.clone();
        let at = channel.len() - map.len();
        long_map[at..at + 4].copy_from_slice(&(pairs.len() as u32 + 1).to_le_bytes());
        long_map.push(0);
        assert!(!fields_fit(op::CHANNEL, &long_map));
        let schema = [&[1, 0][..], &string("Roi"), &string("jsonschema"), &string("{}")].concat();
        assert!(fields_fit(op::SCHEMA, &schema));
        assert!(!fields_fit(op::SCHEMA, &schema[..schema.len() - 1]));
        let metadata = [string("run"), map.clone()].concat();
        assert!(fields_fit(op::METADATA, &metadata));
        let mut huge = metadata.clone();
        huge[..4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(!fields_fit(op::METADATA, &huge));
    }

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
