//! Log subscriber set-up. The filter comes from `RUST_LOG` (default `info`).

use tracing::Subscriber;
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::MakeWriter;
use tracing_subscriber::util::{SubscriberInitExt, TryInitError};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// One JSON object per line, event fields at the top level.
    Json,
    /// Human-readable, several lines per event.
    #[default]
    Pretty,
}

/// A subscriber writing `format` to `sink` (stderr for the binary; tests pass
/// a sink that discards output unless `TEST_LOG` is set).
pub fn subscriber<W>(format: LogFormat, sink: W) -> Box<dyn Subscriber + Send + Sync>
where
    W: for<'a> MakeWriter<'a> + Send + Sync + 'static,
{
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(sink);
    match format {
        LogFormat::Json => Box::new(builder.json().flatten_event(true).finish()),
        LogFormat::Pretty => Box::new(builder.pretty().finish()),
    }
}

/// Installs `subscriber` as the global default; fails when one is installed.
pub fn init(subscriber: Box<dyn Subscriber + Send + Sync>) -> Result<(), TryInitError> {
    subscriber.try_init()
}
