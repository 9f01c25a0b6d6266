//! The launch manifest (`deploy/launch.toml`): which services to run, how, and in what
//! order. Wiring lives here, not in code, as in dora-rs's dataflow files.
//!
//! Invariant: a manifest that loads names each service once, depends only on services it
//! lists, has no dependency cycle, and gives every restart setting a usable value.

use serde::Deserialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// When a service that exited is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RestartMode {
    /// After any exit, clean or not (a daemon that should never stop).
    #[default]
    Always,
    /// After a crash or a non-zero exit; a clean exit is final.
    OnFailure,
    /// Never: one run.
    Never,
}

/// Restart settings of one service (defaults in `Default`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RestartPolicy {
    pub mode: RestartMode,
    /// First delay after a crash, ms. Default 100.
    pub backoff_initial_ms: u64,
    /// The delay doubles per consecutive crash up to this, ms. Default 5000.
    pub backoff_max_ms: u64,
    /// Give up after this many crashes within `window_s`. Default 5.
    pub max_crashes: u32,
    /// Default 60.
    pub window_s: f64,
    /// A run longer than this resets the backoff to its initial value, s. Default 10.
    pub stable_after_s: f64,
}

impl Default for RestartPolicy {
    fn default() -> Self {
        Self {
            mode: RestartMode::Always,
            backoff_initial_ms: 100,
            backoff_max_ms: 5000,
            max_crashes: 5,
            window_s: 60.0,
            stable_after_s: 10.0,
        }
    }
}

/// One service to run.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServiceSpec {
    pub name: String,
    /// A bare name is looked up beside the `sar` executable first, then on `PATH`.
    pub binary: String,
    #[serde(default)]
    pub args: Vec<String>,
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    #[serde(default)]
    pub depends_on: Vec<String>,
    #[serde(default)]
    pub restart: RestartPolicy,
}

/// Settings of the supervisor itself.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorSettings {
    /// How long a service may take to stop after SIGTERM before SIGKILL, s. Default 3.
    pub grace_period_s: f64,
}

impl Default for SupervisorSettings {
    fn default() -> Self {
        Self { grace_period_s: 3.0 }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    #[serde(default)]
    pub supervisor: SupervisorSettings,
    #[serde(rename = "service")]
    pub services: Vec<ServiceSpec>,
}

#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    #[error("{path}: cannot read: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

impl Manifest {
    pub fn load(path: &Path) -> Result<Self, ManifestError> {
        let text = std::fs::read_to_string(path).map_err(|source| ManifestError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text).map_err(|message| ManifestError::Invalid {
            path: path.to_owned(),
            message,
        })
    }

    pub fn parse(text: &str) -> Result<Self, String> {
        let de = toml::de::Deserializer::parse(text).map_err(|e| e.to_string())?;
        let manifest: Manifest = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            format!("{path}: {}", e.into_inner())
        })?;
        manifest.validate()?;
        Ok(manifest)
    }

    fn validate(&self) -> Result<(), String> {
        if self.services.is_empty() {
            return Err("lists no [[service]]".into());
        }
        let mut seen = HashMap::new();
        for (i, s) in self.services.iter().enumerate() {
            let valid_name = !s.name.is_empty()
                && s.name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
            if !valid_name {
                return Err(format!(
                    "service[{i}].name `{}`: use letters, digits, - or _",
                    s.name
                ));
            }
            if seen.insert(s.name.as_str(), i).is_some() {
                return Err(format!("service[{i}].name: `{}` is listed twice", s.name));
            }
            let r = &s.restart;
            if r.backoff_initial_ms == 0 || r.backoff_max_ms < r.backoff_initial_ms {
                return Err(format!(
                    "service `{}`: restart.backoff_initial_ms must be > 0 and <= backoff_max_ms",
                    s.name
                ));
            }
            if r.max_crashes == 0 || !is_positive(r.window_s) || !is_non_negative(r.stable_after_s) {
                return Err(format!(
                    "service `{}`: restart.max_crashes and restart.window_s must be > 0",
                    s.name
                ));
            }
        }
        if !is_non_negative(self.supervisor.grace_period_s) {
            return Err("supervisor.grace_period_s must be >= 0".into());
        }
        for s in &self.services {
            for d in &s.depends_on {
                if !seen.contains_key(d.as_str()) {
                    return Err(format!(
                        "service `{}`: depends_on names `{d}`, which is not in the manifest",
                        s.name
                    ));
                }
            }
        }
        self.start_order().map(|_| ())
    }

    /// Indices of the services in an order where each comes after everything it depends
    /// on; ties keep manifest order, so the order is stable and predictable.
    pub fn start_order(&self) -> Result<Vec<usize>, String> {
        let index: HashMap<&str, usize> = self
            .services
            .iter()
            .enumerate()
            .map(|(i, s)| (s.name.as_str(), i))
            .collect();
        let mut placed = vec![false; self.services.len()];
        let mut order = Vec::with_capacity(self.services.len());
        while order.len() < self.services.len() {
            let next = (0..self.services.len()).find(|&i| {
                !placed[i]
                    && self.services[i]
                        .depends_on
                        .iter()
                        .all(|d| index.get(d.as_str()).is_some_and(|&j| placed[j]))
            });
            match next {
                Some(i) => {
                    placed[i] = true;
                    order.push(i);
                }
                None => {
                    let stuck: Vec<&str> = (0..self.services.len())
                        .filter(|&i| !placed[i])
                        .map(|i| self.services[i].name.as_str())
                        .collect();
                    return Err(format!("dependency cycle among: {}", stuck.join(", ")));
                }
            }
        }
        Ok(order)
    }

    pub fn grace_period(&self) -> Duration {
        Duration::from_secs_f64(self.supervisor.grace_period_s)
    }
}

fn is_positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

fn is_non_negative(v: f64) -> bool {
    v.is_finite() && v >= 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[supervisor]
grace_period_s = 1.5

[[service]]
name = "planner"
binary = "sar-planner"
depends_on = ["tracker", "bridge"]

[[service]]
name = "tracker"
binary = "sar-tracker"
args = ["--config", "deploy/sar.toml"]
env = { RUST_LOG = "debug" }

[[service]]
name = "bridge"
binary = "sar-px4-bridge"
restart = { mode = "on-failure", max_crashes = 3 }
"#;

    #[test]
    fn parses_and_orders_dependencies_first() {
        let m = Manifest::parse(GOOD).unwrap();
        let names: Vec<&str> = m
            .start_order()
            .unwrap()
            .iter()
            .map(|&i| m.services[i].name.as_str())
            .collect();
        assert_eq!(names, ["tracker", "bridge", "planner"]);
        assert_eq!(m.services[1].env["RUST_LOG"], "debug");
        assert_eq!(m.services[2].restart.mode, RestartMode::OnFailure);
        assert_eq!(m.services[2].restart.max_crashes, 3);
        assert_eq!(m.services[2].restart.backoff_initial_ms, 100);
        assert_eq!(m.grace_period(), Duration::from_millis(1500));
    }

    #[test]
    fn cycle_is_refused_with_the_services_named() {
        let text = r#"
[[service]]
name = "a"
binary = "x"
depends_on = ["b"]
[[service]]
name = "b"
binary = "x"
depends_on = ["a"]
"#;
        let e = Manifest::parse(text).unwrap_err();
        assert!(e.contains("cycle") && e.contains("a, b"), "{e}");
    }

    #[test]
    fn unknown_dependency_and_field_are_named() {
        let e = Manifest::parse("[[service]]\nname = \"a\"\nbinary = \"x\"\ndepends_on = [\"zz\"]\n")
            .unwrap_err();
        assert!(e.contains("`zz`"), "{e}");
        let e = Manifest::parse("[[service]]\nname = \"a\"\nbinary = \"x\"\nrestrat = {}\n").unwrap_err();
        assert!(e.contains("restrat"), "{e}");
        let e = Manifest::parse(
            "[[service]]\nname = \"a\"\nbinary = \"x\"\n[[service]]\nname = \"a\"\nbinary = \"y\"\n",
        )
        .unwrap_err();
        assert!(e.contains("twice"), "{e}");
    }

    #[test]
    fn shipped_manifests_load_and_run_only_nodes_of_the_graph() {
        let deploy = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy");
        let graph = sar_interfaces::graph::graph();
        for name in ["launch.toml", "sim.toml", "replay.toml"] {
            let m = Manifest::load(&deploy.join(name)).unwrap_or_else(|e| panic!("{e}"));
            for s in &m.services {
                assert!(
                    graph.node_of_binary(&s.binary).is_some(),
                    "{name}: service `{}` runs `{}`, which deploy/graph.toml does not name",
                    s.name,
                    s.binary
                );
            }
        }
    }
}
