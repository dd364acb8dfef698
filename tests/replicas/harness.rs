//! Real server processes ("replicas") over one throwaway PostgreSQL database.
//!
//! The API, all a test needs to start, reach, kill and restart replicas:
//!
//! - [`Cluster::start`]`(n, extra_args)`: a fresh database and `n` replicas
//!   started on it at once (so they also race for its migrations), on the
//!   test server of `support/postgres.rs`. `cluster[i]` is replica `i`; [`Replica::start`] starts one on any
//!   database URL.
//! - [`Replica::addr`]: where it listens; [`Replica::channel`] a connected
//!   channel for any generated client, [`Replica::priors`] and
//!   [`Replica::domains`] the two most used clients, and
//!   [`Replica::create_domain`].
//! - [`Replica::kill`]: SIGKILL (no shutdown, no flush), then reaps it.
//! - [`Replica::restart`]: a new process with the same arguments (killing
//!   the old one if it still runs); its address changes.
//!
//! Every replica is killed when dropped; the database is dropped last.

use std::net::SocketAddr;
use std::ops::{Index, IndexMut};
use std::process::Child;

use action_priors::service::grpc::proto::domains_client::DomainsClient;
use action_priors::service::grpc::proto::priors_client::PriorsClient;
use action_priors::service::grpc::proto::{CreateDomainRequest, Domain};
use tokio::task::JoinHandle;
use tonic::transport::Channel;

use crate::serve;
use crate::test_database::TestDatabase;

/// One `serve --database-url` process.
pub struct Replica {
    args: Vec<String>,
    /// None once killed.
    server: Option<Child>,
    addr: SocketAddr,
}

impl Replica {
    /// Starts `serve --database-url URL EXTRA_ARGS` and waits until it
    /// listens (so after its migrations).
    pub async fn start(database_url: &str, extra_args: &[&str]) -> Replica {
        Starting::spawn(database_url, extra_args).listening().await
    }

    /// Where it listens (loopback, a new port after each restart).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// A channel to it, connected.
    pub async fn channel(&self) -> Channel {
        Channel::from_shared(format!("http://{}", self.addr))
            .unwrap()
            .connect()
            .await
            .unwrap_or_else(|e| panic!("replica at {} refuses connections: {e}", self.addr))
    }

    pub async fn priors(&self) -> PriorsClient<Channel> {
        PriorsClient::new(self.channel().await)
    }

    pub async fn domains(&self) -> DomainsClient<Channel> {
        DomainsClient::new(self.channel().await)
    }

    /// Creates `domain` through this replica.
    pub async fn create_domain(&self, domain: Domain) {
        let request = CreateDomainRequest {
            domain: Some(domain),
        };
        self.domains().await.create_domain(request).await.unwrap();
    }

    /// SIGKILL, and waits for the process to be gone; nothing if it already is.
    pub fn kill(&mut self) {
        if let Some(mut server) = self.server.take() {
            server.kill().expect("the replica can be signalled");
            server.wait().expect("the killed replica is reaped");
        }
    }

    /// Kills it if it runs, then starts it again on the same arguments.
    pub async fn restart(&mut self) {
        self.kill();
        let args = std::mem::take(&mut self.args);
        *self = Starting::new(args).listening().await;
    }

    pub fn is_running(&self) -> bool {
        self.server.is_some()
    }
}

impl Drop for Replica {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A replica's process, spawned, before it listens.
struct Starting {
    /// Its address is not known yet; killed if dropped.
    replica: Replica,
    /// Reads the address off the runtime's threads, so that other tasks of
    /// the test keep running meanwhile.
    addr: JoinHandle<SocketAddr>,
}

impl Starting {
    fn spawn(database_url: &str, extra_args: &[&str]) -> Starting {
        let args = ["--database-url", database_url]
            .iter()
            .chain(extra_args)
            .map(|arg| arg.to_string())
            .collect();
        Starting::new(args)
    }

    fn new(args: Vec<String>) -> Starting {
        let mut server = serve::spawn(&args);
        let stdout = server.stdout.take().expect("stdout is piped");
        Starting {
            replica: Replica {
                args,
                server: Some(server),
                addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            },
            addr: tokio::task::spawn_blocking(move || serve::listening_addr(stdout)),
        }
    }

    async fn listening(mut self) -> Replica {
        self.replica.addr = self.addr.await.expect("the replica announces its address");
        self.replica
    }
}

/// Replicas over one fresh database.
pub struct Cluster {
    /// Declared first: dropped (killed) before the database.
    replicas: Vec<Replica>,
    _database: TestDatabase,
}

impl Cluster {
    /// A fresh database and `n` replicas started on it concurrently, each
    /// with `extra_args`.
    pub async fn start(n: usize, extra_args: &[&str]) -> Cluster {
        let database = TestDatabase::create();
        let starting: Vec<Starting> = (0..n)
            .map(|_| Starting::spawn(&database.url, extra_args))
            .collect();
        let mut replicas = Vec::with_capacity(n);
        for replica in starting {
            replicas.push(replica.listening().await);
        }
        Cluster {
            replicas,
            _database: database,
        }
    }

    pub fn len(&self) -> usize {
        self.replicas.len()
    }
}

impl Index<usize> for Cluster {
    type Output = Replica;

    fn index(&self, i: usize) -> &Replica {
        &self.replicas[i]
    }
}

impl IndexMut<usize> for Cluster {
    fn index_mut(&mut self, i: usize) -> &mut Replica {
        &mut self.replicas[i]
    }
}
