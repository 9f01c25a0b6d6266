//! The detector on the committed model: the inference process on frames the synthetic
//! camera renders in another process, the Rust decode against Ultralytics' own output on
//! the same frame, and clear refusals of broken model files.

use sar_eval::detector::{Evaluation, Truth};
use sar_inference::agreement::{Agreement, DetectOutput};
use sar_inference::decode::Candidate;
use sar_interfaces::messages::{Detections, Ned, Quaternion, VehicleState};
use sar_interfaces::optics::{Camera, Pose, victim_box};
use sar_interfaces::scenario::Scenario;
use sar_sim_world::render::{MIN_VISIBLE, World};
use sar_system_tests::*;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn model_dir() -> PathBuf {
    repo_root().join("models/yolov8n-sar")
}

/// Runs `sar-inference` with `args`, expects it to refuse to start, returns its stderr.
fn refused(ns: &str, args: &[&str]) -> String {
    let out = command("sar-inference", ns)
        .args(args)
        .current_dir(repo_root())
        .output()
        .unwrap();
    assert!(!out.status.success(), "started with {args:?}");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Publishes `state` (the camera renders from it) until the detections of the frame
/// captured at its stamp come back.
fn detections_of(
    states: &sar_interfaces::ipc::Publisher<VehicleState>,
    detections: &sar_interfaces::ipc::Subscriber<Detections>,
    state: &VehicleState,
    what: &str,
) -> Detections {
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        assert!(Instant::now() < end, "no detections for {what}");
        states.publish_copy(state).unwrap();
        if let Some(d) = detections.recv_timeout(Duration::from_millis(300)).unwrap()
            && d.capture_time_ns == state.stamp_ns
        {
            return d.payload().clone();
        }
    }
}

#[test]
fn the_inference_process_finds_victims_in_frames_rendered_by_the_camera_process() {
    let ns = namespace();
    let dir = scratch(&ns);
    let scenario_path = repo_root().join("tests/fixtures/heldout.toml");
    let config = dir.join("sar.toml");
    std::fs::write(
        &config,
        format!(
            "[camera]\nsource = \"synthetic\"\nfps = 20\n[mission]\nscenario = \"{}\"\n[inference]\nmodel = \"{}\"\n",
            scenario_path.display(),
            // The export's directory, as Ultralytics users give it.
            model_dir().display()
        ),
    )
    .unwrap();
    let bus = sar_interfaces::ipc::Bus::in_namespace("inference-test", &ns).unwrap();
    let states = bus.publisher::<VehicleState>().unwrap();
    let detections = bus.subscriber::<Detections>().unwrap();
    let mut camera = command("sar-camera", &ns);
    camera.arg("--config").arg(&config);
    let _camera = Proc::spawn(camera);
    let mut inference = command("sar-inference", &ns);
    inference.arg("--config").arg(&config);
    let inference = Proc::spawn(inference);
    assert!(
        inference
            .wait_stderr(&["detector loaded"], Duration::from_secs(30))
            .is_some(),
        "the inference service did not start"
    );

    // Poses over the held-out world's victims, as a sweep sees them: 35-45 m up, any
    // heading, the victim anywhere in the middle of the frame.
    let scenario = Scenario::load(&scenario_path).unwrap();
    let victims = scenario.victims();
    let optics = Camera::new(
        640,
        480,
        scenario.camera.hfov_deg,
        scenario.camera.mount_pitch_deg,
    );
    let world = World::new(&scenario);
    let mut eval = Evaluation::new(2, 0.25);
    let mut latencies_ms = Vec::new();
    // Victims hidden under a canopy are no ground truth: no camera sees them.
    let seeable: Vec<_> = victims
        .iter()
        .filter(|v| world.visible_fraction(v) >= MIN_VISIBLE)
        .collect();
    for (i, v) in seeable.iter().enumerate().take(20) {
        let yaw = i as f64 * 0.9;
        let state = VehicleState {
            stamp_ns: 1_000_000_000 * (i as u64 + 1),
            position_ned: Ned::new(
                v.position[0] + (i % 5) as f64 * 2.0 - 4.0,
                v.position[1] + (i % 3) as f64 * 3.0 - 3.0,
                -(35.0 + (i % 4) as f64 * 3.0),
            ),
            attitude: Quaternion {
                w: (yaw / 2.0).cos(),
                x: 0.0,
                y: 0.0,
                z: (yaw / 2.0).sin(),
            },
            ..Default::default()
        };
        let found = detections_of(&states, &detections, &state, &format!("the frame of pose {i}"));
        latencies_ms.push(found.timings.end_to_end_us as f64 / 1e3);
        let pose = Pose::from_state(&state);
        let truths: Vec<Truth> = victims
            .iter()
            .filter(|v| world.visible_fraction(v) >= MIN_VISIBLE)
            .filter_map(|v| victim_box(&optics, &pose, v))
            .map(Truth::from)
            .collect();
        let dets: Vec<Candidate> = found.items.iter().map(Candidate::from).collect();
        eval.add(&dets, &truths);
    }
    let s = eval.summary();
    latencies_ms.sort_by(f64::total_cmp);
    eprintln!(
        "held-out frames through camera + inference: {} frames, {} victims, found {:.3} (with the right class {:.3}), precision {:.3}, {:.2} false positives a frame, frame-to-detections p50 {:.0} ms",
        s.frames,
        s.truths,
        s.victim_recall,
        s.recall,
        s.precision,
        s.false_positives_per_frame,
        latencies_ms[latencies_ms.len() / 2]
    );
    assert!(s.truths >= 20, "every pose has its victim in view: {s:?}");
    // A victim counts as found by a box at IoU >= 0.5 of either class: lying or standing
    // matters less than being there (both are reported).
    assert!(s.victim_recall >= 0.9, "recall at IoU 0.5 below 0.9: {s:?}");
}

/// Ultralytics' own prediction (its NCNN backend, same model, same frame), stored by
/// `tools/make-inference-fixture.py`.
/// NCNN picks its x86 kernels at run time by instruction set. The detector on this CPU and,
/// emulated by qemu-user, on an AVX2 EPYC without AVX-512 (`EPYC-Rome`) and on a CPU without
/// AVX (`Nehalem`: NCNN's SSE kernels): the same boxes of the same classes, scores and
/// corners apart by rounding only, the differences printed. `tools/build-ncnn.sh` leaves
/// the AVX-512 kernels out, so an AVX-512 CPU runs the AVX2 ones too; under qemu even those
/// differ in the last bits (it computes the approximate reciprocals exactly), which is why
/// this compares within a bound and the mission's digest is the CPU's (see the README).
#[test]
#[cfg(target_arch = "x86_64")]
fn the_detectors_boxes_differ_by_rounding_only_between_instruction_sets() {
    // Two boxes, one of them at 0.4996: a frame where a decision could flip.
    let frame = repo_root().join("tests/fixtures/ultralytics/000027.png");
    let detect = |qemu_cpu: Option<&str>| -> Vec<(String, f64, Vec<f64>)> {
        let mut c = match qemu_cpu {
            Some(cpu) => {
                let mut c = std::process::Command::new("qemu-x86_64");
                c.args(["-cpu", cpu]).arg(bin("sar"));
                c
            }
            None => std::process::Command::new(bin("sar")),
        };
        let out = c
            .args(["detect", "--json", "--model"])
            .arg(model_dir())
            .arg(&frame)
            .current_dir(repo_root())
            .output()
            .unwrap_or_else(|e| panic!("{qemu_cpu:?}: {e} (tools/setup.sh installs qemu-user)"));
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["images"][0]["detections"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| {
                let corners = d["box"].as_array().unwrap().iter().map(|c| c.as_f64().unwrap());
                (
                    d["class"].to_string(),
                    d["score"].as_f64().unwrap(),
                    corners.collect(),
                )
            })
            .collect()
    };
    let here = detect(None);
    assert_eq!(here.len(), 2, "{here:?}");
    let avx512 = std::fs::read_to_string("/proc/cpuinfo").is_ok_and(|c| c.contains(" avx512f"));
    for cpu in ["EPYC-Rome", "Nehalem"] {
        let there = detect(Some(cpu));
        assert_eq!(there.len(), here.len(), "{cpu}: {there:?} against {here:?}");
        let (mut score, mut corner) = (0.0f64, 0.0f64);
        for (a, b) in here.iter().zip(&there) {
            assert_eq!(a.0, b.0, "{cpu}: another class");
            score = score.max((a.1 - b.1).abs());
            corner = corner.max(
                a.2.iter()
                    .zip(&b.2)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0.0, f64::max),
            );
        }
        eprintln!(
            "{cpu} (qemu) against this CPU (AVX-512: {avx512}): scores apart by up to {score:.1e}, corners by {corner:.1e} px"
        );
        assert!(score < 1e-4 && corner < 1e-2, "{cpu}: {there:?} against {here:?}");
    }
}

#[test]
fn the_rust_decode_matches_ultralytics_on_the_same_frames() {
    let fixture_dir = repo_root().join("tests/fixtures/ultralytics");
    let theirs: DetectOutput =
        serde_json::from_str(&std::fs::read_to_string(fixture_dir.join("expected.json")).unwrap()).unwrap();
    let images: Vec<PathBuf> = theirs.images.iter().map(|i| fixture_dir.join(&i.path)).collect();
    let out = command("sar", &namespace())
        .current_dir(repo_root())
        .args(["detect", "--json", "--model"])
        .arg(model_dir().join("model.ncnn.param"))
        .args(&images)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let ours: DetectOutput = serde_json::from_slice(&out.stdout).unwrap();
    let mut agreement = Agreement::default();
    for (t, o) in theirs.images.iter().zip(&ours.images) {
        agreement
            .add(&t.detections, &o.detections, 0.35)
            .unwrap_or_else(|e| panic!("{}: {e}", t.path));
    }
    assert!(agreement.within(2.0, 0.05), "against Ultralytics: {agreement:?}");
    assert!(
        agreement.compared >= 3,
        "the fixture holds too few confident boxes to compare ({})",
        agreement.compared
    );
}

/// A second detector, made by `tools/train-detector.sh` with other class names (a very
/// small YOLOv8, `MODEL_YAML=tiny NAMES=casualty_prone,casualty_upright`), as the
/// directory Ultralytics' export writes.
fn other_model_dir() -> PathBuf {
    repo_root().join("tests/fixtures/casualty_ncnn_model")
}

#[test]
fn an_export_directory_and_a_detector_with_other_class_names_work() {
    let ns = namespace();
    let dir = scratch(&ns);
    let frames: Vec<PathBuf> = ["000000.png", "000006.png"]
        .iter()
        .map(|f| repo_root().join("tests/fixtures/ultralytics").join(f))
        .collect();
    let detect = |model: &Path| -> serde_json::Value {
        let out = command("sar", &ns)
            .current_dir(repo_root())
            .args(["detect", "--json", "--model"])
            .arg(model)
            .args(&frames)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    // The directory and its param file are the same model.
    let by_dir = detect(&model_dir());
    assert_eq!(by_dir, detect(&model_dir().join("model.ncnn.param")));
    assert!(!by_dir["images"][0]["detections"].as_array().unwrap().is_empty());

    // The other detector: `sar detect` names its classes from its own metadata.
    let other = detect(&other_model_dir());
    for image in other["images"].as_array().unwrap() {
        for d in image["detections"].as_array().unwrap() {
            let class = d["class"].as_str().unwrap();
            assert!(class.starts_with("casualty_"), "{class}");
        }
    }
    // The service refuses it while the config names people it does not have ...
    let err = refused(&ns, &["--model", other_model_dir().to_str().unwrap()]);
    assert!(
        err.contains("inference.person_classes: `person_lying` is not a class of")
            && err.contains("casualty_prone, casualty_upright"),
        "{err}"
    );
    // ... and runs it once they are its names: detections reach the bus numbered by
    // person_classes.
    let config = dir.join("casualty.toml");
    std::fs::write(
        &config,
        format!(
            "[camera]\nsource = \"synthetic\"\nfps = 20\n[inference]\nmodel = \"{}\"\nperson_classes = [\"casualty_upright\", \"casualty_prone\"]\n[tracker]\ncentre_contact_classes = [\"casualty_prone\", \"casualty_upright\"]\n",
            other_model_dir().display()
        ),
    )
    .unwrap();
    let check = command("sar", &ns)
        .current_dir(repo_root())
        .args(["config", "check"])
        .arg(&config)
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    let bus = sar_interfaces::ipc::Bus::in_namespace("inference-test", &ns).unwrap();
    let states = bus.publisher::<VehicleState>().unwrap();
    let detections = bus.subscriber::<Detections>().unwrap();
    let mut camera = command("sar-camera", &ns);
    camera.arg("--config").arg(&config);
    let _camera = Proc::spawn(camera);
    let mut inference = command("sar-inference", &ns);
    inference.arg("--config").arg(&config).current_dir(repo_root());
    let inference = Proc::spawn(inference);
    let loaded = inference
        .wait_stderr(&["detector loaded"], Duration::from_secs(30))
        .expect("the inference service did not start with the other detector");
    assert!(loaded.contains("casualty_prone"), "{loaded}");
    let state = VehicleState {
        stamp_ns: 7_000_000_000,
        position_ned: Ned::new(20.0, 30.0, -40.0),
        attitude: Quaternion {
            w: 1.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let found = detections_of(&states, &detections, &state, "the other detector's frame");
    assert!(found.items.iter().all(|d| d.class_id < 2), "{:?}", found.items);
}

fn broken_copy(dir: &Path, edit: impl FnOnce(&Path)) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    for f in ["model.ncnn.param", "model.ncnn.bin", "metadata.yaml"] {
        std::fs::copy(model_dir().join(f), dir.join(f)).unwrap();
    }
    edit(dir);
    dir.join("model.ncnn.param")
}

#[test]
fn broken_or_mismatched_models_are_refused_at_start_with_the_reason() {
    let ns = namespace();
    let dir = scratch(&ns);

    let err = refused(&ns, &["--model", "/nonexistent/model.ncnn.param"]);
    assert!(
        err.contains("inference.model") && err.contains("/nonexistent/model.ncnn.param"),
        "{err}"
    );

    let config = dir.join("blob.toml");
    std::fs::write(
        &config,
        format!(
            "[inference]\nmodel = \"{}\"\noutput_blob = \"output0\"\n",
            model_dir().join("model.ncnn.param").display()
        ),
    )
    .unwrap();
    let err = refused(&ns, &["--config", config.to_str().unwrap()]);
    assert!(
        err.contains("no output blob `output0`") && err.contains("out0"),
        "{err}"
    );

    // A layer type NCNN does not know, as a corrupt or foreign file has.
    let param = broken_copy(&dir.join("corrupt"), |d| {
        let p = d.join("model.ncnn.param");
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, text.replacen("Convolution ", "Convolutoin ", 1)).unwrap();
    });
    let err = refused(&ns, &["--model", param.to_str().unwrap()]);
    assert!(
        err.contains("not an NCNN param file") && err.contains("corrupt/model.ncnn.param"),
        "{err}"
    );

    // Weights cut short.
    let param = broken_copy(&dir.join("short"), |d| {
        let b = d.join("model.ncnn.bin");
        let bytes = std::fs::read(&b).unwrap();
        std::fs::write(&b, &bytes[..bytes.len() / 2]).unwrap();
    });
    let err = refused(&ns, &["--model", param.to_str().unwrap()]);
    assert!(
        err.contains("weights do not fit") && err.contains("short/model.ncnn.bin"),
        "{err}"
    );

    // Class names of another model.
    let param = broken_copy(&dir.join("classes"), |d| {
        std::fs::write(
            d.join("metadata.yaml"),
            "imgsz: [640, 640]\nnames:\n  0: person_lying\n  1: person_standing\n  2: c\n",
        )
        .unwrap();
    });
    let err = refused(&ns, &["--model", param.to_str().unwrap()]);
    assert!(err.contains("3 class names give 7 rows"), "{err}");
}

#[test]
fn the_inference_benchmark_reports_raw_and_service_times_and_the_evaluation() {
    let ns = namespace();
    let negatives = scratch(&ns).join("negatives");
    std::fs::create_dir_all(&negatives).unwrap();
    // The camera's test pattern: no person in it.
    let pattern = sar_camera::TestPattern::new(640, 480);
    let mut px = vec![0u8; 640 * 480 * 3];
    pattern.fill(1234, &mut px);
    image_png(&negatives.join("pattern.png"), 640, 480, &px);
    let out = command("sar", &ns)
        .current_dir(repo_root())
        .args([
            "bench",
            "inference",
            "--json",
            "--frames",
            "10",
            "--eval-frames",
            "8",
            "--ncnn-options",
        ])
        .args([
            "--compare",
            "models/yolov8n-sar",
            "--compare",
            "tests/fixtures/casualty_ncnn_model",
        ])
        .arg("--negatives-dir")
        .arg(&negatives)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let runs = v["runs"].as_array().unwrap();
    let rows: Vec<(String, u64)> = runs
        .iter()
        .map(|r| {
            (
                r["options"].as_str().unwrap().to_string(),
                r["threads"].as_u64().unwrap(),
            )
        })
        .collect();
    // Both models at 1 and 2 threads, and the first one's NCNN options each switched off.
    assert_eq!(
        rows.iter()
            .filter(|(o, _)| o == "defaults")
            .map(|r| r.1)
            .collect::<Vec<_>>(),
        [1, 2, 1, 2]
    );
    for off in ["packing off", "winograd off", "sgemm off"] {
        assert_eq!(rows.iter().filter(|(o, _)| o == off).count(), 1, "{rows:?}");
    }
    for r in runs {
        assert_eq!(
            r["frames"].as_u64(),
            Some(10),
            "every frame asked for was timed: {r}"
        );
        assert!(r["raw_median_ms"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["fps"].as_f64().unwrap() > 0.0, "{r}");
    }
    // The evaluation ran the committed model on held-out rendered frames with victims in
    // them: a broken decode, letterbox or matching gives an mAP near 0, the model about
    // 0.9 (model card); eight frames leave room either way. The tiny detector is far worse.
    let models = v["models"].as_array().unwrap();
    assert_eq!(models.len(), 2);
    let ours = &models[0];
    assert_eq!(ours["eval"]["frames"].as_u64(), Some(8));
    assert!(ours["eval"]["truths"].as_u64().unwrap() >= 4, "{v}");
    let map50 = ours["eval"]["map50"].as_f64().unwrap();
    assert!(map50 > 0.5, "mAP50 {map50} on held-out frames: {v}");
    assert!(models[1]["eval"]["map50"].as_f64().unwrap() < map50, "{v}");
    assert_eq!(ours["negatives"]["images"].as_u64(), Some(1), "{v}");
    assert!(
        ours["negatives"]["false_positives_per_image"].as_f64().is_some(),
        "{v}"
    );
}

fn image_png(path: &Path, w: u32, h: u32, rgb: &[u8]) {
    let file = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(rgb).unwrap();
}
