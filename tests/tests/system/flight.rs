//! The PX4 bridge and the simulated vehicle as separate processes on real UDP: a whole
//! flight driven through the bus, a link drop, and pymavlink as an independent peer.

use sar_interfaces::ipc::{Bus, Publisher, Subscriber};
use sar_interfaces::messages::*;
use sar_system_tests::*;
use std::time::{Duration, Instant};

struct Flight {
    sim: Proc,
    bridge: Proc,
    _failsafe: Proc,
    bus: Bus,
    commands: Publisher<VehicleCommand>,
    setpoints: Publisher<Setpoint>,
    state: Subscriber<VehicleState>,
    results: Subscriber<CommandResult>,
    seq: u64,
}

impl Flight {
    fn start(ns: &str, scenario: Option<&std::path::Path>, time_scale: f64) -> Flight {
        let port = free_udp_port();
        let dir = scratch(ns);
        let config = config_with_link(&dir, &format!("udpin:127.0.0.1:{port}"));
        let bus = Bus::in_namespace("flight-test", ns).unwrap();
        let state = bus.subscriber::<VehicleState>().unwrap();
        let results = bus.subscriber::<CommandResult>().unwrap();
        let mut bridge = command("sar-px4-bridge", ns);
        bridge.arg("--config").arg(&config);
        let bridge = Proc::spawn(bridge);
        let failsafe = failsafe(ns, &config);
        let mut sim = command("sar-sim-vehicle", ns);
        sim.args(["--bind", "127.0.0.1:0", "--peer", &format!("127.0.0.1:{port}")])
            .args(["--time-scale", &time_scale.to_string()]);
        if let Some(s) = scenario {
            sim.arg("--scenario").arg(s);
        }
        let sim = Proc::spawn(sim);
        Flight {
            commands: bus.publisher::<VehicleCommand>().unwrap(),
            setpoints: bus.publisher::<Setpoint>().unwrap(),
            bus,
            state,
            results,
            bridge,
            _failsafe: failsafe,
            sim,
            seq: 0,
        }
    }

    fn command(&mut self, kind: CommandKind, altitude_m: f32) -> CommandResult {
        self.seq += 1;
        let seq = self.seq;
        self.commands
            .publish_copy(&VehicleCommand {
                stamp_ns: 0,
                sequence: seq,
                kind,
                source: CommandSource::Operator,
                altitude_m,
            })
            .unwrap();
        wait_for(&self.results, Duration::from_secs(10), |r| r.sequence == seq)
            .unwrap_or_else(|| panic!("no result for {kind:?}"))
    }

    fn wait_state(
        &self,
        what: &str,
        timeout: Duration,
        pred: impl FnMut(&VehicleState) -> bool,
    ) -> VehicleState {
        wait_for(&self.state, timeout, pred).unwrap_or_else(|| panic!("vehicle never {what}"))
    }
}

#[test]
fn arm_takeoff_offboard_to_three_setpoints_hold_rtl_and_land() {
    let ns = namespace();
    let mut f = Flight::start(&ns, None, 4.0);
    // Ready once a heartbeat (mode), home and a 3D fix have all been heard; they come at
    // different rates, so wait for all of them.
    let ready = f.wait_state(
        "connected with home, fix and mode",
        Duration::from_secs(10),
        |s| {
            s.link == LinkStatus::Connected
                && s.home_valid
                && s.gps_fix == GpsFix::Fix3d
                && s.flight_mode != FlightMode::Unknown
        },
    );
    assert_eq!(ready.flight_mode, FlightMode::Hold);
    assert!(!ready.armed);

    assert_eq!(f.command(CommandKind::Arm, 0.0).outcome, CommandOutcome::Accepted);
    f.wait_state("armed", Duration::from_secs(5), |s| s.armed);
    assert_eq!(
        f.command(CommandKind::Takeoff, 20.0).outcome,
        CommandOutcome::Accepted
    );
    // EXTENDED_SYS_STATE comes at 2 Hz, so the landed state may trail the mode a little.
    f.wait_state("at 20 m, in hold, in the air", Duration::from_secs(20), |s| {
        (s.position_ned.down + 20.0).abs() < 0.5
            && s.flight_mode == FlightMode::Hold
            && s.landed_state == LandedState::InAir
    });

    let targets = [
        Ned::new(40.0, 0.0, -20.0),
        Ned::new(40.0, 40.0, -25.0),
        // 5 m inside the paper fence's edge: flown at 5 m/s, a setpoint on the edge itself
        // would be a predicted breach (and the failsafe would bring it home).
        Ned::new(5.0, 40.0, -20.0),
    ];
    f.setpoints
        .publish_copy(&Setpoint {
            position: targets[0],
            purpose: SetpointPurpose::Sweep,
            ..Default::default()
        })
        .unwrap();
    let r = f.command(CommandKind::StartOffboard, 0.0);
    assert_eq!(r.outcome, CommandOutcome::Accepted, "{r:?}");
    for (i, t) in targets.iter().enumerate() {
        // Streamed as the planner does (the bridge holds when setpoints stop for 1.5 s).
        let deadline = Instant::now() + Duration::from_secs(30);
        let s = loop {
            f.setpoints
                .publish_copy(&Setpoint {
                    position: *t,
                    purpose: SetpointPurpose::Sweep,
                    ..Default::default()
                })
                .unwrap();
            if let Some(s) = wait_for(&f.state, Duration::from_millis(200), |s| {
                s.position_ned.horizontal_distance(t) < 1.0 && (s.position_ned.down - t.down).abs() < 1.0
            }) {
                break s;
            }
            assert!(Instant::now() < deadline, "vehicle never at setpoint {i}");
        };
        assert_eq!(s.flight_mode, FlightMode::Offboard);
        // The geodetic position agrees with NED about home (through ECEF, both ways).
        let back = sar_interfaces::geo::LocalFrame::new(s.home).to_ned(&s.position_geo);
        assert!(back.horizontal_distance(&s.position_ned) < 0.05);
    }

    assert_eq!(
        f.command(CommandKind::Hold, 0.0).outcome,
        CommandOutcome::Accepted
    );
    let held = f.wait_state("in hold", Duration::from_secs(5), |s| {
        s.flight_mode == FlightMode::Hold
    });
    assert!(held.position_ned.horizontal_distance(&targets[2]) < 2.0);

    assert_eq!(
        f.command(CommandKind::ReturnToLaunch, 0.0).outcome,
        CommandOutcome::Accepted
    );
    f.wait_state("returning", Duration::from_secs(5), |s| {
        s.flight_mode == FlightMode::ReturnToLaunch
    });
    let landed = f.wait_state("landed and disarmed at home", Duration::from_secs(60), |s| {
        !s.armed && s.landed_state == LandedState::OnGround
    });
    assert!(
        landed.position_ned.horizontal_distance(&Ned::default()) < 1.0,
        "{:?}",
        landed.position_ned
    );
    assert!(landed.battery_percent < 100.0 && landed.battery_percent > 90.0);
}

#[test]
fn a_link_drop_is_reported_within_the_heartbeat_timeout_and_so_is_recovery() {
    let ns = namespace();
    let dir = scratch(&ns);
    let scenario = dir.join("linkloss.toml");
    let base = std::fs::read_to_string(repo_root().join("deploy/scenarios/paper.toml")).unwrap();
    std::fs::write(
        &scenario,
        format!("{base}\n[[fault]]\nkind = \"link_loss\"\nstart_s = 3.0\nend_s = 10.0\n"),
    )
    .unwrap();
    let f = Flight::start(&ns, Some(&scenario), 1.0);
    let links = f.bus.subscriber::<LinkReport>().unwrap();
    f.wait_state("connected", Duration::from_secs(10), |s| {
        s.link == LinkStatus::Connected
    });

    let down = f
        .sim
        .wait_stderr(&["fault: MAVLink link down"], Duration::from_secs(10))
        .expect("the fault happened");
    let lost = f.wait_state("reported lost", Duration::from_secs(10), |s| {
        s.link == LinkStatus::Lost
    });
    assert_eq!(lost.link, LinkStatus::Lost);
    let lost_line = f
        .bridge
        .wait_stderr(&["link to the autopilot lost"], Duration::from_secs(5))
        .expect("the bridge logs the loss");
    // Judged on the 1 Hz heartbeats: `link_timeout_s` (3 s) after the last one, which came
    // at most one period (and a timer tick) before the fault. Measured between the two
    // services' own log stamps, so a slow reader in this test cannot shift it.
    let detect = logged_between(&down, &lost_line);
    assert!(
        detect >= Duration::from_millis(1950) && detect < Duration::from_millis(4500),
        "loss reported {detect:?} after the fault ({down} / {lost_line})"
    );

    let up = f
        .sim
        .wait_stderr(&["fault: MAVLink link back up"], Duration::from_secs(15))
        .expect("the link came back");
    f.wait_state("reported recovered", Duration::from_secs(5), |s| {
        s.link == LinkStatus::Connected
    });
    let recovered = f
        .bridge
        .wait_stderr(&["link to the autopilot recovered"], Duration::from_secs(5))
        .expect("the bridge logs the recovery");
    let regain = logged_between(&up, &recovered);
    assert!(
        regain < Duration::from_millis(1500),
        "recovery reported {regain:?} after the link came back ({up} / {recovered})"
    );
    let report = wait_for(&links, Duration::from_secs(3), |r| {
        r.losses >= 1 && r.status == LinkStatus::Connected
    })
    .expect("a link report counting the loss");
    assert_eq!(report.losses, 1);
}

fn python(args: &[&str]) -> std::process::Child {
    python_with(args, &[])
}

/// The pymavlink peer with `env` set (the drifting vehicle's clock).
fn python_with(args: &[&str], env: &[(&str, String)]) -> std::process::Child {
    std::process::Command::new("python3")
        .arg(repo_root().join("tests/peers/pymavlink_peer.py"))
        .args(args)
        .envs(env.iter().map(|(k, v)| (k, v)))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("python3 with pymavlink (tools/setup.sh installs it)")
}

#[test]
fn pymavlink_decodes_the_simulator_as_px4() {
    let ns = namespace();
    let port = free_udp_port();
    let mut peer = python(&["decode-sim", &port.to_string(), "4"]);
    let peer_log = lines(peer.stderr.take().unwrap(), true);
    assert!(
        wait_line(&peer_log, &["ready"], Duration::from_secs(30)).is_some(),
        "the pymavlink peer never bound its socket"
    );
    let mut sim = command("sar-sim-vehicle", &ns);
    sim.args(["--bind", "127.0.0.1:0", "--peer", &format!("127.0.0.1:{port}")]);
    let _sim = Proc::spawn(sim);
    let out = peer.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "pymavlink peer failed: {text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(v["heartbeat"]["type"], 2);
    assert_eq!(v["heartbeat"]["autopilot"], 12);
    assert_eq!(v["COM_DL_LOSS_T"], 10);
    assert!(v["rates_hz"]["ATTITUDE_QUATERNION"].as_f64().unwrap() > 30.0);
    // GNSS after the first states (the scenario's gnss_start_s, 2 s at time scale 1).
    let gnss_after = v["gnss_after_heartbeat_s"].as_f64().unwrap();
    assert!(gnss_after > 0.5, "GNSS {gnss_after} s after the heartbeat");
}

#[test]
fn the_bridge_handles_a_scripted_pymavlink_vehicle_with_a_refusal_and_garbage() {
    let ns = namespace();
    let port = free_udp_port();
    let dir = scratch(&ns);
    let config = config_with_link(&dir, &format!("udpin:127.0.0.1:{port}"));
    let bus = Bus::in_namespace("flight-test", &ns).unwrap();
    let state = bus.subscriber::<VehicleState>().unwrap();
    let results = bus.subscriber::<CommandResult>().unwrap();
    let links = bus.subscriber::<LinkReport>().unwrap();
    let commands = bus.publisher::<VehicleCommand>().unwrap();
    let mut bridge = command("sar-px4-bridge", &ns);
    bridge.arg("--config").arg(&config);
    let bridge = Proc::spawn(bridge);
    let _failsafe = failsafe(&ns, &config);
    // The bridge says "bridging" once its socket is bound and its topics are open.
    assert!(
        bridge
            .wait_stderr(&["bridging"], Duration::from_secs(10))
            .is_some()
    );
    let peer = python(&["vehicle", &port.to_string(), "5"]);

    let s = wait_for(&state, Duration::from_secs(5), |s| {
        s.home_valid && s.position_geo.lat_deg > 47.3 && s.flight_mode != FlightMode::Unknown
    })
    .expect("state");
    // The script flies 100 m north and 50 m east of home at 30 m (to its own rough radii).
    assert!(
        (s.position_ned.north - 100.0).abs() < 1.0 && (s.position_ned.east - 50.0).abs() < 1.0,
        "{:?}",
        s.position_ned
    );
    assert!((s.position_ned.down + 30.0).abs() < 0.1);
    assert_eq!(s.flight_mode, FlightMode::Hold);

    commands
        .publish_copy(&VehicleCommand {
            sequence: 9,
            kind: CommandKind::Arm,
            source: CommandSource::Operator,
            ..Default::default()
        })
        .unwrap();
    let r = wait_for(&results, Duration::from_secs(5), |r| r.sequence == 9)
        .expect("a result for the arm command");
    assert_eq!(r.outcome, CommandOutcome::Refused);
    assert_eq!(r.mav_result, 2, "MAV_RESULT_DENIED carried through");
    assert_eq!(
        r.reason.to_string(),
        "Preflight Fail: vertical velocity unstable",
        "PX4's STATUSTEXT is the refusal's reason"
    );
    assert!(
        bridge
            .wait_stderr(
                &["autopilot: Preflight Fail", "severity=2"],
                Duration::from_secs(5)
            )
            .is_some()
    );

    let report = wait_for(&links, Duration::from_secs(5), |r| {
        r.garbage_bytes > 0 && r.malformed_chunks >= 2
    })
    .expect("garbage counted");
    assert_eq!(report.status, LinkStatus::Connected, "garbage is not fatal");
    assert!(
        bridge
            .saw_stderr(&["NAV_DLL_ACT = 0 differs"], Duration::from_secs(5))
            .is_some()
    );

    let out = peer.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let seen: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(seen["bridge_heartbeats"].as_u64().unwrap() >= 3, "{seen}");
    let cmds = seen["commands"].as_array().unwrap();
    let arms: Vec<_> = cmds.iter().filter(|c| c["command"] == 400).collect();
    assert_eq!(arms.len(), 1, "a refused command is not retried: {seen}");
    // The script streams no LOCAL_POSITION_NED, GPS_RAW_INT, BATTERY_STATUS or
    // EXTENDED_SYS_STATE: those, and only those, are asked for (SET_MESSAGE_INTERVAL).
    let mut asked: Vec<u64> = cmds
        .iter()
        .filter(|c| c["command"] == 511)
        .map(|c| c["param1"].as_f64().unwrap() as u64)
        .collect();
    asked.sort();
    asked.dedup();
    assert_eq!(asked, vec![24, 32, 147, 245], "{seen}");
    let reqs: Vec<&str> = seen["param_requests"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    for p in sar_interfaces::messages::PX4_FAILSAFE_PARAMS {
        assert!(reqs.contains(&p), "{p} not read: {reqs:?}");
    }
}

#[test]
fn the_raw_stream_is_forwarded_to_a_ground_station_both_ways() {
    use mavlink::dialects::common::{COMMAND_LONG_DATA, MavCmd, MavMessage};
    use sar_mavlink::codec::{Decoder, Encoder};
    let ns = namespace();
    let dir = scratch(&ns);
    let port = free_udp_port();
    let gcs = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    let config = config_with_link(&dir, &format!("udpin:127.0.0.1:{port}"));
    edit_config(
        &config,
        "# gcs_forward = \"udpout:127.0.0.1:14550\"",
        &format!("gcs_forward = \"udpout:{}\"", gcs.local_addr().unwrap()),
    );
    edit_config(&config, "gcs_control = false", "gcs_control = true");
    let bus = Bus::in_namespace("gcs-test", &ns).unwrap();
    let state = bus.subscriber::<VehicleState>().unwrap();
    let mut bridge = command("sar-px4-bridge", &ns);
    bridge.arg("--config").arg(&config);
    let bridge = Proc::spawn(bridge);
    let mut sim = command("sar-sim-vehicle", &ns);
    sim.args(["--bind", "127.0.0.1:0", "--peer", &format!("127.0.0.1:{port}")]);
    let _sim = Proc::spawn(sim);

    // The ground station hears the vehicle's own heartbeat through the bridge.
    let mut decoder = Decoder::datagram();
    let mut buf = [0u8; 2048];
    let mut bridge_addr = None;
    let end = Instant::now() + Duration::from_secs(10);
    let mut heard = false;
    while Instant::now() < end && !heard {
        if let Ok((n, from)) = gcs.recv_from(&mut buf) {
            bridge_addr = Some(from);
            heard = decoder.decode(&buf[..n]).iter().any(|(h, m)| {
                h.system_id == 1 && h.component_id == 1 && matches!(m, MavMessage::HEARTBEAT(_))
            });
        }
    }
    assert!(heard, "no vehicle heartbeat reached the ground station");
    // PX4 arms only with a global position: wait until GNSS reports.
    assert!(
        wait_for(&state, Duration::from_secs(10), |s| s.gps_fix.is_3d()).is_some(),
        "no GNSS fix"
    );
    // And its commands reach the vehicle: arm from the "ground station".
    let mut enc = Encoder::new(255, 190);
    let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    gcs.send_to(&enc.encode(&arm), bridge_addr.unwrap()).unwrap();
    let armed = wait_for(&state, Duration::from_secs(5), |s| s.armed);
    assert!(
        armed.is_some(),
        "the ground station's arm command did not reach the vehicle"
    );
    assert!(
        bridge
            .wait_stderr(
                &["ground station sent COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM"],
                Duration::from_secs(5)
            )
            .is_some(),
        "a ground station's command is logged"
    );
}

/// Another host on the vehicle's network: it speaks for the autopilot from its own address
/// (armed, offboard, home 5 km away) and sends ARM to the ground-station forward, while the
/// real ground station (read-only) sends ARM too. Nothing of it reaches the vehicle or the
/// state, the bridge sends it nothing, and every refusal is counted.
#[test]
fn an_intruder_cannot_arm_through_the_gcs_port_redirect_the_setpoints_or_move_home() {
    use mavlink::dialects::common::{COMMAND_LONG_DATA, MavCmd, MavMessage};
    use sar_mavlink::codec::Encoder;
    let ns = namespace();
    let dir = scratch(&ns);
    let port = free_udp_port();
    let gcs = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    let config = config_with_link(&dir, &format!("udpin:127.0.0.1:{port}"));
    edit_config(
        &config,
        "# gcs_forward = \"udpout:127.0.0.1:14550\"",
        &format!("gcs_forward = \"udpout:{}\"", gcs.local_addr().unwrap()),
    );
    let bus = Bus::in_namespace("intruder-test", &ns).unwrap();
    let state = bus.subscriber::<VehicleState>().unwrap();
    let links = bus.subscriber::<LinkReport>().unwrap();
    let mut bridge = command("sar-px4-bridge", &ns);
    bridge.arg("--config").arg(&config);
    let bridge = Proc::spawn(bridge);
    let mut sim = command("sar-sim-vehicle", &ns);
    sim.args(["--bind", "127.0.0.1:0", "--peer", &format!("127.0.0.1:{port}")]);
    let _sim = Proc::spawn(sim);
    let before =
        wait_for(&state, Duration::from_secs(10), |s| s.home_valid).expect("the real vehicle's home");
    assert!(
        bridge
            .wait_stderr(&["locked to the autopilot"], Duration::from_secs(5))
            .is_some()
    );
    // Where the bridge's forward is: the address the ground station hears it from.
    let mut buf = [0u8; 2048];
    let end = Instant::now() + Duration::from_secs(10);
    let bridge_gcs = loop {
        if let Ok((_, from)) = gcs.recv_from(&mut buf) {
            break from;
        }
        assert!(Instant::now() < end, "nothing forwarded to the ground station");
    };
    let mut enc = Encoder::new(255, 190);
    let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    gcs.send_to(&enc.encode(&arm), bridge_gcs).unwrap();
    let mut peer = python_with(
        &["intruder", &port.to_string(), "3"],
        &[("GCS_PORT", bridge_gcs.port().to_string())],
    );
    // Every state while the intruder speaks: the real vehicle's, disarmed, home unmoved.
    let mut states = 0;
    while peer.try_wait().unwrap().is_none() {
        while let Some(s) = state.try_recv().unwrap() {
            states += 1;
            assert!(!s.armed, "armed by the intruder: {s:?}");
            assert_eq!(s.home, before.home, "home moved by the intruder");
            assert_ne!(s.flight_mode, FlightMode::Offboard);
        }
        bus.wait(Duration::from_millis(20));
    }
    assert!(states > 10, "the real vehicle's state kept coming ({states})");
    let out = peer.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(got["sent"].as_u64().unwrap() >= 30, "{got}");
    assert_eq!(
        got["from_autopilot_port"],
        serde_json::json!({}),
        "the bridge answered the intruder: {got}"
    );
    assert_eq!(got["from_gcs_port"], 0, "{got}");
    let sent = got["sent"].as_u64().unwrap();
    let report = wait_for(&links, Duration::from_secs(5), |r| {
        r.foreign_datagrams >= sent && r.gcs_refused >= 1
    })
    .expect("the intruder's datagrams and the ground station's ARM counted");
    assert_eq!(report.status, LinkStatus::Connected);
    assert!(
        bridge
            .wait_stderr(
                &["ground station's COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM not forwarded"],
                Duration::from_secs(5)
            )
            .is_some()
    );
    let last = wait_for(&state, Duration::from_secs(5), |_| true).unwrap();
    assert!(!last.armed && last.home == before.home);
}

#[test]
fn a_heartbeat_from_another_address_while_the_bridge_starts_cannot_take_the_link() {
    // The shipped link form, on ports of this test: bound to P, hearing only Q.
    let ns = namespace();
    let dir = scratch(&ns);
    let (port, vehicle_port) = (free_udp_port(), free_udp_port());
    let config = config_with_link(&dir, &format!("udp:127.0.0.1:{port}->127.0.0.1:{vehicle_port}"));
    let bus = Bus::in_namespace("first-sender-test", &ns).unwrap();
    let state = bus.subscriber::<VehicleState>().unwrap();
    let links = bus.subscriber::<LinkReport>().unwrap();
    let mut bridge = command("sar-px4-bridge", &ns);
    bridge.arg("--config").arg(&config);
    let bridge = Proc::spawn(bridge);
    assert!(
        bridge
            .wait_stderr(&["bridging"], Duration::from_secs(10))
            .is_some()
    );
    // Before the autopilot: an armed "PX4" in offboard with a home 5 km away.
    let peer = python_with(
        &["intruder", &port.to_string(), "2"],
        &[("GCS_PORT", free_udp_port().to_string())],
    );
    let out = peer.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        got["from_autopilot_port"],
        serde_json::json!({}),
        "answered: {got}"
    );
    wait_for(&links, Duration::from_secs(5), |r| r.foreign_datagrams >= 10)
        .expect("the first sender's datagrams counted and dropped");
    let mut sim = command("sar-sim-vehicle", &ns);
    sim.args([
        "--bind",
        &format!("127.0.0.1:{vehicle_port}"),
        "--peer",
        &format!("127.0.0.1:{port}"),
    ]);
    let _sim = Proc::spawn(sim);
    let real = wait_for(&state, Duration::from_secs(10), |s| s.home_valid).expect("the real vehicle's home");
    assert!(
        (real.home.lat_deg - 47.397742).abs() < 1e-4,
        "home {:?}",
        real.home
    );
    assert!(
        !real.armed && real.flight_mode != FlightMode::Offboard,
        "{real:?}"
    );
}

/// A bridge on a loopback port of its own, nothing else running; its port and a bus.
fn bridge_alone(ns: &str) -> (Proc, u16, Bus) {
    let dir = scratch(ns);
    let port = free_udp_port();
    let config = config_with_link(&dir, &format!("udpin:127.0.0.1:{port}"));
    let bus = Bus::in_namespace("bridge-test", ns).unwrap();
    let mut bridge = command("sar-px4-bridge", ns);
    bridge.arg("--config").arg(&config);
    let bridge = Proc::spawn(bridge);
    assert!(
        bridge
            .wait_stderr(&["bridging"], Duration::from_secs(10))
            .is_some()
    );
    (bridge, port, bus)
}

/// As a real autopilot on a link in another MAVLink mode (or ArduPilot's defaults): only a
/// 1 Hz heartbeat until asked. The bridge asks for every stream it needs at its rate, the
/// state fills in, and the link judged on heartbeats never flaps.
#[test]
fn an_autopilot_that_streams_nothing_until_asked_gets_its_streams_and_never_flaps_the_link() {
    let ns = namespace();
    let (_bridge, port, bus) = bridge_alone(&ns);
    let state = bus.subscriber::<VehicleState>().unwrap();
    let links = bus.subscriber::<LinkReport>().unwrap();
    let peer = python(&["silent-autopilot", &port.to_string(), "14"]);
    let filled = wait_for(&state, Duration::from_secs(20), |s| {
        s.home_valid
            && s.gps_fix == GpsFix::Fix3d
            && s.battery_voltage > 15.0
            && s.landed_state == LandedState::InAir
            && s.position_geo.lat_deg > 47.3
    });
    assert!(filled.is_some(), "the state never filled in");
    let connected = wait_for(&links, Duration::from_secs(5), |r| {
        r.status == LinkStatus::Connected
    })
    .unwrap();
    // Eight more heartbeat periods on the bridge's clock.
    let later = wait_for(&links, Duration::from_secs(15), |r| {
        r.stamp_ns > connected.stamp_ns + 8_000_000_000
    })
    .expect("link reports go on");
    assert_eq!(later.losses, 0, "the link flapped: {later:?}");
    assert_eq!(later.status, LinkStatus::Connected);
    assert_eq!(later.streams_missing, 0);
    let out = peer.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let asked: Vec<(u64, f64)> = got["requests"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["id"].as_u64().unwrap(), r["interval_us"].as_f64().unwrap()))
        .collect();
    // ATTITUDE_QUATERNION 50 Hz, GLOBAL_POSITION_INT 50 Hz, HOME_POSITION 1 Hz, ...
    for (id, interval) in [
        (31, 20_000.0),
        (33, 20_000.0),
        (32, 33_333.0),
        (24, 200_000.0),
        (1, 500_000.0),
        (147, 1e6),
        (245, 500_000.0),
        (242, 1e6),
    ] {
        assert!(
            asked
                .iter()
                .any(|(i, us)| *i == id && (us - interval).abs() < 1.0),
            "message {id} not asked for at {interval} us: {asked:?}"
        );
    }
    assert!(
        !asked.iter().any(|(i, _)| *i == 65),
        "RC_CHANNELS asked for without a mission switch"
    );
}

/// An autopilot that is not PX4 (its heartbeat says ArduPilot) is refused with the reason,
/// not flown with misread modes: no state is published, its frames are counted.
#[test]
fn an_autopilot_that_is_not_px4_is_refused_with_the_reason() {
    let ns = namespace();
    let (bridge, port, bus) = bridge_alone(&ns);
    let state = bus.subscriber::<VehicleState>().unwrap();
    let links = bus.subscriber::<LinkReport>().unwrap();
    let peer = python_with(
        &["silent-autopilot", &port.to_string(), "4"],
        &[("AUTOPILOT", "ardupilot".into())],
    );
    assert!(
        bridge
            .wait_stderr(
                &["refusing the autopilot", "MAV_AUTOPILOT_ARDUPILOTMEGA, not PX4"],
                Duration::from_secs(10)
            )
            .is_some()
    );
    let report =
        wait_for(&links, Duration::from_secs(10), |r| r.foreign_frames >= 2).expect("its heartbeats counted");
    assert_eq!(report.status, LinkStatus::NeverConnected);
    let out = peer.wait_with_output().unwrap();
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(got["requests"], serde_json::json!([]), "nothing asked of it");
    assert!(
        state.try_recv().unwrap().is_none(),
        "a state was published for it"
    );
}

/// A pymavlink autopilot whose boot clock is three hours ahead of ours and runs 50 ppm
/// fast: the bridge's TIMESYNC estimate is within a millisecond on loopback, its states
/// carry mission-clock stamps, and the tracker locates detections with them.
#[test]
fn the_bridge_time_syncs_to_an_autopilot_clock_hours_away_and_drifting() {
    use sar_interfaces::time::monotonic_ns;
    let ns = namespace();
    let port = free_udp_port();
    let dir = scratch(&ns);
    let config = config_with_link(&dir, &format!("udpin:127.0.0.1:{port}"));
    let bus = Bus::in_namespace("timesync-test", &ns).unwrap();
    let links = bus.subscriber::<LinkReport>().unwrap();
    let states = bus.subscriber::<VehicleState>().unwrap();
    let detections = bus.publisher::<Detections>().unwrap();
    let rois = bus.subscriber::<RoiArray>().unwrap();
    let mut bridge = command("sar-px4-bridge", &ns);
    bridge.arg("--config").arg(&config);
    let bridge = Proc::spawn(bridge);
    assert!(
        bridge
            .wait_stderr(&["bridging"], Duration::from_secs(10))
            .is_some()
    );
    let mut tracker = command("sar-tracker", &ns);
    tracker
        .arg("--config")
        .arg(&config)
        .env("SAR_STATE_DIR", dir.join("state"));
    let tracker = Proc::spawn(tracker);
    assert!(
        tracker
            .wait_stderr(&["tracking"], Duration::from_secs(10))
            .is_some()
    );
    let (offset_s, ppm) = (3.0 * 3600.0 + 0.4321, 50.0);
    let peer = python_with(
        &["drifting-vehicle", &port.to_string(), "14"],
        &[("OFFSET_S", offset_s.to_string()), ("DRIFT_PPM", ppm.to_string())],
    );

    // The autopilot's clock minus ours, at our time t.
    let truth = |t: u64| offset_s * 1e9 + ppm * 1e-6 * t as f64;
    let synced = wait_for(&links, Duration::from_secs(20), |r| r.clock_synced).expect("time sync converges");
    // A few seconds more, so the drift is measured too.
    let r = wait_for(&links, Duration::from_secs(20), |r| {
        r.stamp_ns > synced.stamp_ns + 4_000_000_000
    })
    .unwrap();
    let error_ns = r.clock_offset_ns as f64 - truth(r.stamp_ns);
    eprintln!(
        "time sync: offset error {:.3} ms, round trip {} us, drift {:.1} ppm",
        error_ns / 1e6,
        r.clock_rtt_ns / 1000,
        r.clock_drift_ppm
    );
    assert!(
        error_ns.abs() < 1e6,
        "offset off by {:.3} ms: {r:?}",
        error_ns / 1e6
    );

    // States on the mission clock: stamped when measured, not hours away, not on arrival.
    while states.try_recv().unwrap().is_some() {}
    let s = wait_for(&states, Duration::from_secs(5), |s| {
        s.clock_synced && s.home_valid
    })
    .unwrap();
    let age = monotonic_ns() as i64 - s.position_time_ns() as i64;
    assert!((0..200_000_000).contains(&age), "position stamped {age} ns ago");

    // Detections stamped at those states' times are located: the vehicle hovers 30 m over
    // home, so a box at the image centre is at home.
    let mut located = None;
    for k in 0..6u64 {
        let s = wait_for(&states, Duration::from_secs(5), |s| s.clock_synced).unwrap();
        let mut d = Detections {
            frame_sequence: k,
            capture_time_ns: s.position_time_ns().min(s.attitude_time_ns()),
            image_width: 640,
            image_height: 480,
            ..Default::default()
        };
        sar_interfaces::Vector::push(
            &mut d.items,
            Detection {
                bbox: BoundingBox {
                    x1: 310.0,
                    y1: 230.0,
                    x2: 330.0,
                    y2: 250.0,
                },
                class_id: 0,
                score: 0.9,
            },
        )
        .unwrap();
        detections.publish_copy(&d).unwrap();
        if let Some(a) = wait_for(&rois, Duration::from_secs(2), |a| !a.items.is_empty()) {
            located = Some(a);
            break;
        }
    }
    let a = located.expect("an ROI from detections stamped on the mission clock");
    let p = a.items[0].position_ned;
    assert!(
        p.north.hypot(p.east) < 2.0,
        "ROI at {p:?}, the vehicle is over home"
    );
    let out = peer.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    drop((bridge, tracker));
}

/// MAVLink 2 signing on the autopilot link: a pymavlink autopilot that signs and takes
/// only signed frames gets the bridge's (signed) stream requests and fills the state; an
/// unsigned HOME_POSITION 5 km away sent from the autopilot's own socket is counted and
/// dropped, home stays.
#[test]
fn with_signing_only_the_autopilots_signed_frames_count_and_the_bridges_are_signed() {
    let ns = namespace();
    let dir = scratch(&ns);
    let port = free_udp_port();
    let key = "3f".repeat(32);
    let key_file = dir.join("mavlink.key");
    std::fs::write(&key_file, &key).unwrap();
    let config = config_with_link(&dir, &format!("udpin:127.0.0.1:{port}"));
    edit_config(
        &config,
        "# signing_key_file = \"/etc/sar/mavlink-signing.key\"",
        &format!("signing_key_file = \"{}\"", key_file.display()),
    );
    let bus = Bus::in_namespace("signing-test", &ns).unwrap();
    let state = bus.subscriber::<VehicleState>().unwrap();
    let links = bus.subscriber::<LinkReport>().unwrap();
    let mut bridge = command("sar-px4-bridge", &ns);
    bridge.arg("--config").arg(&config);
    let bridge = Proc::spawn(bridge);
    assert!(
        bridge
            .wait_stderr(
                &["MAVLink 2 signing on the autopilot link"],
                Duration::from_secs(10)
            )
            .is_some()
    );
    let peer = python_with(
        &["silent-autopilot", &port.to_string(), "10"],
        &[("SIGNING_KEY", key)],
    );
    let filled = wait_for(&state, Duration::from_secs(20), |s| {
        s.home_valid && s.gps_fix == GpsFix::Fix3d && s.position_geo.lat_deg > 47.3
    })
    .expect("the signed streams never came (were the requests signed?)");
    assert!(
        (filled.home.lat_deg - 47.397742).abs() < 1e-6,
        "{:?}",
        filled.home
    );
    let report =
        wait_for(&links, Duration::from_secs(15), |r| r.unsigned_frames >= 3).expect("the spoofs counted");
    assert_eq!(report.status, LinkStatus::Connected);
    let last = wait_for(&state, Duration::from_secs(5), |_| true).unwrap();
    assert!(
        (last.home.lat_deg - 47.397742).abs() < 1e-6,
        "home moved: {:?}",
        last.home
    );
    let out = peer.wait_with_output().unwrap();
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(got["spoofs"].as_u64().unwrap() >= 3, "{got}");
}
