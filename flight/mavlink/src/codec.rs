//! MAVLink 2 framing through the `mavlink` crate, with the accounting a flight link needs:
//! every byte that is not part of a CRC-valid, known frame is counted and dropped, never
//! fatal.
//!
//! Invariant: `bytes_in == frame_bytes + garbage_bytes + pending` at all times, so a
//! corrupt link shows up in the figures, not as a silent gap. With MAVLink 2 signing set
//! ([`Signing`]), a frame not signed with the key (or replayed) is counted in `unsigned`
//! and never decoded, and every frame sent is signed.

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use std::sync::Arc;

/// A MAVLink 2 signing key (`signing_key_file`: 64 hex digits, PX4's 32-byte secret).
#[derive(Clone)]
pub struct Signing {
    data: Arc<mavlink::SigningData>,
}

impl Signing {
    /// Signs what we send on link `link_id`; accepts frames signed with `key` only, unless
    /// `accept_unsigned` (while a fleet moves to signing).
    pub fn new(key: [u8; 32], link_id: u8, accept_unsigned: bool) -> Self {
        let config = mavlink::SigningConfig::new(key, link_id, true, accept_unsigned);
        Self {
            data: Arc::new(mavlink::SigningData::from_config(config)),
        }
    }

    /// Reads a key file: 64 hex digits (whitespace around them ignored).
    pub fn read_key(path: &std::path::Path) -> Result<[u8; 32], String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let hex = text.trim();
        if hex.len() != 64 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(format!(
                "{}: a signing key is 64 hex digits (32 bytes), e.g. from `head -c 32 /dev/urandom | xxd -p -c 64`",
                path.display()
            ));
        }
        let mut key = [0u8; 32];
        for (i, k) in key.iter_mut().enumerate() {
            *k = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).expect("checked hex");
        }
        Ok(key)
    }
}

impl std::fmt::Debug for Signing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Signing(..)")
    }
}

/// The largest MAVLink 2 frame (header, 255-byte payload, CRC, signature).
const MAX_FRAME: usize = 280;

/// What a link has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CodecStats {
    pub bytes_in: u64,
    pub frames: u64,
    pub frame_bytes: u64,
    /// Bytes that belonged to no valid frame (noise, CRC failures, unknown messages).
    pub garbage_bytes: u64,
    /// Chunks (datagrams or reads) that contained garbage.
    pub malformed_chunks: u64,
    /// Frames with a valid CRC whose payload the dialect could not decode.
    pub undecodable: u64,
    /// Frames dropped because signing is on and they were not signed with the key (or
    /// were a replay, or MAVLink 1).
    pub unsigned: u64,
}

/// Splits received bytes into messages.
#[derive(Debug)]
pub struct Decoder {
    /// Stream links (serial) keep a frame split across reads; datagram links do not.
    stream: bool,
    pending: Vec<u8>,
    pub stats: CodecStats,
    signing: Option<Signing>,
}

impl Decoder {
    pub fn datagram() -> Self {
        Self {
            stream: false,
            pending: Vec::new(),
            stats: CodecStats::default(),
            signing: None,
        }
    }

    pub fn stream() -> Self {
        Self {
            stream: true,
            ..Self::datagram()
        }
    }

    /// Bytes kept for the next chunk (a stream's frame split across reads).
    pub fn pending_bytes(&self) -> usize {
        self.pending.len()
    }

    /// Only frames signed with this key are decoded.
    pub fn with_signing(mut self, signing: Signing) -> Self {
        self.signing = Some(signing);
        self
    }

    /// Decodes everything complete in `chunk` (plus what an earlier chunk left pending).
    pub fn decode(&mut self, chunk: &[u8]) -> Vec<(MavHeader, MavMessage)> {
        self.stats.bytes_in += chunk.len() as u64;
        let garbage_before = self.stats.garbage_bytes;
        self.pending.extend_from_slice(chunk);
        let buf = std::mem::take(&mut self.pending);
        let mut out = Vec::new();
        let mut reader = mavlink::MavlinkReader::new(&buf[..]);
        let mut frame_bytes = 0usize;
        let mut last_frame: Option<Vec<u8>> = None;
        while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
            frame_bytes += raw_len(&raw);
            if self.stream {
                last_frame = Some(raw_bytes(&raw).to_vec());
            }
            self.stats.frames += 1;
            if let Some(s) = &self.signing {
                let signed = match &raw {
                    MAVLinkMessageRaw::V2(r) => s.data.verify_signature(r),
                    // MAVLink 1 cannot be signed: taken only when unsigned frames are.
                    MAVLinkMessageRaw::V1(_) => s.data.verify_signature(&MAVLinkV2MessageRaw::new()),
                };
                if !signed {
                    self.stats.unsigned += 1;
                    continue;
                }
            }
            let version = match raw {
                MAVLinkMessageRaw::V1(_) => MavlinkVersion::V1,
                MAVLinkMessageRaw::V2(_) => MavlinkVersion::V2,
            };
            match MavMessage::parse(version, raw.message_id(), raw.payload()) {
                Ok(msg) => out.push((
                    MavHeader {
                        system_id: raw.system_id(),
                        component_id: raw.component_id(),
                        sequence: raw.sequence(),
                    },
                    msg,
                )),
                Err(_) => self.stats.undecodable += 1,
            }
        }
        self.stats.frame_bytes += frame_bytes as u64;
        // The reader stops at the end of the input; whatever it did not turn into frames is
        // garbage, except (on a stream) a possible frame start at the tail.
        let rest = unconsumed_tail(&buf, last_frame.as_deref(), self.stream);
        let garbage = buf.len() - frame_bytes - rest.len();
        self.stats.garbage_bytes += garbage as u64;
        self.pending = rest.to_vec();
        if self.stats.garbage_bytes > garbage_before {
            self.stats.malformed_chunks += 1;
        }
        out
    }
}

fn raw_bytes(raw: &MAVLinkMessageRaw) -> &[u8] {
    match raw {
        MAVLinkMessageRaw::V1(r) => r.raw_bytes(),
        MAVLinkMessageRaw::V2(r) => r.raw_bytes(),
    }
}

fn raw_len(raw: &MAVLinkMessageRaw) -> usize {
    raw_bytes(raw).len()
}

/// The bytes worth keeping for the next read on a stream: from the first start-of-frame
/// marker after the last decoded frame whose claimed length runs past the end of what we
/// have (a marker whose frame would fit was already tried by the reader and rejected).
fn unconsumed_tail<'a>(buf: &'a [u8], last_frame: Option<&[u8]>, stream: bool) -> &'a [u8] {
    if !stream {
        return &[];
    }
    let end = match last_frame {
        Some(f) => buf
            .windows(f.len())
            .rposition(|w| w == f)
            .map(|i| i + f.len())
            .unwrap_or(buf.len()),
        None => 0,
    };
    let len = buf.len();
    for p in end..len {
        let claimed = match (buf[p], buf.get(p + 1), buf.get(p + 2)) {
            (0xFD, Some(&n), Some(&flags)) => n as usize + 12 + if flags & 1 == 1 { 13 } else { 0 },
            (0xFE, Some(&n), _) => n as usize + 8,
            (0xFD | 0xFE, _, _) => MAX_FRAME,
            _ => continue,
        };
        if p + claimed > len {
            return &buf[p..];
        }
    }
    &[]
}

/// Builds outgoing MAVLink 2 frames with this end's ids and a running sequence number.
#[derive(Debug, Clone)]
pub struct Encoder {
    pub system_id: u8,
    pub component_id: u8,
    sequence: u8,
    signing: Option<Signing>,
}

impl Encoder {
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
            sequence: 0,
            signing: None,
        }
    }

    /// Every frame is signed with this key.
    pub fn with_signing(mut self, signing: Signing) -> Self {
        self.signing = Some(signing);
        self
    }

    /// `msg` with someone else's header (a ground station's frame relayed after checking
    /// it), signed when this encoder signs.
    pub fn relay(&self, header: MavHeader, msg: &MavMessage) -> Vec<u8> {
        match &self.signing {
            Some(s) => {
                let mut raw = MAVLinkV2MessageRaw::new();
                raw.serialize_message_for_signing(header, msg);
                s.data.sign_message(&mut raw);
                raw.raw_bytes().to_vec()
            }
            None => frame(header, msg),
        }
    }

    pub fn encode(&mut self, msg: &MavMessage) -> Vec<u8> {
        let header = MavHeader {
            system_id: self.system_id as u32,
            component_id: self.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.relay(header, msg)
    }
}

/// One MAVLink 2 frame of `msg` with someone else's header (relaying a ground station's
/// frame after checking it).
pub fn frame(header: MavHeader, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(header, msg);
    raw.raw_bytes().to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{HEARTBEAT_DATA, MavAutopilot, MavType};

    fn heartbeat(enc: &mut Encoder) -> Vec<u8> {
        enc.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            custom_mode: 0x0004_0000,
            ..Default::default()
        }))
    }

    #[test]
    fn round_trips_and_counts_garbage_between_frames() {
        let mut enc = Encoder::new(1, 1);
        let mut bytes = heartbeat(&mut enc);
        bytes.extend_from_slice(b"\x00\x13garbage\xfd\x09\x00");
        bytes.extend(heartbeat(&mut enc));
        let mut dec = Decoder::datagram();
        let msgs = dec.decode(&bytes);
        assert_eq!(msgs.len(), 2);
        assert_eq!(msgs[1].0.sequence, 1);
        let s = dec.stats;
        assert_eq!(s.frames, 2);
        assert_eq!(s.malformed_chunks, 1);
        assert_eq!(s.bytes_in, s.frame_bytes + s.garbage_bytes);
        assert!(s.garbage_bytes >= 12, "{s:?}");
    }

    #[test]
    fn a_corrupted_frame_is_dropped_not_fatal() {
        let mut enc = Encoder::new(1, 1);
        let mut bad = heartbeat(&mut enc);
        let n = bad.len();
        bad[n - 1] ^= 0xFF; // break the CRC
        let mut dec = Decoder::datagram();
        assert!(dec.decode(&bad).is_empty());
        assert_eq!(dec.stats.garbage_bytes, n as u64);
        assert_eq!(
            dec.decode(&heartbeat(&mut enc)).len(),
            1,
            "the next frame still decodes"
        );
    }

    #[test]
    fn with_signing_only_frames_signed_with_the_key_decode_and_a_replay_is_refused() {
        let key = [7u8; 32];
        let mut signed = Encoder::new(1, 1).with_signing(Signing::new(key, 0, false));
        let mut other_key = Encoder::new(1, 1).with_signing(Signing::new([8u8; 32], 0, false));
        let mut unsigned = Encoder::new(1, 1);
        let mut dec = Decoder::datagram().with_signing(Signing::new(key, 0, false));
        let good = heartbeat(&mut signed);
        assert_eq!(dec.decode(&good).len(), 1);
        assert!(dec.decode(&heartbeat(&mut unsigned)).is_empty());
        assert!(dec.decode(&heartbeat(&mut other_key)).is_empty());
        assert!(
            dec.decode(&good).is_empty(),
            "the same signed frame again is a replay"
        );
        assert_eq!(dec.decode(&heartbeat(&mut signed)).len(), 1);
        let s = dec.stats;
        assert_eq!((s.frames, s.unsigned, s.garbage_bytes), (5, 3, 0));
        // Accepting unsigned frames (a fleet moving to signing) lets them through.
        let mut lax = Decoder::datagram().with_signing(Signing::new(key, 0, true));
        assert_eq!(lax.decode(&heartbeat(&mut unsigned)).len(), 1);
    }

    #[test]
    fn a_signing_key_file_is_64_hex_digits() {
        let dir = std::env::temp_dir().join(format!("sar-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("key");
        std::fs::write(&p, format!("{}\n", "0a".repeat(32))).unwrap();
        assert_eq!(Signing::read_key(&p), Ok([10u8; 32]));
        std::fs::write(&p, "secret").unwrap();
        assert!(Signing::read_key(&p).unwrap_err().contains("64 hex digits"));
    }

    #[test]
    fn a_stream_keeps_a_frame_split_across_reads() {
        let mut enc = Encoder::new(1, 1);
        let frame = heartbeat(&mut enc);
        let mut dec = Decoder::stream();
        let (a, b) = frame.split_at(7);
        assert!(dec.decode(a).is_empty());
        assert_eq!(dec.decode(b).len(), 1);
        assert_eq!(dec.stats.garbage_bytes, 0);
        assert_eq!(dec.stats.bytes_in, dec.stats.frame_bytes);
    }
}
