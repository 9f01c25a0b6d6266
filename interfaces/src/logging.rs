//! Logging set-up shared by every binary: `tracing` to stderr (stdout stays free for
//! JSON output and the supervisor's pipes), filtered by `RUST_LOG` (default `info`),
//! every line carrying the service's name.

use tracing_subscriber::EnvFilter;

/// Installs the subscriber and enters a span named after the service for the life of the
/// process. Safe to call twice (the second call does nothing).
pub fn init(service: &'static str) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let installed = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(false)
        .try_init()
        .is_ok();
    if installed {
        // Held for the life of the process so every event is tagged with the service.
        std::mem::forget(tracing::info_span!("svc", name = service).entered());
    }
}

/// A service's `main`: logging set up, `run` called, any error logged in full (its chain
/// of causes) and the process ended with status 1, so the supervisor sees a failure.
pub fn run_service<E: std::fmt::Display>(service: &'static str, run: impl FnOnce() -> Result<(), E>) {
    init(service);
    if let Err(e) = run() {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}
