//! The persistent action-prior store: the only module that touches the disk.
//!
//! [`PriorStore`] is the boundary; [`sled_store::SledStore`] the embedded
//! implementation, [`postgres::PgStore`] the one any number of replicas
//! share. Both keep the same records, so a backup moves between them.

use std::future::Future;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::Arc;

use crate::engine::prior::{Key, MAX_EVIDENCE, PriorTable};
use crate::service::model::{
    DomainName, DomainRecord, DomainSpec, PolicyInfo, PolicySubmission, SubmitOutcome,
    ValidationError,
};

mod aggregate;
pub mod backup;
pub mod postgres;
pub mod runs;
pub mod sled_store;

pub use backup::{Backup, BackupFileError, BackupSummary};
pub use postgres::{DEFAULT_PRIOR_CACHE_KEYS, PgStore};
pub use runs::{Claimed, Enqueued, Renewal, RunInputs, RunStore};
pub use sled_store::{SledStore, sled_config};

/// The store a server (or `restore`) opens.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StoreLocation {
    /// The embedded store in this directory.
    Sled(PathBuf),
    /// A PostgreSQL database, by URL.
    Postgres(String),
}

impl std::fmt::Display for StoreLocation {
    /// The directory, or the URL without its password.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StoreLocation::Sled(dir) => write!(f, "{}", dir.display()),
            StoreLocation::Postgres(url) => match (url.find("://"), url.rfind('@')) {
                (Some(scheme), Some(at)) if at > scheme => {
                    let user = url[scheme + 3..at].split(':').next().unwrap_or_default();
                    write!(f, "{}{user}@{}", &url[..scheme + 3], &url[at + 1..])
                }
                _ => f.write_str(url),
            },
        }
    }
}

/// One store, seen through each of its capabilities.
#[derive(Clone)]
pub struct Stores {
    pub priors: Arc<dyn PriorStore>,
    pub runs: Arc<dyn RunStore>,
    pub backup: Arc<dyn Backup>,
}

impl Stores {
    pub fn new<S: PriorStore + RunStore + Backup>(store: Arc<S>) -> Self {
        Stores {
            priors: store.clone(),
            runs: store.clone(),
            backup: store,
        }
    }

    /// Opens (creating or migrating as need be) the store at `location`,
    /// with a prior cache of `prior_cache_keys` keys on PostgreSQL (sled
    /// reads its own memory). Blocks until it is ready.
    pub fn open(location: &StoreLocation, prior_cache_keys: usize) -> Result<Self, StoreError> {
        Ok(match location {
            StoreLocation::Sled(dir) => Stores::new(Arc::new(SledStore::open(dir)?)),
            StoreLocation::Postgres(url) => Stores::new(Arc::new(PgStore::connect_with_cache(
                url,
                prior_cache_keys,
            )?)),
        })
    }
}

/// Figures about the whole store, for logs and metrics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StoreStats {
    pub domains: u64,
    pub keys: u64,
    pub policies: u64,
    pub bytes_on_disk: u64,
    /// Keys this process's prior cache answered, and fetched, since it
    /// started (PostgreSQL only).
    pub prior_cache_hits: u64,
    pub prior_cache_misses: u64,
}

#[derive(Clone, Debug, thiserror::Error)]
pub enum StoreError {
    #[error("domain {0} not found")]
    DomainNotFound(String),
    #[error("domain {0} already exists with a different definition")]
    DomainConflict(String),
    #[error("policy {policy_id} not found in domain {domain}")]
    PolicyNotFound { domain: String, policy_id: String },
    #[error("policy {policy_id} already exists in domain {domain} with other content")]
    PolicyConflict { domain: String, policy_id: String },
    #[error("policy {policy_id} was retracted from domain {domain}; its id stays reserved")]
    PolicyRetracted { domain: String, policy_id: String },
    #[error("run {0} not found")]
    RunNotFound(String),
    #[error(
        "store layout version {found} is newer than this build supports ({supported}); upgrade action-priors"
    )]
    UnsupportedLayout { found: u32, supported: u32 },
    /// A submission that does not fit its domain as stored now (e.g. the
    /// domain was recreated with fewer actions after the request was
    /// validated); nothing was counted.
    #[error("invalid submission: {0}")]
    InvalidSubmission(String),
    /// Counting the submission would take the evidence at a key past
    /// [`MAX_EVIDENCE`]; nothing was counted.
    #[error(
        "weight: counting this policy would take the evidence at key {key:?}, action {action}, past {MAX_EVIDENCE}; nothing was counted"
    )]
    EvidenceOutOfRange { key: Vec<i64>, action: usize },
    #[error("store data is corrupt: {0}")]
    Corrupt(String),
    #[error("store i/o failed: {0}")]
    Io(String),
    /// The database cannot be reached or cannot take the work now (a
    /// restart or failover, every connection busy, a conflict it resolved
    /// by refusing): the same request may be retried, and a retried policy
    /// counts once.
    #[error("store unavailable, retry: {0}")]
    Unavailable(String),
}

/// Refuses `evidence` (at `key`, after a submission was added) when any
/// action's passes [`MAX_EVIDENCE`]: every backend checks before it applies.
pub fn check_evidence(key: &[i64], evidence: &[f64]) -> Result<(), StoreError> {
    match evidence
        .iter()
        .position(|&e| e.is_nan() || e > MAX_EVIDENCE)
    {
        Some(action) => Err(StoreError::EvidenceOutOfRange {
            key: key.to_vec(),
            action,
        }),
        None => Ok(()),
    }
}

/// Keys of one width laid out one after another, as a packed read sends
/// them.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct KeyRows {
    values: Vec<i64>,
    width: usize,
}

impl KeyRows {
    /// None unless `values` holds whole keys of `width` values (a width of
    /// 0 only for no keys).
    pub fn new(values: Vec<i64>, width: usize) -> Option<Self> {
        let whole = match width {
            0 => values.is_empty(),
            width => values.len() % width == 0,
        };
        whole.then_some(KeyRows { values, width })
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn len(&self) -> usize {
        self.values.len().checked_div(self.width).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Each key's values, in order.
    pub fn iter(&self) -> std::slice::ChunksExact<'_, i64> {
        self.values.chunks_exact(self.width.max(1))
    }

    /// The values of key `i`.
    fn get(&self, i: usize) -> &[i64] {
        &self.values[i * self.width..(i + 1) * self.width]
    }
}

/// The keys of one read, in order: listed one by one, or rows of one width.
#[derive(Clone, Copy, Debug)]
pub enum ReadKeys<'a> {
    Listed(&'a [Key]),
    Rows(&'a KeyRows),
}

impl<'a> ReadKeys<'a> {
    pub fn len(self) -> usize {
        match self {
            ReadKeys::Listed(keys) => keys.len(),
            ReadKeys::Rows(rows) => rows.len(),
        }
    }

    pub fn is_empty(self) -> bool {
        self.len() == 0
    }

    /// Each key's values, in order.
    pub fn iter(self) -> impl ExactSizeIterator<Item = &'a [i64]> {
        (0..self.len()).map(move |i| match self {
            ReadKeys::Listed(keys) => keys[i].values(),
            ReadKeys::Rows(rows) => rows.get(i),
        })
    }
}

/// What a request's read does with what the store finds: the domain's
/// definition first, then each key's counts.
pub trait CountsReader {
    /// Sees the domain's definition before any count is read, and may
    /// refuse the read, which then reads nothing. A store may call it again
    /// with a later definition (the domain was created again meanwhile):
    /// the last call decides.
    fn check(&mut self, spec: &DomainSpec) -> Result<(), ValidationError>;
    /// The counts at the next key and whether it is observed, in the order
    /// of the keys, once the last `check` has accepted.
    fn visit(&mut self, counts: &[f64], observed: bool);
}

/// The answer to a read its reader may refuse: the store's failure, or
/// the reader's refusal, or the value.
pub type Checked<T> = Result<Result<T, ValidationError>, StoreError>;

/// [`PriorStore::read_counts_async`]'s answer, to await.
pub type Reading<'a> = Pin<Box<dyn Future<Output = Checked<u64>> + Send + 'a>>;

/// Every operation but `read_counts_async` is synchronous and may block on
/// the disk: async callers run them on a blocking thread.
pub trait PriorStore: Send + Sync + 'static {
    /// Creates a domain, or returns the existing one when its definition is the
    /// same (`false` in the second field then).
    fn create_domain(&self, spec: DomainSpec) -> Result<(DomainRecord, bool), StoreError>;
    fn get_domain(&self, name: &DomainName) -> Result<DomainRecord, StoreError>;
    fn list_domains(&self) -> Result<Vec<DomainRecord>, StoreError>;
    /// Deletes a domain with its policies and counts.
    fn delete_domain(&self, name: &DomainName) -> Result<(), StoreError>;

    /// Applies eq. (5) for every entry, wholly or not at all, durably before
    /// returning. A retry (same id, same fingerprint) returns the first outcome
    /// with `duplicate = true`.
    fn submit_policy(&self, policy: PolicySubmission) -> Result<SubmitOutcome, StoreError>;
    /// Removes exactly one policy's contribution; returns the domain version.
    /// Retracting a retracted policy changes nothing.
    fn retract_policy(&self, domain: &DomainName, policy_id: &str) -> Result<u64, StoreError>;
    fn list_policies(&self, domain: &DomainName) -> Result<Vec<PolicyInfo>, StoreError>;

    /// A request's read: `reader` checks the domain's definition, then
    /// visits the counts at each of `keys`, in order, read at one domain
    /// version (returned). A domain not found is that, whatever the reader
    /// would have said.
    fn read_counts(
        &self,
        domain: &DomainName,
        keys: ReadKeys<'_>,
        reader: &mut dyn CountsReader,
    ) -> Checked<u64>;
    /// [`PriorStore::read_counts`] for an async caller. A store whose
    /// reads wait on I/O awaits it without holding the caller's thread; the
    /// default answers in place, for a store that reads its own memory.
    fn read_counts_async<'a>(
        &'a self,
        domain: &'a DomainName,
        keys: ReadKeys<'a>,
        reader: &'a mut (dyn CountsReader + Send),
    ) -> Reading<'a> {
        Box::pin(std::future::ready(self.read_counts(domain, keys, reader)))
    }
    /// The whole prior of a domain at one version, for export and for runs.
    fn snapshot(&self, domain: &DomainName) -> Result<(DomainRecord, PriorTable), StoreError>;

    fn stats(&self) -> Result<StoreStats, StoreError>;
    /// Makes everything acknowledged durable (used at shutdown).
    fn flush(&self) -> Result<(), StoreError>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evidence_past_the_maximum_is_refused_naming_the_key_and_action() {
        assert!(check_evidence(&[1], &[0.0, MAX_EVIDENCE]).is_ok());
        let past = check_evidence(&[1, 2], &[1.0, MAX_EVIDENCE * 1.001, 0.0]);
        assert!(matches!(
            past,
            Err(StoreError::EvidenceOutOfRange { ref key, action: 1 }) if key == &[1, 2]
        ));
        let nan = check_evidence(&[3], &[f64::NAN, 0.0]);
        assert!(matches!(
            nan,
            Err(StoreError::EvidenceOutOfRange { action: 0, .. })
        ));
    }
}
