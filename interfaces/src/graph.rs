//! The vehicle's dataflow graph, `deploy/graph.toml` (compiled in): each node, the topics it
//! takes and gives, and its place in a lock-step step.
//!
//! Invariant: a node the graph names opens only the topics the graph gives it (the bus
//! refuses any other, see [`Graph::allows`]); every topic a node takes has a producer in
//! the graph; every topic of [`topics::ALL`] is in it. So the file is the one place a
//! topic's producers and consumers are named, and it cannot drift from the code.

use crate::config::FailsafePolicy;
use crate::messages::LockstepStage;
use crate::topics;
use serde::Deserialize;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::OnceLock;

/// The graph file, as built in.
pub const SOURCE: &str = include_str!("../../deploy/graph.toml");
/// Where it lives in the tree (for messages).
pub const PATH: &str = "deploy/graph.toml";

/// The whole graph (made by [`Graph::parse`], which checks it and orders its turns).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Graph {
    pub runtime: Runtime,
    #[serde(rename = "node")]
    pub nodes: Vec<Node>,
    /// The stages of each turn, in turn order (from the nodes' `turn`s, at parse).
    #[serde(skip)]
    turns: Vec<Vec<LockstepStage>>,
}

/// What paces every node rather than belonging to one: the clock and the acknowledgements.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Runtime {
    pub topics: Vec<String>,
}

/// One service process, named as it joins the bus.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Node {
    pub name: String,
    /// The executable that runs it (what a manifest names).
    pub binary: String,
    /// Its lock-step stage; none for a node that takes no turn (it only watches).
    #[serde(default)]
    pub stage: Option<LockstepStage>,
    /// Its place in a step: lower first, equal at once.
    #[serde(default)]
    pub turn: Option<u32>,
    /// One line: what it is for.
    pub about: String,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    /// Inputs whose silence the node acts on, each with how old its newest sample may be
    /// before the producer counts as gone ([`Deadline`]).
    #[serde(default)]
    pub deadlines: BTreeMap<String, Deadline>,
}

/// An input's deadline: seconds, or the safety policy's value that sets it
/// (`failsafe.failsafe_heartbeat_s`), so a deadline the operator may tune is tuned in one
/// place and every node that watches the input uses the same.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum Deadline {
    Seconds(f64),
    Policy(String),
}

impl Deadline {
    /// The deadline in seconds under `policy`, or why it has none.
    pub fn seconds(&self, policy: &FailsafePolicy) -> Result<f64, String> {
        let s = match self {
            Deadline::Seconds(s) => *s,
            Deadline::Policy(key) => {
                let field = key
                    .strip_prefix("failsafe.")
                    .ok_or_else(|| format!("`{key}` is no safety policy value (failsafe.NAME)"))?;
                let values = serde_json::to_value(policy).map_err(|e| e.to_string())?;
                values
                    .get(field)
                    .and_then(serde_json::Value::as_f64)
                    .ok_or_else(|| format!("`{key}` is no number of [failsafe]"))?
            }
        };
        if s.is_finite() && s > 0.0 {
            Ok(s)
        } else {
            Err(format!(
                "{self:?} is {s} s: a deadline is a positive, finite time"
            ))
        }
    }
}

/// A node's input deadlines under one safety policy, in nanoseconds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Deadlines {
    by_topic: BTreeMap<String, u64>,
}

impl Deadlines {
    /// The deadline of `topic`, ns; an input the graph gives none never goes stale.
    pub fn of(&self, topic: &str) -> u64 {
        self.by_topic.get(topic).copied().unwrap_or(u64::MAX)
    }

    /// Whether a sample of `topic` taken at `heard_ns` still counts at `now_ns`.
    pub fn fresh(&self, topic: &str, heard_ns: Option<u64>, now_ns: u64) -> bool {
        heard_ns.is_some_and(|t| now_ns.saturating_sub(t) <= self.of(topic))
    }
}

impl Node {
    /// Its inputs or its outputs.
    pub fn ports(&self, port: Port) -> &[String] {
        match port {
            Port::Input => &self.inputs,
            Port::Output => &self.outputs,
        }
    }
}

/// Which way a node uses a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Port {
    Input,
    Output,
}

/// The built-in graph. Its validity is checked by a unit test, so the panic cannot ship.
pub fn graph() -> &'static Graph {
    static GRAPH: OnceLock<Graph> = OnceLock::new();
    GRAPH.get_or_init(|| Graph::parse(SOURCE).unwrap_or_else(|e| panic!("{PATH}: {e}")))
}

impl Graph {
    /// Parses and checks a graph file; the error names the node and topic at fault.
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut graph: Graph = toml::from_str(text).map_err(|e| e.to_string())?;
        graph.check()?;
        let mut by_turn: BTreeMap<u32, Vec<LockstepStage>> = BTreeMap::new();
        for n in &graph.nodes {
            if let (Some(s), Some(t)) = (n.stage, n.turn) {
                by_turn.entry(t).or_default().push(s);
            }
        }
        graph.turns = by_turn.into_values().collect();
        Ok(graph)
    }

    fn check(&self) -> Result<(), String> {
        let known = |t: &str| topics::ALL.contains(&t);
        for t in &self.runtime.topics {
            if !known(t) {
                return Err(format!("runtime topic `{t}` is no topic"));
            }
        }
        let mut names = BTreeSet::new();
        let mut stages = std::collections::HashMap::new();
        for n in &self.nodes {
            if !names.insert(n.name.as_str()) {
                return Err(format!("node `{}` is named twice", n.name));
            }
            match (n.stage, n.turn) {
                (Some(LockstepStage::Free), _) => {
                    return Err(format!("node `{}`: `free` is no stage of a node", n.name));
                }
                (Some(s), Some(_)) => {
                    if let Some(other) = stages.insert(s, n.name.as_str()) {
                        return Err(format!("nodes `{other}` and `{}` both take stage {s:?}", n.name));
                    }
                }
                (None, None) => {}
                _ => return Err(format!("node `{}`: `stage` and `turn` go together", n.name)),
            }
            for (t, d) in &n.deadlines {
                if !n.inputs.contains(t) {
                    return Err(format!(
                        "node `{}`: deadline of `{t}`, which is no input of it",
                        n.name
                    ));
                }
                d.seconds(&FailsafePolicy::default())
                    .map_err(|e| format!("node `{}`: deadline of `{t}`: {e}", n.name))?;
            }
            for (list, what) in [(&n.inputs, "input"), (&n.outputs, "output")] {
                let mut seen = BTreeSet::new();
                for t in list {
                    if !known(t) {
                        return Err(format!(
                            "node `{}`: {what} `{t}` is no topic (topics are: {})",
                            n.name,
                            topics::ALL.join(", ")
                        ));
                    }
                    if self.is_runtime(t) {
                        return Err(format!(
                            "node `{}`: {what} `{t}` is the runtime's, open to every node",
                            n.name
                        ));
                    }
                    if !seen.insert(t) {
                        return Err(format!("node `{}`: {what} `{t}` is named twice", n.name));
                    }
                }
            }
        }
        for t in topics::ALL.iter().filter(|t| !self.is_runtime(t)) {
            if self.producers(t).is_empty() {
                return Err(format!("topic `{t}` has no producer"));
            }
        }
        for n in &self.nodes {
            if let Some(t) = n.inputs.iter().find(|t| self.producers(t).is_empty()) {
                return Err(format!("node `{}` takes `{t}`, which no node gives", n.name));
            }
        }
        Ok(())
    }

    /// The input deadlines of node `name` under `policy` (none for a node the graph lacks).
    /// A policy value out of range is refused when the configuration loads, so every
    /// deadline of a loaded policy resolves; one that would not is left out and logged.
    pub fn deadlines(&self, name: &str, policy: &FailsafePolicy) -> Deadlines {
        let mut by_topic = BTreeMap::new();
        for (t, d) in self.node(name).map(|n| &n.deadlines).into_iter().flatten() {
            match d.seconds(policy) {
                Ok(s) => {
                    by_topic.insert(t.clone(), (s * 1e9) as u64);
                }
                Err(e) => tracing::error!(node = name, topic = %t, "{PATH}: {e}"),
            }
        }
        Deadlines { by_topic }
    }

    pub fn node(&self, name: &str) -> Option<&Node> {
        self.nodes.iter().find(|n| n.name == name)
    }

    /// The node a manifest's binary runs (a path or a bare name).
    pub fn node_of_binary(&self, binary: &str) -> Option<&Node> {
        let name = binary.rsplit('/').next().unwrap_or(binary);
        self.nodes.iter().find(|n| n.binary == name)
    }

    /// The lock-step stage a manifest's binary takes, if any.
    pub fn stage_of(&self, binary: &str) -> Option<LockstepStage> {
        self.node_of_binary(binary)?.stage
    }

    /// The node that takes `stage`'s turns.
    pub fn node_of_stage(&self, stage: LockstepStage) -> Option<&Node> {
        self.nodes.iter().find(|n| n.stage == Some(stage))
    }

    /// The turns of a lock-step step, in order; the stages of one turn run at once.
    pub fn turns(&self) -> &[Vec<LockstepStage>] {
        &self.turns
    }

    /// Whether `topic` is the runtime's (open to every node, in no node's lists).
    pub fn is_runtime(&self, topic: &str) -> bool {
        self.runtime.topics.iter().any(|t| t == topic)
    }

    /// The nodes that give `topic`.
    pub fn producers(&self, topic: &str) -> Vec<&str> {
        self.using(topic, Port::Output)
    }

    /// The nodes that take `topic`.
    pub fn consumers(&self, topic: &str) -> Vec<&str> {
        self.using(topic, Port::Input)
    }

    fn using(&self, topic: &str, port: Port) -> Vec<&str> {
        self.nodes
            .iter()
            .filter(|n| n.ports(port).iter().any(|t| t == topic))
            .map(|n| n.name.as_str())
            .collect()
    }

    /// Whether `node` may open `topic` as `port`: always for a process the graph does not
    /// name (tools, tests) and for the runtime's topics; otherwise only as the graph says.
    pub fn allows(&self, node: &str, topic: &str, port: Port) -> Result<(), String> {
        let Some(n) = self.node(node) else {
            return Ok(());
        };
        if self.is_runtime(topic) {
            return Ok(());
        }
        let list = n.ports(port);
        let what = match port {
            Port::Input => "input",
            Port::Output => "output",
        };
        if list.iter().any(|t| t == topic) {
            Ok(())
        } else {
            Err(format!(
                "{PATH} gives node `{node}` no {what} `{topic}` (its {what}s: {}): declare it there first",
                if list.is_empty() {
                    "none".to_string()
                } else {
                    list.join(", ")
                }
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_graph_is_whole_and_orders_the_turns_as_a_step_runs_them() {
        let g = Graph::parse(SOURCE).unwrap();
        use LockstepStage::*;
        assert_eq!(
            g.turns(),
            vec![
                vec![Vehicle],
                vec![Bridge],
                vec![Camera, Inference],
                vec![Tracker],
                vec![Planner],
                vec![Failsafe],
                vec![Recorder],
            ]
        );
        assert_eq!(g.stage_of("/usr/bin/sar-planner"), Some(Planner));
        assert_eq!(g.node_of_stage(Planner).map(|n| n.name.as_str()), Some("planner"));
        assert_eq!(g.stage_of("sar-telemetry"), None);
        assert_eq!(g.stage_of("sar-unknown"), None);
        // Every run is recorded whole: the recorder takes every topic but the runtime's.
        let recorder = g.node("recorder").unwrap();
        for t in topics::ALL.iter().filter(|t| !g.is_runtime(t)) {
            assert!(recorder.inputs.iter().any(|i| i == t), "the recorder misses {t}");
        }
        assert_eq!(g.producers(topics::SETPOINT), vec!["planner"]);
        assert!(g.consumers(topics::FAILSAFE_STATE).contains(&"px4-bridge"));
    }

    #[test]
    fn input_deadlines_come_from_the_graph_and_the_policy_values_it_names() {
        let g = graph();
        let mut policy = FailsafePolicy::default();
        let planner = g.deadlines("planner", &policy);
        let bridge = g.deadlines("px4-bridge", &policy);
        // One deadline for the failsafe's heartbeat, whoever watches it.
        let heartbeat = (policy.failsafe_heartbeat_s * 1e9) as u64;
        assert_eq!(planner.of(topics::FAILSAFE_STATE), heartbeat);
        assert_eq!(bridge.of(topics::FAILSAFE_STATE), heartbeat);
        assert_eq!(
            bridge.of(topics::SETPOINT),
            (policy.setpoint_stale_s * 1e9) as u64
        );
        assert_eq!(planner.of(topics::DETECTIONS), 2_000_000_000);
        assert!(planner.fresh(topics::FAILSAFE_STATE, Some(1), 1 + heartbeat));
        assert!(!planner.fresh(topics::FAILSAFE_STATE, Some(1), 2 + heartbeat));
        assert!(!planner.fresh(topics::FAILSAFE_STATE, None, 0));
        // An input without one never goes stale; the operator's value is the one used.
        assert_eq!(planner.of(topics::ROIS), u64::MAX);
        policy.failsafe_heartbeat_s = 0.25;
        assert_eq!(
            g.deadlines("px4-bridge", &policy).of(topics::FAILSAFE_STATE),
            250_000_000
        );
    }

    #[test]
    fn a_node_may_open_only_what_the_graph_gives_it() {
        let g = graph();
        assert!(g.allows("tracker", topics::DETECTIONS, Port::Input).is_ok());
        assert!(g.allows("tracker", topics::ROIS, Port::Output).is_ok());
        let e = g.allows("tracker", topics::SETPOINT, Port::Output).unwrap_err();
        assert!(
            e.contains("tracker") && e.contains(topics::SETPOINT) && e.contains(PATH),
            "{e}"
        );
        let e = g
            .allows("sim-vehicle", topics::VEHICLE_STATE, Port::Input)
            .unwrap_err();
        assert!(e.contains("none"), "{e}");
        // The runtime's topics are every node's; a process the graph does not name is free.
        assert!(g.allows("tracker", topics::LOCKSTEP_ACK, Port::Output).is_ok());
        assert!(g.allows("sar-echo", topics::SETPOINT, Port::Input).is_ok());
    }

    #[test]
    fn a_graph_that_does_not_hold_together_is_refused_naming_what_is_wrong() {
        let base = |node: &str| {
            format!("[runtime]\ntopics = [\"sar/sim/clock/v2\", \"sar/sim/lockstep_ack/v2\"]\n{node}")
        };
        let cases = [
            (
                "[[node]]\nname = \"a\"\nbinary = \"a\"\nabout = \"\"\ninputs = [\"sar/nowhere/v1\"]\noutputs = []\n",
                "input `sar/nowhere/v1` is no topic",
            ),
            (
                "[[node]]\nname = \"a\"\nbinary = \"a\"\nstage = \"planner\"\nabout = \"\"\ninputs = []\noutputs = []\n",
                "`stage` and `turn` go together",
            ),
            (
                "[[node]]\nname = \"a\"\nbinary = \"a\"\nabout = \"\"\ninputs = []\noutputs = [\"sar/sim/clock/v2\"]\n",
                "is the runtime's",
            ),
            (
                "[[node]]\nname = \"a\"\nbinary = \"a\"\nabout = \"\"\ninputs = []\noutputs = []\n",
                "has no producer",
            ),
            (
                "[[node]]\nname = \"a\"\nbinary = \"a\"\nabout = \"\"\ninputs = []\noutputs = []\ndeadlines = { \"sar/sim/clock/v2\" = 1.0 }\n",
                "which is no input of it",
            ),
        ];
        for (node, want) in cases {
            let e = Graph::parse(&base(node)).unwrap_err();
            assert!(e.contains(want), "{e} (wanted: {want})");
        }
        // Deadlines that are no time, or name no policy value, in the real file.
        for (bad, want) in [
            ("\"failsafe.failsafe_heartbeat_s\"", ""),
            ("\"failsafe.no_such_s\"", "is no number of [failsafe]"),
            ("\"planner.speed\"", "is no safety policy value"),
            ("inf", "positive, finite"),
            ("0.0", "positive, finite"),
        ] {
            let text = SOURCE.replacen(
                "\"sar/failsafe/state/v2\" = \"failsafe.failsafe_heartbeat_s\"",
                &format!("\"sar/failsafe/state/v2\" = {bad}"),
                1,
            );
            match Graph::parse(&text) {
                Ok(_) => assert!(want.is_empty(), "{bad} accepted"),
                Err(e) => assert!(
                    !want.is_empty() && e.contains(want) && e.contains("deadline"),
                    "{bad}: {e}"
                ),
            }
        }
        // The real file with the planner's setpoints taken out: the failsafe takes them.
        let cut = SOURCE.replacen("    \"sar/planner/setpoint/v1\",\n    \"sar/planner/status/v2\",\n    \"sar/vehicle/command/v1\",", "    \"sar/planner/status/v2\",\n    \"sar/vehicle/command/v1\",", 1);
        assert_ne!(cut, SOURCE);
        let e = Graph::parse(&cut).unwrap_err();
        assert!(e.contains("sar/planner/setpoint/v1"), "{e}");
    }
}
