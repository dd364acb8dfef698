//! Backup and restore of a [`SledStore`]: every record of every sled tree,
//! whatever its tag, so that records added by later layouts come along.

use std::io::{Read, Write};
use std::path::Path;
use std::sync::PoisonError;

use sled::{Batch, Db, IVec};

use super::durable::DurableDb;
use super::{LAYOUT_VERSION, SledStore, layout};
use crate::service::store::backup::{self, Backup, BackupFileError, BackupSummary, Snapshot, Tree};
use crate::service::store::{PriorStore, StoreError};

impl Backup for SledStore {
    fn backup(&self, out: &mut dyn Write) -> Result<BackupSummary, StoreError> {
        // Gathered into memory (sled's values are shared, not copied) so that
        // writers wait only for the scan, not for a slow reader of `out`.
        let snapshot = {
            let _no_writers = self
                .write_gate
                .write()
                .unwrap_or_else(PoisonError::into_inner);
            gather(&self.db)?
        };
        backup::write(&snapshot, out)
            .map_err(|e| StoreError::Io(format!("cannot write the backup: {e}")))
    }
}

fn gather(db: &Db) -> Result<Snapshot<IVec>, StoreError> {
    let layout_version = layout::stored_version(db)?
        .ok_or_else(|| StoreError::Corrupt("the store has no layout version".into()))?;
    let mut names = db.tree_names();
    names.sort_unstable();
    let trees = names
        .into_iter()
        .map(|name| {
            let records = db.open_tree(&name)?.iter().collect::<Result<_, _>>()?;
            Ok(Tree { name, records })
        })
        .collect::<Result<_, StoreError>>()?;
    Ok(Snapshot {
        layout_version,
        trees,
    })
}

impl SledStore {
    /// Restores a backup into the store directory `dir`, which must be empty
    /// (or missing) unless `force`, when the store there is replaced, and
    /// returns the restored store, flushed. The whole backup is checked before
    /// anything is written; the restored store is then opened as usual, which
    /// migrates an older layout forward and checks every domain's figures
    /// against its records.
    pub fn restore(
        dir: &Path,
        input: &mut dyn Read,
        force: bool,
    ) -> Result<(SledStore, BackupSummary), BackupFileError> {
        if !force && !is_empty_dir(dir)? {
            return Err(BackupFileError::NotEmpty(dir.to_owned()));
        }
        let (snapshot, summary) = backup::read(input)?;
        if snapshot.layout_version > LAYOUT_VERSION {
            return Err(BackupFileError::UnsupportedLayout {
                found: snapshot.layout_version,
                supported: LAYOUT_VERSION,
            });
        }
        let db = DurableDb::open(dir)?;
        install(&db, snapshot)?;
        let store = SledStore::from_db(db)?;
        store.flush()?;
        Ok((store, summary))
    }
}

/// A backup's records brought to the current layout: installed into a
/// temporary store, which migrates and checks them as opening does, and
/// gathered again. How another backend reads a backup of any layout.
pub(crate) fn current_records(
    snapshot: Snapshot<Vec<u8>>,
) -> Result<Snapshot<IVec>, BackupFileError> {
    if snapshot.layout_version > LAYOUT_VERSION {
        return Err(BackupFileError::UnsupportedLayout {
            found: snapshot.layout_version,
            supported: LAYOUT_VERSION,
        });
    }
    let db = DurableDb::temporary()?;
    install(&db, snapshot)?;
    let store = SledStore::from_db(db)?;
    Ok(gather(&store.db)?)
}

/// Replaces every record of `db` with the snapshot's, one batch per tree.
fn install(db: &DurableDb, snapshot: Snapshot<Vec<u8>>) -> Result<(), StoreError> {
    // Clearing rather than dropping trees: sled cannot drop its default one,
    // and an empty tree holds no record.
    for name in db.tree_names() {
        db.open_tree(name)?.clear()?;
    }
    for tree in snapshot.trees {
        let mut batch = Batch::default();
        for (key, value) in tree.records {
            batch.insert(key, value);
        }
        db.open_tree(tree.name)?.apply_batch(batch)?;
    }
    db.flush()?;
    Ok(())
}

fn is_empty_dir(dir: &Path) -> std::io::Result<bool> {
    match std::fs::read_dir(dir) {
        Ok(mut entries) => Ok(entries.next().is_none()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(true),
        Err(e) => Err(e),
    }
}
