//! `sar-sim-vehicle`: the simulated multicopter on PX4 SITL's MAVLink ports. With no
//! arguments it flies the paper's scenario, bound to 14580 and sending to 14540, so any
//! tool that connects to PX4 SITL (MAVSDK, QGroundControl, pymavlink) can fly it.

use anyhow::Context;
use clap::Parser;
use sar_interfaces::scenario::Scenario;
use sar_mavlink::codec::{Decoder, Encoder};
use sar_mavlink::link::{Link, LinkAddress};
use sar_sim_vehicle::autopilot::Autopilot;
use sar_sim_vehicle::faults::FaultClock;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "sar-sim-vehicle",
    about = "A PX4-like simulated multicopter behind MAVLink/UDP"
)]
struct Args {
    /// Scenario file (default: the paper's 600 m x 400 m box).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Local address to bind (PX4 SITL: 14580).
    #[arg(long, default_value = "0.0.0.0:14580")]
    bind: String,
    /// Where the companion listens (PX4 SITL sends to 14540).
    #[arg(long, default_value = "127.0.0.1:14540")]
    peer: String,
    /// Sim seconds per real second.
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    /// Stop after this many sim seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// MAVLink system id.
    #[arg(long, default_value_t = 1)]
    system_id: u8,
}

fn main() {
    sar_interfaces::logging::run_service("sim-vehicle", || run(Args::parse()));
}

/// Largest sim step, s: small enough for the controller, whatever the time scale.
const MAX_STEP: f64 = 0.005;
const TICK: Duration = Duration::from_millis(4);

fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.time_scale > 0.0 && args.time_scale <= 100.0,
        "--time-scale must be in (0, 100]"
    );
    let scenario = match &args.scenario {
        Some(p) => Scenario::load(p).map_err(anyhow::Error::msg)?,
        None => Scenario::paper_default(),
    };
    let address: LinkAddress = format!("udp:{}->{}", args.bind, args.peer)
        .parse()
        .map_err(anyhow::Error::msg)
        .context("--bind/--peer")?;
    let mut link = Link::open(&address).with_context(|| format!("opening {address}"))?;
    let mut decoder = Decoder::datagram();
    let mut encoder = Encoder::new(args.system_id, 1);
    let mut ap = Autopilot::new(&scenario);
    let mut faults = FaultClock::new(&scenario.faults);
    tracing::info!(scenario = %scenario.name, link = %address, time_scale = args.time_scale, "simulating");

    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing a signal handler")?;
    }
    let start = Instant::now();
    let mut buf = [0u8; 2048];
    let mut link_was_down = false;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let sim_target = start.elapsed().as_secs_f64() * args.time_scale;
        if args.duration.is_some_and(|d| ap.t >= d) {
            break;
        }
        while ap.t + 1e-9 < sim_target {
            let dt = (sim_target - ap.t).min(MAX_STEP);
            ap.step(dt);
            for pct in faults.battery_drops(ap.t) {
                tracing::warn!("fault: battery loses {pct} %");
                ap.battery.lose(pct);
            }
            ap.gps_ok = !faults.gps_lost(ap.t);
            let down = faults.link_down(ap.t);
            if down != link_was_down {
                tracing::warn!(
                    t = ap.t,
                    "fault: MAVLink link {}",
                    if down { "down" } else { "back up" }
                );
                link_was_down = down;
            }
            for msg in ap.telemetry() {
                if !down {
                    link.send(&encoder.encode(&msg))?;
                }
            }
        }
        for e in ap.events.drain(..) {
            tracing::info!(t = format!("{:.2}", ap.t), "{e}");
        }
        // Sleep by waiting on the socket: an incoming command wakes us at once.
        let n = link.recv(&mut buf, TICK)?;
        if n > 0 && !faults.link_down(ap.t) {
            for (header, msg) in decoder.decode(&buf[..n]) {
                if header.system_id == args.system_id as u32 && header.component_id == 1 {
                    continue; // our own echo on a shared port
                }
                for reply in ap.handle(&msg) {
                    link.send(&encoder.encode(&reply))?;
                }
            }
        }
    }
    tracing::info!(t = ap.t, dropped_bytes = decoder.stats.garbage_bytes, "stopped");
    Ok(())
}
