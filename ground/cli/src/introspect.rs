//! `sar topics`, `sar echo` and `sar pub`: look at and poke the live bus, as `ros2 topic`
//! does. Messages are printed and parsed as the interfaces' serde JSON.

use anyhow::{Context, bail};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use sar_interfaces::graph::graph;
use sar_interfaces::ipc::{Bus, config};
use sar_interfaces::messages::{
    CommandSource, FrameHeader, MissionCommand, MissionCommandKind, MissionCommandResult, PlannerStatus,
    pixel_checksum,
};
use sar_interfaces::time::monotonic_ns;
use sar_interfaces::topics::{self, FRAMES, Message};
use sar_interfaces::with_message_type;
use serde::Serialize;
use std::time::{Duration, Instant};

#[derive(Debug, Serialize)]
struct TopicRow {
    name: String,
    pattern: String,
    publishers: Option<usize>,
    subscribers: Option<usize>,
    nodes: Vec<String>,
}

/// Publishers and subscribers of a pub-sub service, if it is one of ours.
fn port_counts(bus: &Bus, name: &str) -> Option<(usize, usize)> {
    let service_name = ServiceName::new(name).ok()?;
    let builder = bus.node().service_builder(&service_name);
    if name == FRAMES || name.starts_with("sar/bench/") {
        let s = builder
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .open()
            .ok()?;
        let d = s.dynamic_config();
        return Some((d.number_of_publishers(), d.number_of_subscribers()));
    }
    with_message_type!(name, T => {
        let s = builder.publish_subscribe::<T>().open().ok()?;
        let d = s.dynamic_config();
        (d.number_of_publishers(), d.number_of_subscribers())
    })
}

pub fn topics(json: bool) -> anyhow::Result<()> {
    let cfg = config()?;
    let mut rows = Vec::new();
    ipc::Service::list(&cfg, |details| {
        let name = details.static_details.name().to_string();
        let pattern = format!("{}", details.static_details.messaging_pattern());
        let nodes = details
            .dynamic_details
            .map(|d| {
                d.nodes
                    .iter()
                    .map(|n| match n {
                        NodeState::Alive(v) => v
                            .details()
                            .as_ref()
                            .map(|d| d.name().to_string())
                            .unwrap_or_else(|| "?".into()),
                        NodeState::Dead(_) => "(dead)".into(),
                        NodeState::Inaccessible(_) => "(inaccessible)".into(),
                        NodeState::Undefined(_) => "(undefined)".into(),
                    })
                    .collect()
            })
            .unwrap_or_default();
        rows.push(TopicRow {
            name,
            pattern,
            publishers: None,
            subscribers: None,
            nodes,
        });
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("listing iceoryx2 services: {e:?}"))?;
    // Events share their topic's name; show the pub-sub side, which carries the data.
    rows.retain(|r| !r.pattern.to_lowercase().contains("event"));
    rows.sort_by(|a, b| a.name.cmp(&b.name));
    let bus = Bus::new("sar-topics")?;
    for r in &mut rows {
        if let Some((p, s)) = port_counts(&bus, &r.name) {
            r.publishers = Some(p);
            r.subscribers = Some(s);
        }
        r.nodes.retain(|n| n != "sar-topics");
        r.nodes.sort();
        r.nodes.dedup();
    }
    if json {
        println!("{}", serde_json::json!({ "topics": rows }));
        return Ok(());
    }
    if rows.is_empty() {
        println!("no live topics (is `sar up` running, with the same SAR_IPC_NAMESPACE?)");
        return Ok(());
    }
    let opt = |v: Option<usize>| v.map(|v| v.to_string()).unwrap_or_else(|| "-".into());
    println!("{:<34} {:>4} {:>4}  nodes", "topic", "pubs", "subs");
    for r in rows {
        println!(
            "{:<34} {:>4} {:>4}  {}",
            r.name,
            opt(r.publishers),
            opt(r.subscribers),
            r.nodes.join(", ")
        );
    }
    Ok(())
}

/// One topic of `sar topics --graph`: the nodes that give and take it.
#[derive(serde::Serialize)]
struct GraphRow<'a> {
    topic: &'a str,
    producers: Vec<&'a str>,
    consumers: Vec<&'a str>,
}

/// `sar topics --graph`: each topic with the nodes that give and take it, from the graph.
pub fn graph_table(json: bool) -> anyhow::Result<()> {
    let g = graph();
    let rows: Vec<GraphRow> = topics::ALL
        .iter()
        .map(|t| {
            let runtime = g.is_runtime(t);
            GraphRow {
                topic: t,
                producers: if runtime {
                    vec!["(runtime)"]
                } else {
                    g.producers(t)
                },
                consumers: if runtime {
                    vec!["(every node)"]
                } else {
                    g.consumers(t)
                },
            }
        })
        .collect();
    if json {
        println!(
            "{}",
            serde_json::json!({ "graph": sar_interfaces::graph::PATH, "topics": rows })
        );
        return Ok(());
    }
    println!("{:<34} {:<26} consumers", "topic", "producers");
    for r in &rows {
        println!(
            "{:<34} {:<26} {}",
            r.topic,
            r.producers.join(", "),
            r.consumers.join(", ")
        );
    }
    println!("\nturns of a lock-step step:");
    for (i, group) in g.turns().iter().enumerate() {
        let names: Vec<&str> = group
            .iter()
            .filter_map(|s| g.node_of_stage(*s).map(|n| n.name.as_str()))
            .collect();
        println!("  {}. {}", i + 1, names.join(" + "));
    }
    Ok(())
}

/// Prints messages of `topic` as they arrive until `count`, a signal, or `timeout` with
/// nothing received (an error, so scripts notice a silent topic).
pub fn echo(topic: &str, count: Option<u64>, json: bool, timeout: Option<f64>) -> anyhow::Result<()> {
    let name = topics::resolve(topic).map_err(anyhow::Error::msg)?;
    let bus = Bus::new("sar-echo")?;
    let timeout = timeout.map(Duration::from_secs_f64);
    if name == FRAMES {
        let sub = bus.frame_subscriber()?;
        return echo_loop(&bus, name, count, timeout, || {
            Ok(sub.recv_timeout(Duration::from_millis(100))?.map(|s| {
                let h = *s.user_header();
                let latency_us = monotonic_ns().saturating_sub(h.publish_time_ns) as f64 / 1e3;
                let checksum = pixel_checksum(s.payload());
                if json {
                    serde_json::json!({ "header": h, "bytes": s.payload().len(), "checksum": checksum, "latency_us": latency_us })
                        .to_string()
                } else {
                    format!(
                        "frame {} {}x{} {:?} {} bytes crc32 {checksum:08x} latency {latency_us:.0} us",
                        h.sequence,
                        h.width,
                        h.height,
                        h.pixel_format,
                        s.payload().len()
                    )
                }
            }))
        });
    }
    with_message_type!(name, T => echo_messages::<T>(&bus, count, json, timeout)).expect("resolved topic")
}

fn echo_messages<T: Message>(
    bus: &Bus,
    count: Option<u64>,
    json: bool,
    timeout: Option<Duration>,
) -> anyhow::Result<()> {
    let sub = bus.subscriber::<T>()?;
    echo_loop(bus, T::TOPIC.name, count, timeout, || {
        Ok(match sub.recv_timeout(Duration::from_millis(100))? {
            Some(s) if json => Some(serde_json::to_string(s.payload())?),
            Some(s) => Some(format!("{}\n---", serde_json::to_string_pretty(s.payload())?)),
            None => None,
        })
    })
}

fn echo_loop(
    bus: &Bus,
    name: &str,
    count: Option<u64>,
    timeout: Option<Duration>,
    mut next: impl FnMut() -> anyhow::Result<Option<String>>,
) -> anyhow::Result<()> {
    let mut seen = 0u64;
    let mut last = Instant::now();
    // A readiness signal for scripts and tests: from here on nothing published is missed.
    tracing::info!(topic = name, "subscribed");
    while count.is_none_or(|c| seen < c) && bus.wait(Duration::ZERO) {
        match next()? {
            Some(line) => {
                println!("{line}");
                seen += 1;
                last = Instant::now();
            }
            None => {
                if let Some(t) = timeout
                    && last.elapsed() > t
                {
                    bail!(
                        "no message on {name} for {:.1} s ({seen} received)",
                        t.as_secs_f64()
                    );
                }
            }
        }
    }
    Ok(())
}

/// Publishes the JSON message `text` on `topic` `count` times at `rate_hz`, then keeps the
/// publisher alive `linger` so late subscribers still get it from the topic's history.
pub fn publish(topic: &str, text: &str, count: u64, rate_hz: f64, linger: f64) -> anyhow::Result<()> {
    let name = topics::resolve(topic).map_err(anyhow::Error::msg)?;
    if name == FRAMES {
        bail!("frames cannot be published from JSON; run sar-camera");
    }
    let bus = Bus::new("sar-pub")?;
    with_message_type!(name, T => publish_as::<T>(&bus, text, count, rate_hz, linger))
        .expect("resolved topic")
}

fn publish_as<T: Message + Clone>(
    bus: &Bus,
    text: &str,
    count: u64,
    rate_hz: f64,
    linger: f64,
) -> anyhow::Result<()> {
    // `-` reads one JSON message a line from stdin, each published once, in order.
    let messages: Vec<T> = if text == "-" {
        std::io::stdin()
            .lines()
            .enumerate()
            .filter(|(_, l)| l.as_ref().map_or(true, |l| !l.trim().is_empty()))
            .map(|(i, l)| {
                topics::parse_message::<T>(&l?)
                    .map_err(anyhow::Error::msg)
                    .with_context(|| format!("stdin line {}", i + 1))
            })
            .collect::<anyhow::Result<_>>()?
    } else {
        let msg = topics::parse_message::<T>(text).map_err(anyhow::Error::msg)?;
        (0..count).map(|_| msg.clone()).collect()
    };
    let publisher = bus.publisher::<T>()?;
    let period = Duration::from_secs_f64(1.0 / rate_hz.max(1e-3));
    for (i, msg) in messages.iter().enumerate() {
        publisher
            .publish_copy(msg)
            .with_context(|| format!("message {i}"))?;
        if i + 1 < messages.len() && !bus.wait(period) {
            break;
        }
    }
    eprintln!("published {} message(s) on {}", messages.len(), T::TOPIC.name);
    bus.wait(Duration::from_secs_f64(linger));
    Ok(())
}

/// `sar mission start|resume|pause`: an operator's word to the planner, sent once the
/// planner is heard (the topic keeps no history: a restarted planner must never act on
/// an old `Start`), then the planner's answer (`MissionCommandResult`) is the outcome.
pub fn mission(kind: MissionCommandKind, wait_s: f64) -> anyhow::Result<()> {
    let bus = Bus::new("sar-mission")?;
    let statuses = bus.subscriber::<PlannerStatus>()?;
    let results = bus.subscriber::<MissionCommandResult>()?;
    let commands = bus.publisher::<MissionCommand>()?;
    let deadline = Instant::now() + Duration::from_secs_f64(wait_s);
    let before = loop {
        if let Some(s) = statuses.recv_timeout(Duration::from_millis(200))? {
            break s.clone();
        }
        if Instant::now() > deadline || !bus.wait(Duration::ZERO) {
            bail!("no planner status in {wait_s} s: is sar-planner running?");
        }
    };
    // A sequence of its own: the time, so a second `sar mission` is not taken for this one.
    let sequence = sar_interfaces::time::monotonic_ns();
    commands.publish_copy(&MissionCommand {
        stamp_ns: before.stamp_ns,
        sequence,
        kind,
        source: CommandSource::Operator,
        ..Default::default()
    })?;
    eprintln!("{kind:?} sent; the planner was {:?}", before.mode);
    while Instant::now() < deadline && bus.wait(Duration::ZERO) {
        if let Some(r) = results.recv_timeout(Duration::from_millis(200))?
            && r.sequence == sequence
            && r.source == CommandSource::Operator
        {
            println!("planner: {}", r.note);
            if r.accepted {
                return Ok(());
            }
            bail!("the planner did not take the {kind:?}");
        }
    }
    bail!("no answer from the planner within {wait_s} s (is sar-planner running?)")
}
