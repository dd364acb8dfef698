//! Typed settings of `action-priors serve`. Every flag can also come from an
//! environment variable (documented in docs/operations.md).

use std::net::SocketAddr;
use std::num::NonZeroUsize;
use std::path::PathBuf;

/// 16 MiB: room for a policy of about 100 000 entries.
pub const DEFAULT_MAX_MESSAGE_SIZE: usize = 16 * 1024 * 1024;

/// 10^11 environment steps: hours of one core, at most.
pub const DEFAULT_MAX_RUN_STEPS: u64 = 100_000_000_000;

#[derive(Clone, Debug, clap::Args)]
pub struct ServeSettings {
    /// Address to listen on; port 0 picks a free port (printed at start-up).
    #[arg(long, env = "ACTION_PRIORS_LISTEN", default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// Directory of the persistent store, created when missing.
    #[arg(long, env = "ACTION_PRIORS_DATA_DIR", default_value = "./data")]
    pub data_dir: PathBuf,
    /// Largest message, in bytes, each service decodes or encodes.
    #[arg(long, env = "ACTION_PRIORS_MAX_MESSAGE_SIZE", default_value_t = DEFAULT_MAX_MESSAGE_SIZE)]
    pub max_message_size: usize,
    /// Seconds in-flight calls get to finish after SIGTERM or SIGINT; then
    /// the remaining connections are dropped (acknowledged calls are durable).
    #[arg(long, env = "ACTION_PRIORS_SHUTDOWN_GRACE_SECS", default_value_t = 30)]
    pub shutdown_grace_secs: u64,
    /// Learning runs executed at once (each on its own thread); more wait
    /// in a FIFO queue.
    #[arg(long, env = "ACTION_PRIORS_MAX_CONCURRENT_RUNS", default_value = "1")]
    pub max_concurrent_runs: NonZeroUsize,
    /// Largest run StartRun accepts, in environment steps at most
    /// (episodes x repeats x tasks x step cap).
    #[arg(long, env = "ACTION_PRIORS_MAX_RUN_STEPS", default_value_t = DEFAULT_MAX_RUN_STEPS)]
    pub max_run_steps: u64,
}
