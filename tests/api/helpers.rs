use std::net::SocketAddr;
use std::sync::LazyLock;

use action_priors::config::{DEFAULT_MAX_MESSAGE_SIZE, ServeSettings};
use action_priors::grpc::proto::domains_client::DomainsClient;
use action_priors::grpc::proto::priors_client::PriorsClient;
use action_priors::grpc::proto::{
    CreateDomainRequest, Domain, ExportPriorsRequest, GetDomainRequest, GetPriorsRequest, Key,
    KeyKind, PolicyEntry, Prior, SubmitPolicyRequest, SubmitPolicyResponse,
};
use action_priors::server::{Application, ServerError};
use action_priors::telemetry::{self, LogFormat};
use tempfile::TempDir;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tonic::Status;
use tonic::transport::Channel;

/// Logs are discarded unless TEST_LOG is set.
static TRACING: LazyLock<()> = LazyLock::new(|| {
    let subscriber = if std::env::var_os("TEST_LOG").is_some() {
        telemetry::subscriber(LogFormat::Pretty, std::io::stdout)
    } else {
        telemetry::subscriber(LogFormat::Pretty, std::io::sink)
    };
    telemetry::init(subscriber).expect("no other subscriber is installed");
});

/// The domain most tests use: four actions, pseudocount 1.
pub const GRID: &str = "grid";

pub struct TestApp {
    pub addr: SocketAddr,
    pub channel: Channel,
    pub domains: DomainsClient<Channel>,
    pub priors: PriorsClient<Channel>,
    data_dir: TempDir,
    shutdown: oneshot::Sender<()>,
    server: JoinHandle<Result<(), ServerError>>,
}

/// The real server on 127.0.0.1:0 over a fresh store.
pub async fn spawn_app() -> TestApp {
    spawn_app_in(tempfile::tempdir().expect("a temporary directory")).await
}

/// A server with the `grid` domain created.
pub async fn spawn_app_with_grid() -> TestApp {
    let app = spawn_app().await;
    app.create_domain(grid_domain())
        .await
        .expect("grid is valid");
    app
}

/// The real server over the store in `data_dir` (which it keeps).
pub async fn spawn_app_in(data_dir: TempDir) -> TestApp {
    LazyLock::force(&TRACING);
    let settings = ServeSettings {
        listen: "127.0.0.1:0".parse().unwrap(),
        data_dir: data_dir.path().to_owned(),
        max_message_size: DEFAULT_MAX_MESSAGE_SIZE,
        shutdown_grace_secs: 5,
    };
    let app = Application::build(settings)
        .await
        .expect("the server starts");
    let addr = app.local_addr();
    let (shutdown, stopped) = oneshot::channel();
    let server = tokio::spawn(app.run_until(async {
        let _ = stopped.await;
    }));
    let channel = connect(addr).await;
    TestApp {
        addr,
        domains: DomainsClient::new(channel.clone()),
        priors: PriorsClient::new(channel.clone()),
        channel,
        data_dir,
        shutdown,
        server,
    }
}

pub async fn connect(addr: SocketAddr) -> Channel {
    Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .expect("the server accepts connections")
}

impl TestApp {
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Shuts the server down gracefully and starts a new one on the same store.
    pub async fn restart(self) -> TestApp {
        let TestApp {
            data_dir,
            shutdown,
            server,
            ..
        } = self;
        shutdown.send(()).expect("the server is running");
        server.await.unwrap().expect("the server stops cleanly");
        spawn_app_in(data_dir).await
    }

    pub async fn create_domain(&self, domain: Domain) -> Result<Domain, Status> {
        let request = CreateDomainRequest {
            domain: Some(domain),
        };
        Ok(self
            .domains
            .clone()
            .create_domain(request)
            .await?
            .into_inner())
    }

    pub async fn get_domain(&self, name: &str) -> Result<Domain, Status> {
        let request = GetDomainRequest { name: name.into() };
        Ok(self.domains.clone().get_domain(request).await?.into_inner())
    }

    pub async fn submit(
        &self,
        request: SubmitPolicyRequest,
    ) -> Result<SubmitPolicyResponse, Status> {
        Ok(self
            .priors
            .clone()
            .submit_policy(request)
            .await?
            .into_inner())
    }

    /// The counts at `key` in `grid`.
    pub async fn counts(&self, key: &[i64]) -> Vec<f64> {
        let request = GetPriorsRequest {
            domain: GRID.into(),
            keys: vec![self::key(key)],
            ..Default::default()
        };
        let mut response = self
            .priors
            .clone()
            .get_priors(request)
            .await
            .unwrap()
            .into_inner();
        response.priors.remove(0).counts
    }

    /// Everything a client can see of a domain: its record and every prior.
    pub async fn state(&self, domain: &str) -> (Domain, Vec<Prior>) {
        let record = self.get_domain(domain).await.unwrap();
        let request = ExportPriorsRequest {
            domain: domain.into(),
        };
        let mut stream = self
            .priors
            .clone()
            .export_priors(request)
            .await
            .unwrap()
            .into_inner();
        let mut priors = Vec::new();
        while let Some(prior) = stream.message().await.unwrap() {
            priors.push(prior);
        }
        (record, priors)
    }
}

pub fn grid_domain() -> Domain {
    Domain {
        name: GRID.into(),
        actions: ["up", "down", "left", "right"].map(String::from).to_vec(),
        key_kind: KeyKind::State.into(),
        description: "a 4-action grid world".into(),
        ..Default::default()
    }
}

pub fn key(values: &[i64]) -> Key {
    Key {
        values: values.to_vec(),
    }
}

pub fn best(key: &[i64], actions: &[u32]) -> PolicyEntry {
    PolicyEntry {
        key: Some(self::key(key)),
        best_actions: actions.to_vec(),
        q_values: Vec::new(),
    }
}

pub fn q(key: &[i64], q_values: &[f64]) -> PolicyEntry {
    PolicyEntry {
        key: Some(self::key(key)),
        best_actions: Vec::new(),
        q_values: q_values.to_vec(),
    }
}

/// A policy for `grid`; the weight is left at its default of 1.
pub fn policy(id: &str, entries: Vec<PolicyEntry>) -> SubmitPolicyRequest {
    SubmitPolicyRequest {
        domain: GRID.into(),
        policy_id: id.into(),
        entries,
        ..Default::default()
    }
}

pub fn weighted(id: &str, weight: f64, entries: Vec<PolicyEntry>) -> SubmitPolicyRequest {
    SubmitPolicyRequest {
        weight: Some(weight),
        ..policy(id, entries)
    }
}

pub fn assert_close(actual: &[f64], expected: &[f64]) {
    assert_eq!(actual.len(), expected.len(), "{actual:?} vs {expected:?}");
    for (a, e) in actual.iter().zip(expected) {
        assert!((a - e).abs() < 1e-12, "{actual:?} vs {expected:?}");
    }
}
