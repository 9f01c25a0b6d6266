//! Runs a manifest: starts services in dependency order, prefixes their output with
//! their names, restarts crashed ones per their policy (cleaning the dead node's shared
//! memory first), and on stop ends them in reverse order, SIGTERM then SIGKILL.
//!
//! Invariant: when [`run`] returns, every child it started has been reaped; children
//! also get SIGTERM from the kernel if the supervisor itself dies (PR_SET_PDEATHSIG).

use crate::manifest::{Manifest, ServiceSpec};
use crate::restart::{Decision, ExitKind, RestartTracker};
use sar_interfaces::Vector;
use sar_interfaces::ipc::{Bus, Publisher};
use sar_interfaces::messages::{ServiceHealth, ServiceRunState, SupervisorHealth};
use std::io::{BufRead, BufReader, Read};
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

const TICK: Duration = Duration::from_millis(10);

/// How one service's run ended, for the summary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FinalState {
    /// Still running when the supervisor was stopped, then stopped by it.
    Stopped,
    Finished(String),
    GaveUp(String),
}

#[derive(Debug, Clone)]
pub struct ServiceReport {
    pub name: String,
    pub starts: u32,
    pub crashes: u32,
    pub final_state: FinalState,
}

enum SlotState {
    Running { child: Child, started: Instant },
    Restarting { at: Instant, died: Instant },
    Done(FinalState),
}

struct Slot {
    spec: ServiceSpec,
    tracker: RestartTracker,
    state: SlotState,
    starts: u32,
    crashes: u32,
}

/// Where a manifest's bare binary name is found: beside the running executable (so a
/// `cargo build` tree works without installing), else on `PATH`.
pub fn resolve_binary(binary: &str) -> PathBuf {
    if binary.contains('/') {
        return PathBuf::from(binary);
    }
    if let Ok(exe) = std::env::current_exe()
        && let Some(dir) = exe.parent()
    {
        let beside = dir.join(binary);
        if beside.is_file() {
            return beside;
        }
    }
    PathBuf::from(binary)
}

fn forward_lines(name: String, stream: impl Read + Send + 'static) {
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines() {
            match line {
                Ok(line) => eprintln!("{name:<12}| {line}"),
                Err(_) => break,
            }
        }
    });
}

/// The OpenMP wait policy every child gets unless its manifest entry or the supervisor's
/// own environment sets one. NCNN's OpenMP threads (libgomp) otherwise spin for a while
/// after every parallel region, and with more threads than free cores they take the cores
/// the bridge, the failsafe and the camera need: two detectors at two threads each on two
/// cores took 105 s of wall clock spinning against 36 s passive (`sar bench inference`,
/// twice at once), for 10-20 % on one forward pass with the cores to itself. libgomp reads
/// it once, when it is loaded, so it can only be set before the process starts.
pub const OPENMP_WAIT_POLICY: (&str, &str) = ("OMP_WAIT_POLICY", "passive");

/// The environment a service is started with, beyond the supervisor's own.
pub fn child_env(spec: &ServiceSpec, inherited: impl Fn(&str) -> bool) -> Vec<(String, String)> {
    let mut env: Vec<(String, String)> = spec.env.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let (key, value) = OPENMP_WAIT_POLICY;
    if !spec.env.contains_key(key) && !inherited(key) {
        env.push((key.into(), value.into()));
    }
    env.push(("SAR_SERVICE_NAME".into(), spec.name.clone()));
    env
}

fn spawn(spec: &ServiceSpec) -> std::io::Result<Child> {
    let mut cmd = Command::new(resolve_binary(&spec.binary));
    cmd.args(&spec.args)
        .envs(child_env(spec, |k| std::env::var_os(k).is_some()))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        // Own process group: a Ctrl-C in the terminal reaches only the supervisor, which
        // then stops the children in order, and a stop signal reaches a child's children.
        .process_group(0);
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd.spawn()?;
    if let Some(out) = child.stdout.take() {
        forward_lines(spec.name.clone(), out);
    }
    if let Some(err) = child.stderr.take() {
        forward_lines(spec.name.clone(), err);
    }
    Ok(child)
}

fn signal_group(child: &Child, signal: i32) {
    // The child leads its own group (process_group(0)), so -pid reaches it and its children.
    // SAFETY: kill has no memory effects; a stale pid fails with ESRCH, which is fine.
    unsafe { libc::kill(-(child.id() as i32), signal) };
}

fn clean_shared_memory(after: &str) {
    match sar_interfaces::ipc::cleanup_dead_nodes() {
        Ok(0) => {}
        Ok(n) => tracing::info!("cleaned shared memory of {n} dead node(s) after {after}"),
        Err(e) => tracing::warn!("cleaning shared memory after {after}: {e}"),
    }
}

impl Slot {
    fn start(&mut self, now: Instant) {
        match spawn(&self.spec) {
            Ok(child) => {
                self.starts += 1;
                tracing::info!(service = %self.spec.name, pid = child.id(), "started");
                self.state = SlotState::Running { child, started: now };
            }
            Err(e) => {
                tracing::error!(service = %self.spec.name, "cannot start `{}`: {e}", self.spec.binary);
                self.crashes += 1;
                self.decide(ExitKind::Failed(127), Duration::ZERO, now);
            }
        }
    }

    fn decide(&mut self, exit: ExitKind, ran_for: Duration, now: Instant) {
        let name = &self.spec.name;
        self.state = match self.tracker.on_exit(exit, ran_for, now) {
            Decision::RestartAfter(delay) => {
                tracing::warn!(service = %name, "{exit} after {:.1} s; restarting in {} ms", ran_for.as_secs_f64(), delay.as_millis());
                SlotState::Restarting {
                    at: now + delay,
                    died: now,
                }
            }
            Decision::Finished => {
                tracing::info!(service = %name, "{exit}; not restarting");
                SlotState::Done(FinalState::Finished(exit.to_string()))
            }
            Decision::GiveUp(why) => {
                tracing::error!(service = %name, "giving up on {name}: {why}");
                SlotState::Done(FinalState::GaveUp(why))
            }
        };
    }

    fn poll(&mut self, now: Instant) {
        match &mut self.state {
            SlotState::Running { child, started } => {
                let started = *started;
                if let Ok(Some(status)) = child.try_wait() {
                    let exit = ExitKind::from_status(status);
                    if exit.is_crash() {
                        self.crashes += 1;
                        clean_shared_memory(&format!("{} {exit}", self.spec.name));
                    }
                    self.decide(exit, now.duration_since(started), now);
                }
            }
            SlotState::Restarting { at, died } => {
                if now >= *at {
                    let died = *died;
                    self.start(now);
                    if let SlotState::Running { child, .. } = &self.state {
                        tracing::info!(
                            service = %self.spec.name,
                            pid = child.id(),
                            "restarted {:.0} ms after it died",
                            now.duration_since(died).as_secs_f64() * 1e3
                        );
                    }
                }
            }
            SlotState::Done(_) => {}
        }
    }

    fn stop(&mut self, grace: Duration) {
        if let SlotState::Running { child, .. } = &mut self.state {
            let name = &self.spec.name;
            signal_group(child, libc::SIGTERM);
            let deadline = Instant::now() + grace;
            let status = loop {
                match child.try_wait() {
                    Ok(Some(status)) => break Some(status),
                    Ok(None) if Instant::now() < deadline => std::thread::sleep(TICK),
                    _ => break None,
                }
            };
            match status {
                Some(status) => {
                    tracing::info!(service = %name, "stopped ({})", ExitKind::from_status(status))
                }
                None => {
                    tracing::warn!(service = %name, "did not stop within {:.1} s; sending SIGKILL", grace.as_secs_f64());
                    signal_group(child, libc::SIGKILL);
                    let _ = child.wait();
                }
            }
        }
        if !matches!(self.state, SlotState::Done(_)) {
            self.state = SlotState::Done(FinalState::Stopped);
        }
    }

    fn health(&self) -> ServiceHealth {
        let (state, pid) = match &self.state {
            SlotState::Running { child, .. } => (ServiceRunState::Running, child.id()),
            SlotState::Restarting { .. } => (ServiceRunState::Restarting, 0),
            SlotState::Done(FinalState::GaveUp(_)) => (ServiceRunState::GaveUp, 0),
            SlotState::Done(_) => (ServiceRunState::Finished, 0),
        };
        ServiceHealth::new(&self.spec.name, state, self.starts.saturating_sub(1), pid)
    }

    fn report(&self) -> ServiceReport {
        let final_state = match &self.state {
            SlotState::Done(s) => s.clone(),
            _ => FinalState::Stopped,
        };
        ServiceReport {
            name: self.spec.name.clone(),
            starts: self.starts,
            crashes: self.crashes,
            final_state,
        }
    }
}

/// `sar/supervisor/health/v1`: every service's state, each second and on every change.
/// The supervisor runs without it if the bus cannot be opened (it says so): restarting
/// services matters more than reporting on them.
struct HealthReport {
    publisher: Option<(Bus, Publisher<SupervisorHealth>)>,
    last: Vec<ServiceHealth>,
    next: Instant,
}

impl HealthReport {
    fn open() -> Self {
        let publisher = Bus::new("supervisor")
            .and_then(|bus| {
                let p = bus.publisher::<SupervisorHealth>()?;
                Ok((bus, p))
            })
            .map_err(|e| tracing::warn!("no health reports on the bus: {e}"))
            .ok();
        Self {
            publisher,
            last: Vec::new(),
            next: Instant::now(),
        }
    }

    fn publish(&mut self, slots: &[Slot], now: Instant) {
        let Some((_, publisher)) = &self.publisher else {
            return;
        };
        let services: Vec<ServiceHealth> = slots.iter().map(Slot::health).collect();
        if services == self.last && now < self.next {
            return;
        }
        let mut report = SupervisorHealth {
            stamp_ns: sar_interfaces::time::monotonic_ns(),
            ..Default::default()
        };
        for s in &services {
            let _ = report.services.push(*s);
        }
        if let Err(e) = publisher.publish(|m| m.clone_from(&report)) {
            tracing::warn!("publishing health: {e}");
        }
        self.last = services;
        self.next = now + Duration::from_secs(1);
    }
}

/// Runs `manifest` until `stop` is set or every service has finished or been given up.
pub fn run(manifest: &Manifest, stop: Arc<AtomicBool>) -> Vec<ServiceReport> {
    clean_shared_memory("a previous run");
    let order = manifest.start_order().expect("validated manifest");
    let mut slots: Vec<Slot> = order
        .iter()
        .map(|&i| {
            let spec = manifest.services[i].clone();
            Slot {
                tracker: RestartTracker::new(spec.restart.clone()),
                spec,
                state: SlotState::Done(FinalState::Stopped),
                starts: 0,
                crashes: 0,
            }
        })
        .collect();
    for slot in &mut slots {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        slot.start(Instant::now());
    }
    let mut health = HealthReport::open();
    while !stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        for slot in &mut slots {
            slot.poll(now);
        }
        health.publish(&slots, now);
        if slots.iter().all(|s| matches!(s.state, SlotState::Done(_))) {
            tracing::info!("every service has ended");
            break;
        }
        std::thread::sleep(TICK);
    }
    if stop.load(Ordering::SeqCst) {
        tracing::info!("stopping {} service(s) in reverse start order", slots.len());
    }
    for slot in slots.iter_mut().rev() {
        slot.stop(manifest.grace_period());
    }
    slots.iter().map(Slot::report).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(env: &[(&str, &str)]) -> ServiceSpec {
        let text = format!(
            "[[service]]\nname = \"inference\"\nbinary = \"sar-inference\"\nenv = {{ {} }}\n",
            env.iter()
                .map(|(k, v)| format!("{k} = \"{v}\""))
                .collect::<Vec<_>>()
                .join(", ")
        );
        Manifest::parse(&text).unwrap().services.remove(0)
    }

    fn value(env: &[(String, String)], key: &str) -> Option<String> {
        env.iter().find(|(k, _)| k == key).map(|(_, v)| v.clone())
    }

    #[test]
    fn children_wait_passively_unless_the_manifest_or_the_supervisors_environment_says_otherwise() {
        let nothing_inherited = |_: &str| false;
        let env = child_env(&spec(&[("RUST_LOG", "debug")]), nothing_inherited);
        assert_eq!(value(&env, "OMP_WAIT_POLICY").as_deref(), Some("passive"));
        assert_eq!(value(&env, "RUST_LOG").as_deref(), Some("debug"));
        assert_eq!(value(&env, "SAR_SERVICE_NAME").as_deref(), Some("inference"));
        let active = child_env(&spec(&[("OMP_WAIT_POLICY", "active")]), nothing_inherited);
        assert_eq!(value(&active, "OMP_WAIT_POLICY").as_deref(), Some("active"));
        assert_eq!(active.iter().filter(|(k, _)| k == "OMP_WAIT_POLICY").count(), 1);
        // Set where `sar up` was started: inherited as it is, not overridden.
        let inherited = child_env(&spec(&[]), |k| k == "OMP_WAIT_POLICY");
        assert_eq!(value(&inherited, "OMP_WAIT_POLICY"), None);
    }
}
