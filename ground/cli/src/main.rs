//! `sar`: the user's entry point to the SAR stack. Each subcommand lives in a library:
//! `up` in `sar-supervisor`, `sim` in `sar-sim`, the rest in this crate's `lib.rs`.

use anyhow::Context;
use clap::{Parser, Subcommand};
use sar_cli::{
    bench_inference, bench_ipc, bench_mission, bench_planner, dataset, detect, introspect, record, replay,
};
use sar_interfaces::config::SarConfig;
use sar_interfaces::messages::MissionCommandKind;
use sar_sim as sim;
use sar_supervisor::up::{self, MissionStart};
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Parser)]
#[command(name = "sar", version, about = "Search-and-rescue autonomy stack")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Launch, watch and restart the services of a manifest until SIGINT/SIGTERM.
    Up {
        #[arg(long, default_value = "deploy/launch.toml")]
        manifest: PathBuf,
        /// Continue the last mission (its sweep and ROIs) instead of starting a new one.
        #[arg(long)]
        resume: bool,
    },
    /// Run a complete simulated mission and print what happened.
    Sim {
        #[arg(long, default_value = "deploy/sim.toml")]
        manifest: PathBuf,
        /// Configuration the services use (the manifest passes it to them too).
        #[arg(long, default_value = "deploy/sim-sar.toml")]
        config: PathBuf,
        /// Give up after this many wall-clock seconds (a hang guard: in lock-step the
        /// outcome does not depend on how long it takes; a loaded machine takes longer).
        #[arg(long, default_value_t = 3600.0)]
        duration: f64,
        /// Run against the wall clock (at the simulator's --time-scale in the manifest)
        /// instead of in lock-step.
        #[arg(long)]
        realtime: bool,
        /// Lock-step: simulated milliseconds a step.
        #[arg(long, default_value_t = 50)]
        step_ms: u64,
        /// Lock-step: at most this many simulated seconds a wall-clock second (for a peer
        /// on the wall clock, e.g. a ground station beating every 50 ms; the outcome still
        /// does not depend on the machine's speed, only on the peer's timing).
        #[arg(long, conflicts_with = "realtime", value_parser = positive_speed)]
        max_speed: Option<f64>,
        /// `ncnn`: the manifest's inference service; `synthetic`: detections made here
        /// from the vehicle pose (the manifest must not run sar-inference then).
        #[arg(long, value_enum, default_value = "ncnn")]
        detector: sim::DetectorChoice,
        /// SIGKILL a service at a simulated time, SERVICE@SECONDS (e.g. planner@600), or
        /// `random` (a random service at a random time); repeatable.
        #[arg(long)]
        kill: Vec<sim::Kill>,
        /// End the run at this simulated time, s (e.g. when a fault leaves the vehicle
        /// hovering with nobody to bring it down).
        #[arg(long)]
        max_sim_time: Option<f64>,
    },
    /// List the live topics with their publishers, subscribers and nodes.
    Topics {
        #[arg(long)]
        json: bool,
        /// The topics as the dataflow graph (deploy/graph.toml) wires them, not the live bus.
        #[arg(long)]
        graph: bool,
    },
    /// Print the messages of a topic as they arrive.
    Echo {
        /// Full name (sar/tracker/rois/v1) or a short one (rois, vehicle/state).
        topic: String,
        /// Stop after this many messages.
        #[arg(long)]
        count: Option<u64>,
        /// One JSON object a line.
        #[arg(long)]
        json: bool,
        /// Fail if nothing arrives for this many seconds.
        #[arg(long)]
        timeout: Option<f64>,
    },
    /// Publish a message given as JSON (as `sar echo --json` prints it).
    Pub {
        topic: String,
        /// The message as JSON, or `-` for one JSON message a line from stdin.
        message: String,
        #[arg(long, default_value_t = 1)]
        count: u64,
        #[arg(long, default_value_t = 10.0)]
        rate: f64,
        /// Seconds to stay up after the last message, for late subscribers.
        #[arg(long, default_value_t = 0.5)]
        linger: f64,
    },
    /// Run the detector on image files (PNG/JPEG) and print the boxes.
    Detect {
        /// A YOLOv8 NCNN export: its directory (`yolo export format=ncnn` writes one) or
        /// its param file (default: `inference.model` of the config).
        #[arg(long)]
        model: Option<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
        /// One JSON object: {"images":[{"path","detections":[{"class","score","box"}]}]}.
        #[arg(long)]
        json: bool,
        #[arg(required = true)]
        images: Vec<PathBuf>,
    },
    /// Write rendered frames with YOLO labels from the renderer's ground truth (training
    /// and evaluation data for the detector).
    Dataset {
        #[command(flatten)]
        what: dataset::DatasetArgs,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// An operator's word to the mission (`start`, `resume`, `pause`), or the plan of a
    /// search area before the flight (`plan AREA`).
    Mission {
        #[command(subcommand)]
        action: MissionCmd,
    },
    /// Publish a recording's bus messages back into iceoryx2 with their recorded timing.
    Replay {
        file: PathBuf,
        /// Faster (2) or slower (0.5) than recorded.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Seconds from the recording's start to begin at, and to end at.
        #[arg(long)]
        start: Option<f64>,
        #[arg(long)]
        end: Option<f64>,
        /// Start over at the end, until stopped.
        #[arg(long = "loop")]
        repeat: bool,
        /// Only these topics (`rois,vehicle/state`), published as recorded; or only these
        /// sources (`camera,vehicle`, and any of `inference,tracker,planner,failsafe`),
        /// with the downstream services not named run live on them, in lock-step.
        #[arg(long, value_delimiter = ',')]
        only: Vec<String>,
        /// Replay the inputs (camera and vehicle) and run the detector, tracker, planner
        /// and failsafe live on them, in lock-step: `--only camera,vehicle`.
        #[arg(long)]
        inputs: bool,
        /// Live replay: report where the live services' outputs differ from the recorded
        /// ones (exit status 1 when they do).
        #[arg(long)]
        compare: bool,
        /// `--compare`: an ROI or route point further than this from the recorded one has
        /// moved, m.
        #[arg(long, default_value_t = 1.0)]
        moved_m: f64,
        /// `--compare`: transitions (modes, commands, failsafe) this far apart are one, s.
        #[arg(long, default_value_t = 0.5)]
        time_s: f64,
        /// Live replay: run the services with this configuration instead of the recorded
        /// one (the recorded scenario stays).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Live replay: the services that may run live.
        #[arg(long, default_value = "deploy/replay.toml")]
        manifest: PathBuf,
        /// Live replay: simulated ms a step (default: the recording's own step).
        #[arg(long)]
        step_ms: Option<u64>,
    },
    /// Draw a picture of a recorded mission (map, track, victims, ROIs; altitude and
    /// battery over time) as a PNG.
    Report {
        file: PathBuf,
        /// Default: `report.png` beside the recording.
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
    /// Convert a recording to a Rerun file (`rerun run.rrd` opens it); runs `sar-rerun`.
    Rerun {
        file: PathBuf,
        /// Default: beside the recording, `.rrd` for `.mcap`.
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
    /// The ground station's side of the Zenoh link (`certs`, `router`); runs `sar-ground`
    /// with the arguments that follow (`sar ground --help`).
    #[command(disable_help_flag = true)]
    Ground {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Look into a recording (`info`), or make a whole file of one cut short (`recover`).
    Record {
        #[command(subcommand)]
        action: RecordCmd,
    },
    /// Check a configuration file or print the defaults.
    Config {
        #[command(subcommand)]
        action: ConfigCmd,
    },
    /// Benchmarks that print figures.
    Bench {
        #[command(subcommand)]
        which: BenchCmd,
    },
}

#[derive(Subcommand)]
enum MissionCmd {
    /// Start the mission (after the pre-flight checks).
    Start(MissionWait),
    /// Take control back after PX4 or the pilot took it.
    Resume(MissionWait),
    /// Hold where it is.
    Pause(MissionWait),
    /// Plan a search area (QGroundControl `.plan`, GeoJSON or KML): the sweep, its length,
    /// time and battery; refused if the battery does not cover it.
    Plan {
        area: PathBuf,
        /// Home, LAT,LON in degrees (where the vehicle will arm; default: the middle of
        /// the area).
        #[arg(long, value_parser = sar_cli::plan::parse_home)]
        home: Option<sar_interfaces::messages::GeoPoint>,
        /// Configuration whose scenario gives the vehicle (altitude, speed, camera,
        /// battery) and whose `[planner]` and `[failsafe]` the plan follows (default:
        /// $SAR_CONFIG, else built-in defaults).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Draw the sweep into this PNG.
        #[arg(long, short)]
        output: Option<PathBuf>,
    },
}

#[derive(clap::Args)]
struct MissionWait {
    /// Seconds to wait for the planner, and then for its answer.
    #[arg(long, default_value_t = 10.0)]
    wait: f64,
}

#[derive(Subcommand)]
enum RecordCmd {
    /// Channels, message counts and time span; for a file cut short, how much was read.
    Info {
        file: PathBuf,
        /// One JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Write what FILE holds up to its damage as a whole, indexed MCAP file.
    Recover {
        file: PathBuf,
        /// The clean copy (default: FILE without `.tmp`, or FILE with `.recovered.mcap`).
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
}

fn check_config(file: &Path) -> anyhow::Result<()> {
    let c = SarConfig::load(file)?;
    let scenario = c.scenario().map_err(anyhow::Error::msg)?;
    let model = sar_inference::ModelSpec::resolve(&c.inference).context("inference.model")?;
    println!(
        "{}: OK (mission {}: \"{}\"; detector {}: {} classes, input {}x{})",
        file.display(),
        c.mission.scenario.display(),
        scenario.name,
        model.param.display(),
        model.class_names.len(),
        model.input_w,
        model.input_h
    );
    Ok(())
}

#[derive(Subcommand)]
enum ConfigCmd {
    /// Load FILE as the services would and report the first problem: the config itself,
    /// then the files it names (the mission's scenario, the detector's model), which are
    /// looked for from the current directory, as the services do.
    Check { file: PathBuf },
    /// Print every setting with its default value.
    Defaults,
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Frame hop latency: iceoryx2 zero-copy versus a Unix socket copy.
    Ipc {
        #[arg(long, default_value_t = 300)]
        samples: u64,
        /// Payload sizes in bytes (default 65536, 921600, 4 MiB, 8 MiB).
        #[arg(long, value_delimiter = ',')]
        sizes: Option<Vec<usize>>,
        #[arg(long)]
        json: bool,
    },
    /// Routers side by side with the paper's Table 4, a dynamic case and scaling.
    Planner {
        /// Instances in the static case.
        #[arg(long, default_value_t = 100)]
        seeds: u64,
        /// One instance from a JSON file: {"start":[x,y],"points":[[x,y],...]}.
        #[arg(long)]
        instance: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Mission effectiveness per router: victims found and visited, localisation, mission
    /// time and time from sighting to visit, against a perfect-perception oracle and the
    /// omniscient bound; the paper's case, then generated scenarios.
    Mission {
        /// Generated scenarios after the paper's case.
        #[arg(long, default_value_t = 20)]
        runs: usize,
        /// Routers to fly, comma-separated (nn, lig, ours).
        #[arg(long, default_value = "lig,ours")]
        routers: String,
        #[arg(long)]
        json: bool,
    },
    /// Detector speed (raw NCNN against the service path) and quality on held-out frames.
    Inference {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Override `inference.model`.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Timed frames per thread count.
        #[arg(long, default_value_t = 100)]
        frames: usize,
        /// Held-out frames rendered for the evaluation.
        #[arg(long, default_value_t = 60)]
        eval_frames: usize,
        /// Evaluate on this YOLO-format set (images/, labels/) instead.
        #[arg(long)]
        eval_dir: Option<PathBuf>,
        /// Compare these exports (directories or param files; repeatable) instead of the
        /// configured one: other input sizes, an INT8 export.
        #[arg(long = "compare", value_name = "MODEL")]
        compare: Vec<PathBuf>,
        /// Images with no person seen from above: false positives an image on them.
        #[arg(long)]
        negatives_dir: Option<PathBuf>,
        /// Also time NCNN's packing, Winograd and GEMM convolution switched off.
        #[arg(long)]
        ncnn_options: bool,
        #[arg(long)]
        json: bool,
    },
    /// The sending side of `bench ipc` (started by it).
    #[command(hide = true)]
    IpcPeer {
        #[arg(long)]
        transport: bench_ipc::Transport,
        #[arg(long)]
        bytes: usize,
        #[arg(long)]
        samples: u64,
        #[arg(long)]
        socket: PathBuf,
    },
}

fn main() {
    // `sar detect ... | head` should end quietly when the reader goes, as other tools do.
    // SAFETY: restoring the default disposition of a signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    sar_interfaces::logging::init("sar");
    let result = match Cli::parse().command {
        Cmd::Up { manifest, resume } => up::up(
            &manifest,
            if resume {
                MissionStart::Resume
            } else {
                MissionStart::New
            },
        ),
        Cmd::Sim {
            manifest,
            config,
            duration,
            realtime,
            step_ms,
            max_speed,
            detector,
            kill,
            max_sim_time,
        } => sim::sim(&sim::SimOptions {
            manifest: &manifest,
            config: Some(&config),
            duration: Duration::from_secs_f64(duration),
            detector,
            timing: if realtime {
                sim::Timing::Realtime
            } else {
                sim::Timing::Lockstep { step_ms, max_speed }
            },
            kills: kill,
            max_sim_s: max_sim_time,
        }),
        Cmd::Mission { action } => match action {
            MissionCmd::Start(w) => introspect::mission(MissionCommandKind::Start, w.wait),
            MissionCmd::Resume(w) => introspect::mission(MissionCommandKind::Resume, w.wait),
            MissionCmd::Pause(w) => introspect::mission(MissionCommandKind::Pause, w.wait),
            MissionCmd::Plan {
                area,
                home,
                config,
                output,
            } => sar_cli::plan::run(&area, home, config.as_deref(), output.as_deref()).map(|_| ()),
        },
        Cmd::Replay {
            file,
            speed,
            start,
            end,
            repeat,
            only,
            inputs,
            compare,
            moved_m,
            time_s,
            config,
            manifest,
            step_ms,
        } => replay::replay(
            &file,
            &replay::ReplayOptions {
                speed,
                start_s: start,
                end_s: end,
                repeat,
                only: &only,
                inputs,
                compare: compare.then_some(sim::replay::compare::Tolerance {
                    moved_m,
                    time_s,
                    ..Default::default()
                }),
                config: config.as_deref(),
                manifest: &manifest,
                step_ms,
            },
        ),
        Cmd::Report { file, output } => (|| {
            let out = output.unwrap_or_else(|| file.with_file_name("report.png"));
            let m = sar_report::report_file(&file, &out)?;
            println!(
                "report: {} ({:.0} s of mission, {} ROIs, {} of {} victims found)",
                out.display(),
                m.span_s,
                m.rois.len(),
                m.found.iter().filter(|f| **f == Some(true)).count(),
                m.found.iter().filter(|f| f.is_some()).count()
            );
            Ok(())
        })(),
        Cmd::Rerun { file, output } => (|| {
            let bin = sar_supervisor::run::resolve_binary("sar-rerun");
            let mut c = std::process::Command::new(&bin);
            c.arg(&file);
            if let Some(o) = output {
                c.arg("-o").arg(o);
            }
            let status = c.status().map_err(|e| {
                anyhow::anyhow!(
                    "{}: {e} (built with `cargo build --release --workspace`?)",
                    bin.display()
                )
            })?;
            anyhow::ensure!(status.success(), "sar-rerun {status}");
            Ok(())
        })(),
        Cmd::Ground { args } => {
            use std::os::unix::process::CommandExt;
            let bin = sar_supervisor::run::resolve_binary("sar-ground");
            // `sar-ground` takes this process's place: a router or a screen run through
            // `sar` gets the signals sent to it (SIGTERM from systemd or a shell), and no
            // child is left running when `sar` is stopped. `exec` returns only on failure.
            let e = std::process::Command::new(&bin).args(&args).exec();
            Err(anyhow::anyhow!(
                "{}: {e} (built with `cargo build --release --workspace`?)",
                bin.display()
            ))
        }
        Cmd::Record { action } => match action {
            RecordCmd::Info { file, json } => record::info(&file, json),
            RecordCmd::Recover { file, output } => record::recover(&file, output),
        },
        Cmd::Topics { json, graph } if graph => introspect::graph_table(json),
        Cmd::Topics { json, .. } => introspect::topics(json),
        Cmd::Echo {
            topic,
            count,
            json,
            timeout,
        } => introspect::echo(&topic, count, json, timeout),
        Cmd::Pub {
            topic,
            message,
            count,
            rate,
            linger,
        } => introspect::publish(&topic, &message, count, rate, linger),
        Cmd::Detect {
            model,
            config,
            json,
            images,
        } => SarConfig::load_or_default(config.as_deref())
            .map_err(Into::into)
            .and_then(|c| detect::detect(&c.inference, model.as_deref(), &images, json)),
        Cmd::Dataset { what, config } => dataset::run(config.as_deref(), &what),
        Cmd::Bench {
            which:
                BenchCmd::Inference {
                    config,
                    model,
                    frames,
                    eval_frames,
                    eval_dir,
                    compare,
                    negatives_dir,
                    ncnn_options,
                    json,
                },
        } => SarConfig::load_or_default(config.as_deref())
            .map_err(anyhow::Error::from)
            .and_then(|mut c| {
                if let Some(m) = model {
                    c.inference = c.inference.with_model(m);
                }
                let scenario = c.scenario().map_err(anyhow::Error::msg)?;
                let b = bench_inference::BenchInference {
                    frames,
                    eval_frames,
                    eval_dir: eval_dir.as_deref(),
                    models: &compare,
                    negatives_dir: negatives_dir.as_deref(),
                    options: ncnn_options,
                    json,
                };
                bench_inference::run(&c.inference, &scenario, (c.camera.width, c.camera.height), &b)
            }),
        Cmd::Config {
            action: ConfigCmd::Check { file },
        } => check_config(&file),
        Cmd::Config {
            action: ConfigCmd::Defaults,
        } => {
            print!("{}", SarConfig::defaults_toml());
            Ok(())
        }
        Cmd::Bench {
            which: BenchCmd::Ipc { samples, sizes, json },
        } => bench_ipc::run(
            sizes.as_deref().unwrap_or(bench_ipc::DEFAULT_SIZES),
            samples,
            json,
        ),
        Cmd::Bench {
            which:
                BenchCmd::Planner {
                    seeds,
                    instance,
                    json,
                },
        } => bench_planner::run(seeds, json, instance.as_deref()),
        Cmd::Bench {
            which: BenchCmd::Mission { runs, routers, json },
        } => bench_mission::parse_routers(&routers).and_then(|r| bench_mission::run(runs, &r, json)),
        Cmd::Bench {
            which:
                BenchCmd::IpcPeer {
                    transport,
                    bytes,
                    samples,
                    socket,
                },
        } => bench_ipc::peer(transport, bytes, samples, &socket),
    };
    if let Err(e) = result {
        eprintln!("sar: error: {e:#}");
        std::process::exit(1);
    }
}

/// `--max-speed`: a finite number of simulated seconds a wall-clock second, above 0.
fn positive_speed(s: &str) -> Result<f64, String> {
    s.parse::<f64>()
        .ok()
        .filter(|x| x.is_finite() && *x > 0.0)
        .ok_or_else(|| format!("`{s}`: a speed is a finite number above 0 (e.g. 4 for four times real time)"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_speed_bound_is_finite_and_above_zero() {
        assert_eq!(positive_speed("3"), Ok(3.0));
        for bad in ["0", "-1", "inf", "NaN", "fast"] {
            let e = positive_speed(bad).unwrap_err();
            assert!(e.contains(bad), "{e}");
        }
    }
}
