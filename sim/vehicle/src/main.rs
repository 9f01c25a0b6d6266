//! `sar-sim-vehicle`: the simulated multicopter on PX4 SITL's MAVLink ports. With no
//! arguments it flies the paper's scenario, bound to 14580 and sending to 14540, so any
//! tool that connects to PX4 SITL (MAVSDK, QGroundControl, pymavlink) can fly it.

use anyhow::Context;
use clap::Parser;
use mavlink::dialects::common::MavType;
use sar_interfaces::clock::lockstep_from_env;
use sar_interfaces::ipc::{Bus, Publisher, Wakeable};
use sar_interfaces::messages::SimClock;
use sar_interfaces::node::{Flow, Node, Turn, run as run_node};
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
    let unknown = Autopilot::unknown_params(&scenario);
    anyhow::ensure!(
        unknown.is_empty(),
        "autopilot.params: the simulated PX4 has no parameter {}",
        unknown.join(", ")
    );
    let link = Link::open(&address).with_context(|| format!("opening {address}"))?;
    tracing::info!(scenario = %scenario.name, link = %address, time_scale = args.time_scale, "simulating");
    // The simulator owns the clock: in lock-step it moves only when the conductor says,
    // otherwise with the wall clock times `--time-scale`; free-running it is published so
    // every service can run on simulated time (`SAR_CLOCK=sim`).
    let bus = Bus::new("sim-vehicle")?;
    let clock = if lockstep_from_env() {
        ClockRole::Follows
    } else {
        ClockRole::Publishes
    };
    let mut node = VehicleNode::open(&bus, &scenario, link, args.system_id, clock)?;
    node.time_scale = args.time_scale;
    node.duration = args.duration;
    run_node(&bus, &mut node)?;
    tracing::info!(
        t = node.sim.ap.t,
        dropped_bytes = node.sim.decoder.stats.garbage_bytes,
        "stopped"
    );
    Ok(())
}

/// The vehicle as the runtime drives it: a turn takes what the companion sent, then steps
/// physics up to the turn's time. Free-running it keeps the clock itself (the wall clock
/// times `--time-scale`) and sleeps on its socket, so a command wakes it at once.
struct VehicleNode {
    sim: Sim,
    /// Free-running, where the mission clock is published (in lock-step the conductor's).
    clock: Option<Publisher<SimClock>>,
    start: Instant,
    time_scale: f64,
    duration: Option<f64>,
    /// Datagrams the wait read, for the next turn.
    arrived: Vec<(Vec<u8>, Option<std::net::SocketAddr>)>,
}

/// Whether the vehicle publishes the mission clock (free-running: it is the clock) or
/// follows a conductor's (lock-step: the conductor publishes it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ClockRole {
    Publishes,
    Follows,
}

impl VehicleNode {
    /// The vehicle of `scenario` behind `link`, at time scale 1 and with no end, wired to
    /// `bus` as the process is.
    fn open(
        bus: &Bus,
        scenario: &Scenario,
        link: Link,
        system_id: u8,
        clock: ClockRole,
    ) -> anyhow::Result<Self> {
        let mut ap = Autopilot::new(scenario);
        let faults = FaultClock::new(&scenario.faults);
        if faults.has_radio() {
            // Sticks centred, every switch low.
            ap.rc = Some(std::array::from_fn(|i| if i < 4 { 1500 } else { 1000 }));
        }
        let clock = match clock {
            ClockRole::Publishes => Some(bus.publisher::<SimClock>()?),
            ClockRole::Follows => None,
        };
        let sim = Sim {
            link,
            decoder: Decoder::datagram(),
            encoder: Encoder::new(system_id, 1),
            ground_encoder: Encoder::new(GROUND_SYSTEM_ID, 190),
            ground_period: (scenario.ground_station.heartbeat_hz > 0.0)
                .then(|| 1.0 / scenario.ground_station.heartbeat_hz),
            next_ground_s: 0.0,
            ground_was_down: false,
            ap,
            faults,
            link_was_down: false,
            system_id,
        };
        Ok(Self {
            sim,
            clock,
            start: Instant::now(),
            time_scale: 1.0,
            duration: None,
            arrived: Vec::new(),
        })
    }
}

impl Node for VehicleNode {
    type Error = anyhow::Error;

    fn name(&self) -> &'static str {
        "sim-vehicle"
    }

    fn wakers(&self) -> Vec<&dyn Wakeable> {
        Vec::new()
    }

    fn idle(&self) -> Duration {
        TICK
    }

    fn wait(&mut self, bus: &Bus) -> anyhow::Result<bool> {
        if !bus.wait(Duration::ZERO) {
            return Ok(false);
        }
        self.sim.link.take(TICK, &mut self.arrived)?;
        Ok(true)
    }

    fn own_clock_ns(&self) -> Option<u64> {
        Some((self.start.elapsed().as_secs_f64() * self.time_scale * 1e9) as u64)
    }

    fn turn(&mut self, turn: &Turn) -> anyhow::Result<Flow> {
        // What the companion sent since the last turn, then physics up to now.
        self.sim.link.take(Duration::ZERO, &mut self.arrived)?;
        for (bytes, _) in std::mem::take(&mut self.arrived) {
            self.sim.handle(&bytes)?;
        }
        self.sim.advance_to(turn.now_ns as f64 / 1e9)?;
        if let Some(c) = &self.clock {
            let now_ns = (self.sim.ap.t * 1e9) as u64;
            c.publish(|m| m.now_ns = now_ns)?;
        }
        Ok(if self.duration.is_some_and(|d| self.sim.ap.t >= d) {
            Flow::Stop
        } else {
            Flow::Continue
        })
    }
}

/// The simulated vehicle behind its MAVLink link.
struct Sim {
    link: Link,
    decoder: Decoder,
    encoder: Encoder,
    ap: Autopilot,
    faults: FaultClock,
    link_was_down: bool,
    system_id: u8,
    /// The simulated ground station: its encoder, heartbeat period and next beat.
    ground_encoder: Encoder,
    ground_period: Option<f64>,
    next_ground_s: f64,
    ground_was_down: bool,
}

/// QGroundControl's usual system id.
const GROUND_SYSTEM_ID: u8 = 255;

impl Sim {
    /// Steps physics (at most MAX_STEP at a time) up to sim time `target` s, applying the
    /// scenario's faults and sending the telemetry that falls due.
    fn advance_to(&mut self, target: f64) -> anyhow::Result<()> {
        let ap = &mut self.ap;
        while ap.t + 1e-9 < target {
            let dt = (target - ap.t).min(MAX_STEP);
            ap.step(dt);
            for mode in self.faults.mode_switches(ap.t) {
                tracing::warn!(t = ap.t, "fault: the pilot switches to {mode:?}");
                ap.pilot_switch(mode);
            }
            for (channel, pwm) in self.faults.rc_switches(ap.t) {
                tracing::warn!(t = ap.t, "the pilot moves RC channel {channel} to {pwm} µs");
                if let Some(c) = ap
                    .rc
                    .as_mut()
                    .and_then(|rc| rc.get_mut(usize::from(channel).wrapping_sub(1)))
                {
                    *c = pwm;
                }
            }
            for (name, value) in self.faults.param_sets(ap.t) {
                tracing::warn!(
                    t = ap.t,
                    "the operator sets {name} = {value} from the ground station"
                );
                ap.ground_param_set(&name, value);
            }
            for pct in self.faults.battery_drops(ap.t) {
                tracing::warn!("fault: battery loses {pct} %");
                ap.battery.lose(pct);
            }
            ap.gps_ok = !self.faults.gps_lost(ap.t);
            let wind = self.faults.wind(ap.t);
            if wind != ap.wind {
                tracing::warn!(
                    t = ap.t,
                    "fault: wind now {:.1} m/s north, {:.1} m/s east",
                    wind[0],
                    wind[1]
                );
                ap.wind = wind;
            }
            ap.bias = self.faults.setpoint_bias(ap.t);
            let ground_down = self.faults.ground_link_down(ap.t);
            if ground_down != self.ground_was_down {
                tracing::warn!(
                    t = ap.t,
                    "fault: ground station {}",
                    if ground_down {
                        "out of range"
                    } else {
                        "heard again"
                    }
                );
                self.ground_was_down = ground_down;
            }
            let down = self.faults.link_down(ap.t);
            if down != self.link_was_down {
                tracing::warn!(
                    t = ap.t,
                    "fault: MAVLink link {}",
                    if down { "down" } else { "back up" }
                );
                self.link_was_down = down;
            }
            for msg in ap.streams_due() {
                if !down {
                    self.link.send(&self.encoder.encode(&msg))?;
                }
            }
            if let Some(period) = self.ground_period
                && ap.t + 1e-9 >= self.next_ground_s
            {
                self.next_ground_s += period;
                if !ground_down {
                    // PX4 hears the ground station over its radio and forwards its
                    // heartbeat to the companion (MAV_x_FORWARD).
                    ap.on_ground_heartbeat();
                    if !down {
                        let hb = sar_mavlink::px4::peer_heartbeat(MavType::MAV_TYPE_GCS);
                        self.link.send(&self.ground_encoder.encode(&hb))?;
                    }
                }
            }
        }
        for e in ap.events.drain(..) {
            tracing::info!(t = format!("{:.2}", ap.t), "{e}");
        }
        Ok(())
    }

    fn handle(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        if bytes.is_empty() || self.faults.link_down(self.ap.t) {
            return Ok(());
        }
        for (header, msg) in self.decoder.decode(bytes) {
            if header.system_id == self.system_id as u32 && header.component_id == 1 {
                continue; // our own echo on a shared port
            }
            for reply in self.ap.handle(&msg) {
                self.link.send(&self.encoder.encode(&reply))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    //! The vehicle's process under the rig, a companion on a loopback socket: the same
    //! MAVLink in both modes, its clock published only when it is the clock.
    use super::*;
    use mavlink::Message;
    use mavlink::dialects::common::{COMMAND_LONG_DATA, MavCmd, MavMessage, MavModeFlag, MavResult};
    use sar_interfaces::node::{Mode, Rig};

    /// What the companion heard: (turn, message name, armed flag of a heartbeat, the ack's
    /// result).
    type Heard = Vec<(u32, &'static str, Option<bool>, Option<MavResult>)>;

    fn fly(mode: Mode) -> (Heard, Vec<u64>) {
        let rig = Rig::new("sim-vehicle", mode).unwrap();
        let mut companion = Link::open(&"udpin:127.0.0.1:0".parse().unwrap()).unwrap();
        let at = companion.local_addr().unwrap();
        let link = Link::open(&format!("udp:127.0.0.1:0->{at}").parse().unwrap()).unwrap();
        let clock = match mode {
            Mode::Lockstep => ClockRole::Follows,
            Mode::Free => ClockRole::Publishes,
        };
        let mut node = VehicleNode::open(&rig.node_bus, &Scenario::paper_default(), link, 1, clock).unwrap();
        let clock_sub = rig.peer.subscriber::<SimClock>().unwrap();
        let (mut decoder, mut encoder) = (Decoder::datagram(), Encoder::new(1, 191));
        let (mut heard, mut clocks) = (Heard::new(), Vec::new());
        let mut buf = [0u8; 2048];
        for k in 1..=200u32 {
            if k == 150 {
                // At 3 s, with the GNSS fix PX4 needs to arm.
                let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    param1: 1.0,
                    target_system: 1,
                    target_component: 1,
                    ..Default::default()
                });
                assert!(companion.send(&encoder.encode(&arm)).unwrap());
            }
            assert_eq!(
                rig.turn(&mut node, u64::from(k) * 20_000_000).unwrap(),
                Flow::Continue
            );
            while let n @ 1.. = companion.try_recv(&mut buf).unwrap() {
                if companion.peer().is_none() {
                    companion.lock_peer(companion.last_source().unwrap());
                }
                for (header, msg) in decoder.decode(&buf[..n]) {
                    if header.system_id != 1 {
                        continue; // the simulated ground station's heartbeat, PX4 forwarding it
                    }
                    let (armed, result) = match &msg {
                        MavMessage::HEARTBEAT(h) => (
                            Some(h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)),
                            None,
                        ),
                        MavMessage::COMMAND_ACK(a) => (None, Some(a.result)),
                        _ => (None, None),
                    };
                    heard.push((k, msg.message_name(), armed, result));
                }
            }
            while let Some(c) = clock_sub.try_recv().unwrap() {
                clocks.push(c.now_ns);
            }
        }
        (heard, clocks)
    }

    #[test]
    fn the_vehicle_answers_its_companion_in_the_turn_and_streams_on_mission_time_in_both_modes() {
        let (lockstep, no_clock) = fly(Mode::Lockstep);
        let (free, clocks) = fly(Mode::Free);
        assert_eq!(lockstep, free, "the same MAVLink, turn by turn, in both modes");
        let beats: Vec<_> = lockstep.iter().filter(|h| h.1 == "HEARTBEAT").collect();
        // PX4 beats at 1 Hz from its start: at 0, 1, 2, 3 and 4 s; armed from the one
        // after the command (the turn takes the command before it steps).
        assert_eq!(
            beats.iter().map(|b| b.0).collect::<Vec<_>>(),
            [1, 50, 100, 150, 200]
        );
        assert!(beats.iter().all(|b| b.2 == Some(b.0 >= 150)), "{beats:?}");
        let acks: Vec<_> = lockstep.iter().filter(|h| h.1 == "COMMAND_ACK").collect();
        assert_eq!(acks.len(), 1, "{acks:?}");
        assert_eq!(
            (acks[0].0, acks[0].3),
            (150, Some(MavResult::MAV_RESULT_ACCEPTED))
        );
        // Position (once the estimate is valid) at PX4's 30 Hz: every step of the last
        // second's 50 turns gives 0 or 1.
        let positions = lockstep
            .iter()
            .filter(|h| h.1 == "LOCAL_POSITION_NED" && h.0 > 150)
            .count();
        assert!(
            (29..=31).contains(&positions),
            "{positions} positions in the last second"
        );
        // The clock: none from a follower, every turn's time from the vehicle that is it.
        assert!(no_clock.is_empty());
        // (The physics' time is a sum of float steps: within a microsecond of the turn's.)
        assert_eq!(clocks.len(), 200);
        for (k, c) in (1..=200u64).zip(&clocks) {
            assert!(c.abs_diff(k * 20_000_000) < 1_000, "turn {k}: clock {c}");
        }
    }
}
