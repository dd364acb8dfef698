//! The server around the core: the validated vocabulary, the store, the
//! runner, the gRPC layer, authentication, limits, the sessions' memory
//! budget, metrics and settings.

pub mod auth;
pub mod budget;
pub mod config;
pub mod grpc;
pub mod limits;
pub mod metrics;
pub mod model;
pub mod runner;
pub mod server;
pub mod store;
pub mod telemetry;
