//! Several real server processes over one PostgreSQL database: what a
//! replica acknowledges, every other one serves, through retries, SIGKILLs
//! and start-ups cut short, on the PostgreSQL test server of
//! `support/postgres.rs`, as the other PostgreSQL tests are.

mod harness;
mod kills;
mod reads;
mod retries;
mod runs;

// Each test crate uses part of the support modules.
#[allow(dead_code)]
#[path = "../support/postgres.rs"]
mod test_database;

#[allow(dead_code)]
#[path = "../support/serve.rs"]
mod serve;

#[allow(dead_code)]
#[path = "../support/requests.rs"]
mod requests;
