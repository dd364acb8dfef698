pub mod grpc;
pub mod mdp;
pub mod model;
pub mod prior;
pub mod store;
