//! The gRPC server: binds first (so callers learn the port before serving),
//! then serves every service until told to stop, then stops the learning
//! runs and flushes the store.

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::transport::Server;
use tonic_health::ServingStatus;

use crate::config::ServeSettings;
use crate::grpc::proto::domains_server::DomainsServer;
use crate::grpc::proto::priors_server::PriorsServer;
use crate::grpc::proto::runs_server::RunsServer;
use crate::grpc::{DomainsService, PriorsService, RunsService, proto};
use crate::runner::{RunLimits, Runner};
use crate::store::sled_store::SledStore;
use crate::store::{PriorStore, StoreError};

#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("cannot open the store in {path}: {source}", path = .path.display())]
    OpenStore { path: PathBuf, source: StoreError },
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

/// A store, its runs and a bound listener, ready to serve.
pub struct Application {
    settings: ServeSettings,
    listener: TcpListener,
    local_addr: SocketAddr,
    store: Arc<dyn PriorStore>,
    runner: Runner,
}

impl Application {
    /// Opens the store (marking runs a previous server left unfinished as
    /// interrupted), then binds the listen address.
    pub async fn build(settings: ServeSettings) -> Result<Self, ServerError> {
        // Start-up and shut-down serve no calls, so blocking on the store's
        // disk there stalls nothing.
        let store = Arc::new(SledStore::open(&settings.data_dir).map_err(|source| {
            ServerError::OpenStore {
                path: settings.data_dir.clone(),
                source,
            }
        })?);
        let limits = RunLimits {
            max_concurrent: settings.max_concurrent_runs.get(),
            max_steps: settings.max_run_steps,
        };
        let runner = Runner::new(store.clone(), store.clone(), limits)?;
        let bind_error = |source| ServerError::Bind {
            addr: settings.listen,
            source,
        };
        let listener = TcpListener::bind(settings.listen)
            .await
            .map_err(bind_error)?;
        let local_addr = listener.local_addr().map_err(bind_error)?;
        Ok(Application {
            settings,
            listener,
            local_addr,
            store,
            runner,
        })
    }

    /// The bound address (the actual port when 0 was asked for).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Serves until `shutdown` resolves, interrupts the learning runs, lets
    /// in-flight calls finish, waits for the runs to stop, then flushes the
    /// store.
    pub async fn run_until(
        self,
        shutdown: impl Future<Output = ()> + Send,
    ) -> Result<(), ServerError> {
        let limit = self.settings.max_message_size;
        let domains = DomainsServer::new(DomainsService::new(self.store.clone()))
            .max_decoding_message_size(limit)
            .max_encoding_message_size(limit);
        let priors = PriorsServer::new(PriorsService::new(self.store.clone()))
            .max_decoding_message_size(limit)
            .max_encoding_message_size(limit);
        let runs = RunsServer::new(RunsService::new(self.runner.clone()))
            .max_decoding_message_size(limit)
            .max_encoding_message_size(limit);

        let (health_reporter, health) = tonic_health::server::health_reporter();
        health_reporter
            .set_serving::<DomainsServer<DomainsService>>()
            .await;
        health_reporter
            .set_serving::<PriorsServer<PriorsService>>()
            .await;
        health_reporter
            .set_serving::<RunsServer<RunsService>>()
            .await;
        health_reporter
            .set_service_status("", ServingStatus::Serving)
            .await;

        let reflection = || {
            tonic_reflection::server::Builder::configure()
                .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        };
        let reflection_v1 = reflection().build_v1()?;
        let reflection_v1alpha = reflection().build_v1alpha()?;

        let stats = self.store.stats()?;
        tracing::info!(
            listen = %self.local_addr,
            data_dir = %self.settings.data_dir.display(),
            max_message_size = limit,
            max_concurrent_runs = self.settings.max_concurrent_runs.get(),
            max_run_steps = self.settings.max_run_steps,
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
        let serve = Server::builder()
            .add_service(health)
            .add_service(reflection_v1)
            .add_service(reflection_v1alpha)
            .add_service(domains)
            .add_service(priors)
            .add_service(runs)
            .serve_with_incoming_shutdown(TcpListenerStream::new(self.listener), async move {
                shutdown.await;
                runner.interrupt_all();
                let _ = signalled.send(());
            });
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
