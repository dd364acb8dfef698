//! The command line: `serve`, `export`, `import`, `backup`, `restore`,
//! `experiment`, `run`, `features`, `token`. A new
//! subcommand is a new [`Command`] variant with its arguments, and an arm in
//! [`run`].

pub mod backup;
pub mod experiment;
pub mod features;
pub mod runs;

use std::io::{BufWriter, IsTerminal, Write};
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use crate::client::transfer::{self, TransferError};
use crate::client::{self, ConnectError, Connection, TlsFiles};
use crate::service::auth::{self, Grant, NewTokenError};
use crate::service::config::ServeSettings;
use crate::service::server::{Application, ServerError};
use crate::service::store::BackupFileError;
use crate::service::telemetry::{self, LogFormat};

#[derive(Debug, Parser)]
#[command(name = "action-priors", version, about)]
pub struct Cli {
    /// How to write logs (to stderr) [default: pretty on a terminal, json
    /// otherwise].
    #[arg(long, global = true, value_enum, env = "ACTION_PRIORS_LOG_FORMAT")]
    pub log_format: Option<LogFormat>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Serve the gRPC API until SIGTERM or SIGINT.
    Serve(ServeSettings),
    /// Write a domain and its priors to stdout as JSON Lines.
    Export(ExportArgs),
    /// Read JSON Lines written by `export` from stdin and load them.
    Import(ImportArgs),
    /// Write a consistent snapshot of a running server's whole store to a file.
    Backup(backup::BackupArgs),
    /// Restore a backup file into a data directory (no server running on it).
    Restore(backup::RestoreArgs),
    /// Reproduce the paper's figures (CSV, SVG and PNG).
    Experiment(experiment::ExperimentArgs),
    /// Learning runs on a server: start, watch, get, list, cancel.
    #[command(subcommand)]
    Run(runs::RunCommand),
    /// Score a domain's observation features by the entropy of its priors.
    Features(features::FeaturesArgs),
    /// Manage bearer tokens.
    #[command(subcommand)]
    Token(TokenCommand),
}

#[derive(Debug, Subcommand)]
pub enum TokenCommand {
    /// Print a new random token (first line) and the tokens file line that
    /// accepts it (second line).
    New(NewTokenArgs),
}

#[derive(Debug, Args)]
pub struct NewTokenArgs {
    /// Comma-separated SCOPE:DOMAIN grants; SCOPE is read, write, run or
    /// admin, DOMAIN a domain name or * (every domain).
    #[arg(long, value_delimiter = ',', required = true)]
    pub scopes: Vec<Grant>,
    /// The token's name in the file and in logs (default: from its digest).
    #[arg(long)]
    pub name: Option<String>,
}

#[derive(Debug, Args)]
pub struct ServerArg {
    /// The server: host:port, or a URL (http://host:port, https://host:port).
    #[arg(
        long = "server",
        env = "ACTION_PRIORS_SERVER",
        default_value = "http://127.0.0.1:50051"
    )]
    pub url: String,
    /// The bearer token to call with (needed when the server has a tokens
    /// file); prefer the environment variable, which stays out of `ps`.
    #[arg(long, env = "ACTION_PRIORS_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// PEM certificate of the CA that signed the server's certificate: talk
    /// TLS (use an https:// URL).
    #[arg(long, env = "ACTION_PRIORS_CA_CERT")]
    pub ca_cert: Option<PathBuf>,
    /// PEM client certificate, for a server that requires mutual TLS.
    #[arg(long, env = "ACTION_PRIORS_CLIENT_CERT", requires_all = ["client_key", "ca_cert"])]
    pub client_cert: Option<PathBuf>,
    /// PEM private key of --client-cert.
    #[arg(long, env = "ACTION_PRIORS_CLIENT_KEY", requires = "client_cert")]
    pub client_key: Option<PathBuf>,
    /// The name the server's certificate must carry, when it is not the
    /// URL's host.
    #[arg(long, env = "ACTION_PRIORS_TLS_DOMAIN", requires = "ca_cert")]
    pub tls_domain: Option<String>,
}

impl ServerArg {
    pub async fn connect(&self) -> Result<Connection, ConnectError> {
        let tls = TlsFiles {
            ca_cert: self.ca_cert.clone(),
            identity: self.client_cert.clone().zip(self.client_key.clone()),
            domain_name: self.tls_domain.clone(),
        };
        client::connect(&self.url, &tls, self.token.as_deref()).await
    }
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The domain to export.
    #[arg(long, env = "ACTION_PRIORS_DOMAIN")]
    pub domain: String,
    #[command(flatten)]
    pub server: ServerArg,
}

#[derive(Debug, Args)]
pub struct ImportArgs {
    /// When the domain already holds evidence, add the file's counts to it
    /// (a file imported before adds nothing again).
    #[arg(long, conflicts_with = "replace")]
    pub merge: bool,
    /// When the domain already holds evidence, delete the domain (its
    /// policies, evidence and definition) and load the file's in its place.
    #[arg(long)]
    pub replace: bool,
    #[command(flatten)]
    pub server: ServerArg,
}

impl ImportArgs {
    fn existing(&self) -> transfer::Existing {
        match (self.merge, self.replace) {
            (true, _) => transfer::Existing::Merge,
            (_, true) => transfer::Existing::Replace,
            _ => transfer::Existing::Refuse,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error("cannot set up logging: {0}")]
    Telemetry(#[from] tracing_subscriber::util::TryInitError),
    #[error(transparent)]
    Server(#[from] ServerError),
    #[error(transparent)]
    Connect(#[from] ConnectError),
    #[error(transparent)]
    Transfer(#[from] TransferError),
    #[error(transparent)]
    Backup(#[from] BackupFileError),
    #[error("cannot listen for shutdown signals: {0}")]
    Signal(std::io::Error),
    #[error("cannot start the async runtime: {0}")]
    Runtime(std::io::Error),
    /// Bad arguments: nothing was done (exit code 2).
    #[error("{0}")]
    Usage(String),
    #[error("{0}")]
    Experiment(String),
    #[error("cannot make a token: {0}")]
    Token(NewTokenError),
    #[error("{}", client::status_line(.0))]
    Rpc(#[from] tonic::Status),
    #[error("{0}")]
    Run(String),
    #[error("cannot write to standard output: {0}")]
    Stdout(std::io::Error),
}

impl CliError {
    /// The process exit code: 2 for bad arguments, 1 for failures.
    pub fn exit_code(&self) -> u8 {
        if matches!(self, CliError::Usage(_)) {
            2
        } else {
            1
        }
    }

    /// Whether the reader of standard output went away (`| head`), which
    /// ends a command quietly: there is nobody left to tell.
    pub fn is_closed_stdout(&self) -> bool {
        matches!(self, CliError::Stdout(e) if e.kind() == std::io::ErrorKind::BrokenPipe)
    }
}

/// Writes a command's output to standard output, with an error where
/// `print!` would panic (a closed pipe).
pub(crate) fn print_stdout(text: std::fmt::Arguments) -> Result<(), CliError> {
    let mut out = std::io::stdout().lock();
    out.write_fmt(text)
        .and_then(|()| out.flush())
        .map_err(CliError::Stdout)
}

/// Runs a command: the experiments on the calling thread (they bring their own
/// thread pool), everything else on a tokio runtime.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Experiment(args) => run_experiment(args),
        Command::Token(TokenCommand::New(args)) => new_token(args),
        command => tokio::runtime::Runtime::new()
            .map_err(CliError::Runtime)?
            .block_on(run_async(cli.log_format, command)),
    }
}

async fn run_async(log_format: Option<LogFormat>, command: Command) -> Result<(), CliError> {
    let format = log_format.unwrap_or_else(LogFormat::for_stderr);
    let colour = std::io::stderr().is_terminal();
    telemetry::init(telemetry::subscriber(format, colour, std::io::stderr))?;
    match command {
        Command::Serve(settings) => serve(settings).await,
        Command::Export(args) => {
            let channel = args.server.connect().await?;
            let mut out = BufWriter::new(std::io::stdout().lock());
            let exported = transfer::export(channel, &args.domain, &mut out)
                .await
                .and_then(|keys| out.flush().map(|()| keys).map_err(TransferError::from));
            // The export's only i/o is its writing of stdout.
            let keys = exported.map_err(|error| match error {
                TransferError::Io(error) => CliError::Stdout(error),
                error => error.into(),
            })?;
            tracing::info!(domain = args.domain, keys, "exported");
            Ok(())
        }
        Command::Import(args) => {
            let channel = args.server.connect().await?;
            let summary =
                transfer::import(channel, std::io::stdin().lock(), args.existing()).await?;
            tracing::info!(
                domain = summary.domain,
                keys = summary.keys,
                policies = summary.policies,
                duplicates = summary.duplicates,
                counts_added = summary.counts_added,
                replaced = summary.replaced,
                "imported"
            );
            Ok(())
        }
        Command::Backup(args) => {
            let channel = args.server.connect().await?;
            let summary = backup::download(channel, &args.out).await?;
            tracing::info!(
                out = %args.out.display(),
                records = summary.records,
                bytes = summary.bytes,
                layout_version = summary.layout_version,
                "backed up"
            );
            Ok(())
        }
        Command::Restore(args) => {
            // Offline and short: blocking the runtime's thread stalls nothing.
            let summary = backup::restore(&args)?;
            tracing::info!(
                store = %args.location(),
                records = summary.records,
                layout_version = summary.layout_version,
                "restored"
            );
            Ok(())
        }
        Command::Experiment(args) => run_experiment(args),
        Command::Token(TokenCommand::New(args)) => new_token(args),
        Command::Run(command) => runs::run(command).await,
        Command::Features(args) => features::run(args).await,
    }
}

fn new_token(args: NewTokenArgs) -> Result<(), CliError> {
    let made = auth::new_token(args.name.as_deref(), &args.scopes).map_err(|e| match e {
        NewTokenError::Name(_) => CliError::Usage(e.to_string()),
        NewTokenError::Random(_) => CliError::Token(e),
    })?;
    print_stdout(format_args!("{}\n{}\n", made.token, made.line))
}

fn run_experiment(args: experiment::ExperimentArgs) -> Result<(), CliError> {
    experiment::run(args).map_err(|e| match e {
        experiment::ExperimentCommandError::Usage(message) => CliError::Usage(message),
        experiment::ExperimentCommandError::Failed(message) => CliError::Experiment(message),
    })
}

async fn serve(settings: ServeSettings) -> Result<(), CliError> {
    let app = Application::build(settings).await?;
    // Before announcing the port: a SIGTERM sent as soon as the line is read
    // must find the handler installed.
    let shutdown = shutdown_signal()?;
    // A plain line on stdout, for scripts and tests that asked for port 0.
    // Nobody reading it is no reason to stop serving.
    if let Err(error) = print_stdout(format_args!("listening on {}\n", app.local_addr())) {
        tracing::warn!(%error, "could not announce the address on stdout");
    }
    app.run_until(shutdown).await?;
    Ok(())
}

/// Resolves at the first SIGTERM or SIGINT.
fn shutdown_signal() -> Result<impl Future<Output = ()> + Send, CliError> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut terminate = signal(SignalKind::terminate()).map_err(CliError::Signal)?;
    let mut interrupt = signal(SignalKind::interrupt()).map_err(CliError::Signal)?;
    Ok(async move {
        let name = tokio::select! {
            _ = terminate.recv() => "SIGTERM",
            _ = interrupt.recv() => "SIGINT",
        };
        tracing::info!(signal = name, "shutting down: finishing in-flight calls");
    })
}
