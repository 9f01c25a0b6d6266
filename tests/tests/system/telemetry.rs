//! `sar-telemetry` against a ground station written with Zenoh's own Python package
//! (`tests/peers/zenoh_ground.py`): a real Zenoh session over TCP, the vehicle in client
//! mode connecting to the ground, the bus on one side, the ground's samples and queries on
//! the other.

use sar_interfaces::Vector;
use sar_interfaces::ipc::{Bus, Publisher};
use sar_interfaces::messages::*;
use sar_system_tests::*;
use sar_system_tests::{ground_summary as summary, python_ground as ground};
use std::time::Duration;

/// `sim_clock`: the telemetry takes its time from `sar/sim/clock` (the test moves it).
fn telemetry(ns: &str, port: u16, vehicle: &str, sim_clock: bool) -> Proc {
    let dir = scratch(ns);
    let config = dir.join("telemetry.toml");
    std::fs::write(
        &config,
        format!("[telemetry]\nvehicle_id = \"{vehicle}\"\nconnect = [\"tcp/127.0.0.1:{port}\"]\n"),
    )
    .unwrap();
    let mut c = command("sar-telemetry", ns);
    c.arg("--config").arg(&config);
    if sim_clock {
        c.env(sar_interfaces::clock::CLOCK_ENV, "sim");
    }
    let p = Proc::spawn(c);
    assert!(
        p.wait_stderr(&["telemetry up"], Duration::from_secs(30))
            .is_some()
    );
    p
}

/// Returns once the telemetry has begun a whole pass after this call: it drains every input
/// at the start of a pass and publishes the ground link at its end, so the second link
/// published after everything queued now is read was published by a pass that began after
/// this call (what the test published before it was taken). Events from two topics are
/// numbered in the order the telemetry takes them, which is the order of its passes, not
/// of the publishes: without this a pass can read an empty ROI topic, then a failsafe
/// change published after the ROIs.
fn after_a_whole_pass(ground_link: &sar_interfaces::ipc::Subscriber<GroundLink>) {
    while ground_link.try_recv().unwrap().is_some() {}
    for _ in 0..2 {
        assert!(
            wait_for(ground_link, Duration::from_secs(30), |_| true).is_some(),
            "the telemetry published no ground link"
        );
    }
}

/// Answers `c` as the planner does when it pauses.
fn planner_accepts(results: &Publisher<MissionCommandResult>, c: &MissionCommand) {
    results
        .publish_copy(&MissionCommandResult {
            sequence: c.sequence,
            kind: c.kind,
            source: c.source,
            accepted: true,
            note: static_str("paused by an operator: holding"),
            ..Default::default()
        })
        .unwrap();
}

fn roi_list(revision: u64, id: u32) -> RoiArray {
    let mut r = RoiArray {
        stamp_ns: revision,
        revision,
        ..Default::default()
    };
    r.items
        .push(Roi {
            id,
            state: RoiState::Confirmed,
            confidence: 0.9,
            position_ned: Ned {
                north: 12.0,
                east: 34.0,
                down: 0.0,
            },
            ..Default::default()
        })
        .unwrap();
    r
}

/// States at 50 Hz reach the ground at most at 5 Hz, as JSON; the ROI confirmation and the
/// failsafe's transition are numbered events; the ground's heartbeat is the bus's ground
/// link; a late joiner's query gets the newest state, ROIs and route.
#[test]
fn the_ground_gets_state_at_five_hz_events_in_order_and_answers_to_late_joiners() {
    let ns = namespace();
    let port = free_tcp_port();
    let g = ground(port, "t1", &["--wait-events", "2", "--wait-key", "route"]);
    let _t = telemetry(&ns, port, "t1", true);
    let bus = Bus::in_namespace("telemetry-test", &ns).unwrap();
    let ground_link = bus.subscriber::<GroundLink>().unwrap();
    // The ground's heartbeat arrives as a Zenoh ground link: the session is up both ways.
    let link = wait_for(&ground_link, Duration::from_secs(30), |g| {
        g.via == GroundLinkVia::Zenoh && g.last_heard_ns().is_some()
    });
    assert!(link.is_some(), "no ground link from the heartbeat");
    let clock = bus.publisher::<SimClock>().unwrap();
    let states = bus.publisher::<VehicleState>().unwrap();
    let rois = bus.publisher::<RoiArray>().unwrap();
    let failsafe = bus.publisher::<FailsafeState>().unwrap();
    let planner = bus.publisher::<PlannerStatus>().unwrap();
    failsafe.publish_copy(&FailsafeState::default()).unwrap();
    // 3 s of states at 50 Hz on the mission clock the test moves: the telemetry's rate
    // limit reads that clock, so what it may send does not depend on this machine.
    let sent_states = 150u64;
    for i in 0..sent_states {
        let t = i * 20_000_000;
        clock
            .publish_copy(&SimClock {
                now_ns: t,
                ..Default::default()
            })
            .unwrap();
        states
            .publish_copy(&VehicleState {
                stamp_ns: t,
                battery_percent: 80.0,
                ..Default::default()
            })
            .unwrap();
    }
    rois.publish_copy(&roi_list(1, 5)).unwrap();
    after_a_whole_pass(&ground_link);
    failsafe
        .publish_copy(&FailsafeState {
            stamp_ns: 7,
            action: FailsafeAction::Hold,
            reason: FailsafeReason::LinkLoss,
            ..Default::default()
        })
        .unwrap();
    let mut status = PlannerStatus {
        mode: PlannerMode::Sweep,
        ..Default::default()
    };
    status
        .route
        .push(GroundPoint {
            north: 1.0,
            east: 2.0,
        })
        .unwrap();
    planner.publish_copy(&status).unwrap();
    let s = summary(g);
    let state = &s["counts"]["sar/t1/state"];
    let n = state.as_u64().unwrap_or(0);
    assert!(n >= 1, "{s}");
    // 2.98 s of mission time at 5 Hz from 0: 0, 0.2, …, 2.8 s, 15 at most.
    assert!(
        n <= 15,
        "{n} states at the ground of {sent_states} on the bus over 2.98 s: {s}"
    );
    assert_eq!(s["encodings"]["sar/t1/state"], "application/json");
    let events = s["events_live"].as_array().unwrap();
    assert_eq!(events.len(), 2, "{s}");
    assert_eq!(events[0]["seq"], 1);
    assert_eq!(events[0]["kind"], "roi_confirmed");
    assert_eq!(events[0]["roi"]["id"], 5);
    assert_eq!(events[1]["seq"], 2);
    assert_eq!(events[1]["kind"], "failsafe");
    assert_eq!(events[1]["action"], "hold");
    // The late joiner's query: the newest of every key.
    for key in ["sar/t1/state", "sar/t1/rois", "sar/t1/route", "sar/t1/failsafe"] {
        assert!(
            s["latest_keys"].as_array().unwrap().contains(&key.into()),
            "{key} not answered: {s}"
        );
    }
    assert_eq!(s["latest"]["sar/t1/rois"]["items"][0]["id"], 5);
    assert_eq!(s["events_queried"].as_array().unwrap().len(), 2);
}

/// Events made while no ground station is reachable are kept: a station that comes up
/// later asks for the events after the last it has (none) and gets them all, in order.
#[test]
fn events_made_while_the_ground_is_away_reach_it_in_order_when_it_comes() {
    let ns = namespace();
    let port = free_tcp_port();
    // Nothing listens on the port yet: the vehicle starts anyway and keeps trying.
    let t = telemetry(&ns, port, "t2", false);
    let bus = Bus::in_namespace("telemetry-test", &ns).unwrap();
    let ground_link = bus.subscriber::<GroundLink>().unwrap();
    let rois = bus.publisher::<RoiArray>().unwrap();
    let failsafe = bus.publisher::<FailsafeState>().unwrap();
    failsafe.publish_copy(&FailsafeState::default()).unwrap();
    for (i, id) in [3u32, 4, 9].into_iter().enumerate() {
        rois.publish_copy(&roi_list(i as u64 + 1, id)).unwrap();
    }
    after_a_whole_pass(&ground_link);
    failsafe
        .publish_copy(&FailsafeState {
            action: FailsafeAction::ReturnToLaunch,
            reason: FailsafeReason::BatteryLow,
            ..Default::default()
        })
        .unwrap();
    after_a_whole_pass(&ground_link);
    // The station asks for the events until its query is answered with all four.
    let g = ground(port, "t2", &["--wait-queried", "4", "--since", "0"]);
    let s = summary(g);
    let seqs: Vec<u64> = s["events_queried"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["seq"].as_u64().unwrap())
        .collect();
    assert_eq!(seqs, [1, 2, 3, 4], "{s}");
    let ids: Vec<u64> = s["events_queried"].as_array().unwrap()[..3]
        .iter()
        .map(|e| e["roi"]["id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, [3, 4, 9]);
    assert_eq!(s["events_queried"][3]["action"], "return_to_launch");
    assert!(
        t.wait_stderr(&["ground reachable"], Duration::from_secs(10))
            .is_some()
    );
}

/// A ground station's commands as Zenoh queries: Hold goes to the planner and Land to the
/// bridge over the bus (this test answers for both), each query answered with the outcome
/// and the station logged; once the failsafe lands the vehicle, a Resume or a Return is
/// refused by its priority before anything reaches the bus.
#[test]
fn ground_commands_are_answered_with_their_outcome_and_the_failsafe_keeps_priority() {
    let ns = namespace();
    let port = free_tcp_port();
    let bus = Bus::in_namespace("command-test", &ns).unwrap();
    let mission_commands = bus.subscriber::<MissionCommand>().unwrap();
    let vehicle_commands = bus.subscriber::<VehicleCommand>().unwrap();
    let mission_results = bus.publisher::<MissionCommandResult>().unwrap();
    let vehicle_results = bus.publisher::<CommandResult>().unwrap();
    let failsafe = bus.publisher::<FailsafeState>().unwrap();
    let states = bus.publisher::<VehicleState>().unwrap();
    let ground_link = bus.subscriber::<GroundLink>().unwrap();
    let texts = bus.publisher::<AutopilotText>().unwrap();
    let g = ground(
        port,
        "c1",
        &[
            "--station",
            "ops-tent",
            "--wait-key",
            "state",
            "--commands",
            "hold,land,resume,return_home",
            "--add-roi",
            r#"{"north": 120.5, "east": 40}"#,
        ],
    );
    let t = telemetry(&ns, port, "c1", false);
    failsafe.publish_copy(&FailsafeState::default()).unwrap();
    assert!(
        wait_for(&ground_link, Duration::from_secs(30), |g| g.via
            == GroundLinkVia::Zenoh
            && g.last_heard_ns().is_some())
        .is_some(),
        "the session never came up"
    );
    // PX4's words reach the ground too.
    texts
        .publish_copy(&AutopilotText {
            severity: 2,
            text: static_str("Preflight Fail: vertical velocity unstable"),
            ..Default::default()
        })
        .unwrap();
    // The station waits for a state before it commands.
    states.publish_copy(&VehicleState::default()).unwrap();
    let hold = wait_for(&mission_commands, Duration::from_secs(30), |c| {
        c.source == CommandSource::Ground
    })
    .expect("the Hold reached the planner's topic");
    assert_eq!(hold.kind, MissionCommandKind::Pause);
    planner_accepts(&mission_results, &hold);
    let land = wait_for(&vehicle_commands, Duration::from_secs(30), |c| {
        c.source == CommandSource::Ground
    })
    .expect("the Land reached the bridge's topic");
    assert_eq!(land.kind, CommandKind::Land);
    // The failsafe lands too (battery); then the bridge says the autopilot took the Land.
    failsafe
        .publish_copy(&FailsafeState {
            action: FailsafeAction::Land,
            reason: FailsafeReason::BatteryCritical,
            ..Default::default()
        })
        .unwrap();
    vehicle_results
        .publish_copy(&CommandResult {
            sequence: land.sequence,
            kind: land.kind,
            source: land.source,
            outcome: CommandOutcome::Accepted,
            ..Default::default()
        })
        .unwrap();
    // A place to look at goes to the planner even under the failsafe (it moves nothing now).
    let add = wait_for(&mission_commands, Duration::from_secs(30), |c| {
        c.source == CommandSource::Ground
    })
    .expect("the ROI to add reached the planner's topic");
    assert_eq!(add.kind, MissionCommandKind::AddRoi);
    assert_eq!((add.target.north, add.target.east), (120.5, 40.0));
    mission_results
        .publish_copy(&MissionCommandResult {
            sequence: add.sequence,
            kind: add.kind,
            source: add.source,
            accepted: true,
            note: static_str("ROI 1000001 added at (120.5, 40.0) m: it is in the route"),
            ..Default::default()
        })
        .unwrap();
    let s = summary(g);
    let answers: Vec<(String, String, String)> = s["commands"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let a = &c["answers"][0]["ok"];
            (
                c["name"].as_str().unwrap().to_owned(),
                a["outcome"].as_str().unwrap_or("none").to_owned(),
                a["reason"].as_str().unwrap_or("").to_owned(),
            )
        })
        .collect();
    let expect = |n: &str, o: &str, r: &str| (n.to_owned(), o.to_owned(), r.to_owned());
    assert_eq!(
        answers,
        vec![
            expect("hold", "accepted", "paused by an operator: holding"),
            expect("land", "accepted", "the autopilot accepted it"),
            expect("resume", "refused", "failsafe Land is in force"),
            expect("return_home", "refused", "failsafe Land is in force"),
            expect(
                "add_roi",
                "accepted",
                "ROI 1000001 added at (120.5, 40.0) m: it is in the route"
            ),
        ],
        "{s}"
    );
    for c in s["commands"].as_array().unwrap() {
        assert_eq!(c["answers"][0]["ok"]["station"], "ops-tent");
        assert_eq!(c["answers"][0]["encoding"], "application/json");
    }
    assert_eq!(
        s["latest"]["sar/c1/statustext"]["text"], "Preflight Fail: vertical velocity unstable",
        "{s}"
    );
    // Refused by the failsafe's priority: nothing else reached the bus.
    assert!(mission_commands.try_recv().unwrap().is_none());
    assert!(vehicle_commands.try_recv().unwrap().is_none());
    assert!(
        t.saw_stderr(
            &["ground command", "command=\"land\"", "station=ops-tent"],
            Duration::from_secs(5)
        )
        .is_some(),
        "the sender is logged"
    );
    // Every command is an event every station sees (asked for after the commands).
    let commanded: Vec<&str> = s["events_queried"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == "command")
        .map(|e| e["command"].as_str().unwrap())
        .collect();
    assert_eq!(
        commanded,
        vec!["hold", "land", "resume", "return_home", "add_roi"],
        "{s}"
    );
}

/// A station that is a client of the ground router, configured by `config`.
fn station(config: &std::path::Path, vehicle: &str, args: &[&str]) -> Proc {
    let mut c = std::process::Command::new("python3");
    c.arg(repo_root().join("tests/peers/zenoh_ground.py"))
        .arg("--config")
        .arg(config)
        .args(["--vehicle", vehicle, "--timeout", "30"])
        .args(args);
    let p = Proc::spawn(c);
    assert!(wait_line(&p.stdout, &["ready"], Duration::from_secs(60)).is_some());
    p
}

/// The secured deployment `sar ground certs` writes: a router with mutual TLS, a password
/// per identity and access control (`sar ground router`), the vehicle a client of it. A
/// viewer watches the state but its Hold never reaches the vehicle (the router refuses it,
/// and counts it); an operator's Hold is answered; a station with a wrong password gets
/// nothing.
#[test]
fn over_tls_a_viewer_watches_an_operator_commands_and_a_stranger_gets_nothing() {
    let ns = namespace();
    let dir = scratch(&ns);
    let port = free_tcp_port();
    let certs = dir.join("certs");
    let made = std::process::Command::new(bin("sar-ground"))
        .args(["certs", "--out"])
        .arg(&certs)
        .args(["--vehicles", "s1", "--router-names", "localhost"])
        .args(["--endpoint", &format!("tls/localhost:{port}")])
        .output()
        .unwrap();
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    for f in [
        "ca.pem",
        "router.pem",
        "s1.pem",
        "viewer.json5",
        "operator.json5",
        "router.json5",
        "users.txt",
    ] {
        assert!(certs.join(f).exists(), "{f} not written");
    }
    let mut r = std::process::Command::new(bin("sar-ground"));
    r.args(["router", "--config"]).arg(certs.join("router.json5"));
    let router = Proc::spawn(r);
    assert!(
        router
            .wait_stderr(&["router up"], Duration::from_secs(30))
            .is_some()
    );
    let config = dir.join("vehicle.toml");
    std::fs::write(
        &config,
        format!(
            "[telemetry]\nvehicle_id = \"s1\"\nconnect = [\"tls/localhost:{port}\"]\nzenoh_config = \"{}\"\n",
            certs.join("s1.json5").display()
        ),
    )
    .unwrap();
    let mut t = command("sar-telemetry", &ns);
    t.arg("--config").arg(&config);
    let t = Proc::spawn(t);
    assert!(
        t.wait_stderr(&["Zenoh session open"], Duration::from_secs(30))
            .is_some()
    );
    // The vehicle's state, ten times a second while the stations come and go.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let publishing = {
        let (stop, ns) = (stop.clone(), ns.clone());
        std::thread::spawn(move || {
            let bus = Bus::in_namespace("tls-state", &ns).unwrap();
            let states = bus.publisher::<VehicleState>().unwrap();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                states.publish_copy(&VehicleState::default()).unwrap();
                bus.wait(Duration::from_millis(100));
            }
        })
    };
    let bus = Bus::in_namespace("tls-test", &ns).unwrap();
    let mission_commands = bus.subscriber::<MissionCommand>().unwrap();
    let mission_results = bus.publisher::<MissionCommandResult>().unwrap();

    let viewer = summary(station(
        &certs.join("viewer.json5"),
        "s1",
        &[
            "--station",
            "watcher",
            "--wait-key",
            "state",
            "--commands",
            "hold",
        ],
    ));
    assert!(
        viewer["counts"]["sar/s1/state"].as_u64().unwrap_or(0) >= 1,
        "the viewer sees nothing: {viewer}"
    );
    assert_eq!(
        viewer["commands"][0]["answers"],
        serde_json::json!([]),
        "a viewer's Hold was answered: {viewer}"
    );
    assert!(
        mission_commands.try_recv().unwrap().is_none(),
        "a viewer's Hold reached the planner"
    );
    assert!(
        router
            .saw_stderr(
                &["access control refused", "sar/s1/cmd/hold"],
                Duration::from_secs(10)
            )
            .is_some(),
        "the router did not count the refusal"
    );

    let operator = station(
        &certs.join("operator.json5"),
        "s1",
        &["--station", "ops", "--wait-key", "state", "--commands", "hold"],
    );
    let hold = wait_for(&mission_commands, Duration::from_secs(30), |c| {
        c.source == CommandSource::Ground
    })
    .expect("the operator's Hold reached the planner's topic");
    planner_accepts(&mission_results, &hold);
    let operator = summary(operator);
    assert_eq!(
        operator["commands"][0]["answers"][0]["ok"]["outcome"], "accepted",
        "{operator}"
    );
    assert_eq!(operator["commands"][0]["answers"][0]["ok"]["station"], "ops");

    // A viewer and an operator forge the vehicle's samples (and another vehicle's, and an
    // invented station's heartbeat): none reaches another station. Each one's own
    // heartbeat does (the marker), so the router was passing their traffic.
    for (forger, user) in [("viewer.json5", "viewer"), ("operator.json5", "operator")] {
        let keys = [
            "sar/s1/state",
            "sar/s1/rois",
            "sar/s1/failsafe",
            "sar/s1/events/999",
            "sar/s1/mission",
            "sar/s2/state",
            "sar/ground/invented/heartbeat",
        ];
        let out = std::process::Command::new("python3")
            .arg(repo_root().join("tests/peers/zenoh_forger.py"))
            .arg("--listener")
            .arg(certs.join(if user == "viewer" {
                "operator.json5"
            } else {
                "viewer.json5"
            }))
            .arg("--forger")
            .arg(certs.join(forger))
            .args(["--user", user, "--keys", &keys.join(",")])
            .output()
            .expect("python3 with zenoh (tools/setup.sh installs it)");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(
            got["marker_seen"], true,
            "{user}'s own heartbeat never arrived: {got}"
        );
        assert_eq!(got["forged_seen"], serde_json::json!({}), "{user} forged: {got}");
    }

    // The operator's files with another password: refused at the handshake.
    let stranger = dir.join("stranger.json5");
    let text = std::fs::read_to_string(certs.join("operator.json5")).unwrap();
    let mut cfg: serde_json::Value = serde_json::from_str(&text).unwrap();
    cfg["transport"]["auth"]["usrpwd"]["password"] = "guessed".into();
    std::fs::write(&stranger, cfg.to_string()).unwrap();
    let s = summary(station(
        &stranger,
        "s1",
        &["--wait-key", "state", "--timeout", "5", "--commands", "hold"],
    ));
    let saw = s["counts"].as_object().map(|c| c.len()).unwrap_or(0);
    assert!(s.get("open_error").is_some() || saw == 0, "a stranger saw {s}");
    assert!(
        s["commands"][0]["answers"]
            .as_array()
            .is_none_or(|a| a.is_empty()),
        "{s}"
    );
    assert!(mission_commands.try_recv().unwrap().is_none());
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    publishing.join().unwrap();
}

/// The text tmux shows of `session`'s screen now.
fn screen(session: &str) -> String {
    let out = std::process::Command::new("tmux")
        .args(["capture-pane", "-p", "-t", session])
        .output()
        .expect("tmux (tools/setup.sh installs it)");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A tmux pane's output as a readiness signal: tmux copies everything the program writes
/// into a FIFO (`pipe-pane`), a thread reads it, and every chunk is a redraw after which
/// the screen is worth capturing again. No polling on a timer.
struct ScreenWatch {
    session: String,
    redraws: std::sync::mpsc::Receiver<()>,
}

impl ScreenWatch {
    fn new(session: &str, dir: &std::path::Path) -> Self {
        let fifo = dir.join("pane.fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a plain path, created once.
        assert_eq!(
            unsafe { libc::mkfifo(c.as_ptr(), 0o600) },
            0,
            "mkfifo {}",
            fifo.display()
        );
        let (tx, redraws) = std::sync::mpsc::channel();
        let path = fifo.clone();
        std::thread::spawn(move || {
            use std::io::Read;
            // Opening blocks until tmux opens the other end.
            let Ok(mut f) = std::fs::File::open(&path) else {
                return;
            };
            let mut buf = [0u8; 4096];
            while matches!(f.read(&mut buf), Ok(n) if n > 0) {
                if tx.send(()).is_err() {
                    return;
                }
            }
        });
        let ok = std::process::Command::new("tmux")
            .args([
                "pipe-pane",
                "-O",
                "-t",
                session,
                &format!("cat >> {}", fifo.display()),
            ])
            .status()
            .unwrap();
        assert!(ok.success());
        Self {
            session: session.to_string(),
            redraws,
        }
    }

    /// Waits until every needle is on the screen, checking after each redraw.
    fn wait(&self, needles: &[&str], timeout: Duration) -> Result<String, String> {
        let end = std::time::Instant::now() + timeout;
        loop {
            let s = screen(&self.session);
            if needles.iter().all(|n| s.contains(n)) {
                return Ok(s);
            }
            let left = end.saturating_duration_since(std::time::Instant::now());
            match self.redraws.recv_timeout(left) {
                Ok(()) => while self.redraws.try_recv().is_ok() {},
                Err(_) => return Err(screen(&self.session)),
            }
        }
    }
}

struct Tmux(String);

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = std::process::Command::new("tmux")
            .args(["kill-session", "-t", &self.0])
            .status();
    }
}

/// `sar ground watch` in a real terminal (tmux): it shows the vehicle, its mode and its
/// ROIs; `h` then `y` sends a Hold that reaches the planner's topic, and the answer is shown.
#[test]
fn the_terminal_ground_station_shows_the_vehicle_and_its_rois_and_sends_a_hold() {
    let ns = namespace();
    let port = free_tcp_port();
    let name = format!("sar-{ns}");
    let cmd = format!(
        "{} watch --listen tcp/127.0.0.1:{port} --station tui",
        bin("sar-ground").display()
    );
    let ok = std::process::Command::new("tmux")
        .args(["new-session", "-d", "-s", &name, "-x", "160", "-y", "50", &cmd])
        .status()
        .expect("tmux (tools/setup.sh installs it)");
    assert!(ok.success());
    let _tmux = Tmux(name.clone());
    let watch = ScreenWatch::new(&name, &scratch(&ns));
    watch
        .wait(&["sar ground", "station tui"], Duration::from_secs(30))
        .expect("the screen never came up");
    let _t = telemetry(&ns, port, "t9", false);
    let bus = Bus::in_namespace("tui-test", &ns).unwrap();
    let ground_link = bus.subscriber::<GroundLink>().unwrap();
    assert!(
        wait_for(&ground_link, Duration::from_secs(30), |g| g.via
            == GroundLinkVia::Zenoh
            && g.last_heard_ns().is_some())
        .is_some(),
        "the station's heartbeat never reached the vehicle"
    );
    let states = bus.publisher::<VehicleState>().unwrap();
    let rois = bus.publisher::<RoiArray>().unwrap();
    let planner = bus.publisher::<PlannerStatus>().unwrap();
    let mission_commands = bus.subscriber::<MissionCommand>().unwrap();
    let mission_results = bus.publisher::<MissionCommandResult>().unwrap();
    rois.publish_copy(&roi_list(1, 7)).unwrap();
    planner
        .publish_copy(&PlannerStatus {
            mode: PlannerMode::Sweep,
            ..Default::default()
        })
        .unwrap();
    // The vehicle's state at 10 Hz, as the bridge publishes it; the screen is checked
    // after each redraw.
    let shown = ["t9", "Sweep", "ROI   7", "battery 77 %"];
    let seen = (0..300).find_map(|i| {
        states
            .publish_copy(&VehicleState {
                battery_percent: 77.0,
                armed: true,
                position_ned: Ned::new(i as f64 * 0.1, 5.0, -40.0),
                ..Default::default()
            })
            .unwrap();
        watch.wait(&shown, Duration::from_millis(100)).ok()
    });
    let seen = seen.unwrap_or_else(|| panic!("the vehicle never showed:\n{}", screen(&name)));
    assert!(seen.contains("ROIs (1)"), "{seen}");
    let keys = |k: &str| {
        assert!(
            std::process::Command::new("tmux")
                .args(["send-keys", "-t", &name, k])
                .status()
                .unwrap()
                .success()
        );
    };
    keys("h");
    watch
        .wait(&["send HOLD to t9? y / n"], Duration::from_secs(10))
        .expect("no confirmation asked");
    assert!(
        mission_commands.try_recv().unwrap().is_none(),
        "sent before the confirmation"
    );
    keys("y");
    let hold = wait_for(&mission_commands, Duration::from_secs(20), |c| {
        c.source == CommandSource::Ground
    })
    .expect("the Hold reached the planner's topic");
    assert_eq!(hold.kind, MissionCommandKind::Pause);
    planner_accepts(&mission_results, &hold);
    watch
        .wait(
            &["hold from tui: Accepted (paused by an operator: holding)"],
            Duration::from_secs(20),
        )
        .unwrap_or_else(|s| panic!("the answer never showed:\n{s}"));
    keys("q");
}

/// The whole small mission with the telemetry on: a ground station receives the state,
/// the ROIs and a JPEG thumbnail of each confirmed ROI, the late joiner's query answers
/// them, and the bytes the mission cost at the default rates are counted (README figure:
/// `SAR_TEST_SHOW=1 cargo test --release -p sar-system-tests --test telemetry mission -- --nocapture`).
#[test]
fn a_ground_station_gets_state_rois_and_thumbnails_from_a_running_mission() {
    let port = free_tcp_port();
    let g = ground(
        port,
        "sar1",
        &["--wait-key", "rois", "--until-quiet", "5", "--timeout", "600"],
    );
    let mut sim = SmallSim::new("ncnn");
    sim.telemetry_port = Some(port);
    let run = sim.run();
    assert!(run.success, "{}\n{}", run.stdout, run.stderr);
    let s = summary(g);
    let counts = s["counts"].as_object().unwrap();
    assert!(counts["sar/sar1/state"].as_u64().unwrap() > 10, "{s}");
    assert!(
        counts.contains_key("sar/sar1/rois") && counts.contains_key("sar/sar1/route"),
        "{s}"
    );
    let thumbs: Vec<&String> = counts
        .keys()
        .filter(|k| k.starts_with("sar/sar1/thumb/"))
        .collect();
    let confirmed = s["events_live"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == "roi_confirmed")
        .count();
    assert!(confirmed >= 1, "{s}");
    assert_eq!(thumbs.len(), confirmed, "a thumbnail per confirmed ROI: {s}");
    for k in &thumbs {
        assert_eq!(s["encodings"][k.as_str()], "image/jpeg");
        assert!(
            s["heads"][k.as_str()].as_str().unwrap().starts_with("ffd8ff"),
            "not a JPEG: {s}"
        );
    }
    assert!(
        counts.contains_key("sar/sar1/mission"),
        "the mission's fence and home: {s}"
    );
    // Until it landed: the last mode change.
    let mission_s = run.flight_modes().last().map_or(0.0, |(_, t)| *t);
    let bytes: u64 = s["bytes"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    eprintln!(
        "telemetry: {bytes} bytes over {mission_s:.0} s of mission = {:.2} kB/s; by key: {}",
        bytes as f64 / 1000.0 / mission_s.max(1.0),
        s["bytes"]
    );
}

/// The radio out of range, as a router stopped: ROI confirmations made while it is down are
/// kept, and a station that comes back through the restarted router asks for the events
/// after the last it had and gets them, in order.
#[test]
fn a_link_cut_at_the_router_loses_no_roi_event_and_the_station_gets_them_in_order() {
    let ns = namespace();
    let dir = scratch(&ns);
    let port = free_tcp_port();
    let router_cfg = dir.join("router.json5");
    std::fs::write(
        &router_cfg,
        format!(
            "{{mode: \"router\", listen: {{endpoints: [\"tcp/127.0.0.1:{port}\"]}}, scouting: {{multicast: {{enabled: false}}}}}}"
        ),
    )
    .unwrap();
    let station_cfg = dir.join("station.json5");
    std::fs::write(
        &station_cfg,
        format!(
            "{{mode: \"client\", connect: {{endpoints: [\"tcp/127.0.0.1:{port}\"]}}, scouting: {{multicast: {{enabled: false}}}}}}"
        ),
    )
    .unwrap();
    let router = || {
        let mut r = std::process::Command::new(bin("sar-ground"));
        r.args(["router", "--config"]).arg(&router_cfg);
        let p = Proc::spawn(r);
        assert!(p.wait_stderr(&["router up"], Duration::from_secs(30)).is_some());
        p
    };
    let first = router();
    let t = telemetry(&ns, port, "cut1", false);
    assert!(
        t.wait_stderr(&["Zenoh session open"], Duration::from_secs(30))
            .is_some()
    );
    let bus = Bus::in_namespace("cut-test", &ns).unwrap();
    let rois = bus.publisher::<RoiArray>().unwrap();
    rois.publish_copy(&roi_list(1, 1)).unwrap();
    // The first station has event 1.
    let s1 = summary(station(&station_cfg, "cut1", &["--wait-queried", "1"]));
    assert_eq!(s1["events_queried"][0]["seq"], 1, "{s1}");
    drop(first);
    assert!(
        t.wait_stderr(&["ground unreachable"], Duration::from_secs(30))
            .is_some(),
        "the cut was not noticed"
    );
    // Three more ROIs confirmed while the ground is out of reach.
    let mut list = roi_list(2, 1);
    for (rev, id) in [(2u64, 2u32), (3, 3), (4, 4)] {
        list.revision = rev;
        list.stamp_ns = rev;
        let mut r = list.items[0];
        r.id = id;
        list.items.push(r).unwrap();
        rois.publish_copy(&list).unwrap();
    }
    let _second = router();
    assert!(
        t.wait_stderr(&["ground reachable"], Duration::from_secs(60))
            .is_some(),
        "the vehicle never reconnected"
    );
    let s2 = summary(station(
        &station_cfg,
        "cut1",
        &["--since", "1", "--wait-queried", "3"],
    ));
    let seqs: Vec<u64> = s2["events_queried"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["seq"].as_u64().unwrap())
        .collect();
    assert_eq!(seqs, vec![2, 3, 4], "{s2}");
    let ids: Vec<u64> = s2["events_queried"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["roi"]["id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, vec![2, 3, 4]);
}

/// The ground link over Zenoh is the one the failsafe watches: in a small mission with no
/// MAVLink ground station at all, a Zenoh station's heartbeat keeps the link up until the
/// station goes (after the first ROI); then the failsafe holds for the link's loss and
/// returns home 10 s later.
#[test]
fn the_zenoh_ground_heartbeat_stopping_triggers_the_link_loss_failsafe() {
    let port = free_tcp_port();
    // Beating every 50 ms of wall clock, against a lock-step mission held to at most four
    // times real time (`--max-speed 4`), with a link-loss time of 5 s: the station may
    // stall up to 1.25 s of wall clock, whatever the machine's pace, and a loaded machine
    // can only slow the mission. (At 3x with 0.8 s, a 0.27 s stall of the station under
    // CI's load lost the link at 3 s.) The synthetic detector: the link, not the detector,
    // is under test, and the first ROI it confirms is the station's cue to go.
    let g = ground(
        port,
        "sar1",
        &["--wait-events", "1", "--timeout", "600", "--beat-s", "0.05"],
    );
    let mut sim = SmallSim::new("synthetic");
    sim.args.extend(["--max-speed".into(), "4".into()]);
    sim.config_edits
        .push(("link_loss_s = 0.8".into(), "link_loss_s = 5.0".into()));
    sim.telemetry_port = Some(port);
    // PX4's forwarded ground station is silent the whole flight: Zenoh is the only ground link.
    sim.scenario_extra = "[[fault]]\nkind = \"ground_link_loss\"\nstart_s = 0.0\nend_s = 5000.0\n".into();
    let run = sim.run();
    let s = summary(g);
    assert!(s["counts"]["sar/sar1/rois"].as_u64().unwrap_or(0) >= 1, "{s}");
    let first_roi_s = s["events_live"][0]["at_ns"].as_f64().unwrap() / 1e9;
    let events = run.failsafe_events();
    let (hold, why) = run
        .first("Hold")
        .unwrap_or_else(|| panic!("no hold: {events:?}\n{}", run.stdout));
    assert_eq!(why, "LinkLoss", "{events:?}");
    assert!(
        hold > first_roi_s,
        "the link was lost at {hold} s, before the station went (after {first_roi_s} s): {events:?}"
    );
    let (rth, why) = run
        .first("ReturnToLaunch")
        .unwrap_or_else(|| panic!("no return: {events:?}"));
    assert_eq!(why, "LinkLoss");
    assert!(
        (rth - hold - 10.0).abs() <= 0.5,
        "return {:.2} s after the hold",
        rth - hold
    );
    assert!(run.stdout.contains("result: ENDED SAFELY"), "{}", run.stdout);
}

#[test]
fn a_router_started_through_sar_stops_on_sigterm_and_leaves_nothing_running() {
    let ns = namespace();
    let dir = scratch(&ns);
    let port = free_tcp_port();
    let config = dir.join("router.json5");
    std::fs::write(
        &config,
        format!(
            r#"{{"mode": "router", "listen": {{"endpoints": ["tcp/127.0.0.1:{port}"]}}, "scouting": {{"multicast": {{"enabled": false}}}}}}"#
        ),
    )
    .unwrap();
    let mut c = command("sar", &ns);
    c.args(["ground", "router", "--config"]).arg(&config);
    let mut router = Proc::spawn(c);
    assert!(
        router
            .wait_stderr(&["router up"], Duration::from_secs(30))
            .is_some()
    );
    assert!(std::net::TcpStream::connect(("127.0.0.1", port)).is_ok());
    router.signal(libc::SIGTERM);
    router
        .wait_exit(Duration::from_secs(10))
        .expect("sar stops on SIGTERM");
    // Nothing of it listens any more: no child was left behind.
    assert!(
        std::net::TcpStream::connect(("127.0.0.1", port)).is_err(),
        "the router still listens after sar stopped"
    );
}
