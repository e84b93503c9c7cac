//! Logs: `tracing` events (the server's and axum's) on stderr, human-readable or as JSON
//! lines for a log shipper, filtered by `RUST_LOG` (default `info`).

use tracing_subscriber::EnvFilter;
use tracing_subscriber::filter::LevelFilter;

/// How log lines look.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    /// One readable line per event.
    #[default]
    Human,
    /// One JSON object per line (`timestamp`, `level`, `target`, `message` and the fields).
    Json,
}

/// Installs the process's log subscriber. The filter is `RUST_LOG` when set, else `filter`
/// (the config file's `log`), else `info`; a directive that does not parse is reported and
/// skipped rather than silencing everything. A second call keeps the first subscriber.
pub fn init(format: LogFormat, filter: Option<&str>) {
    let from_env = std::env::var("RUST_LOG").ok().filter(|f| !f.trim().is_empty());
    let directives = from_env.as_deref().or(filter).unwrap_or("info");
    let builder = EnvFilter::builder().with_default_directive(LevelFilter::INFO.into());
    let (env_filter, bad) = match builder.parse(directives) {
        Ok(f) => (f, None),
        Err(e) => {
            (EnvFilter::builder().with_default_directive(LevelFilter::INFO.into()).parse_lossy(directives), Some(e))
        }
    };
    let installed = match format {
        LogFormat::Human => tracing_subscriber::fmt()
            .with_env_filter(env_filter)
            .with_writer(std::io::stderr)
            .with_ansi(colours())
            .with_target(false)
            .try_init(),
        LogFormat::Json => tracing_subscriber::fmt()
            .json()
            .flatten_event(true)
            .with_current_span(false)
            .with_env_filter(env_filter)
            .with_writer(std::io::stderr)
            .try_init(),
    };
    if installed.is_ok()
        && let Some(e) = bad
    {
        tracing::warn!("log filter {directives:?}: {e}; the directives that parse are used");
    }
}

/// Colours only on a terminal, and not when `NO_COLOR` is set (no-color.org).
fn colours() -> bool {
    use std::io::IsTerminal;
    std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty())
}
