//! `action-priors backup` (online, through the Admin service) and `restore`
//! (offline, into a data directory no server is using).

use std::ffi::OsString;
use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use clap::Args;

use super::{CliError, ServerArg};
use crate::client::Connection;
use crate::client::transfer::TransferError;
use crate::service::grpc::proto::BackupRequest;
use crate::service::grpc::proto::admin_client::AdminClient;
use crate::service::store::{BackupSummary, PgStore, SledStore, StoreLocation, backup};

#[derive(Debug, Args)]
pub struct BackupArgs {
    #[command(flatten)]
    pub server: ServerArg,
    /// The backup file to write (replaced only once the new one is whole).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct RestoreArgs {
    /// The store directory to restore into: empty or missing, and not in use
    /// by a server.
    #[arg(
        long,
        env = "ACTION_PRIORS_DATA_DIR",
        required_unless_present = "database_url"
    )]
    pub data_dir: Option<PathBuf>,
    /// Restore into this PostgreSQL database instead: one holding no domain
    /// and no run, with no server using it.
    #[arg(long, env = "ACTION_PRIORS_DATABASE_URL", conflicts_with = "data_dir")]
    pub database_url: Option<String>,
    /// Replace the store already in --data-dir (or the database).
    #[arg(long)]
    pub force: bool,
    /// A file written by `action-priors backup`.
    pub file: PathBuf,
}

/// Downloads a backup beside `out`, checks it end to end, then renames it
/// into place: `out` is never left holding a partial backup.
pub async fn download(channel: Connection, out: &Path) -> Result<BackupSummary, CliError> {
    let mut partial = OsString::from(out);
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    let result = download_to(channel, &partial).await.and_then(|()| {
        let summary = backup::verify(&mut BufReader::new(File::open(&partial).map_err(io)?))?;
        std::fs::rename(&partial, out).map_err(io)?;
        Ok(summary)
    });
    if result.is_err() {
        // Best effort: the error at hand matters more than this one.
        let _ = std::fs::remove_file(&partial);
    }
    result
}

async fn download_to(channel: Connection, path: &Path) -> Result<(), CliError> {
    let mut stream = AdminClient::new(channel)
        .backup(BackupRequest {})
        .await
        .map_err(TransferError::from)?
        .into_inner();
    let mut file = BufWriter::new(File::create(path).map_err(io)?);
    while let Some(chunk) = stream.message().await.map_err(TransferError::from)? {
        file.write_all(&chunk.data).map_err(io)?;
    }
    let file = file.into_inner().map_err(|e| io(e.into_error()))?;
    file.sync_all().map_err(io)?;
    Ok(())
}

pub fn restore(args: &RestoreArgs) -> Result<BackupSummary, CliError> {
    let mut input = BufReader::new(File::open(&args.file).map_err(io)?);
    let summary = match args.location() {
        StoreLocation::Sled(dir) => SledStore::restore(&dir, &mut input, args.force)?.1,
        StoreLocation::Postgres(url) => PgStore::restore(&url, &mut input, args.force)?.1,
    };
    Ok(summary)
}

impl RestoreArgs {
    pub fn location(&self) -> StoreLocation {
        match &self.database_url {
            Some(url) => StoreLocation::Postgres(url.clone()),
            // clap requires --data-dir without --database-url.
            None => StoreLocation::Sled(self.data_dir.clone().unwrap_or_default()),
        }
    }
}

fn io(error: std::io::Error) -> CliError {
    CliError::Backup(error.into())
}
