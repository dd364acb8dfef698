use std::collections::HashMap;
use std::future::Future;
use std::net::{Ipv4Addr, SocketAddr};
use std::path::Path;
use std::sync::LazyLock;

use action_priors::client::{Bearer, Connection};
use action_priors::service::auth::{self, Grant};
use action_priors::service::config::ServeSettings;
use action_priors::service::grpc::proto::domains_client::DomainsClient;
use action_priors::service::grpc::proto::priors_client::PriorsClient;
use action_priors::service::grpc::proto::{
    CreateDomainRequest, Domain, ExportPriorsRequest, GetDomainRequest, GetPriorsRequest, Prior,
    SubmitPolicyRequest, SubmitPolicyResponse,
};
use action_priors::service::server::{Application, ServerError};
use action_priors::service::telemetry::{self, LogFormat};
use tempfile::TempDir;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tonic::Status;
use tonic::transport::Channel;

pub use crate::requests::{GRID, best, grid_domain, key, packed_policy, policy, q, weighted};
use crate::test_database::TestDatabase;

/// A store backend the servers of a test run on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    Sled,
    Postgres,
}

tokio::task_local! {
    static BACKEND: Backend;
}

/// Runs `test` with every server it starts on `backend` (sled otherwise).
pub async fn on(backend: Backend, test: impl Future<Output = ()>) {
    BACKEND.scope(backend, test).await
}

/// The backend of the test at hand.
pub fn backend() -> Backend {
    BACKEND
        .try_with(|backend| *backend)
        .unwrap_or(Backend::Sled)
}

/// Defines each test once per backend, as `on_sled::name` and
/// `on_postgres::name`; a test's attributes (`#[tokio::test]`, its flavor)
/// go on both.
macro_rules! contract {
    ($($(#[$attr:meta])* async fn $name:ident() $body:block)*) => {
        $(async fn $name() $body)*
        mod on_sled {
            $($(#[$attr])*
            async fn $name() {
                $crate::helpers::on($crate::helpers::Backend::Sled, super::$name()).await
            })*
        }
        mod on_postgres {
            $($(#[$attr])*
            async fn $name() {
                $crate::helpers::on($crate::helpers::Backend::Postgres, super::$name()).await
            })*
        }
    };
}
pub(crate) use contract;

/// Where a server keeps its store: a directory, or a database (its own,
/// or by URL one that another server of the test owns).
pub enum StorePlace {
    Dir(TempDir),
    Database(TestDatabase),
    Shared(String),
}

impl StorePlace {
    /// A fresh store of the test's backend.
    pub fn new() -> StorePlace {
        match backend() {
            Backend::Sled => StorePlace::Dir(tempfile::tempdir().expect("a temporary directory")),
            Backend::Postgres => StorePlace::Database(TestDatabase::create()),
        }
    }

    /// The `serve` (or `restore`) arguments naming it.
    pub fn args(&self) -> [String; 2] {
        match self {
            StorePlace::Dir(dir) => ["--data-dir".into(), dir.path().display().to_string()],
            StorePlace::Database(database) => ["--database-url".into(), database.url.clone()],
            StorePlace::Shared(url) => ["--database-url".into(), url.clone()],
        }
    }

    fn configure(&self, settings: &mut ServeSettings) {
        match self {
            StorePlace::Dir(dir) => settings.data_dir = dir.path().to_owned(),
            StorePlace::Database(database) => settings.database_url = Some(database.url.clone()),
            StorePlace::Shared(url) => settings.database_url = Some(url.clone()),
        }
    }
}

/// Logs are discarded unless TEST_LOG is set.
static TRACING: LazyLock<()> = LazyLock::new(|| {
    let subscriber = if std::env::var_os("TEST_LOG").is_some() {
        telemetry::subscriber(LogFormat::Pretty, true, std::io::stdout)
    } else {
        telemetry::subscriber(LogFormat::Pretty, false, std::io::sink)
    };
    telemetry::init(subscriber).expect("no other subscriber is installed");
});

pub struct TestApp {
    /// Where clients connect (loopback, also when listening on 0.0.0.0).
    pub addr: SocketAddr,
    pub metrics_addr: Option<SocketAddr>,
    /// Plaintext, connected on first use.
    pub channel: Channel,
    pub domains: DomainsClient<Channel>,
    pub priors: PriorsClient<Channel>,
    /// Tokens by name, for a server started by [`spawn_app_with_tokens`].
    pub tokens: HashMap<String, String>,
    settings: ServeSettings,
    store: StorePlace,
    /// Configuration files (tokens, certificates), kept for restarts.
    _files: TempDir,
    shutdown: oneshot::Sender<()>,
    server: JoinHandle<Result<(), ServerError>>,
}

/// The real server on 127.0.0.1:0 over a fresh store of the test's backend.
pub async fn spawn_app() -> TestApp {
    spawn_app_with(|_, _| {}).await
}

/// Like [`spawn_app`], with settings changed by `configure`, which may write
/// files into the directory it is given.
pub async fn spawn_app_with(configure: impl FnOnce(&mut ServeSettings, &Path)) -> TestApp {
    spawn_app_in_with(StorePlace::new(), configure).await
}

/// The real server over the store `store` (which it keeps).
pub async fn spawn_app_in(store: StorePlace) -> TestApp {
    spawn_app_in_with(store, |_, _| {}).await
}

/// Another replica over `app`'s database (a PostgreSQL one), with
/// settings changed by `configure`.
pub async fn spawn_replica_with(
    app: &TestApp,
    configure: impl FnOnce(&mut ServeSettings, &Path),
) -> TestApp {
    let url = app
        .settings
        .database_url
        .clone()
        .expect("replicas share a PostgreSQL database");
    spawn_app_in_with(StorePlace::Shared(url), configure).await
}

pub async fn spawn_app_in_with(
    store: StorePlace,
    configure: impl FnOnce(&mut ServeSettings, &Path),
) -> TestApp {
    let files = tempfile::tempdir().expect("a temporary directory");
    let mut settings =
        ServeSettings::new("127.0.0.1:0".parse().unwrap(), files.path().join("data"));
    store.configure(&mut settings);
    settings.shutdown_grace_secs = 5;
    configure(&mut settings, files.path());
    start(store, files, settings).await
}

/// A server accepting one token per `(name, scopes)`, e.g.
/// `("reader", "read:*")`; the tokens are in [`TestApp::tokens`].
pub async fn spawn_app_with_tokens(tokens: &[(&str, &str)]) -> TestApp {
    spawn_app_with_tokens_and(tokens, |_, _| {}).await
}

pub async fn spawn_app_with_tokens_and(
    tokens: &[(&str, &str)],
    configure: impl FnOnce(&mut ServeSettings, &Path),
) -> TestApp {
    let made: Vec<_> = tokens
        .iter()
        .map(|(name, scopes)| {
            let grants: Vec<Grant> = scopes.split(',').map(|g| g.parse().unwrap()).collect();
            (*name, auth::new_token(Some(name), &grants).unwrap())
        })
        .collect();
    let mut app = spawn_app_with(|settings, dir| {
        let path = dir.join("tokens.toml");
        let lines: Vec<&str> = made.iter().map(|(_, t)| t.line.as_str()).collect();
        std::fs::write(&path, lines.join("\n")).unwrap();
        settings.tokens_file = Some(path);
        configure(settings, dir);
    })
    .await;
    app.tokens = made
        .into_iter()
        .map(|(name, t)| (name.to_owned(), t.token))
        .collect();
    app
}

/// Sends `authorization: Bearer TOKEN` with every call.
pub fn bearer(token: &str) -> Bearer {
    Bearer::new(Some(token)).expect("a token is ASCII")
}

pub type Authed = Connection;

/// A server with the `grid` domain created.
pub async fn spawn_app_with_grid() -> TestApp {
    let app = spawn_app().await;
    app.create_domain(grid_domain())
        .await
        .expect("grid is valid");
    app
}

async fn start(store: StorePlace, files: TempDir, settings: ServeSettings) -> TestApp {
    LazyLock::force(&TRACING);
    let app = Application::build(settings.clone())
        .await
        .expect("the server starts");
    let mut addr = app.local_addr();
    if addr.ip().is_unspecified() {
        addr.set_ip(Ipv4Addr::LOCALHOST.into());
    }
    let metrics_addr = app.metrics_addr();
    let (shutdown, stopped) = oneshot::channel();
    let server = tokio::spawn(app.run_until(async {
        let _ = stopped.await;
    }));
    // Lazy: a TLS server would refuse an eager plaintext connection.
    let channel = Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect_lazy();
    TestApp {
        addr,
        metrics_addr,
        domains: DomainsClient::new(channel.clone()),
        priors: PriorsClient::new(channel.clone()),
        channel,
        tokens: HashMap::new(),
        settings,
        store,
        _files: files,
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

    /// Shuts the server down gracefully and starts a new one on the same store
    /// with the same settings.
    pub async fn restart(self) -> TestApp {
        let TestApp {
            settings,
            store,
            _files: files,
            tokens,
            shutdown,
            server,
            ..
        } = self;
        shutdown.send(()).expect("the server is running");
        server.await.unwrap().expect("the server stops cleanly");
        TestApp {
            tokens,
            ..start(store, files, settings).await
        }
    }

    /// Shuts the server down gracefully and waits until it has stopped.
    pub async fn stop(self) {
        self.shutdown.send(()).expect("the server is running");
        self.server
            .await
            .unwrap()
            .expect("the server stops cleanly");
    }

    /// The token named `name` (see [`spawn_app_with_tokens`]).
    pub fn token(&self, name: &str) -> Bearer {
        bearer(&self.tokens[name])
    }

    pub fn domains_as(&self, name: &str) -> DomainsClient<Authed> {
        DomainsClient::with_interceptor(self.channel.clone(), self.token(name))
    }

    pub fn priors_as(&self, name: &str) -> PriorsClient<Authed> {
        PriorsClient::with_interceptor(self.channel.clone(), self.token(name))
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

pub fn assert_close(actual: &[f64], expected: &[f64]) {
    assert_eq!(actual.len(), expected.len(), "{actual:?} vs {expected:?}");
    for (a, e) in actual.iter().zip(expected) {
        assert!((a - e).abs() < 1e-12, "{actual:?} vs {expected:?}");
    }
}
