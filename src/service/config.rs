//! Typed settings of `action-priors serve`. Every flag can also come from an
//! environment variable (documented in docs/operations.md). Each limit is
//! built from these by its own `from_settings`.

use std::net::SocketAddr;
use std::num::{NonZeroU32, NonZeroUsize};
use std::path::PathBuf;

use crate::service::store::{DEFAULT_PRIOR_CACHE_KEYS, StoreLocation};

/// 16 MiB: room for a policy of about 100 000 entries.
pub const DEFAULT_MAX_MESSAGE_SIZE: usize = 16 * 1024 * 1024;
pub const DEFAULT_LISTEN: &str = "127.0.0.1:50051";
pub const DEFAULT_DATA_DIR: &str = "./data";
pub const DEFAULT_SHUTDOWN_GRACE_SECS: u64 = 30;
pub const DEFAULT_MAX_KEYS_PER_REQUEST: usize = 10_000;
pub const DEFAULT_MAX_POLICY_ENTRIES: usize = 1_000_000;
pub const DEFAULT_MAX_SESSIONS: u64 = 256;
pub const DEFAULT_MAX_SESSION_KEYS: u64 = 1_000_000;
pub const DEFAULT_MAX_SESSION_MEMORY_MIB: u64 = 4096;
pub const DEFAULT_SESSION_IDLE_TIMEOUT_SECS: u64 = 300;

/// A run's lease: how long its replica may go without renewing it before
/// any other replica records the run interrupted.
pub const DEFAULT_RUN_LEASE_SECS: u64 = 10;
/// How often a replica renews its runs' leases, looks for queued runs and
/// cancellations, and reads a run it follows for a watcher.
pub const DEFAULT_RUN_POLL_MS: u64 = 500;

/// 10^11 environment steps: hours of one core, at most.
pub const DEFAULT_MAX_RUN_STEPS: u64 = 100_000_000_000;

#[derive(Clone, Debug, clap::Args)]
pub struct ServeSettings {
    /// Address to listen on; port 0 picks a free port (printed at start-up).
    /// Without --tokens-file only a loopback address is allowed.
    #[arg(long, env = "ACTION_PRIORS_LISTEN", default_value = DEFAULT_LISTEN)]
    pub listen: SocketAddr,
    /// Directory of the embedded (sled) store, created when missing.
    #[arg(long, env = "ACTION_PRIORS_DATA_DIR", default_value = DEFAULT_DATA_DIR)]
    pub data_dir: PathBuf,
    /// Keep the store in PostgreSQL instead (`postgres://user:password@host/db`),
    /// shared by every replica given the same URL; not with --data-dir.
    #[arg(long, env = "ACTION_PRIORS_DATABASE_URL", conflicts_with = "data_dir")]
    pub database_url: Option<String>,
    /// Keys of priors each replica keeps in memory over PostgreSQL (about
    /// 100 bytes plus 8 per action each), served while the domain's version
    /// stays the one they were read at; 0 turns the cache off.
    #[arg(long, env = "ACTION_PRIORS_PRIOR_CACHE_KEYS", default_value_t = DEFAULT_PRIOR_CACHE_KEYS)]
    pub prior_cache_keys: usize,
    /// Largest message, in bytes, each service decodes or encodes.
    #[arg(long, env = "ACTION_PRIORS_MAX_MESSAGE_SIZE", default_value_t = DEFAULT_MAX_MESSAGE_SIZE)]
    pub max_message_size: usize,
    /// Seconds in-flight calls get to finish after SIGTERM or SIGINT; then
    /// the remaining connections are dropped (acknowledged calls are durable).
    #[arg(long, env = "ACTION_PRIORS_SHUTDOWN_GRACE_SECS", default_value_t = DEFAULT_SHUTDOWN_GRACE_SECS)]
    pub shutdown_grace_secs: u64,
    /// Most learning sessions open at once; more are RESOURCE_EXHAUSTED.
    #[arg(long, env = "ACTION_PRIORS_MAX_SESSIONS", default_value_t = DEFAULT_MAX_SESSIONS,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_sessions: u64,
    /// Most distinct state keys one session's Q table may hold.
    #[arg(long, env = "ACTION_PRIORS_MAX_SESSION_KEYS", default_value_t = DEFAULT_MAX_SESSION_KEYS,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_session_keys: u64,
    /// MiB that the open sessions' learners (Q tables, keys, prior
    /// snapshots) may hold together; a session that would take them past it
    /// ends with RESOURCE_EXHAUSTED.
    #[arg(long, env = "ACTION_PRIORS_MAX_SESSION_MEMORY_MIB", default_value_t = DEFAULT_MAX_SESSION_MEMORY_MIB,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_session_memory_mib: u64,
    /// Seconds a session may wait for its client (a request, or room to send
    /// a response) before it ends with DEADLINE_EXCEEDED.
    #[arg(long, env = "ACTION_PRIORS_SESSION_IDLE_TIMEOUT_SECS", default_value_t = DEFAULT_SESSION_IDLE_TIMEOUT_SECS,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub session_idle_timeout_secs: u64,
    /// TOML file of accepted bearer tokens (their SHA-256 digests) and their
    /// scopes; without it every call is allowed, on loopback only.
    #[arg(long, env = "ACTION_PRIORS_TOKENS_FILE")]
    pub tokens_file: Option<PathBuf>,
    /// PEM certificate chain of the server: serve TLS only.
    #[arg(long, env = "ACTION_PRIORS_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "ACTION_PRIORS_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// PEM CA certificate(s): require client certificates signed by them
    /// (mutual TLS).
    #[arg(long, env = "ACTION_PRIORS_TLS_CLIENT_CA", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
    /// Address of the Prometheus endpoint (`GET /metrics`); off when absent.
    #[arg(long, env = "ACTION_PRIORS_METRICS_LISTEN")]
    pub metrics_listen: Option<SocketAddr>,
    /// Most keys one GetPriors call may ask for.
    #[arg(long, env = "ACTION_PRIORS_MAX_KEYS_PER_REQUEST", default_value_t = DEFAULT_MAX_KEYS_PER_REQUEST)]
    pub max_keys_per_request: usize,
    /// Most entries one submitted policy may have.
    #[arg(long, env = "ACTION_PRIORS_MAX_POLICY_ENTRIES", default_value_t = DEFAULT_MAX_POLICY_ENTRIES)]
    pub max_policy_entries: usize,
    /// Calls per second each token may make, on average; off when absent.
    #[arg(long, env = "ACTION_PRIORS_RATE_LIMIT_PER_SECOND")]
    pub rate_limit_per_second: Option<NonZeroU32>,
    /// Calls a token may make at once above the rate (default: the rate).
    #[arg(
        long,
        env = "ACTION_PRIORS_RATE_LIMIT_BURST",
        requires = "rate_limit_per_second"
    )]
    pub rate_limit_burst: Option<NonZeroU32>,
    /// Learning runs executed at once (each on its own thread); more wait
    /// in a FIFO queue.
    #[arg(long, env = "ACTION_PRIORS_MAX_CONCURRENT_RUNS", default_value = "1")]
    pub max_concurrent_runs: NonZeroUsize,
    /// Largest run StartRun accepts, in environment steps at most
    /// (episodes x repeats x tasks x step cap).
    #[arg(long, env = "ACTION_PRIORS_MAX_RUN_STEPS", default_value_t = DEFAULT_MAX_RUN_STEPS)]
    pub max_run_steps: u64,
    /// Seconds a replica's lease on a learning run lasts unrenewed; when
    /// it expires (the replica died or lost the database) another replica
    /// records the run interrupted. Keep it several --run-poll-ms long.
    #[arg(long, env = "ACTION_PRIORS_RUN_LEASE_SECS", default_value_t = DEFAULT_RUN_LEASE_SECS,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub run_lease_secs: u64,
    /// Milliseconds between a replica's rounds over the shared runs: renew
    /// its leases, learn of cancellations, claim queued runs, end expired
    /// ones; and between reads of a run watched on another replica.
    #[arg(long, env = "ACTION_PRIORS_RUN_POLL_MS", default_value_t = DEFAULT_RUN_POLL_MS,
          value_parser = clap::value_parser!(u64).range(10..))]
    pub run_poll_ms: u64,
}

impl ServeSettings {
    /// The defaults of every flag, listening on `listen` over `data_dir`.
    pub fn new(listen: SocketAddr, data_dir: PathBuf) -> Self {
        ServeSettings {
            listen,
            data_dir,
            database_url: None,
            prior_cache_keys: DEFAULT_PRIOR_CACHE_KEYS,
            max_message_size: DEFAULT_MAX_MESSAGE_SIZE,
            shutdown_grace_secs: DEFAULT_SHUTDOWN_GRACE_SECS,
            tokens_file: None,
            tls_cert: None,
            tls_key: None,
            tls_client_ca: None,
            metrics_listen: None,
            max_keys_per_request: DEFAULT_MAX_KEYS_PER_REQUEST,
            max_policy_entries: DEFAULT_MAX_POLICY_ENTRIES,
            rate_limit_per_second: None,
            rate_limit_burst: None,
            max_sessions: DEFAULT_MAX_SESSIONS,
            max_session_keys: DEFAULT_MAX_SESSION_KEYS,
            max_session_memory_mib: DEFAULT_MAX_SESSION_MEMORY_MIB,
            session_idle_timeout_secs: DEFAULT_SESSION_IDLE_TIMEOUT_SECS,
            max_concurrent_runs: NonZeroUsize::MIN,
            max_run_steps: DEFAULT_MAX_RUN_STEPS,
            run_lease_secs: DEFAULT_RUN_LEASE_SECS,
            run_poll_ms: DEFAULT_RUN_POLL_MS,
        }
    }

    /// Where the store lives: PostgreSQL when a URL is given, else sled.
    pub fn store(&self) -> StoreLocation {
        match &self.database_url {
            Some(url) => StoreLocation::Postgres(url.clone()),
            None => StoreLocation::Sled(self.data_dir.clone()),
        }
    }
}
