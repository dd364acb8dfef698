//! sled 0.34 writes a value over a quarter of a segment (128 KiB at the
//! default segment size: a contributions record of some 5,000 keys, or a
//! long run's curve) to a file of its own under `blobs/`, and never fsyncs
//! that file (spacejam/sled#1077): `Db::flush` alone would acknowledge a
//! write that a power cut tears, and recovery stops reading the log at the
//! first torn blob. [`DurableDb::flush`] fsyncs the blob files it has not
//! synced yet, and their directory, before sled's flush. Every writer
//! flushes after applying its batch, and sled has written a batch's blobs
//! when the apply returns, so when a flush returns, every blob of the log
//! up to that writer's batch is on disk.
//!
//! Those syncs cost a large submit a third of its time, so a new store
//! keeps values of up to 2 MiB out of blobs: its segments are 8 MiB
//! ([`config`]). sled refuses to open a store with another segment size
//! than it was made with, so an existing store keeps its own.

use std::collections::HashSet;
use std::ffi::OsString;
use std::fs::File;
use std::io;
use std::ops::Deref;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use sled::Db;

use super::lock;
use crate::service::store::StoreError;

/// Segments of a store made from now on: values up to a quarter of this
/// (2 MiB: a contributions record of some 80,000 keys) stay in the log.
const NEW_STORE_SEGMENT_SIZE: usize = 8 << 20;

/// The configuration that opens the store in `dir`: its own segment size if
/// it exists, [`NEW_STORE_SEGMENT_SIZE`] if it is new. Also for tools and
/// tests that read a store's sled records directly.
pub fn config(dir: &Path) -> Result<sled::Config, StoreError> {
    let segment_size = match std::fs::read(dir.join("conf")) {
        Ok(conf) => stored_segment_size(&conf)?,
        Err(e) if e.kind() == io::ErrorKind::NotFound => NEW_STORE_SEGMENT_SIZE,
        Err(e) => return Err(StoreError::Io(format!("reading {}: {e}", dir.display()))),
    };
    Ok(sled::Config::new().path(dir).segment_size(segment_size))
}

/// The `segment_size: N` line of sled's `conf` file (text lines, then a
/// 4-byte checksum that sled checks itself).
fn stored_segment_size(conf: &[u8]) -> Result<usize, StoreError> {
    conf.split(|&b| b == b'\n')
        .find_map(|line| line.strip_prefix(b"segment_size: "))
        .and_then(|value| std::str::from_utf8(value).ok()?.parse().ok())
        .ok_or_else(|| StoreError::Corrupt("sled's conf file names no segment size".into()))
}

/// A sled database whose `flush` makes large values durable too. Functions
/// that flush take a `&DurableDb`: through a `&Db` they would reach sled's
/// own flush.
pub(super) struct DurableDb {
    db: Db,
    /// `blobs/` of the store's directory; none for a temporary store.
    blobs: Option<PathBuf>,
    /// The blob files known to be synced, as of the last flush.
    synced: Mutex<HashSet<OsString>>,
}

impl DurableDb {
    /// Opens (creating if need be) the store's database in directory `dir`.
    pub(super) fn open(dir: &Path) -> Result<Self, StoreError> {
        Ok(Self::new(config(dir)?.open()?, Some(dir)))
    }

    /// A database in a fresh temporary directory: nothing to keep.
    pub(super) fn temporary() -> Result<Self, StoreError> {
        Ok(Self::new(sled::Config::new().temporary(true).open()?, None))
    }

    /// `db` opened in directory `dir`, or temporary (nothing to keep) if none.
    fn new(db: Db, dir: Option<&Path>) -> Self {
        DurableDb {
            db,
            blobs: dir.map(|dir| dir.join("blobs")),
            synced: Mutex::default(),
        }
    }

    /// Syncs the blob files written since the last flush, then flushes sled;
    /// returns how many blob files it synced.
    pub(super) fn flush(&self) -> Result<usize, StoreError> {
        let synced = match &self.blobs {
            Some(blobs) => self
                .sync_blobs(blobs)
                .map_err(|e| StoreError::Io(format!("syncing {}: {e}", blobs.display())))?,
            None => 0,
        };
        self.db.flush()?;
        Ok(synced)
    }

    fn sync_blobs(&self, dir: &Path) -> io::Result<usize> {
        let mut synced = lock(&self.synced);
        let entries = match std::fs::read_dir(dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(0),
            Err(e) => return Err(e),
        };
        let mut present = HashSet::with_capacity(synced.len());
        let mut newly_synced = 0;
        for entry in entries {
            let name = entry?.file_name();
            if !synced.contains(&name) {
                match File::open(dir.join(&name)).and_then(|file| file.sync_all()) {
                    Ok(()) => newly_synced += 1,
                    // sled removed a blob it no longer needs.
                    Err(e) if e.kind() == io::ErrorKind::NotFound => continue,
                    Err(e) => return Err(e),
                }
            }
            present.insert(name);
        }
        if newly_synced > 0 {
            // The new files' names are durable only once their directory is.
            File::open(dir)?.sync_all()?;
        }
        *synced = present;
        Ok(newly_synced)
    }
}

impl Deref for DurableDb {
    type Target = Db;

    fn deref(&self) -> &Db {
        &self.db
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flush_syncs_each_blob_file_once_and_small_values_make_none() {
        let dir = tempfile::tempdir().unwrap();
        let db = DurableDb::new(
            sled::Config::new().path(dir.path()).open().unwrap(),
            Some(dir.path()),
        );

        db.insert(b"small", vec![1u8; 1024]).unwrap();
        assert_eq!(db.flush().unwrap(), 0);
        db.insert(b"large", vec![2u8; 256 * 1024]).unwrap();
        assert_eq!(db.flush().unwrap(), 1);
        assert_eq!(db.flush().unwrap(), 0);
        db.insert(b"larger", vec![3u8; 512 * 1024]).unwrap();
        assert_eq!(db.flush().unwrap(), 1);
        assert_eq!(db.get(b"large").unwrap().unwrap().len(), 256 * 1024);
    }

    #[test]
    fn a_new_store_keeps_large_values_in_its_log_and_an_existing_one_its_segment_size() {
        let dir = tempfile::tempdir().unwrap();
        let db = DurableDb::new(
            config(dir.path()).unwrap().open().unwrap(),
            Some(dir.path()),
        );
        db.insert(b"large", vec![2u8; 1 << 20]).unwrap();
        assert_eq!(db.flush().unwrap(), 0);
        drop(db);

        let old = tempfile::tempdir().unwrap();
        drop(sled::Config::new().path(old.path()).open().unwrap());
        let reopened = config(old.path()).unwrap().open().unwrap();
        let db = DurableDb::new(reopened, Some(old.path()));
        db.insert(b"large", vec![2u8; 256 * 1024]).unwrap();
        assert_eq!(db.flush().unwrap(), 1);
    }

    #[test]
    fn a_temporary_database_flushes_without_looking_for_blobs() {
        let db = DurableDb::new(sled::Config::new().temporary(true).open().unwrap(), None);
        db.insert(b"large", vec![2u8; 256 * 1024]).unwrap();
        assert_eq!(db.flush().unwrap(), 0);
    }
}
