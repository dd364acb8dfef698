//! Typed settings of `action-priors serve`. Every flag can also come from an
//! environment variable (documented in docs/operations.md).

use std::net::SocketAddr;
use std::path::PathBuf;

/// 16 MiB: room for a policy of about 100 000 entries.
pub const DEFAULT_MAX_MESSAGE_SIZE: usize = 16 * 1024 * 1024;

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
    /// Most learning sessions open at once; more are RESOURCE_EXHAUSTED.
    #[arg(long, env = "ACTION_PRIORS_MAX_SESSIONS", default_value_t = 256,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_sessions: u64,
    /// Most distinct state keys one session's Q table may hold.
    #[arg(long, env = "ACTION_PRIORS_MAX_SESSION_KEYS", default_value_t = 1_000_000,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_session_keys: u64,
    /// Seconds a session may wait for its client (a request, or room to send
    /// a response) before it ends with DEADLINE_EXCEEDED.
    #[arg(long, env = "ACTION_PRIORS_SESSION_IDLE_TIMEOUT_SECS", default_value_t = 300,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub session_idle_timeout_secs: u64,
}
