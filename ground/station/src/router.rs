//! `sar ground router`: the ground station's Zenoh router, the standard zenohd's role in
//! one binary with the stack: the vehicles connect to it over the radio, the stations on
//! the ground LAN. Its access control (from the configuration `sar ground certs` writes)
//! decides who may command; every refusal is counted and logged.
//!
//! Zenoh logs each denial as a trace event of its access-control interceptor and keeps no
//! counter: a tracing layer listening to that one target counts them.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tracing_subscriber::Layer;
use tracing_subscriber::filter::{EnvFilter, Targets};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use zenoh::Wait;

const ACL_TARGET: &str = "zenoh::net::routing::interceptor";

/// Denials seen, and the newest one's text.
#[derive(Default)]
struct Refusals {
    count: AtomicU64,
    last: Mutex<String>,
}

struct RefusalCounter(Arc<Refusals>);

struct Message(String);

impl tracing::field::Visit for Message {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

impl<S: tracing::Subscriber> Layer<S> for RefusalCounter {
    fn on_event(&self, event: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) {
        let mut m = Message(String::new());
        event.record(&mut m);
        if m.0.contains("is unauthorized to") {
            self.0.count.fetch_add(1, Ordering::Relaxed);
            *self.0.last.lock().unwrap() = m.0;
        }
    }
}

pub fn run(config: &std::path::Path) -> anyhow::Result<()> {
    let refusals = Arc::new(Refusals::default());
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    tracing_subscriber::registry()
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_target(false)
                .with_ansi(false)
                .with_filter(filter),
        )
        .with(
            RefusalCounter(refusals.clone())
                .with_filter(Targets::new().with_target(ACL_TARGET, tracing::Level::TRACE)),
        )
        .init();
    let _span = tracing::info_span!("svc", name = "ground-router").entered();
    let z = zenoh::Config::from_file(config).map_err(|e| anyhow::anyhow!("{}: {e}", config.display()))?;
    let session = zenoh::open(z)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the router: {e}"))?;
    tracing::info!(zid = %session.zid(), config = %config.display(), "router up");
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone())?;
    }
    let mut reported = 0;
    while !stop.load(Ordering::Relaxed) {
        // The router works on Zenoh's own threads; this one only reports.
        std::thread::sleep(Duration::from_millis(200));
        let n = refusals.count.load(Ordering::Relaxed);
        if n != reported {
            reported = n;
            tracing::warn!(
                refused = n,
                last = %refusals.last.lock().unwrap(),
                "access control refused a message"
            );
        }
    }
    tracing::info!(refused = reported, "router stopped");
    session.close().wait().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}
