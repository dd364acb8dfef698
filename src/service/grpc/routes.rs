//! What the server serves: every API service with the message size limit
//! and its own limits from the settings, health (each service reported
//! serving) and reflection, all behind the access layer.

use std::sync::Arc;

use tonic::transport::Server;
use tonic::transport::server::Router;
use tonic_health::ServingStatus;
use tower::layer::util::{Identity, Stack};

use super::proto::admin_server::AdminServer;
use super::proto::domains_server::DomainsServer;
use super::proto::priors_server::PriorsServer;
use super::proto::runs_server::RunsServer;
use super::proto::sessions_server::SessionsServer;
use super::{
    AccessLayer, AdminService, DomainsService, Gate, PriorsService, RunsService, SessionLimits,
    SessionsService, proto,
};
use crate::service::config::ServeSettings;
use crate::service::limits::RequestLimits;
use crate::service::runner::Runner;
use crate::service::store::{Backup, PriorStore};

/// The routes of [`routes`], ready to serve.
pub type Routes = Router<Stack<AccessLayer, Identity>>;

/// What the services work on.
pub struct Backends {
    pub store: Arc<dyn PriorStore>,
    /// The same store, seen by the Admin service.
    pub backup: Arc<dyn Backup>,
    pub runner: Runner,
}

/// Assembles the routes on `server`, letting calls in through `gate`.
pub async fn routes(
    server: Server,
    gate: Gate,
    backends: Backends,
    settings: &ServeSettings,
) -> Result<Routes, tonic_reflection::server::Error> {
    let limit = settings.max_message_size;
    let Backends {
        store,
        backup,
        runner,
    } = backends;
    let domains = DomainsServer::new(DomainsService::new(store.clone()))
        .max_decoding_message_size(limit)
        .max_encoding_message_size(limit);
    let priors = PriorsServer::new(PriorsService::new(
        store.clone(),
        RequestLimits::from_settings(settings),
    ))
    .max_decoding_message_size(limit)
    .max_encoding_message_size(limit);
    let sessions = SessionsServer::new(SessionsService::new(
        store,
        SessionLimits::from_settings(settings),
    ))
    .max_decoding_message_size(limit)
    .max_encoding_message_size(limit);
    let runs = RunsServer::new(RunsService::new(runner))
        .max_decoding_message_size(limit)
        .max_encoding_message_size(limit);
    let admin = AdminServer::new(AdminService::new(backup))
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
        .set_serving::<SessionsServer<SessionsService>>()
        .await;
    health_reporter
        .set_serving::<RunsServer<RunsService>>()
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
    Ok(server
        .layer(AccessLayer::new(gate, limit))
        .add_service(health)
        .add_service(reflection().build_v1()?)
        .add_service(reflection().build_v1alpha()?)
        .add_service(domains)
        .add_service(priors)
        .add_service(sessions)
        .add_service(runs)
        .add_service(admin))
}
