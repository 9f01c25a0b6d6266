//! Every failsafe rule proven in a whole simulated mission with an injected fault: the
//! supervisor, simulated vehicle, bridge, failsafe, planner, tracker and camera as real
//! processes, in lock-step, so every time asserted is simulated time and exact on any
//! machine at any load.

use sar_system_tests::*;

fn fault(text: &str) -> SmallSim {
    let mut sim = SmallSim::new("synthetic");
    sim.scenario_extra = text.to_string();
    sim
}

fn show(run: &SimRun) -> String {
    format!("{}\n--- stderr (tail) ---\n{}", run.stdout, tail(&run.stderr, 60))
}

fn tail(text: &str, lines: usize) -> String {
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

#[test]
fn ground_link_lost_holds_within_a_second_then_returns_home_after_ten() {
    let run = fault("[[fault]]\nkind = \"ground_link_loss\"\nstart_s = 60.0\nend_s = 400.0\n").run();
    let log = show(&run);
    assert!(run.success, "{log}");
    let (hold, why) = run.first("Hold").unwrap_or_else(|| panic!("no hold: {log}"));
    assert_eq!(why, "LinkLoss", "{log}");
    assert!(
        hold > 60.0 && hold - 60.0 <= 1.0,
        "hold {:.2} s after the loss: {log}",
        hold - 60.0
    );
    let (rth, why) = run
        .first("ReturnToLaunch")
        .unwrap_or_else(|| panic!("no return: {log}"));
    assert_eq!(why, "LinkLoss", "{log}");
    assert!(
        (rth - hold - 10.0).abs() <= 0.5,
        "return {:.2} s after the hold: {log}",
        rth - hold
    );
    let (from_home, disarmed) = run.final_position();
    assert!(from_home < 3.0 && disarmed, "not landed at home: {log}");
    assert!(run.stdout.contains("result: ENDED SAFELY"), "{log}");
}

#[test]
fn battery_warns_at_twenty_and_lands_where_it_is_at_fifteen() {
    // About 97 % at 60 s: 77 % lost leaves under 20 %; 5 % more at 90 s, under 15 %.
    // The paper's two thresholds alone: energy to home (on by default) would send the
    // vehicle home at 20 % already (15 % auto-land + 5 % reserve), its own test is below.
    let mut sim = fault(
        "[[fault]]\nkind = \"battery_drain\"\nat_s = 60.0\npercent = 77.0\n\
         [[fault]]\nkind = \"battery_drain\"\nat_s = 90.0\npercent = 5.0\n",
    );
    sim.config_edits.push((
        "battery_land_percent = 15.0".into(),
        "battery_land_percent = 15.0\nenergy_to_home = false".into(),
    ));
    let run = sim.run();
    let log = show(&run);
    assert!(run.success, "{log}");
    let (warn, why) = run.first("Warn").unwrap_or_else(|| panic!("no warning: {log}"));
    assert_eq!(why, "BatteryLow", "{log}");
    assert!((60.0..=61.0).contains(&warn), "warned at {warn}: {log}");
    let (land, why) = run.first("Land").unwrap_or_else(|| panic!("no landing: {log}"));
    assert_eq!(why, "BatteryCritical", "{log}");
    assert!((90.0..=91.0).contains(&land), "landed at {land}: {log}");
    assert!(
        run.first("ReturnToLaunch").is_none(),
        "no return home first: {log}"
    );
    let (from_home, disarmed) = run.final_position();
    assert!(
        disarmed && from_home > 10.0,
        "landed where it was, not at home: {log}"
    );
}

#[test]
fn a_predicted_fence_breach_returns_home_before_the_fence_is_passed_by_the_margin() {
    // A 9.5 m/s gust toward the east edge on the eastbound leg (from 62 s): PX4's
    // controller rejects it within a second, but the first states after it say 14.5 m/s
    // over the ground, whose stop (about 57 m) lies past the fence.
    let run =
        fault("[[fault]]\nkind = \"wind\"\nstart_s = 63.0\nend_s = 66.0\nnorth_m_s = 0.0\neast_m_s = 9.5\n")
            .run();
    let log = show(&run);
    assert!(run.success, "{log}");
    let (_, why) = run
        .first("ReturnToLaunch")
        .unwrap_or_else(|| panic!("no return: {log}"));
    assert_eq!(why, "Geofence", "{log}");
    let outside = run
        .stdout
        .lines()
        .find_map(|l| l.trim().strip_prefix("outside the fence by at most "))
        .map(|m| m.trim_end_matches(" m").parse::<f64>().unwrap())
        .unwrap_or(0.0);
    assert!(
        outside <= 2.0,
        "{outside} m outside the fence (margin 2 m): {log}"
    );
    let (from_home, disarmed) = run.final_position();
    assert!(from_home < 10.0 && disarmed, "{log}");
}

fn killed(service: &str, at_s: f64, max_sim_s: Option<f64>) -> SimRun {
    let mut sim = SmallSim::new("synthetic");
    sim.restart.push((service.into(), "{ mode = \"never\" }".into()));
    sim.args = vec!["--kill".into(), format!("{service}@{at_s}")];
    if let Some(m) = max_sim_s {
        sim.args.extend(["--max-sim-time".into(), m.to_string()]);
    }
    sim.run()
}

#[test]
fn a_planner_killed_and_not_restarted_holds_within_a_second_then_returns() {
    let run = killed("planner", 60.0, None);
    let log = show(&run);
    assert!(run.success, "{log}");
    assert!(run.stdout.contains("killed planner at 60.0 s"), "{log}");
    let (hold, why) = run.first("Hold").unwrap_or_else(|| panic!("no hold: {log}"));
    assert!(why == "ProcessLoss" || why == "PlannerStale", "{why}: {log}");
    assert!((60.0..=61.0).contains(&hold), "held at {hold}: {log}");
    let (rth, _) = run
        .first("ReturnToLaunch")
        .unwrap_or_else(|| panic!("no return: {log}"));
    assert!(
        (rth - hold - 10.0).abs() <= 0.5,
        "returned {:.2} s after the hold: {log}",
        rth - hold
    );
    let (from_home, disarmed) = run.final_position();
    assert!(from_home < 3.0 && disarmed, "{log}");
}

/// The first `t_s=` (or `t=`) value on a stderr line holding `needle`.
fn logged_time(stderr: &str, needle: &str) -> Option<f64> {
    let line = stderr.lines().find(|l| l.contains(needle))?;
    let at = line
        .find(" t_s=")
        .map(|i| i + 5)
        .or_else(|| line.find(" t=").map(|i| i + 3))?;
    line[at..]
        .trim_start_matches('"')
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .next()?
        .parse()
        .ok()
}

#[test]
fn with_the_failsafe_killed_the_bridge_holds_within_half_a_second() {
    let run = killed("failsafe", 60.0, Some(80.0));
    let log = show(&run);
    assert!(run.stdout.contains("killed failsafe at 60.0 s"), "{log}");
    let t = logged_time(&run.stderr, "holding: no failsafe state heard")
        .unwrap_or_else(|| panic!("the bridge did not hold: {log}"));
    assert!(t > 60.0 && t <= 60.55, "held at {t}: {log}");
    // The hold is the stack's own, so the planner waits for it to be released, which it
    // never is with no live failsafe: the vehicle stays in Hold to the end.
    assert!(
        run.stderr
            .contains("Watchdog holds the vehicle: waiting, the mission goes on when it lets go"),
        "{log}"
    );
    assert!(!run.stderr.contains("asking for offboard"), "{log}");
    let modes = run.flight_modes();
    let after: Vec<&str> = modes
        .iter()
        .filter(|(_, t)| *t > 60.0)
        .map(|(m, _)| m.as_str())
        .collect();
    assert_eq!(after, ["Hold"], "{modes:?}");
}

#[test]
fn with_the_bridge_killed_the_vehicle_applies_com_of_loss_t_as_px4_does() {
    let run = killed("px4-bridge", 60.0, Some(75.0));
    let log = show(&run);
    assert!(run.stdout.contains("killed px4-bridge at 60.0 s"), "{log}");
    let t = logged_time(&run.stderr, "offboard setpoints stopped (COM_OF_LOSS_T)")
        .unwrap_or_else(|| panic!("the vehicle did not hold: {log}"));
    assert!(t > 60.5 && t <= 61.1, "held at {t} (COM_OF_LOSS_T = 1 s): {log}");
    // PX4 takes COM_OBL_RC_ACT's mode, which the bridge set to Hold (PX4's default is
    // Position mode, hovering with nobody on the sticks).
    assert!(
        run.stderr
            .contains("mode Offboard -> Hold (offboard setpoints stopped"),
        "{log}"
    );
    // The failsafe blames the silent bridge, not the planner it starved.
    let (hold, why) = run.first("Hold").unwrap_or_else(|| panic!("no hold: {log}"));
    assert_eq!(why, "VehicleUnheard", "{log}");
    assert!((60.0..=61.5).contains(&hold), "held at {hold}: {log}");
}

#[test]
fn the_pilot_switching_mode_pauses_the_planner_for_good() {
    let mut sim = fault("[[fault]]\nkind = \"mode_switch\"\nat_s = 60.0\nmode = \"hold\"\n");
    sim.args = vec!["--max-sim-time".into(), "120".into()];
    let run = sim.run();
    let log = show(&run);
    assert!(
        run.stderr
            .contains("paused: Pilot has the vehicle: switched to Hold by the pilot"),
        "{log}"
    );
    assert!(
        !run.stderr.contains("asking for offboard"),
        "took control back: {log}"
    );
    assert!(run.stdout.contains("  Paused after "), "{log}");
    let modes = run.flight_modes();
    let after: Vec<&str> = modes
        .iter()
        .filter(|(_, t)| *t >= 60.0)
        .map(|(m, _)| m.as_str())
        .collect();
    assert_eq!(after, ["Hold"], "{modes:?}");
    assert!(run.failsafe_events().iter().all(|(_, a, _)| a == "None"), "{log}");
}

/// Without auto-start, the pilot's RC mission switch is what starts the mission: nothing
/// flies before it is moved up (at 20 s), the whole mission after.
#[test]
fn the_pilots_rc_mission_switch_starts_the_mission() {
    let mut sim = fault("[[fault]]\nkind = \"rc_switch\"\nat_s = 20.0\nchannel = 7\npwm = 1900\n");
    sim.config_edits = vec![
        ("auto_start = true".into(), "auto_start = false".into()),
        (
            "mission_switch_channel = 0".into(),
            "mission_switch_channel = 7".into(),
        ),
    ];
    let run = sim.run();
    let log = show(&run);
    assert!(run.success, "{log}");
    assert!(run.stderr.contains("mission switch is up"), "{log}");
    assert!(
        run.stderr.contains("mission start: pre-flight checks passed"),
        "{log}"
    );
    let modes = run.flight_modes();
    let takeoff = modes
        .iter()
        .find(|(m, _)| m == "Takeoff")
        .unwrap_or_else(|| panic!("never took off: {modes:?}"));
    // The timeline is in whole seconds; RC comes at 5 Hz, arming takes a round trip.
    assert!(
        takeoff.1 >= 20.0 && takeoff.1 <= 22.0,
        "took off at {}: {modes:?}",
        takeoff.1
    );
}

#[test]
fn a_link_flapping_every_half_second_for_a_minute_holds_at_most_once() {
    let run =
        fault("[[fault]]\nkind = \"ground_link_loss\"\nstart_s = 60.0\nend_s = 120.0\nperiod_s = 1.0\n")
            .run();
    let log = show(&run);
    assert!(run.success, "{log}");
    let holds = run
        .failsafe_events()
        .iter()
        .filter(|(_, a, _)| a == "Hold")
        .count();
    assert!(holds <= 1, "{holds} holds: {log}");
}

#[test]
fn energy_to_home_returns_before_twenty_percent_on_a_long_range_mission() {
    let mut sim = SmallSim::new("synthetic");
    sim.scenario = Some(
        "name = \"long-range-2500x100\"\nseed = 5\n\
         home = { lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }\n\
         [geofence]\npolygon = [[0.0, 0.0], [0.0, 100.0], [2500.0, 100.0], [2500.0, 0.0]]\n\
         [flight]\naltitude_m = 40.0\nspeed_m_s = 5.0\nrtl_altitude_m = 45.0\n\
         [battery]\ninitial_percent = 60.0\n\
         [victims]\ncount = 0\n"
            .into(),
    );
    let run = sim.run();
    let log = show(&run);
    assert!(run.success, "{log}");
    let (_, why) = run
        .first("ReturnToLaunch")
        .unwrap_or_else(|| panic!("no return: {log}"));
    assert_eq!(why, "EnergyToHome", "{log}");
    let line = run
        .stderr
        .lines()
        .find(|l| l.contains("(EnergyToHome): battery "))
        .unwrap_or_else(|| panic!("{log}"));
    let pct: f64 = line
        .split("battery ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(pct > 20.0, "returned at {pct} %: {log}");
    assert!(
        run.first("Warn")
            .is_none_or(|(t, _)| t > run.first("ReturnToLaunch").unwrap().0),
        "{log}"
    );
    let (from_home, disarmed) = run.final_position();
    assert!(from_home < 3.0 && disarmed, "home with the reserve: {log}");
}

#[test]
fn gnss_lost_holds_at_once_then_lands_if_it_persists() {
    let run = fault("[[fault]]\nkind = \"gps_loss\"\nstart_s = 60.0\nend_s = 900.0\n").run();
    let log = show(&run);
    assert!(run.success, "{log}");
    let (hold, why) = run.first("Hold").unwrap_or_else(|| panic!("no hold: {log}"));
    assert_eq!(why, "GpsLoss", "{log}");
    // GPS_RAW_INT comes at 5 Hz: the fix is known lost within 0.2 s.
    assert!((60.0..=60.5).contains(&hold), "held at {hold}: {log}");
    let (land, _) = run.first("Land").unwrap_or_else(|| panic!("no landing: {log}"));
    assert!(
        (land - hold - 10.0).abs() <= 0.1,
        "landed {:.2} s after the hold: {log}",
        land - hold
    );
    assert!(run.final_position().1, "{log}");
}

#[test]
fn perception_gone_warns_then_returns_home() {
    let run = killed("camera", 60.0, None);
    let log = show(&run);
    assert!(run.success, "{log}");
    let (warn, why) = run.first("Warn").unwrap_or_else(|| panic!("no warning: {log}"));
    assert_eq!(why, "PerceptionLoss", "{log}");
    assert!((60.0..=61.0).contains(&warn), "warned at {warn}: {log}");
    let (rth, why) = run
        .first("ReturnToLaunch")
        .unwrap_or_else(|| panic!("no return: {log}"));
    assert_eq!(why, "PerceptionLoss", "{log}");
    // 30 s without perception (perception_rth_s), the first 5 of them to notice silence.
    assert!(
        (rth - warn - 25.0).abs() <= 0.5,
        "returned {:.2} s after the warning: {log}",
        rth - warn
    );
    let (from_home, disarmed) = run.final_position();
    assert!(from_home < 3.0 && disarmed, "{log}");
}

/// `sar up` with the vehicle's configuration (`deploy/sar.toml`: no auto-start) and a
/// simulated vehicle attached: nothing arms by itself; `sar mission start` is refused with
/// each failing pre-flight check named (no detector, a detector on the test pattern, PX4's
/// failsafe parameters at PX4's defaults); once the operator has fixed them (parameters set
/// from a ground station, as in QGroundControl) it starts.
#[test]
fn on_the_vehicle_nothing_arms_until_sar_mission_start_after_the_checks() {
    use sar_interfaces::ipc::Bus;
    use sar_interfaces::messages::*;
    use std::time::Duration;
    let ns = namespace();
    let dir = scratch(&ns);
    let port = free_udp_port();
    let config = dir.join("sar.toml");
    std::fs::copy(repo_root().join("deploy/sar.toml"), &config).unwrap();
    edit_config(
        &config,
        "link = \"udp:127.0.0.1:14540->127.0.0.1:14580\"",
        &format!("link = \"udpin:127.0.0.1:{port}\""),
    );
    set_scenario(&config, "tests/fixtures/small.toml");
    let gcs = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    edit_config(
        &config,
        "# gcs_forward = \"udpout:127.0.0.1:14550\"",
        &format!("gcs_forward = \"udpout:{}\"", gcs.local_addr().unwrap()),
    );
    // The ground station writes PX4's parameters: it needs control of the forward.
    edit_config(&config, "gcs_control = false", "gcs_control = true");
    let cfg = format!("\"--config\", \"{}\"", config.display());
    let manifest = dir.join("launch.toml");
    std::fs::write(
        &manifest,
        format!(
            "[[service]]\nname = \"sim-vehicle\"\nbinary = \"sar-sim-vehicle\"\n\
             args = [\"--scenario\", \"{small}\", \"--time-scale\", \"1\", \"--bind\", \"127.0.0.1:0\", \"--peer\", \"127.0.0.1:{port}\"]\n\
             [[service]]\nname = \"px4-bridge\"\nbinary = \"sar-px4-bridge\"\nargs = [{cfg}]\n\
             [[service]]\nname = \"failsafe\"\nbinary = \"sar-failsafe\"\nargs = [{cfg}]\n\
             [[service]]\nname = \"planner\"\nbinary = \"sar-planner\"\nargs = [{cfg}]\ndepends_on = [\"px4-bridge\", \"failsafe\"]\n",
            small = repo_root().join("tests/fixtures/small.toml").display(),
        ),
    )
    .unwrap();
    let bus = Bus::in_namespace("preflight-test", &ns).unwrap();
    let states = bus.subscriber::<VehicleState>().unwrap();
    let detections = bus.publisher::<Detections>().unwrap();
    let mut up = command("sar", &ns);
    up.current_dir(repo_root())
        .env("SAR_STATE_DIR", dir.join("state"))
        .args(["up", "--manifest"])
        .arg(&manifest);
    let up = Proc::spawn(up);
    // Real time (`sar up` runs on the companion's clock, so the simulator must too).
    // Ready in every way the autopilot can be (time-synced, fix, home): 40 states later
    // it is still disarmed, and the planner sent nothing.
    let ready = wait_for(&states, Duration::from_secs(30), |s| {
        s.clock_synced && s.home_valid && s.gps_fix == GpsFix::Fix3d && s.link == LinkStatus::Connected
    })
    .expect("the vehicle is ready");
    assert!(!ready.armed);
    let mut later = 0;
    while later < 40 {
        let s = wait_for(&states, Duration::from_secs(10), |_| true).expect("states flow");
        assert!(!s.armed, "armed by itself: {s:?}");
        later += 1;
    }
    // No detector running: the start is refused and the planner names the check.
    let start = || {
        command("sar", &ns)
            .args(["mission", "start", "--wait", "5"])
            .output()
            .unwrap()
    };
    let refused = start();
    assert!(!refused.status.success());
    let named = up.wait_stderr(
        &[
            "mission start refused",
            "no detections",
            "PX4 failsafe parameters differ",
        ],
        Duration::from_secs(10),
    );
    let named = named.expect("the failing checks are not named");
    // The simulated PX4 boots with PX4's defaults: these five differ from [failsafe].
    assert!(
        named.contains("GF_ACTION, NAV_DLL_ACT, BAT_LOW_THR, BAT_CRIT_THR, COM_OBL_RC_ACT ("),
        "{named}"
    );
    // A detector speaks (here the test, at 5 Hz), first on the camera's test pattern.
    let origin = std::sync::Arc::new(std::sync::atomic::AtomicU32::new(FrameOrigin::TestPattern as u32));
    let beat = std::thread::spawn({
        let (ns, origin) = (ns.clone(), origin.clone());
        move || {
            let bus = Bus::in_namespace("detector-stand-in", &ns).unwrap();
            let p = bus.publisher::<Detections>().unwrap();
            for i in 0..150u64 {
                let camera = origin.load(std::sync::atomic::Ordering::Relaxed) == FrameOrigin::Camera as u32;
                p.publish(|d| {
                    d.frame_sequence = i;
                    d.frame_origin = if camera {
                        FrameOrigin::Camera
                    } else {
                        FrameOrigin::TestPattern
                    };
                })
                .unwrap();
                if !bus.wait(Duration::from_millis(200)) {
                    break;
                }
            }
        }
    });
    drop(detections);
    assert!(!start().status.success());
    assert!(
        up.wait_stderr(
            &["mission start refused", "streams TestPattern frames"],
            Duration::from_secs(10)
        )
        .is_some(),
        "a detector on the test pattern passed"
    );
    // The operator sets PX4's parameters from the ground station; PX4 announces them.
    set_px4_params_from_a_ground_station(&gcs);
    let links = bus.subscriber::<LinkReport>().unwrap();
    let consistent = wait_for(&links, Duration::from_secs(10), |l| {
        l.px4_params == Px4ParamCheck::Consistent
    });
    assert!(
        consistent.is_some(),
        "the bridge did not hear the new parameter values"
    );
    // The planner takes inputs before commands: once these are on the bus, a start sees them.
    let seen = bus.subscriber::<Detections>().unwrap();
    origin.store(FrameOrigin::Camera as u32, std::sync::atomic::Ordering::Relaxed);
    assert!(
        wait_for(&seen, Duration::from_secs(10), |d| d.frame_origin
            == FrameOrigin::Camera)
        .is_some()
    );
    let started = start();
    assert!(
        started.status.success(),
        "{}",
        String::from_utf8_lossy(&started.stderr)
    );
    assert!(
        wait_for(&states, Duration::from_secs(30), |s| s.armed).is_some(),
        "did not arm after the start"
    );
    up.signal(libc::SIGTERM);
    let _ = beat.join();
}

/// What an operator does in QGroundControl: set the five failsafe parameters PX4 boots
/// without, through the bridge's ground-station forward.
fn set_px4_params_from_a_ground_station(gcs: &std::net::UdpSocket) {
    use mavlink::dialects::common::{MavMessage, PARAM_SET_DATA};
    use sar_mavlink::codec::Encoder;
    use sar_mavlink::px4::{ParamValue, param_id};
    let mut buf = [0u8; 2048];
    let (_, bridge) = gcs
        .recv_from(&mut buf)
        .expect("the bridge forwards the vehicle's stream to the ground station");
    let mut enc = Encoder::new(255, 190);
    for (name, value) in [
        ("GF_ACTION", ParamValue::Int(3)),
        ("NAV_DLL_ACT", ParamValue::Int(2)),
        ("BAT_LOW_THR", ParamValue::Float(0.20)),
        ("BAT_CRIT_THR", ParamValue::Float(0.15)),
        ("COM_OBL_RC_ACT", ParamValue::Int(5)),
    ] {
        let (param_value, param_type) = value.to_wire();
        let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value,
            target_system: 1,
            target_component: 1,
            param_id: param_id(name),
            param_type,
        });
        gcs.send_to(&enc.encode(&set), bridge).unwrap();
    }
}
