//! Logging set-up shared by all processes.

use std::io::IsTerminal;

use tracing_subscriber::EnvFilter;

/// Output format of the logs (stderr).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Human,
    /// One JSON object per line.
    Json,
}

/// Installs the global tracing subscriber: filter from `RUST_LOG` (e.g. `info`,
/// `ins_driver=debug`), else `default_filter`; logs go to stderr. Safe to call twice (the
/// second call does nothing).
pub fn init_logging(format: LogFormat, default_filter: &str) {
    init_logging_to(format, default_filter, std::io::stderr);
}

/// [`init_logging`] with another writer for the lines (e.g. one that keeps a progress bar
/// whole); colours only when stderr is a terminal.
pub fn init_logging_to<W>(format: LogFormat, default_filter: &str, writer: W)
where
    W: for<'w> tracing_subscriber::fmt::MakeWriter<'w> + Send + Sync + 'static,
{
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_filter));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_ansi(std::io::stderr().is_terminal());
    let _ = match format {
        LogFormat::Human => builder.with_target(false).try_init(),
        LogFormat::Json => builder.json().try_init(),
    };
}
