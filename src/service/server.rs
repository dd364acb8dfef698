//! The gRPC server: checks its security settings and binds first (so callers
//! learn the port, and mistakes show, before serving), then serves the
//! routes of [`grpc::routes`] until told to stop, then stops the learning
//! runs and flushes the store.
//!
//! Deadlines: tonic's server honours each call's `grpc-timeout` header.

use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio::task::JoinSet;
use tonic::transport::server::TcpIncoming;
use tonic::transport::{Certificate, Identity, Server, ServerTlsConfig};

use crate::service::auth::{Tokens, TokensFileError};
use crate::service::config::ServeSettings;
use crate::service::grpc::{self, Backends, Gate, SessionLimits};
use crate::service::limits::RateLimiter;
use crate::service::metrics::{self, Exporter};
use crate::service::runner::{RunLimits, Runner};
use crate::service::store::{Backup, PriorStore, StoreError, Stores};

#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error(
        "refusing to listen on {addr} without --tokens-file: anyone who can reach it could \
         call every RPC; listen on a loopback address (e.g. 127.0.0.1) or give --tokens-file"
    )]
    OpenToNetwork { addr: SocketAddr },
    #[error(transparent)]
    Tokens(#[from] TokensFileError),
    #[error("{0}")]
    TlsSettings(&'static str),
    #[error("cannot read {path}: {source}", path = .path.display())]
    TlsFile {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid TLS certificate or key: {0}")]
    Tls(tonic::transport::Error),
    #[error("cannot set up the metrics recorder: {0}")]
    Metrics(#[from] metrics_exporter_prometheus::BuildError),
    #[error("cannot open the store {location}: {source}")]
    OpenStore {
        location: String,
        source: StoreError,
    },
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("cannot build the reflection service: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("the server failed: {0}")]
    Transport(#[from] tonic::transport::Error),
}

/// A store, its runs and bound listeners, ready to serve.
pub struct Application {
    settings: ServeSettings,
    server: Server,
    gate: Gate,
    listener: TcpListener,
    local_addr: SocketAddr,
    metrics: Option<(Exporter, SocketAddr)>,
    store: Arc<dyn PriorStore>,
    runner: Runner,
    /// The same store, seen by the Admin service.
    backup: Arc<dyn Backup>,
}

impl Application {
    /// Checks the security settings, loads the tokens and certificates,
    /// opens the store (sled marks runs a previous server left unfinished
    /// as interrupted), then binds the listen (and metrics) address.
    pub async fn build(settings: ServeSettings) -> Result<Self, ServerError> {
        let tokens = match &settings.tokens_file {
            Some(path) => Some(Tokens::load(path)?),
            None if settings.listen.ip().is_loopback() => None,
            None => {
                return Err(ServerError::OpenToNetwork {
                    addr: settings.listen,
                });
            }
        };
        let server = Server::builder();
        let server = match tls_config(&settings)? {
            Some(tls) => server.tls_config(tls).map_err(ServerError::Tls)?,
            None => server,
        };
        // Start-up and shut-down serve no calls, so blocking on the store's
        // disk there stalls nothing.
        let location = settings.store();
        let stores = Stores::open(&location, settings.prior_cache_keys).map_err(|source| {
            ServerError::OpenStore {
                location: location.to_string(),
                source,
            }
        })?;
        let store = stores.priors.clone();
        let runner = Runner::new(
            store.clone(),
            stores.runs.clone(),
            RunLimits::from_settings(&settings),
        );
        let (listener, local_addr) = bind(settings.listen).await?;
        let metrics = match settings.metrics_listen {
            Some(addr) => {
                let (listener, local_addr) = bind(addr).await?;
                let exporter = Exporter {
                    listener,
                    handle: metrics::install(&grpc::logged_methods())?,
                    store: store.clone(),
                };
                Some((exporter, local_addr))
            }
            None => None,
        };
        let gate = Gate::new(tokens, RateLimiter::from_settings(&settings));
        Ok(Application {
            settings,
            server,
            gate,
            listener,
            local_addr,
            metrics,
            store,
            backup: stores.backup,
            runner,
        })
    }

    /// The bound address (the actual port when 0 was asked for).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The bound metrics address, when metrics are on.
    pub fn metrics_addr(&self) -> Option<SocketAddr> {
        self.metrics.as_ref().map(|(_, addr)| *addr)
    }

    /// Serves until `shutdown` resolves, interrupts the learning runs, lets
    /// in-flight calls finish, waits for the runs to stop, then flushes the
    /// store.
    pub async fn run_until(
        self,
        shutdown: impl Future<Output = ()> + Send,
    ) -> Result<(), ServerError> {
        let backends = Backends {
            store: self.store.clone(),
            backup: self.backup,
            runner: self.runner.clone(),
        };
        let routes = grpc::routes(self.server, self.gate, backends, &self.settings).await?;

        // Dropping the set (however this returns) stops the metrics endpoint.
        let mut background = JoinSet::new();
        let metrics_listen = self.metrics.map(|(exporter, addr)| {
            background.spawn(exporter.serve());
            addr
        });

        let stats = self.store.stats()?;
        self.runner.serve();
        let sessions = SessionLimits::from_settings(&self.settings);
        tracing::info!(
            listen = %self.local_addr,
            store = %self.settings.store(),
            max_message_size = self.settings.max_message_size,
            max_sessions = sessions.max_sessions,
            max_session_keys = sessions.max_keys,
            max_session_memory_mib = sessions.max_memory_mib,
            session_idle_timeout_secs = sessions.idle_timeout.as_secs(),
            tls = self.settings.tls_cert.is_some(),
            mutual_tls = self.settings.tls_client_ca.is_some(),
            tokens_file = self.settings.tokens_file.as_ref().map(|p| p.display().to_string()),
            metrics_listen = metrics_listen.map(|addr| addr.to_string()),
            max_concurrent_runs = self.settings.max_concurrent_runs.get(),
            max_run_steps = self.settings.max_run_steps,
            replica = self.runner.replica(),
            run_lease_secs = self.settings.run_lease_secs,
            run_poll_ms = self.settings.run_poll_ms,
            domains = stats.domains,
            keys = stats.keys,
            policies = stats.policies,
            bytes_on_disk = stats.bytes_on_disk,
            "server started"
        );

        // The grace period starts when `shutdown` resolves: a client that never
        // closes its connection must not hold the shutdown up for ever.
        // Runs are interrupted first, so that their watchers' streams end.
        let (signalled, grace_started) = oneshot::channel();
        let runner = self.runner.clone();
        // Small unary calls and session steps must not wait on Nagle's
        // algorithm for the client's delayed acknowledgement: set on the
        // accepted connections, as the builder's `tcp_nodelay` is only for
        // listeners that tonic binds itself.
        let serve = routes.serve_with_incoming_shutdown(
            TcpIncoming::from(self.listener).with_nodelay(Some(true)),
            async move {
                shutdown.await;
                runner.interrupt_all();
                let _ = signalled.send(());
            },
        );
        let grace = Duration::from_secs(self.settings.shutdown_grace_secs);
        let grace_expired = async {
            // An error means the server stopped by itself: the other arm wins.
            let _ = grace_started.await;
            tokio::time::sleep(grace).await;
        };
        tokio::select! {
            served = serve => served?,
            () = grace_expired => tracing::warn!(
                shutdown_grace_secs = grace.as_secs(),
                "calls still in flight after the grace period; dropping their connections"
            ),
        }
        // Also when the server stopped by itself.
        self.runner.interrupt_all();
        self.runner.stopped().await;

        self.store.flush()?;
        let stats = self.store.stats()?;
        tracing::info!(
            domains = stats.domains,
            keys = stats.keys,
            policies = stats.policies,
            bytes_on_disk = stats.bytes_on_disk,
            "server stopped; store flushed"
        );
        Ok(())
    }
}

async fn bind(addr: SocketAddr) -> Result<(TcpListener, SocketAddr), ServerError> {
    let bind_error = |source| ServerError::Bind { addr, source };
    let listener = TcpListener::bind(addr).await.map_err(bind_error)?;
    let local_addr = listener.local_addr().map_err(bind_error)?;
    Ok((listener, local_addr))
}

/// The TLS configuration the settings ask for, `None` for plaintext.
fn tls_config(settings: &ServeSettings) -> Result<Option<ServerTlsConfig>, ServerError> {
    let read = |path: &Path| {
        std::fs::read(path).map_err(|source| ServerError::TlsFile {
            path: path.to_owned(),
            source,
        })
    };
    let (cert, key) = match (
        &settings.tls_cert,
        &settings.tls_key,
        &settings.tls_client_ca,
    ) {
        (Some(cert), Some(key), _) => (cert, key),
        (None, None, None) => return Ok(None),
        (None, None, Some(_)) => {
            return Err(ServerError::TlsSettings(
                "--tls-client-ca needs --tls-cert and --tls-key",
            ));
        }
        _ => {
            return Err(ServerError::TlsSettings(
                "--tls-cert and --tls-key go together",
            ));
        }
    };
    let mut config = ServerTlsConfig::new().identity(Identity::from_pem(read(cert)?, read(key)?));
    if let Some(ca) = &settings.tls_client_ca {
        config = config.client_ca_root(Certificate::from_pem(read(ca)?));
    }
    Ok(Some(config))
}
