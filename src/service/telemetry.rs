//! Log subscriber set-up. The filter comes from `RUST_LOG` (default `info`).

use std::io::IsTerminal;

use tracing::Subscriber;
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::MakeWriter;
use tracing_subscriber::util::{SubscriberInitExt, TryInitError};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// One JSON object per line, event fields at the top level.
    Json,
    /// Human-readable, several lines per event.
    Pretty,
}

impl LogFormat {
    /// Pretty for a person at a terminal, JSON for the collectors that read
    /// a service's stderr everywhere else.
    pub fn for_stderr() -> Self {
        if std::io::stderr().is_terminal() {
            LogFormat::Pretty
        } else {
            LogFormat::Json
        }
    }
}

/// A subscriber writing `format` to `sink` (stderr for the binary; tests pass
/// a sink that discards output unless `TEST_LOG` is set), with ANSI colours
/// only when `colour` (a terminal reads them; files and collectors do not).
pub fn subscriber<W>(format: LogFormat, colour: bool, sink: W) -> Box<dyn Subscriber + Send + Sync>
where
    W: for<'a> MakeWriter<'a> + Send + Sync + 'static,
{
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(sink)
        .with_ansi(colour);
    match format {
        LogFormat::Json => Box::new(builder.json().flatten_event(true).finish()),
        LogFormat::Pretty => Box::new(builder.pretty().finish()),
    }
}

/// Installs `subscriber` as the global default; fails when one is installed.
pub fn init(subscriber: Box<dyn Subscriber + Send + Sync>) -> Result<(), TryInitError> {
    subscriber.try_init()
}
