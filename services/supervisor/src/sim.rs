//! `sar sim`: runs the simulated mission's manifest under the supervisor and checks, from
//! outside, what crosses the bus. Until the flight services exist, the mission is the
//! camera pipeline: every frame is re-rendered here and compared byte for byte
//! (CRC-32), its hop latency measured, and gaps and corruption counted.

use crate::up::install_stop_flag;
use sar_camera::TestPattern;
use sar_interfaces::config::SarConfig;
use sar_interfaces::ipc::Bus;
use sar_interfaces::messages::pixel_checksum;
use sar_interfaces::time::monotonic_ns;
use sar_supervisor::LatencyStats;
use sar_supervisor::manifest::Manifest;
use sar_supervisor::run::{FinalState, run};
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

#[derive(Debug, Default)]
struct FrameCheck {
    received: u64,
    intact: u64,
    corrupt: u64,
    gaps: u64,
    latencies_us: Vec<f64>,
}

pub fn sim(manifest_path: &Path, config_path: Option<&Path>, duration: Duration) -> anyhow::Result<()> {
    let manifest = Manifest::load(manifest_path)?;
    let config = SarConfig::load_or_default(config_path)?;
    let stop = install_stop_flag()?;
    println!(
        "sar sim: {} service(s) from {} for {:.0} s",
        manifest.services.len(),
        manifest_path.display(),
        duration.as_secs_f64()
    );
    let runner_stop = stop.clone();
    let runner = std::thread::spawn(move || run(&manifest, runner_stop));

    let bus = Bus::new("sar-sim")?;
    let frames = bus.frame_subscriber()?;
    let pattern = TestPattern::new(config.camera.width, config.camera.height);
    let mut expected = vec![0u8; (config.camera.width * config.camera.height * 3) as usize];
    let mut check = FrameCheck::default();
    let mut last_seq: Option<u64> = None;
    let start = Instant::now();
    let mut last_progress = Instant::now();
    while start.elapsed() < duration && !stop.load(Ordering::SeqCst) {
        if let Some(frame) = frames.recv_timeout(Duration::from_millis(100))? {
            let h = *frame.user_header();
            check
                .latencies_us
                .push(monotonic_ns().saturating_sub(h.publish_time_ns) as f64 / 1e3);
            check.received += 1;
            if let Some(prev) = last_seq
                && h.sequence > prev + 1
            {
                check.gaps += h.sequence - prev - 1;
            }
            last_seq = Some(h.sequence);
            pattern.fill(h.sequence, &mut expected);
            if frame.payload().len() == expected.len()
                && pixel_checksum(frame.payload()) == pixel_checksum(&expected)
            {
                check.intact += 1;
            } else {
                check.corrupt += 1;
            }
        }
        if last_progress.elapsed() >= Duration::from_secs(5) {
            eprintln!(
                "  {:.0} s: {} frames checked",
                start.elapsed().as_secs_f64(),
                check.received
            );
            last_progress = Instant::now();
        }
    }
    stop.store(true, Ordering::SeqCst);
    let reports = runner
        .join()
        .map_err(|_| anyhow::anyhow!("supervisor thread panicked"))?;

    println!("\nservices:");
    for r in &reports {
        let state = match &r.final_state {
            FinalState::Stopped => "stopped at the end".to_string(),
            FinalState::Finished(how) => format!("finished ({how})"),
            FinalState::GaveUp(why) => format!("GAVE UP: {why}"),
        };
        println!(
            "  {:<12} starts {}  crashes {}  {state}",
            r.name, r.starts, r.crashes
        );
    }
    println!(
        "camera pipeline ({}x{} RGB8 through iceoryx2 shared memory):",
        config.camera.width, config.camera.height
    );
    println!(
        "  frames received {}  intact {}  corrupt {}  missed {}",
        check.received, check.intact, check.corrupt, check.gaps
    );
    if let Some(s) = LatencyStats::from_us(&check.latencies_us) {
        println!(
            "  hop latency p50 {:.0} us  p99 {:.0} us  max {:.0} us",
            s.p50_us, s.p99_us, s.max_us
        );
    }
    let ok = check.received > 0
        && check.corrupt == 0
        && !reports
            .iter()
            .any(|r| matches!(r.final_state, FinalState::GaveUp(_)));
    println!("result: {}", if ok { "OK" } else { "FAILED" });
    if !ok {
        anyhow::bail!("the simulated run failed (see above)");
    }
    Ok(())
}
