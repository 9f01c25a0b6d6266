//! `sar-ground` (`sar ground …`): the ground side of the Zenoh link: `certs` makes a
//! secured deployment's files, `router` runs the ground station's router with its access
//! control.

mod certs;
mod router;
mod watch;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "sar-ground", about = "The ground station's side of the Zenoh link")]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Make a CA, certificates for the router, the vehicles and the stations (mutual TLS),
    /// a password per identity, and the Zenoh configuration of each, with the router's
    /// access control (viewer: watch only; operator: also command).
    Certs {
        /// Directory to write into (created).
        #[arg(long, default_value = "ground-certs")]
        out: PathBuf,
        /// The vehicles' `vehicle_id`s: one certificate, password and configuration each.
        #[arg(long, value_delimiter = ',', default_value = "sar1")]
        vehicles: Vec<String>,
        /// Names and addresses the router is reached by (its certificate's subject names).
        #[arg(long, value_delimiter = ',', default_value = "localhost")]
        router_names: Vec<String>,
        /// The router's endpoint (TLS), where vehicles and stations connect.
        #[arg(long, default_value = "tls/localhost:7447")]
        endpoint: String,
    },
    /// The ground station in a terminal: every vehicle heard, the selected one's map,
    /// status, ROIs and events; keys send commands (with a confirmation).
    Watch(watch::Options),
    /// Run the ground station's Zenoh router (the configuration `certs` wrote, or any
    /// zenohd-style JSON5 file).
    Router {
        #[arg(long)]
        config: PathBuf,
    },
}

fn main() {
    let args = Args::parse();
    let result = match args.cmd {
        Cmd::Certs {
            out,
            vehicles,
            router_names,
            endpoint,
        } => {
            sar_interfaces::logging::init("ground");
            certs::make(&certs::Plan {
                out: out.clone(),
                router_names,
                vehicles,
                router_endpoint: endpoint,
            })
            .map(|written| {
                println!("wrote {} files to {}:", written.len(), out.display());
                for w in written {
                    println!("  {}", w.display());
                }
                println!(
                    "run the router with `sar ground router --config {}/router.json5`; on the vehicle set [telemetry] zenoh_config to its .json5",
                    out.display()
                );
            })
        }
        Cmd::Router { config } => router::run(&config),
        Cmd::Watch(options) => {
            // The screen is the terminal's: logs go only where RUST_LOG asks.
            if options.json || std::env::var_os("RUST_LOG").is_some() {
                sar_interfaces::logging::init("ground");
            }
            watch::run(options)
        }
    };
    if let Err(e) = result {
        eprintln!("sar-ground: {e:#}");
        std::process::exit(1);
    }
}
