//! The supervisor with real child processes: restart after SIGKILL, stale shared memory,
//! giving up, and a clean stop that leaves nothing behind.

use sar_system_tests::*;
use std::time::Duration;

fn manifest(dir: &std::path::Path, body: &str) -> std::path::PathBuf {
    let path = dir.join("launch.toml");
    std::fs::write(&path, body).unwrap();
    path
}

fn tempdir(ns: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("sar-test-{ns}"));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn sigkilled_child_is_restarted_within_a_second_and_sigterm_stops_everything() {
    let ns = namespace();
    let dir = tempdir(&ns);
    let camera = bin("sar-camera");
    let m = manifest(
        &dir,
        &format!(
            "[supervisor]\ngrace_period_s = 2\n[[service]]\nname = \"camera\"\nbinary = \"{}\"\nargs = [\"--fps\", \"20\"]\n",
            camera.display()
        ),
    );
    let mut up = command("sar", &ns);
    up.args(["up", "--manifest"]).arg(&m);
    let mut up = Proc::spawn(up);
    let started = up
        .wait_stderr(&["started", "service=camera"], Duration::from_secs(10))
        .expect("camera started");
    let pid: i32 = field(&started, "pid").unwrap().parse().unwrap();

    // Frames flow before the kill.
    let ok = command("sar", &ns)
        .args(["echo", "frames", "--count", "3", "--timeout", "10"])
        .output()
        .unwrap();
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));

    let killed_at = time_of_day();
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let restarted = up
        .wait_stderr(&["restarted", "service=camera"], Duration::from_secs(5))
        .expect("restart");
    // From the kill to the supervisor's own stamp on the restart: how fast this test's
    // reader gets to the line does not count.
    let restart_delay = since_time_of_day(killed_at, logged_at(&restarted));
    assert!(
        restart_delay < Duration::from_secs(1),
        "restart took {restart_delay:?}"
    );
    let new_pid: i32 = field(&restarted, "pid").unwrap().parse().unwrap();
    assert_ne!(new_pid, pid);

    // The restarted child reopened its services: frames flow again, numbered from 0.
    let again = command("sar", &ns)
        .args(["echo", "frames", "--json", "--count", "2", "--timeout", "10"])
        .output()
        .unwrap();
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let first: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&again.stdout).lines().next().unwrap()).unwrap();
    assert!(first["header"]["sequence"].as_u64().unwrap() < 60, "{first}");

    up.signal(libc::SIGTERM);
    let status = up
        .wait_exit(Duration::from_secs(10))
        .expect("sar up stops on SIGTERM");
    assert!(status.success(), "{status:?}");
    assert!(!alive(new_pid), "camera {new_pid} outlived the supervisor");
    assert!(!alive(pid));
}

#[test]
fn stale_shared_memory_of_sigkilled_publishers_does_not_block_restarts() {
    let ns = namespace();
    // A long-lived subscriber sees every incarnation of the camera.
    let mut echo = command("sar", &ns);
    echo.args(["echo", "frames", "--json", "--timeout", "30"]);
    let echo = Proc::spawn(echo);
    // More incarnations than the topic allows publishers (4): without cleaning up the
    // dead ones, the fifth could not open its publisher.
    for round in 0..6 {
        let mut cam = command("sar-camera", &ns);
        cam.args(["--fps", "50"]);
        let cam = Proc::spawn(cam);
        let line = wait_line(&echo.stdout, &["\"sequence\":3,"], Duration::from_secs(10));
        assert!(
            line.is_some(),
            "round {round}: the restarted camera published nothing"
        );
        cam.signal(libc::SIGKILL);
        drop(cam);
    }
}

#[test]
fn a_crash_looping_service_is_given_up_and_said_so() {
    let ns = namespace();
    let dir = tempdir(&ns);
    let m = manifest(
        &dir,
        &format!(
            "[[service]]\nname = \"broken\"\nbinary = \"{}\"\nargs = [\"--config\", \"/nonexistent/sar.toml\"]\nrestart = {{ max_crashes = 3, backoff_initial_ms = 20, backoff_max_ms = 40 }}\n",
            bin("sar-camera").display()
        ),
    );
    let mut up = command("sar", &ns);
    up.args(["up", "--manifest"]).arg(&m);
    let mut up = Proc::spawn(up);
    assert!(
        up.wait_stderr(&["giving up on broken", "3 crashes"], Duration::from_secs(10))
            .is_some()
    );
    let status = up
        .wait_exit(Duration::from_secs(10))
        .expect("sar up ends when nothing is left to run");
    assert!(!status.success());
}

#[test]
fn services_start_in_dependency_order() {
    let ns = namespace();
    let dir = tempdir(&ns);
    let camera = bin("sar-camera").display().to_string();
    let m = manifest(
        &dir,
        &format!(
            "[[service]]\nname = \"late\"\nbinary = \"{camera}\"\ndepends_on = [\"early\"]\nargs = [\"--count\", \"1\"]\nrestart = {{ mode = \"never\" }}\n\
             [[service]]\nname = \"early\"\nbinary = \"{camera}\"\nargs = [\"--count\", \"1\"]\nrestart = {{ mode = \"never\" }}\n"
        ),
    );
    let mut up = command("sar", &ns);
    up.args(["up", "--manifest"]).arg(&m);
    let mut up = Proc::spawn(up);
    let first = up.wait_stderr(&["started"], Duration::from_secs(10)).unwrap();
    assert!(first.contains("service=early"), "{first}");
    let status = up
        .wait_exit(Duration::from_secs(20))
        .expect("one-shot services end the run");
    assert!(status.success());
}
