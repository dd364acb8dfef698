//! The gRPC API (`actionpriors.v1`): one file per service, conversions between
//! the generated types and the model in [`convert`], the mapping of every
//! error to a [`tonic::Status`] in [`status`], who may call what in
//! [`access`], the routes the server serves in [`routes`].

mod access;
mod admin;
mod call_log;
mod codec;
mod convert;
mod domains;
mod priors;
mod routes;
mod runs;
mod sessions;
mod status;

use tonic::Status;

pub use access::{Access, AccessLayer, Gate};
pub use admin::AdminService;
pub(crate) use call_log::logged_methods;
pub use convert::runs::{proto_schedule, run_record};
pub use domains::DomainsService;
pub use priors::PriorsService;
pub use routes::{Backends, Routes, routes};
pub use runs::RunsService;
pub use sessions::{SessionLimits, SessionsService};

/// The validation every service runs on what clients send, public for the
/// fuzz target (`fuzz/`): each function returns a `ValidationError` naming
/// the field at fault, and must never panic.
pub mod validation {
    pub use super::convert::domains::domain_spec;
    pub use super::convert::key;
    pub use super::convert::read_keys::requested_keys;
    pub use super::convert::submissions::submission;
}

/// The conversions of a vector session's every message, public for their
/// bench (`benches/session_path.rs`).
pub mod session_path {
    pub use super::convert::sessions::{actions_response, batch};
}

/// The generated `actionpriors.v1` types, servers and clients.
pub mod proto {
    tonic::include_proto!("actionpriors.v1");

    /// The encoded descriptors of the API (and its imports), for reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/actionpriors_descriptor.bin"));
}

/// Runs a store operation on the blocking pool: every store call may wait on
/// the disk, which must not stall the runtime's workers.
async fn blocking<T, F>(operation: F) -> Result<T, Status>
where
    T: Send + 'static,
    F: FnOnce() -> Result<T, Status> + Send + 'static,
{
    tokio::task::spawn_blocking(operation)
        .await
        .map_err(Fault::Task)?
}

/// Failures of the server itself rather than of a request.
#[derive(Debug, thiserror::Error)]
enum Fault {
    /// The access layer was not applied to the call.
    #[error("the call was not authenticated")]
    Unguarded,
    #[error("store task failed: {0}")]
    Task(tokio::task::JoinError),
}
