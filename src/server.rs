//! The gRPC server: binds first (so callers learn the port before serving),
//! then serves every service until told to stop, then flushes the store.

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
use crate::grpc::proto::admin_server::AdminServer;
use crate::grpc::proto::domains_server::DomainsServer;
use crate::grpc::proto::priors_server::PriorsServer;
use crate::grpc::{AdminService, DomainsService, PriorsService, proto};
use crate::store::sled_store::SledStore;
use crate::store::{Backup, PriorStore, StoreError};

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

/// A store and a bound listener, ready to serve.
pub struct Application {
    settings: ServeSettings,
    listener: TcpListener,
    local_addr: SocketAddr,
    store: Arc<dyn PriorStore>,
    /// The same store, seen by the Admin service.
    backup: Arc<dyn Backup>,
}

impl Application {
    /// Opens the store, then binds the listen address.
    pub async fn build(settings: ServeSettings) -> Result<Self, ServerError> {
        // Start-up and shut-down serve no calls, so blocking on the store's
        // disk there stalls nothing.
        let store =
            SledStore::open(&settings.data_dir).map_err(|source| ServerError::OpenStore {
                path: settings.data_dir.clone(),
                source,
            })?;
        let bind_error = |source| ServerError::Bind {
            addr: settings.listen,
            source,
        };
        let listener = TcpListener::bind(settings.listen)
            .await
            .map_err(bind_error)?;
        let local_addr = listener.local_addr().map_err(bind_error)?;
        let store = Arc::new(store);
        Ok(Application {
            settings,
            listener,
            local_addr,
            store: store.clone(),
            backup: store,
        })
    }

    /// The bound address (the actual port when 0 was asked for).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Serves until `shutdown` resolves, lets in-flight calls finish, then
    /// flushes the store.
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
        let admin = AdminServer::new(AdminService::new(self.backup))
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
            .set_serving::<AdminServer<AdminService>>()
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
            domains = stats.domains,
            keys = stats.keys,
            policies = stats.policies,
            bytes_on_disk = stats.bytes_on_disk,
            "server started"
        );

        // The grace period starts when `shutdown` resolves: a client that never
        // closes its connection must not hold the shutdown up for ever.
        let (signalled, grace_started) = oneshot::channel();
        let serve = Server::builder()
            .add_service(health)
            .add_service(reflection_v1)
            .add_service(reflection_v1alpha)
            .add_service(domains)
            .add_service(priors)
            .add_service(admin)
            .serve_with_incoming_shutdown(TcpListenerStream::new(self.listener), async {
                shutdown.await;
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
