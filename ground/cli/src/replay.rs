//! `sar replay FILE.mcap`: the recorded bus messages published back into iceoryx2 with
//! their recorded timing (`--speed`, `--start`/`--end`, `--loop`, `--only TOPICS`), with
//! progress; or, with `--inputs` / `--only SOURCES`, the recorded inputs conducted in
//! lock-step through the downstream services run live (`sar_sim::replay`), with a digest
//! and `--compare` against the recorded outputs.
//!
//! Invariant: a message is published as it was recorded (the JSON channels hold every
//! field) and in recorded order; one that does not parse as its topic's type today (a
//! recording of another version) is counted and skipped, never published half-read.

use anyhow::Context;
use sar_interfaces::ipc::Bus;
use sar_interfaces::topics;
use sar_interfaces::with_message_type;
use sar_sim::replay::compare::Tolerance;
use sar_sim::replay::{LiveReplay, Publish, Source, json_publisher, replay_live};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::time::{Duration, Instant};

pub struct ReplayOptions<'a> {
    pub speed: f64,
    pub start_s: Option<f64>,
    pub end_s: Option<f64>,
    pub repeat: bool,
    /// Topic names as a user types them (`rois`, `vehicle/state`), or sources
    /// (`camera,vehicle`); empty: every topic.
    pub only: &'a [String],
    /// `--only camera,vehicle`.
    pub inputs: bool,
    /// Live replay: compare with the recorded outputs.
    pub compare: Option<Tolerance>,
    pub config: Option<&'a Path>,
    pub manifest: &'a Path,
    pub step_ms: Option<u64>,
}

/// One recorded message to publish: its topic, its time from the start of the
/// recording (ns), and its JSON.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    pub topic: &'static str,
    pub offset_ns: u64,
    pub json: Vec<u8>,
}

/// The recorded messages that go back on the bus: bus topics with JSON (frames are
/// JPEG in a recording and are not republished), within `[start, end]` seconds of the
/// recording's first message, of the `only` topics if any. Returns them and the topics
/// skipped (with why).
pub fn select(
    messages: &[mcap::Message<'static>],
    only: &BTreeSet<&'static str>,
    start_s: Option<f64>,
    end_s: Option<f64>,
) -> (Vec<Recorded>, BTreeMap<String, &'static str>) {
    let t0 = messages.iter().map(|m| m.log_time).min().unwrap_or(0);
    let mut out = Vec::new();
    let mut skipped = BTreeMap::new();
    for m in messages {
        let topic = m.channel.topic.as_str();
        let Some(name) = topics::ALL.iter().copied().find(|t| *t == topic) else {
            skipped
                .entry(topic.to_owned())
                .or_insert("not a bus topic (a view for Foxglove)");
            continue;
        };
        if name == topics::FRAMES || m.channel.message_encoding != "json" {
            skipped
                .entry(topic.to_owned())
                .or_insert("frames are recorded as JPEG");
            continue;
        }
        if !only.is_empty() && !only.contains(name) {
            continue;
        }
        let offset_ns = m.log_time - t0;
        let s = offset_ns as f64 / 1e9;
        if start_s.is_some_and(|a| s < a) || end_s.is_some_and(|b| s > b) {
            continue;
        }
        out.push(Recorded {
            topic: name,
            offset_ns,
            json: m.data.to_vec(),
        });
    }
    (out, skipped)
}

/// What `--only` names: sources (a live replay) or topics (published as recorded).
fn sources(o: &ReplayOptions) -> anyhow::Result<Option<BTreeSet<Source>>> {
    if o.inputs {
        anyhow::ensure!(
            o.only.is_empty(),
            "--inputs is `--only camera,vehicle`: give one of them"
        );
        return Ok(Some(Source::INPUTS.into_iter().collect()));
    }
    let named: Vec<Option<Source>> = o.only.iter().map(|s| Source::parse(s)).collect();
    if named.is_empty() || named.iter().all(Option::is_none) {
        return Ok(None);
    }
    if let Some(i) = named.iter().position(Option::is_none) {
        anyhow::bail!(
            "--only `{}` is no source ({}), and topics and sources do not mix",
            o.only[i],
            Source::ALL.map(|s| s.name()).join(", ")
        );
    }
    Ok(Some(named.into_iter().flatten().collect()))
}

pub fn replay(file: &Path, o: &ReplayOptions) -> anyhow::Result<()> {
    if let Some(replayed) = sources(o)? {
        return live(file, o, replayed);
    }
    anyhow::ensure!(
        o.compare.is_none() && o.config.is_none(),
        "--compare and --config are for a live replay (--inputs, or --only SOURCES)"
    );
    anyhow::ensure!(o.speed > 0.0, "--speed must be more than 0");
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let (messages, damage) = sar_recorder::read::messages(&bytes);
    if let Some(why) = &damage {
        eprintln!(
            "replay: {} is damaged; replaying the {} messages before: {why}",
            file.display(),
            messages.len()
        );
    }
    let only = o
        .only
        .iter()
        .map(|t| topics::resolve(t).map_err(anyhow::Error::msg))
        .collect::<anyhow::Result<BTreeSet<_>>>()?;
    let (selected, skipped) = select(&messages, &only, o.start_s, o.end_s);
    for (topic, why) in &skipped {
        eprintln!("replay: not replaying {topic}: {why}");
    }
    anyhow::ensure!(!selected.is_empty(), "nothing to replay in {}", file.display());
    let bus = Bus::new("sar-replay")?;
    let mut publishers: BTreeMap<&'static str, Publish> = BTreeMap::new();
    for r in &selected {
        if !publishers.contains_key(r.topic) {
            let p = with_message_type!(r.topic, T => json_publisher::<T>(&bus)).expect("a bus topic")?;
            publishers.insert(r.topic, p);
        }
    }
    let first = selected[0].offset_ns;
    let span_s = (selected.last().map_or(first, |r| r.offset_ns) - first) as f64 / 1e9;
    tracing::info!(
        messages = selected.len(),
        topics = publishers.len(),
        span_s = format!("{span_s:.1}"),
        speed = o.speed,
        "replaying"
    );
    let (mut published, mut refused) = (0u64, 0u64);
    loop {
        let start = Instant::now();
        let mut next_progress = Instant::now();
        for r in &selected {
            let due = Duration::from_secs_f64((r.offset_ns - first) as f64 / 1e9 / o.speed);
            let wait = due.saturating_sub(start.elapsed());
            if !wait.is_zero() && !bus.wait(wait) {
                eprintln!("\nreplay: stopped");
                return Ok(());
            }
            match publishers[r.topic](&r.json) {
                Ok(()) => published += 1,
                Err(e) => {
                    refused += 1;
                    if refused.is_power_of_two() {
                        tracing::warn!(refused, "a recorded {} message not replayed: {e:#}", r.topic);
                    }
                }
            }
            if Instant::now() >= next_progress {
                next_progress = Instant::now() + Duration::from_secs(1);
                let at = (r.offset_ns - first) as f64 / 1e9;
                eprint!(
                    "\rreplay {at:7.1} / {span_s:.1} s ({:5.1} %), {published} messages",
                    100.0 * at / span_s.max(1e-9)
                );
            }
        }
        if !o.repeat {
            break;
        }
    }
    eprintln!();
    println!(
        "replayed {published} messages on {} topics ({refused} refused)",
        publishers.len()
    );
    Ok(())
}

/// The recorded inputs through live services, in lock-step; the report on stdout.
fn live(file: &Path, o: &ReplayOptions, replayed: BTreeSet<Source>) -> anyhow::Result<()> {
    anyhow::ensure!(
        o.speed == 1.0 && !o.repeat && o.start_s.is_none() && o.end_s.is_none(),
        "a live replay runs lock-step over the whole recording: --speed, --loop, --start and --end do not apply"
    );
    let r = replay_live(&LiveReplay {
        file,
        manifest: o.manifest,
        config: o.config,
        replayed,
        compare: o.compare,
        step_ms: o.step_ms,
        duration: Duration::from_secs(3600),
    })?;
    if let Some(why) = &r.damage {
        println!("replay: the recording is damaged; replayed up to it: {why}");
    }
    let total: u64 = r.replayed.values().sum();
    println!(
        "replay: {} steps of {} ms ({:.1} s), {total} recorded messages replayed ({} frames, {} of them from JPEG; {} refused)",
        r.steps,
        r.step_ns / 1_000_000,
        r.span_s,
        r.replayed.get(topics::FRAMES).copied().unwrap_or(0),
        r.jpeg_frames,
        r.refused
    );
    println!(
        "live: {} published {}",
        r.live_services.join(", "),
        r.live
            .iter()
            .map(|(t, n)| format!("{n} on {t}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "digest: {} ({} messages; the same recording, the same digest)",
        r.digest, r.digest_messages
    );
    if r.detections_not_compared > 0 {
        println!(
            "compare: {} recorded detections are of frames whose pixels were not recorded: not compared",
            r.detections_not_compared
        );
    }
    if let Some(d) = &r.differences {
        if d.is_empty() {
            match r.first_mismatch {
                None => println!("compare: no difference from the recorded outputs (identical)"),
                Some((topic, i, t)) => println!(
                    "compare: no difference beyond the tolerances (ROIs {} m, times {} s), but not identical: {topic} message {} ({:.2} s) is the first that differs",
                    o.compare.map_or(0.0, |t| t.moved_m),
                    o.compare.map_or(0.0, |t| t.time_s),
                    i + 1,
                    t as f64 / 1e9
                ),
            }
        } else {
            println!("compare: {} difference(s) from the recorded outputs:", d.len());
            for x in d {
                println!("  {:>8.2} s  {}", x.at_ns as f64 / 1e9, x.what);
            }
            anyhow::bail!("the live outputs differ from the recorded ones");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::borrow::Cow;
    use std::sync::Arc;

    fn message(topic: &str, encoding: &str, t_s: f64) -> mcap::Message<'static> {
        mcap::Message {
            channel: Arc::new(mcap::Channel {
                id: 1,
                topic: topic.into(),
                schema: None,
                message_encoding: encoding.into(),
                metadata: Default::default(),
            }),
            sequence: 0,
            log_time: (t_s * 1e9) as u64 + 5_000_000_000,
            publish_time: 0,
            data: Cow::Owned(b"{}".to_vec()),
        }
    }

    #[test]
    fn only_bus_topics_in_the_window_are_chosen_and_the_rest_is_named() {
        let ms = vec![
            message(topics::ROIS, "json", 0.0),
            message(topics::VEHICLE_STATE, "json", 1.0),
            message("foxglove/log", "protobuf", 1.5),
            message(topics::FRAMES, "json", 2.0),
            message(topics::ROIS, "json", 3.0),
        ];
        let (all, skipped) = select(&ms, &BTreeSet::new(), None, None);
        assert_eq!(
            all.iter().map(|r| r.topic).collect::<Vec<_>>(),
            [topics::ROIS, topics::VEHICLE_STATE, topics::ROIS]
        );
        assert_eq!(all[2].offset_ns, 3_000_000_000, "times from the first message");
        assert!(skipped.contains_key("foxglove/log") && skipped.contains_key(topics::FRAMES));
        let only = BTreeSet::from([topics::ROIS]);
        let (rois, _) = select(&ms, &only, Some(0.5), Some(3.0));
        assert_eq!(rois.len(), 1);
        assert_eq!(rois[0].offset_ns, 3_000_000_000);
    }
}
