//! Helpers for tests that run the stack's real binaries as separate processes.
//!
//! Every test gets its own iceoryx2 namespace, so tests run in parallel without seeing
//! each other's topics. Binaries are the release build beside the test executable
//! (`cargo build --release --workspace` first; the README's test command does).

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

/// The path of one of the workspace's binaries.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/release/deps/<test> -> target/release/<name>
    let dir = exe.parent().and_then(|d| d.parent()).expect("target dir");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: build the binaries first (cargo build --release --workspace)",
        path.display()
    );
    path
}

/// The repository root (for deploy/ files).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_owned()
}

/// A fresh IPC namespace for one test.
pub fn namespace() -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!("t{}_{}", std::process::id(), N.fetch_add(1, Ordering::SeqCst))
}

/// A command for binary `name` in namespace `ns`.
pub fn command(name: &str, ns: &str) -> Command {
    let mut c = Command::new(bin(name));
    c.env(sar_interfaces::ipc::NAMESPACE_ENV, ns)
        .env("RUST_LOG", "info")
        .current_dir(repo_root());
    c
}

/// A running child whose stdout and stderr lines arrive on channels, killed on drop.
pub struct Proc {
    pub child: Child,
    pub stdout: Receiver<String>,
    pub stderr: Receiver<String>,
    /// Every stderr line read so far, for [`Proc::saw_stderr`].
    history: std::cell::RefCell<Vec<String>>,
}

impl Proc {
    pub fn spawn(mut cmd: Command) -> Proc {
        cmd.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().expect("spawn");
        let stdout = lines(child.stdout.take().unwrap(), false);
        let stderr = lines(child.stderr.take().unwrap(), true);
        Proc {
            child,
            stdout,
            stderr,
            history: Default::default(),
        }
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Waits up to `timeout` for a stderr line containing every one of `needles`, from the
    /// lines not read yet (a second wait for the same line finds the next one).
    pub fn wait_stderr(&self, needles: &[&str], timeout: Duration) -> Option<String> {
        let end = Instant::now() + timeout;
        loop {
            let left = end.checked_duration_since(Instant::now())?;
            let line = self.stderr.recv_timeout(left).ok()?;
            self.history.borrow_mut().push(line.clone());
            if needles.iter().all(|n| line.contains(n)) {
                return Some(line);
            }
        }
    }

    /// Like [`Proc::wait_stderr`], but a line already read by an earlier wait counts too:
    /// for lines whose order against others' does not matter.
    pub fn saw_stderr(&self, needles: &[&str], timeout: Duration) -> Option<String> {
        let seen = self
            .history
            .borrow()
            .iter()
            .find(|l| needles.iter().all(|n| l.contains(n)))
            .cloned();
        seen.or_else(|| self.wait_stderr(needles, timeout))
    }

    /// Waits for exit up to `timeout`; `None` if still running.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Some(s) = self.child.try_wait().unwrap() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    pub fn signal(&self, sig: i32) {
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// All stdout lines until the process exits (or `timeout`).
    pub fn collect_stdout(&mut self, timeout: Duration) -> Vec<String> {
        let end = Instant::now() + timeout;
        let mut out = Vec::new();
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.stdout.recv_timeout(left) {
                Ok(l) => out.push(l),
                Err(_) => break,
            }
        }
        out
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The lines of `stream` (a child's stdout or stderr) as they come, echoed to the test's
/// output when `echo` is set.
pub fn lines(stream: impl std::io::Read + Send + 'static, echo: bool) -> Receiver<String> {
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines() {
            let Ok(line) = line else { break };
            if echo {
                eprintln!("    | {line}");
            }
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

pub fn wait_line(rx: &Receiver<String>, needles: &[&str], timeout: Duration) -> Option<String> {
    let end = Instant::now() + timeout;
    loop {
        let left = end.checked_duration_since(Instant::now())?;
        let line = rx.recv_timeout(left).ok()?;
        if needles.iter().all(|n| line.contains(n)) {
            return Some(line);
        }
    }
}

/// Whether a process with this pid exists (zombies included).
pub fn alive(pid: i32) -> bool {
    unsafe { libc::kill(pid, 0) == 0 }
}

/// The value after `key=` in a log line (`pid=123`).
pub fn field(line: &str, key: &str) -> Option<String> {
    let start = line.find(&format!("{key}="))? + key.len() + 1;
    Some(
        line[start..]
            .split(|c: char| c.is_whitespace() || c == ',')
            .next()?
            .trim_matches('"')
            .to_string(),
    )
}

/// When a log line was written: the time of day of its leading tracing timestamp
/// (`2026-12-15T20:31:28.579940Z`). Two processes' lines compared this way measure what
/// the services did, not when this test's reader thread got round to the line.
pub fn logged_at(line: &str) -> Duration {
    let clock = line
        .split_whitespace()
        .next()
        .and_then(|stamp| stamp.split_once('T'))
        .map(|(_, t)| t.trim_end_matches('Z'))
        .unwrap_or_else(|| panic!("no tracing timestamp at the start of {line:?}"));
    let mut parts = clock.split(':');
    let mut next = |what: &str| -> f64 {
        parts
            .next()
            .and_then(|p| p.parse().ok())
            .unwrap_or_else(|| panic!("no {what} in the timestamp of {line:?}"))
    };
    let (h, m, s) = (next("hours"), next("minutes"), next("seconds"));
    Duration::from_secs_f64(h * 3600.0 + m * 60.0 + s)
}

/// `later - earlier` of two [`logged_at`] times, across midnight too.
pub fn logged_between(earlier: &str, later: &str) -> Duration {
    since_time_of_day(logged_at(earlier), logged_at(later))
}

/// The UTC time of day now, on the clock tracing stamps log lines with.
pub fn time_of_day() -> Duration {
    let since_epoch = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("the clock is after 1970");
    Duration::from_nanos((since_epoch.as_nanos() % 86_400_000_000_000) as u64)
}

/// `later - earlier` of two times of day, across midnight too.
pub fn since_time_of_day(earlier: Duration, later: Duration) -> Duration {
    const DAY: Duration = Duration::from_secs(86_400);
    if later >= earlier {
        later - earlier
    } else {
        later + DAY - earlier
    }
}

/// A UDP port on 127.0.0.1 that was free a moment ago.
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A scratch directory for one test.
pub fn scratch(ns: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sar-test-{ns}"));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Writes `deploy/sar.toml` with `extra` appended (later keys override nothing: use it to
/// add sections the shipped file does not have) and the bridge's link replaced by `link`.
pub fn config_with_link(dir: &std::path::Path, link: &str) -> PathBuf {
    let path = dir.join("sar.toml");
    std::fs::copy(repo_root().join("deploy/sim-sar.toml"), &path).unwrap();
    edit_config(
        &path,
        "link = \"udp:127.0.0.1:14540->127.0.0.1:14580\"",
        &format!("link = \"{link}\""),
    );
    path
}

/// Starts `sar-failsafe` with `config`: the bridge refuses to arm and holds an armed
/// vehicle without one, so every test that flies runs it.
pub fn failsafe(ns: &str, config: &std::path::Path) -> Proc {
    failsafe_with(ns, config, &[])
}

/// `sar-failsafe` with more environment (e.g. `SAR_CLOCK=sim`).
pub fn failsafe_with(ns: &str, config: &std::path::Path, env: &[(&str, &str)]) -> Proc {
    let mut f = command("sar-failsafe", ns);
    f.arg("--config").arg(config).envs(env.iter().copied());
    let f = Proc::spawn(f);
    assert!(
        f.wait_stderr(&["watching"], Duration::from_secs(10)).is_some(),
        "sar-failsafe did not start"
    );
    f
}

/// Replaces `from` with `to` in the file at `path`, failing the test if `from` is not
/// there (a test that edits a config line which no longer exists tests nothing).
pub fn edit_config(path: &std::path::Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(
        text.contains(from),
        "{}: no `{from}` to replace: the test no longer changes what it means to",
        path.display()
    );
    std::fs::write(path, text.replace(from, to)).unwrap();
}

/// Points the mission of the config at `path` to `scenario` (a fixture).
pub fn set_scenario(path: &std::path::Path, scenario: &str) {
    edit_config(
        path,
        "scenario = \"deploy/scenarios/paper.toml\"",
        &format!("scenario = \"{}\"", repo_root().join(scenario).display()),
    );
}

/// Receives from `sub` until `pred` holds for a message or `timeout` passes.
pub fn wait_for<T: sar_interfaces::topics::Message + Clone>(
    sub: &sar_interfaces::ipc::Subscriber<T>,
    timeout: Duration,
    mut pred: impl FnMut(&T) -> bool,
) -> Option<T> {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        if let Some(s) = sub.recv_timeout(Duration::from_millis(50)).unwrap()
            && pred(s.payload())
        {
            return Some(s.payload().clone());
        }
    }
    None
}

/// One whole `sar sim` mission at a time: two in parallel on two cores starve each
/// other's detector and renderer in wall-clock time.
static MISSIONS: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A `sar sim` run of the small scenario (`tests/fixtures/small.toml`), in lock-step unless
/// `args` say otherwise, on a manifest of its own (the real default ports stay free).
pub struct SmallSim {
    /// `synthetic`, or `ncnn` (the synthetic camera and the inference service).
    pub detector: String,
    /// The camera's frames a second: 2 with the synthetic detector, 1 with NCNN, whose
    /// forward pass on every frame is most of a lock-step mission's cost on two cores; a
    /// victim stays in view for about ten seconds at the small scenario's 5 m/s and 40 m.
    pub fps: u32,
    pub time_scale: u32,
    /// More `sar sim` arguments.
    pub args: Vec<String>,
    /// Appended to the scenario (faults, a battery model).
    pub scenario_extra: String,
    /// Replaces the small scenario's text.
    pub scenario: Option<String>,
    /// Restart policies by service name (`{ mode = "never" }`).
    pub restart: Vec<(String, String)>,
    /// Lines replaced in the configuration, (from, to).
    pub config_edits: Vec<(String, String)>,
    /// Run the recorder too, into the run's scratch folder.
    pub record: bool,
    /// Run the telemetry too, a Zenoh client of a ground station listening on this TCP
    /// port of the loopback.
    pub telemetry_port: Option<u16>,
    /// Keep the services' state and the recording on a tmpfs this many MB large (a mount
    /// namespace of the run's own: a disk that fills during the flight).
    pub storage_mb: Option<u32>,
}

/// What a `sar sim` run printed and how it ended.
pub struct SimRun {
    pub success: bool,
    pub stdout: String,
    pub stderr: String,
}

impl SimRun {
    /// The recording `sar sim` reported, and whether it was closed.
    pub fn recording(&self) -> Option<(std::path::PathBuf, bool)> {
        let line = self.stdout.lines().find_map(|l| l.strip_prefix("recording: "))?;
        let path = line.split(" (").next()?;
        Some((path.into(), !line.contains("NOT CLOSED")))
    }

    /// The failsafe's changes from the summary: (simulated s, action, reason).
    pub fn failsafe_events(&self) -> Vec<(f64, String, String)> {
        let mut lines = self.stdout.lines().skip_while(|l| !l.starts_with("failsafe ("));
        lines.next();
        lines
            .take_while(|l| l.starts_with("   ") && l.contains(" s  "))
            .filter_map(|l| {
                let (t, rest) = l.trim().split_once(" s  ")?;
                let (action, reason) = rest.split_once(' ')?;
                Some((
                    t.trim().parse().ok()?,
                    action.to_string(),
                    reason.trim_matches(|c| c == '(' || c == ')').to_string(),
                ))
            })
            .collect()
    }

    /// The flight-mode changes from the summary: (mode, simulated s).
    pub fn flight_modes(&self) -> Vec<(String, f64)> {
        let line = self
            .stdout
            .lines()
            .find_map(|l| l.strip_prefix("flight modes: "))
            .unwrap_or_else(|| panic!("no flight modes: {}", self.stdout));
        line.split(", ")
            .filter_map(|m| {
                let (mode, t) = m.split_once(" at ")?;
                Some((mode.to_string(), t.trim_end_matches(" s").parse().ok()?))
            })
            .collect()
    }

    /// The first event with `action`, if any.
    pub fn first(&self, action: &str) -> Option<(f64, String)> {
        self.failsafe_events()
            .into_iter()
            .find(|(_, a, _)| a == action)
            .map(|(t, _, r)| (t, r))
    }

    /// The summary line that starts with `prefix` (after its indent), without the prefix.
    pub fn line(&self, prefix: &str) -> Option<&str> {
        self.stdout
            .lines()
            .find_map(|l| l.trim_start().strip_prefix(prefix))
    }

    /// The sweep's speed in offboard: (median, max), m/s.
    pub fn sweep_speed(&self) -> (f64, f64) {
        let l = self
            .line("sweep speed (offboard): median ")
            .unwrap_or_else(|| panic!("no sweep speed: {}", self.stdout));
        let (median, rest) = l.split_once(" m/s, max ").unwrap();
        (
            median.parse().unwrap(),
            rest.trim_end_matches(" m/s").parse().unwrap(),
        )
    }

    /// The lowest and highest altitude above home while sweeping offboard, m.
    pub fn sweep_altitude(&self) -> (f64, f64) {
        let l = self
            .line("sweep altitude (offboard): ")
            .unwrap_or_else(|| panic!("no sweep altitude: {}", self.stdout));
        let (lo, rest) = l.split_once(" to ").unwrap();
        (
            lo.parse().unwrap(),
            rest.trim_end_matches(" m above home").parse().unwrap(),
        )
    }

    /// The bridge's time sync at the end: (synced, drift ppm, resets after converging).
    pub fn time_sync(&self) -> (bool, f64, u32) {
        let l = self
            .line("time sync: ")
            .unwrap_or_else(|| panic!("no time sync line: {}", self.stdout));
        let parts: Vec<&str> = l.split(", ").collect();
        let drift = parts[1].trim_start_matches("drift ").trim_end_matches(" ppm");
        let resets = parts[2].split_whitespace().next().unwrap();
        (
            parts[0] == "synced",
            drift.parse().unwrap(),
            resets.parse().unwrap(),
        )
    }

    /// How many texts PX4 said that reached the bus, and the summary's quote of the first.
    pub fn autopilot_texts(&self) -> (usize, String) {
        let l = self
            .line("autopilot texts: ")
            .unwrap_or_else(|| panic!("no autopilot texts line: {}", self.stdout));
        let (n, quoted) = l.split_once(": ").unwrap_or((l, ""));
        (n.parse().unwrap(), quoted.to_string())
    }

    /// The summary's final position: distance from home, m, and whether disarmed.
    pub fn final_position(&self) -> (f64, bool) {
        let line = self
            .stdout
            .lines()
            .find(|l| l.trim_start().starts_with("final position ("))
            .unwrap_or_else(|| panic!("no final position: {}", self.stdout));
        let inner = &line[line.find('(').unwrap() + 1..line.find(')').unwrap()];
        let (n, e) = inner.split_once(", ").unwrap();
        let (n, e): (f64, f64) = (n.parse().unwrap(), e.parse().unwrap());
        (n.hypot(e), line.contains("disarmed"))
    }
}

impl SmallSim {
    pub fn new(detector: &str) -> Self {
        Self {
            detector: detector.into(),
            fps: if detector == "ncnn" { 1 } else { 2 },
            time_scale: 10,
            args: Vec::new(),
            scenario_extra: String::new(),
            scenario: None,
            restart: Vec::new(),
            config_edits: Vec::new(),
            record: false,
            telemetry_port: None,
            storage_mb: None,
        }
    }

    pub fn run(&self) -> SimRun {
        let _one_at_a_time = MISSIONS.lock().unwrap_or_else(|e| e.into_inner());
        let ns = namespace();
        let dir = scratch(&ns);
        let port = free_udp_port();
        let config = config_with_link(&dir, &format!("udpin:127.0.0.1:{port}"));
        let scenario = dir.join("scenario.toml");
        let base = self.scenario.clone().unwrap_or_else(|| {
            std::fs::read_to_string(repo_root().join("tests/fixtures/small.toml")).unwrap()
        });
        std::fs::write(&scenario, format!("{base}\n{}\n", self.scenario_extra)).unwrap();
        edit_config(
            &config,
            "scenario = \"deploy/scenarios/paper.toml\"",
            &format!("scenario = \"{}\"", scenario.display()),
        );
        for (from, to) in &self.config_edits {
            edit_config(&config, from, to);
        }
        let restart = |name: &str| {
            self.restart
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, r)| format!("restart = {r}\n"))
                .unwrap_or_default()
        };
        let service = |name: &str, binary: &str, args: &str| {
            format!(
                "[[service]]\nname = \"{name}\"\nbinary = \"{binary}\"\nargs = [{args}]\n{}",
                restart(name)
            )
        };
        let cfg = format!("\"--config\", \"{}\"", config.display());
        let mut manifest = [
            service(
                "sim-vehicle",
                "sar-sim-vehicle",
                &format!(
                    "\"--scenario\", \"{}\", \"--time-scale\", \"{}\", \"--bind\", \"127.0.0.1:0\", \"--peer\", \"127.0.0.1:{port}\"",
                    scenario.display(),
                    self.time_scale
                ),
            ),
            service("px4-bridge", "sar-px4-bridge", &cfg),
            service("failsafe", "sar-failsafe", &cfg),
            service("planner", "sar-planner", &cfg),
            service("tracker", "sar-tracker", &cfg),
        ]
        .concat();
        // With NCNN the camera renders the world; otherwise its test pattern will do.
        let source = if self.detector == "ncnn" {
            ", \"--source\", \"synthetic\""
        } else {
            ""
        };
        manifest += &service(
            "camera",
            "sar-camera",
            &format!("{cfg}{source}, \"--fps\", \"{}\"", self.fps),
        );
        if self.detector == "ncnn" {
            manifest += &service("inference", "sar-inference", &cfg);
        }
        let store = dir.join("store");
        if self.record {
            let recordings = if self.storage_mb.is_some() {
                store.join("recordings")
            } else {
                dir.join("recordings")
            };
            edit_config(
                &config,
                "dir = \"recordings/runs\"",
                &format!("dir = \"{}\"", recordings.display()),
            );
            manifest += &service("recorder", "sar-recorder", &cfg);
        }
        if let Some(p) = self.telemetry_port {
            edit_config(
                &config,
                "connect = [\"tcp/127.0.0.1:7447\"]",
                &format!("connect = [\"tcp/127.0.0.1:{p}\"]"),
            );
            manifest += &service("telemetry", "sar-telemetry", &cfg);
        }
        let manifest_path = dir.join("sim.toml");
        std::fs::write(&manifest_path, manifest).unwrap();
        let mut sim = command("sar", &ns);
        // The repository root: the configuration names the model relative to it.
        sim.current_dir(repo_root())
            // A hang guard only: in lock-step the outcome does not depend on how long it takes.
            .args(["sim", "--duration", "1800", "--detector", &self.detector])
            .args(&self.args)
            .arg("--manifest")
            .arg(&manifest_path)
            .arg("--config")
            .arg(&config);
        if let Some(mb) = self.storage_mb {
            // The same command in a mount namespace of its own, on a tmpfs of `mb` MB.
            std::fs::create_dir_all(&store).unwrap();
            let mut wrapped = Command::new("unshare");
            // SAFETY: geteuid has no preconditions.
            let root = unsafe { libc::geteuid() } == 0;
            wrapped
                .arg(if root { "-m" } else { "-rm" })
                .args([
                    "sh",
                    "-c",
                    &format!("mount -t tmpfs -o size={mb}m tmpfs \"$0\" && exec \"$@\""),
                ])
                .arg(&store)
                .arg(sim.get_program())
                .args(sim.get_args())
                .current_dir(repo_root())
                .env("SAR_STATE_DIR", store.join("state"));
            for (k, v) in sim.get_envs() {
                match v {
                    Some(v) => wrapped.env(k, v),
                    None => wrapped.env_remove(k),
                };
            }
            sim = wrapped;
        }
        let out = sim.output().unwrap();
        let run = SimRun {
            success: out.status.success(),
            stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        };
        // For the README's figures: `SAR_TEST_SHOW=1 cargo test ... -- --nocapture`.
        if std::env::var_os("SAR_TEST_SHOW").is_some() {
            eprintln!("{}", run.stdout);
            for l in run
                .stderr
                .lines()
                .filter(|l| l.contains(" WARN ") || l.contains(" ERROR "))
            {
                eprintln!("{l}");
            }
        }
        run
    }
}

/// A TCP port of the loopback nobody listens on now.
pub fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A ground station written with Zenoh's Python package (`tests/peers/zenoh_ground.py`)
/// listening on `port` for `vehicle`, started and ready.
pub fn python_ground(port: u16, vehicle: &str, args: &[&str]) -> Proc {
    let mut c = std::process::Command::new("python3");
    c.arg(repo_root().join("tests/peers/zenoh_ground.py"))
        .args(["--listen", &format!("tcp/127.0.0.1:{port}"), "--vehicle", vehicle])
        .args(args);
    let p = Proc::spawn(c);
    assert!(
        wait_line(&p.stdout, &["ready"], Duration::from_secs(60)).is_some(),
        "the Python ground station did not start (tools/setup.sh installs eclipse-zenoh)"
    );
    p
}

/// The summary a [`python_ground`] prints last, as JSON.
pub fn ground_summary(mut g: Proc) -> serde_json::Value {
    let lines = g.collect_stdout(Duration::from_secs(90));
    let last = lines
        .last()
        .unwrap_or_else(|| panic!("no summary from the ground"));
    serde_json::from_str(last).unwrap_or_else(|e| panic!("{e}: {last}"))
}
