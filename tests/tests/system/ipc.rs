//! Frames and ROI arrays between real processes through iceoryx2 shared memory.

use sar_camera::TestPattern;
use sar_interfaces::StaticVec;
use sar_interfaces::Vector;
use sar_interfaces::messages::{GeoPoint, Ned, Roi, RoiArray, RoiState, pixel_checksum};
use sar_system_tests::*;
use std::io::Write;
use std::process::Stdio;
use std::time::Duration;

#[test]
fn frames_arrive_intact_and_in_order_across_processes() {
    let ns = namespace();
    let mut echo = command("sar", &ns);
    echo.args(["echo", "frames", "--json", "--count", "40", "--timeout", "20"]);
    let mut echo = Proc::spawn(echo);
    // The subscriber exists before the first frame, so none is missed.
    assert!(
        echo.wait_stderr(&["subscribed"], Duration::from_secs(20))
            .is_some()
    );
    let mut camera = command("sar-camera", &ns);
    camera.args(["--fps", "30", "--count", "400"]);
    let _camera = Proc::spawn(camera);

    let lines = echo.collect_stdout(Duration::from_secs(30));
    assert_eq!(
        echo.wait_exit(Duration::from_secs(5)).map(|s| s.success()),
        Some(true)
    );
    assert_eq!(lines.len(), 40, "{lines:?}");
    let pattern = TestPattern::new(640, 480);
    let mut expected = vec![0u8; 640 * 480 * 3];
    let mut last = None;
    for line in &lines {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let seq = v["header"]["sequence"].as_u64().unwrap();
        assert_eq!(v["header"]["width"], 640);
        assert_eq!(v["header"]["height"], 480);
        assert_eq!(v["bytes"], 640 * 480 * 3);
        if let Some(prev) = last {
            assert_eq!(seq, prev + 1, "frames out of order or lost");
        }
        last = Some(seq);
        pattern.fill(seq, &mut expected);
        assert_eq!(
            v["checksum"].as_u64().unwrap() as u32,
            pixel_checksum(&expected),
            "frame {seq} damaged"
        );
    }
}

fn roi_array(revision: u64, n: u32) -> RoiArray {
    let mut items = StaticVec::new();
    for id in 1..=n {
        let f = id as f64 + revision as f64 * 0.001;
        items
            .push(Roi {
                id,
                state: if id % 3 == 0 {
                    RoiState::Confirmed
                } else {
                    RoiState::Tentative
                },
                position_ned: Ned::new(f * 3.5, -f * 1.25, 0.0),
                position_geo: GeoPoint {
                    lat_deg: 47.397742 + f * 1e-5,
                    lon_deg: 8.545594 - f * 1e-5,
                    alt_m: 488.0,
                },
                covariance: [1.5, 0.1, 0.1, 2.5],
                confidence: 0.5 + (id % 5) as f32 * 0.1,
                class_id: 0,
                hits: id,
                first_seen_ns: revision * 1_000_000,
                last_seen_ns: revision * 1_000_000 + id as u64,
            })
            .unwrap();
    }
    RoiArray {
        stamp_ns: revision * 1000,
        revision,
        items,
    }
}

#[test]
fn roi_arrays_arrive_intact_and_in_order_across_processes() {
    let ns = namespace();
    let mut echo = command("sar", &ns);
    echo.args(["echo", "rois", "--json", "--count", "20", "--timeout", "20"]);
    let mut echo = Proc::spawn(echo);
    assert!(
        echo.wait_stderr(&["subscribed"], Duration::from_secs(20))
            .is_some()
    );

    let sent: Vec<RoiArray> = (0..20).map(|r| roi_array(r, 100 + r as u32)).collect();
    let mut publisher = command("sar", &ns);
    publisher
        .args(["pub", "rois", "-", "--rate", "50"])
        .stdin(Stdio::piped());
    let mut publisher = publisher.spawn().unwrap();
    {
        let mut stdin = publisher.stdin.take().unwrap();
        for a in &sent {
            writeln!(stdin, "{}", serde_json::to_string(a).unwrap()).unwrap();
        }
    }
    assert!(publisher.wait().unwrap().success());

    let lines = echo.collect_stdout(Duration::from_secs(20));
    assert_eq!(lines.len(), 20);
    for (line, want) in lines.iter().zip(&sent) {
        let got: RoiArray = serde_json::from_str(line).unwrap();
        if &got != want {
            let diff = got.items.iter().zip(want.items.iter()).find(|(a, b)| a != b);
            panic!(
                "revision {} changed in transit: first differing ROI {diff:?}",
                want.revision
            );
        }
        assert_eq!(got.items.len(), 100 + want.revision as usize);
    }
}

#[test]
fn a_malformed_message_is_refused_with_the_field_named() {
    let ns = namespace();
    let out = command("sar", &ns)
        .args(["pub", "rois", r#"{"stamp_ns":1,"revision":"two","items":[]}"#])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("revision"), "{err}");
}

#[test]
fn ipc_benchmark_reports_both_transports_as_json() {
    let ns = namespace();
    let out = command("sar", &ns)
        .args([
            "bench",
            "ipc",
            "--samples",
            "30",
            "--sizes",
            "65536,921600",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let results = v["results"].as_array().unwrap();
    // Every transport at every size asked for, each with every sample measured.
    let mut rows: Vec<(String, u64)> = results
        .iter()
        .map(|r| {
            assert_eq!(r["samples"], 30, "{r}");
            (
                r["transport"].as_str().unwrap().to_string(),
                r["bytes"].as_u64().unwrap(),
            )
        })
        .collect();
    rows.sort();
    let want: Vec<(String, u64)> = [
        ("iceoryx2", 65536),
        ("iceoryx2", 921600),
        ("unix_socket", 65536),
        ("unix_socket", 921600),
    ]
    .iter()
    .map(|(t, b)| (t.to_string(), *b))
    .collect();
    assert_eq!(rows, want);
    assert_eq!(v["ratios"].as_array().map(Vec::len), Some(2), "{v}");
}

/// The graph file is the one place a topic's producers and consumers are named: on the
/// real bus, a node the graph names is refused any port it does not declare.
#[test]
fn a_node_is_refused_a_topic_the_graph_does_not_give_it() {
    use sar_interfaces::ipc::Bus;
    use sar_interfaces::messages::{Detections, Setpoint};
    let ns = namespace();
    let tracker = Bus::in_namespace("tracker", &ns).unwrap();
    assert!(tracker.subscriber::<Detections>().is_ok());
    assert!(tracker.publisher::<RoiArray>().is_ok());
    let refused = tracker
        .publisher::<Setpoint>()
        .err()
        .expect("the tracker gives no setpoints");
    let e = refused.to_string();
    assert!(
        e.contains("deploy/graph.toml") && e.contains("sar/planner/setpoint/v1") && e.contains("tracker"),
        "{e}"
    );
    assert!(tracker.frame_subscriber().is_err(), "the tracker takes no frames");
    // A process the graph does not name (a tool, a test) is not held to it.
    let tool = Bus::in_namespace("graph-test", &ns).unwrap();
    assert!(tool.publisher::<Setpoint>().is_ok());
}

/// `sar topics --graph` prints who gives and takes each topic, from the same file.
#[test]
fn the_graph_table_names_each_topics_producers_and_consumers() {
    let out = command("sar", &namespace())
        .args(["topics", "--graph", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let row = |name: &str| {
        v["topics"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["topic"] == name)
            .cloned()
            .unwrap_or_else(|| panic!("{name} missing: {v}"))
    };
    let setpoints = row("sar/planner/setpoint/v1");
    assert_eq!(setpoints["producers"], serde_json::json!(["planner"]));
    for consumer in ["px4-bridge", "failsafe", "recorder"] {
        assert!(
            setpoints["consumers"]
                .as_array()
                .unwrap()
                .iter()
                .any(|c| c == consumer),
            "{setpoints}"
        );
    }
    assert_eq!(
        row("sar/sim/clock/v2")["producers"],
        serde_json::json!(["(runtime)"])
    );
}

#[test]
fn topics_lists_live_services_with_their_ports_and_nodes() {
    let ns = namespace();
    let mut camera = command("sar-camera", &ns);
    camera.args(["--fps", "20"]);
    let camera = Proc::spawn(camera);
    assert!(
        camera
            .wait_stderr(&["publishing frames"], Duration::from_secs(10))
            .is_some()
    );
    let mut echo = command("sar", &ns);
    echo.args(["echo", "frames", "--count", "1000", "--timeout", "20"]);
    let _echo = Proc::spawn(echo);
    // Poll until the echo process has connected (it may take a moment to start).
    let end = std::time::Instant::now() + Duration::from_secs(10);
    let frames = loop {
        let out = command("sar", &ns).args(["topics", "--json"]).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let found = v["topics"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["name"] == "sar/camera/frames/v1")
            .cloned();
        match found {
            // Nodes and port counts are read one after the other: wait for both to agree.
            Some(f)
                if f["subscribers"] == 1
                    && f["nodes"].as_array().unwrap().iter().any(|n| n == "sar-echo") =>
            {
                break f;
            }
            other => {
                assert!(
                    std::time::Instant::now() < end,
                    "frame topic never showed its subscriber: {other:?}"
                );
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    };
    assert_eq!(frames["publishers"], 1, "{frames}");
    let nodes: Vec<&str> = frames["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert!(
        nodes.contains(&"camera") && nodes.contains(&"sar-echo"),
        "{nodes:?}"
    );
}

#[test]
fn the_synthetic_camera_renders_from_the_vehicle_pose_across_processes() {
    use sar_interfaces::messages::{Quaternion, VehicleState};
    use sar_interfaces::optics::{Camera, Pose};
    use sar_sim_world::render::World;
    let ns = namespace();
    let dir = scratch(&ns);
    let config = dir.join("sar.toml");
    std::fs::write(
        &config,
        format!(
            "[camera]\nsource = \"synthetic\"\nfps = 20\n[mission]\nscenario = \"{}\"\n",
            repo_root().join("deploy/scenarios/paper.toml").display()
        ),
    )
    .unwrap();
    let bus = sar_interfaces::ipc::Bus::in_namespace("render-test", &ns).unwrap();
    let states = bus.publisher::<VehicleState>().unwrap();
    let frames = bus.frame_subscriber().unwrap();
    let mut camera = command("sar-camera", &ns);
    camera.arg("--config").arg(&config);
    let _camera = Proc::spawn(camera);
    let s = sar_interfaces::scenario::Scenario::paper_default();
    let v = s.victims()[3];
    let state = VehicleState {
        stamp_ns: 123_456_789_000,
        position_ned: Ned::new(v.position[0], v.position[1], -40.0),
        attitude: Quaternion {
            w: 0.9,
            x: 0.0,
            y: 0.0,
            z: 0.4359,
        },
        ..Default::default()
    };
    let end = std::time::Instant::now() + Duration::from_secs(15);
    let frame = loop {
        assert!(std::time::Instant::now() < end, "no rendered frame");
        states.publish_copy(&state).unwrap();
        if let Some(f) = frames.recv_timeout(Duration::from_millis(200)).unwrap()
            && f.user_header().capture_time_ns == state.stamp_ns
        {
            break f;
        }
    };
    let mut expected = vec![0u8; 640 * 480 * 3];
    World::new(&s).render(
        &Camera::new(640, 480, s.camera.hfov_deg, s.camera.mount_pitch_deg),
        &Pose::from_state(&state),
        &mut expected,
    );
    assert_eq!(
        pixel_checksum(frame.payload()),
        pixel_checksum(&expected),
        "the frame is the world seen from that pose"
    );
}

/// A Pi camera module through libcamera: the camera service runs the configured app (here
/// a stand-in for `rpicam-vid`, `tests/peers/fake_rpicam_vid.py`) with the size and rate
/// substituted, converts its I420 frames, and starts it again when it ends.
#[test]
fn a_libcamera_app_streams_frames_and_is_started_again_when_it_ends() {
    let ns = namespace();
    let dir = scratch(&ns);
    let config = dir.join("libcamera.toml");
    let fake = repo_root().join("tests/peers/fake_rpicam_vid.py");
    std::fs::write(
        &config,
        format!(
            "[camera]\nsource = \"libcamera\"\nwidth = 64\nheight = 48\nfps = 30\nlibcamera_command = [\"python3\", \"{}\", \"{{width}}\", \"{{height}}\", \"{{fps}}\"]\n",
            fake.display()
        ),
    )
    .unwrap();
    let mut echo = command("sar", &ns);
    echo.args(["echo", "frames", "--json", "--count", "8", "--timeout", "30"]);
    let mut echo = Proc::spawn(echo);
    assert!(
        echo.wait_stderr(&["subscribed"], Duration::from_secs(20))
            .is_some()
    );
    let mut camera = command("sar-camera", &ns);
    camera.arg("--config").arg(&config);
    let camera = Proc::spawn(camera);
    let lines = echo.collect_stdout(Duration::from_secs(40));
    assert_eq!(lines.len(), 8, "{lines:?}");
    // Every frame is one of the app's five greys, converted exactly.
    let greys: Vec<u32> = (0..5u8)
        .map(|n| {
            let px = sar_camera::yuv::bt601(16 + 20 * n, 128, 128);
            pixel_checksum(&px.repeat(64 * 48))
        })
        .collect();
    let shades: Vec<usize> = lines
        .iter()
        .map(|line| {
            let v: serde_json::Value = serde_json::from_str(line).unwrap();
            assert_eq!(
                (v["header"]["width"].as_u64(), v["header"]["height"].as_u64()),
                (Some(64), Some(48))
            );
            assert_eq!(v["header"]["origin"], "camera", "{v}");
            let sum = v["checksum"].as_u64().unwrap() as u32;
            greys
                .iter()
                .position(|g| *g == sum)
                .unwrap_or_else(|| panic!("a frame no app wrote: {v}"))
        })
        .collect();
    // Within one run of the app the greys only rise (a subscriber that falls behind may
    // miss some: iceoryx2 drops the oldest); a fall is the app started again.
    assert!(
        shades.windows(2).all(|w| w[1] != w[0]),
        "a frame repeated: {shades:?}"
    );
    assert!(
        shades.windows(2).any(|w| w[1] < w[0]),
        "the app was not started again: {shades:?}"
    );
    assert!(
        camera
            .wait_stderr(&["reopening the camera"], Duration::from_secs(5))
            .is_some()
    );
}
