//! `actionpriors.v1.Admin`.

use std::io::{self, Write};
use std::sync::Arc;

use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::server::NamedService;
use tonic::{Request, Response, Status};

use super::call_log::CallLog;
use super::proto::admin_server::{Admin, AdminServer};
use super::proto::{BackupChunk, BackupRequest};
use crate::service::store::Backup;

const SERVICE: &str = <AdminServer<AdminService> as NamedService>::NAME;

/// Bytes per BackupChunk: far below any sensible message size limit.
const CHUNK_SIZE: usize = 64 * 1024;

/// Chunks in flight to the client before the backup waits for it.
const CHUNKS_IN_FLIGHT: usize = 4;

pub struct AdminService {
    store: Arc<dyn Backup>,
}

impl AdminService {
    pub fn new(store: Arc<dyn Backup>) -> Self {
        AdminService { store }
    }
}

#[tonic::async_trait]
impl Admin for AdminService {
    type BackupStream = ReceiverStream<Result<BackupChunk, Status>>;

    /// Streams while the backup is written: a failure part-way ends the
    /// stream with the error's status, so the client never takes a partial
    /// stream for a whole backup (the file's checksum also says so).
    async fn backup(
        &self,
        _request: Request<BackupRequest>,
    ) -> Result<Response<Self::BackupStream>, Status> {
        let log = CallLog::start(SERVICE, "Backup", "");
        let (sender, receiver) = mpsc::channel(CHUNKS_IN_FLIGHT);
        let store = self.store.clone();
        tokio::task::spawn_blocking(move || {
            let mut chunks = Chunks {
                sender: sender.clone(),
                buf: Vec::with_capacity(CHUNK_SIZE),
            };
            let result = store.backup(&mut chunks).map_err(Status::from);
            if let Err(status) = &result {
                // Fails only when the client has gone, with nobody to tell.
                let _ = sender.blocking_send(Err(status.clone()));
            }
            // Logged once the backup is written, when its outcome is known.
            let _ = log.finish(result);
        });
        Ok(Response::new(ReceiverStream::new(receiver)))
    }
}

/// Cuts what is written into [`BackupChunk`]s for the response stream,
/// waiting while the client is behind.
struct Chunks {
    sender: mpsc::Sender<Result<BackupChunk, Status>>,
    buf: Vec<u8>,
}

impl Chunks {
    fn send(&mut self) -> io::Result<()> {
        let data = std::mem::replace(&mut self.buf, Vec::with_capacity(CHUNK_SIZE));
        self.sender
            .blocking_send(Ok(BackupChunk { data }))
            .map_err(|_| io::Error::new(io::ErrorKind::BrokenPipe, "the client went away"))
    }
}

impl Write for Chunks {
    fn write(&mut self, bytes: &[u8]) -> io::Result<usize> {
        let n = bytes.len().min(CHUNK_SIZE - self.buf.len());
        self.buf.extend_from_slice(&bytes[..n]);
        if self.buf.len() == CHUNK_SIZE {
            self.send()?;
        }
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        if self.buf.is_empty() {
            Ok(())
        } else {
            self.send()
        }
    }
}
