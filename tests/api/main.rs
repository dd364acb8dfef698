mod auth;
mod backup;
mod bad_input;
mod concurrency;
mod domains;
mod durability;
mod error_details;
mod explore;
mod features;
mod get_priors;
mod helpers;
mod key_width;
mod limits;
mod metrics;
mod operations;
mod retract;
mod robustness;
mod runs;
mod sessions;
mod shared_runs;
mod submit;
mod tls;
mod trajectories;
mod transfer;

// Each test crate uses part of the support module.
#[allow(dead_code)]
#[path = "../support/postgres.rs"]
mod test_database;

#[path = "../support/serve.rs"]
mod serve;

#[path = "../support/requests.rs"]
mod requests;

#[path = "../support/counts.rs"]
mod counts;
