//! `sar bench ipc`: one-way latency of a frame hop between two processes, iceoryx2
//! zero-copy against a Unix-domain-socket copy of the same bytes, in the same run.
//!
//! Method: a peer process (this binary, `bench ipc-peer`) sends one frame at a time and
//! waits for an acknowledgement before the next, so nothing queues. The sender stamps
//! `CLOCK_MONOTONIC` when the frame is ready (pixels written: into shared memory for
//! iceoryx2, into its own buffer for the socket) and the receiver when it can read the
//! whole frame. Both receivers poll (iceoryx2 `receive`, a non-blocking socket `read`),
//! so the figure is the transport's, not the scheduler's wake-up.

use anyhow::{Context, bail};
use iceoryx2::prelude::*;
use sar_interfaces::ipc::Bus;
use sar_interfaces::messages::FrameHeader;
use sar_interfaces::stats::LatencyStats;
use sar_interfaces::time::monotonic_ns;
use serde::Serialize;
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

pub const DEFAULT_SIZES: &[usize] = &[65_536, 921_600, 4 * 1024 * 1024, 8 * 1024 * 1024];
const WARMUP: u64 = 20;
const RESEND_AFTER: Duration = Duration::from_millis(200);

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Transport {
    Iceoryx2,
    UnixSocket,
}

#[derive(Debug, Serialize)]
pub struct Row {
    pub transport: Transport,
    pub bytes: usize,
    #[serde(flatten)]
    pub stats: LatencyStats,
}

fn topic(bytes: usize) -> String {
    format!("sar/bench/ipc/{bytes}")
}

fn ack_service(
    bus: &Bus,
    bytes: usize,
) -> anyhow::Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, u64, ()>> {
    let name =
        ServiceName::new(&format!("sar/bench/ipc_ack/{bytes}")).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    bus.node()
        .service_builder(&name)
        .publish_subscribe::<u64>()
        .subscriber_max_buffer_size(4)
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("ack topic: {e:?}"))
}

fn spawn_peer(transport: Transport, bytes: usize, samples: u64, socket: &Path) -> anyhow::Result<Child> {
    let exe = std::env::current_exe().context("locating the sar executable")?;
    let t = match transport {
        Transport::Iceoryx2 => "iceoryx2",
        Transport::UnixSocket => "unix_socket",
    };
    Command::new(exe)
        .args([
            "bench",
            "ipc-peer",
            "--transport",
            t,
            "--bytes",
            &bytes.to_string(),
        ])
        .args(["--samples", &samples.to_string(), "--socket"])
        .arg(socket)
        .spawn()
        .context("starting the benchmark peer")
}

fn finish_peer(mut child: Child) -> anyhow::Result<()> {
    let status = child.wait()?;
    if !status.success() {
        bail!("benchmark peer {status}");
    }
    Ok(())
}

/// Receiver side for one size over iceoryx2; returns one-way latencies in µs.
fn measure_iceoryx2(bytes: usize, samples: u64) -> anyhow::Result<Vec<f64>> {
    let bus = Bus::new("bench-ipc-rx")?;
    let frames = bus.frame_subscriber_on(&topic(bytes))?;
    let acks = ack_service(&bus, bytes)?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let child = spawn_peer(Transport::Iceoryx2, bytes, samples, Path::new("-"))?;
    let mut latencies = Vec::with_capacity(samples as usize);
    let mut expected = 0u64;
    let deadline = Instant::now() + Duration::from_secs(120);
    while expected < WARMUP + samples {
        if Instant::now() > deadline {
            bail!("iceoryx2 peer stalled at sample {expected}");
        }
        let Some(sample) = frames.try_recv()? else {
            std::hint::spin_loop();
            continue;
        };
        let t1 = monotonic_ns();
        let h: FrameHeader = *sample.user_header();
        if h.sequence != expected {
            continue; // a resend of one already counted
        }
        let p = sample.payload();
        if p.len() != bytes || p[0] != h.sequence as u8 || p[bytes - 1] != h.sequence as u8 {
            bail!("frame {} arrived damaged ({} bytes)", h.sequence, p.len());
        }
        if h.sequence >= WARMUP {
            latencies.push(t1.saturating_sub(h.publish_time_ns) as f64 / 1e3);
        }
        drop(sample);
        acks.send_copy(h.sequence)
            .map_err(|e| anyhow::anyhow!("ack: {e:?}"))?;
        expected += 1;
    }
    finish_peer(child)?;
    Ok(latencies)
}

fn peer_iceoryx2(bytes: usize, samples: u64) -> anyhow::Result<()> {
    let bus = Bus::new("bench-ipc-tx")?;
    let frames = bus.frame_publisher_on(&topic(bytes), bytes)?;
    let acks = ack_service(&bus, bytes)?
        .subscriber_builder()
        .buffer_size(4)
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let header = FrameHeader {
        width: bytes as u32,
        height: 1,
        stride: bytes as u32,
        ..Default::default()
    };
    for seq in 0..WARMUP + samples {
        let mut sent_at = Instant::now() - RESEND_AFTER;
        'wait_ack: loop {
            if sent_at.elapsed() >= RESEND_AFTER {
                frames.publish(
                    FrameHeader {
                        sequence: seq,
                        ..header
                    },
                    |px| px.fill(seq as u8),
                )?;
                sent_at = Instant::now();
            }
            while let Some(ack) = acks.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
                if *ack == seq {
                    break 'wait_ack;
                }
            }
            std::hint::spin_loop();
        }
    }
    Ok(())
}

fn socket_path(bytes: usize) -> PathBuf {
    std::env::temp_dir().join(format!("sar-bench-ipc-{}-{bytes}.sock", std::process::id()))
}

/// Receiver side for one size over a Unix stream socket.
fn measure_unix(bytes: usize, samples: u64) -> anyhow::Result<Vec<f64>> {
    let path = socket_path(bytes);
    let _ = std::fs::remove_file(&path);
    let listener = UnixListener::bind(&path).with_context(|| format!("binding {}", path.display()))?;
    let child = spawn_peer(Transport::UnixSocket, bytes, samples, &path)?;
    let (mut stream, _) = listener.accept()?;
    let _ = std::fs::remove_file(&path);
    stream.set_nonblocking(true)?;
    let mut buf = vec![0u8; 16 + bytes];
    let mut latencies = Vec::with_capacity(samples as usize);
    for seq in 0..WARMUP + samples {
        let mut got = 0;
        while got < buf.len() {
            match stream.read(&mut buf[got..]) {
                Ok(0) => bail!("socket peer closed at sample {seq}"),
                Ok(n) => got += n,
                Err(e) if e.kind() == ErrorKind::WouldBlock => std::hint::spin_loop(),
                Err(e) => return Err(e.into()),
            }
        }
        let t1 = monotonic_ns();
        let got_seq = u64::from_le_bytes(buf[0..8].try_into().unwrap());
        let t0 = u64::from_le_bytes(buf[8..16].try_into().unwrap());
        if got_seq != seq || buf[16] != seq as u8 || buf[16 + bytes - 1] != seq as u8 {
            bail!("socket frame {seq} arrived damaged");
        }
        if seq >= WARMUP {
            latencies.push(t1.saturating_sub(t0) as f64 / 1e3);
        }
        stream.set_nonblocking(false)?;
        stream.write_all(&seq.to_le_bytes())?;
        stream.set_nonblocking(true)?;
    }
    finish_peer(child)?;
    Ok(latencies)
}

fn peer_unix(bytes: usize, samples: u64, path: &Path) -> anyhow::Result<()> {
    let mut stream = UnixStream::connect(path).with_context(|| format!("connecting {}", path.display()))?;
    let mut frame = vec![0u8; bytes];
    let mut ack = [0u8; 8];
    for seq in 0..WARMUP + samples {
        frame.fill(seq as u8);
        let mut head = [0u8; 16];
        head[0..8].copy_from_slice(&seq.to_le_bytes());
        head[8..16].copy_from_slice(&monotonic_ns().to_le_bytes());
        stream.write_all(&head)?;
        stream.write_all(&frame)?;
        stream.read_exact(&mut ack)?;
    }
    Ok(())
}

pub fn peer(transport: Transport, bytes: usize, samples: u64, socket: &Path) -> anyhow::Result<()> {
    match transport {
        Transport::Iceoryx2 => peer_iceoryx2(bytes, samples),
        Transport::UnixSocket => peer_unix(bytes, samples, socket),
    }
}

pub fn run(sizes: &[usize], samples: u64, json: bool) -> anyhow::Result<()> {
    anyhow::ensure!(samples > 0, "--samples must be at least 1");
    let mut rows = Vec::new();
    for &bytes in sizes {
        anyhow::ensure!(bytes >= 1, "payload sizes must be at least 1 byte");
        for transport in [Transport::Iceoryx2, Transport::UnixSocket] {
            eprintln!("measuring {transport:?} with {bytes} bytes, {samples} samples ...");
            let lat = match transport {
                Transport::Iceoryx2 => measure_iceoryx2(bytes, samples),
                Transport::UnixSocket => measure_unix(bytes, samples),
            }
            .with_context(|| format!("{transport:?} at {bytes} bytes"))?;
            let stats = LatencyStats::from_us(&lat).expect("samples > 0");
            rows.push(Row {
                transport,
                bytes,
                stats,
            });
        }
    }
    let ratios: Vec<(usize, f64)> = sizes
        .iter()
        .map(|&b| {
            let p50 = |t| {
                rows.iter()
                    .find(|r| r.bytes == b && r.transport == t)
                    .unwrap()
                    .stats
                    .p50_us
            };
            (b, p50(Transport::UnixSocket) / p50(Transport::Iceoryx2).max(1e-3))
        })
        .collect();
    if json {
        let results: Vec<serde_json::Value> = rows
            .iter()
            .map(|r| {
                serde_json::json!({"transport": r.transport, "bytes": r.bytes, "samples": r.stats.samples,
                "p50_us": r.stats.p50_us, "p99_us": r.stats.p99_us, "max_us": r.stats.max_us})
            })
            .collect();
        let ratios: Vec<_> = ratios
            .iter()
            .map(|(b, r)| serde_json::json!({"bytes": b, "p50_ratio": r}))
            .collect();
        println!("{}", serde_json::json!({ "results": results, "ratios": ratios }));
        return Ok(());
    }
    println!(
        "frame hop between two processes, one-way latency, {samples} samples per row (receivers polling)"
    );
    println!(
        "{:>9}  {:<12} {:>10} {:>10} {:>10}",
        "bytes", "transport", "p50 us", "p99 us", "max us"
    );
    for r in &rows {
        let t = if r.transport == Transport::Iceoryx2 {
            "iceoryx2"
        } else {
            "unix_socket"
        };
        println!(
            "{:>9}  {:<12} {:>10.1} {:>10.1} {:>10.1}",
            r.bytes, t, r.stats.p50_us, r.stats.p99_us, r.stats.max_us
        );
    }
    for (b, r) in ratios {
        println!("{b:>9}  iceoryx2 is {r:.0}x faster than the socket copy (p50)");
    }
    Ok(())
}
