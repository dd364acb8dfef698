//! Submissions by group commit: each policy is grouped and encoded on its
//! caller's thread, then the policies waiting for one domain are counted
//! together, in seq order, in one transaction.
//!
//! Writers of a domain take turns on its row lock whatever they do, and a
//! 10,000-key policy spends most of its turn rewriting evidence rows. In one
//! transaction, concurrent policies over the same keys rewrite each row once,
//! so 64 concurrent writers cost little more than one. Each policy is still
//! its own: its own seq, idempotency and refusal (a policy the batch refuses
//! leaves no trace), and the counts are those of one transaction per policy,
//! bit for bit, since they are folded in the same order.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, mpsc};

use sqlx::{PgPool, Postgres, Row, Transaction};

use super::cache::{self, At, PriorCache};
use super::rows::*;
use super::{StoreError, check_evidence};
use crate::service::model::{DomainName, DomainSpec, PolicySubmission, SubmitOutcome};
use crate::service::store::aggregate::{Aggregate, check_weight};
use crate::service::store::sled_store::codec::{PolicyRecord, whole_key};
use crate::service::store::sled_store::contributions::{self, Contributions, ContributionsWriter};
use foldhash::fast::RandomState as FoldHasher;

/// Policies one transaction counts at most.
const MAX_BATCH_POLICIES: usize = 64;

/// Entries one transaction counts at most, unless one policy alone has more.
const MAX_BATCH_ENTRIES: usize = 1 << 20;

/// A policy ready to count: checked against its domain's actions, and its
/// contributions (sled's `B` record) encoded.
pub(super) struct Prepared {
    policy: PolicySubmission,
    /// The domain's id when it was prepared: if the domain was created
    /// again since, the policy is prepared again for the new one.
    domain_id: i64,
    contributions: Vec<u8>,
}

impl Prepared {
    pub(super) fn new(
        policy: PolicySubmission,
        domain_id: i64,
        spec: &DomainSpec,
    ) -> Result<Prepared, StoreError> {
        let contributions = encode(&policy, spec)?;
        Ok(Prepared::encoded(policy, domain_id, contributions))
    }

    /// A policy whose contributions [`encode`] made for the domain's
    /// actions.
    pub(super) fn encoded(
        policy: PolicySubmission,
        domain_id: i64,
        contributions: Vec<u8>,
    ) -> Prepared {
        Prepared {
            policy,
            domain_id,
            contributions,
        }
    }

    pub(super) fn domain(&self) -> &DomainName {
        &self.policy.domain
    }
}

/// A policy's contributions over `spec`'s actions, checked against its key
/// width.
pub(super) fn encode(policy: &PolicySubmission, spec: &DomainSpec) -> Result<Vec<u8>, StoreError> {
    check_weight(policy.weight)?;
    let aggregate = Aggregate::new(&policy.entries, spec.n_actions(), spec.key_width)?;
    let mut writer = ContributionsWriter::new(policy.weight, aggregate.keys.len());
    aggregate.for_each_key(&mut Vec::new(), |key, hits| {
        writer.push(key, hits);
        Ok(())
    })?;
    Ok(writer.finish())
}

type Reply = mpsc::SyncSender<Result<SubmitOutcome, StoreError>>;

/// The policies waiting for each domain. A domain has an entry exactly while
/// a task, its leader, counts them.
#[derive(Default)]
pub(super) struct SubmitQueues {
    domains: Mutex<HashMap<DomainName, Vec<(Prepared, Reply)>>>,
}

impl SubmitQueues {
    /// Queues a policy; true when no leader counts the domain's policies, so
    /// the caller must start one ([`lead`]).
    pub(super) fn push(&self, prepared: Prepared, reply: Reply) -> bool {
        let mut domains = self.domains.lock().expect("no panic while locked");
        let mut started = false;
        domains
            .entry(prepared.policy.domain.clone())
            .or_insert_with(|| {
                started = true;
                Vec::new()
            })
            .push((prepared, reply));
        started
    }

    /// The next batch of a domain's waiting policies, oldest first; none
    /// (and the domain has no leader any more) when nothing waits.
    fn next_batch(&self, domain: &DomainName) -> Option<Vec<(Prepared, Reply)>> {
        let mut domains = self.domains.lock().expect("no panic while locked");
        let waiting = domains.get_mut(domain)?;
        if waiting.is_empty() {
            domains.remove(domain);
            return None;
        }
        let mut entries = 0;
        let taken = waiting
            .iter()
            .take(MAX_BATCH_POLICIES)
            .enumerate()
            .take_while(|(i, (prepared, _))| {
                entries += prepared.policy.entries.len();
                *i == 0 || entries <= MAX_BATCH_ENTRIES
            })
            .count();
        Some(waiting.drain(..taken).collect())
    }
}

/// Counts a domain's waiting policies, batch after batch, until none waits.
pub(super) async fn lead(
    pool: PgPool,
    cache: Arc<PriorCache>,
    queues: Arc<SubmitQueues>,
    domain: DomainName,
) {
    let _abdication = Abdication {
        queues: &queues,
        domain: &domain,
    };
    while let Some(batch) = queues.next_batch(&domain) {
        let (batch, replies): (Vec<_>, Vec<_>) = batch.into_iter().unzip();
        match count_batch(&pool, &cache, &domain, batch).await {
            Ok((outcomes, written)) => {
                for (reply, outcome) in replies.into_iter().zip(outcomes) {
                    let _ = reply.send(outcome);
                }
                // After the replies: the domain's next submission waits
                // for this leader (or comes after it), so it finds them.
                if let Some((at, written)) = written {
                    cache.store(domain.as_str(), at, written.into_iter());
                }
            }
            Err(error) => {
                for reply in replies {
                    let _ = reply.send(Err(error.clone()));
                }
            }
        }
    }
}

/// A leader that panics drops the domain's waiting policies, whose callers
/// then learn that nothing was counted, so that the next policy starts a
/// new leader instead of waiting for this one.
struct Abdication<'a> {
    queues: &'a SubmitQueues,
    domain: &'a DomainName,
}

impl Drop for Abdication<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            if let Ok(mut domains) = self.queues.domains.lock() {
                domains.remove(self.domain);
            }
        }
    }
}

/// What the keys a committed batch wrote hold at the version it made.
type Written = (At, Vec<(Vec<u8>, cache::Evidence)>);

/// Counts a batch in one transaction under the domain's lock: each policy's
/// outcome, in the batch's order, as if each had been counted alone in that
/// order, and what it wrote unless it wrote nothing; an error when the
/// transaction failed, and then nothing was counted.
async fn count_batch(
    pool: &PgPool,
    cache: &PriorCache,
    domain: &DomainName,
    batch: Vec<Prepared>,
) -> Result<(Vec<Result<SubmitOutcome, StoreError>>, Option<Written>), StoreError> {
    let mut tx = pool.begin().await?;
    let (domain_id, mut record) = fetch_domain(&mut tx, domain, true).await?;
    let n_actions = record.spec.n_actions();
    let batch: Vec<Result<Prepared, StoreError>> = batch
        .into_iter()
        .map(|prepared| match prepared.domain_id == domain_id {
            true => Ok(prepared),
            false => Prepared::new(prepared.policy, domain_id, &record.spec),
        })
        .collect();
    // Read after the lock: what a concurrent first submission stored has
    // committed.
    let mut known = stored_policies(&mut tx, domain_id, &batch).await?;
    let fresh = batch
        .iter()
        .flatten()
        .filter(|prepared| !known.contains_key(&prepared.policy.policy_id));
    let at = (domain_id, record.version);
    let mut evidence = Evidence::read(&mut tx, cache, domain, at, fresh, n_actions).await?;

    let mut outcomes = Vec::with_capacity(batch.len());
    let mut counted = Vec::new();
    for prepared in batch {
        let outcome = prepared.and_then(|prepared| {
            // A policy id met again in the batch is a retry too.
            if let Some(earlier) = known.get(&prepared.policy.policy_id) {
                return earlier.resubmitted(prepared.policy);
            }
            // Prepared against the width known then: the first policy
            // counted, maybe in this batch, may have fixed another since.
            let width = prepared
                .policy
                .entries
                .iter()
                .next()
                .map(|(key, _)| key.len());
            if let (Some(fixed), Some(width)) = (record.spec.key_width, width)
                && fixed != width
            {
                return Err(StoreError::InvalidSubmission(format!(
                    "entries[0]: key has {width} values but the domain's keys have {fixed}"
                )));
            }
            evidence.count(&prepared.contributions)?;
            // As sled fixes it: by a first policy, into no evidence.
            if record.key_count == 0 {
                record.spec.key_width = record.spec.key_width.or(width);
            }
            let policy = PolicyRecord::submitted(record.version + 1, &prepared.policy);
            record.version = policy.seq;
            record.policy_count += 1;
            let outcome = policy.first_outcome();
            known.insert(policy.policy_id.clone(), policy.clone());
            counted.push((policy, prepared.contributions));
            Ok(outcome)
        });
        outcomes.push(outcome);
    }
    if counted.is_empty() {
        return Ok((outcomes, None));
    }
    insert_policies(&mut tx, domain_id, counted).await?;
    let (updated, inserted) = evidence.written();
    record.key_count += inserted.keys.len() as u64;
    for (how, written) in [
        (EvidenceWrite::Update, &updated),
        (EvidenceWrite::Insert, &inserted),
    ] {
        write_evidence(
            &mut tx,
            how,
            domain_id,
            &written.keys,
            &written.counts,
            n_actions,
        )
        .await?;
    }
    update_domain(&mut tx, domain_id, &record).await?;
    tx.commit().await?;
    // What the keys hold at the new version: the next batch, or a read,
    // need not fetch them while no other writer moves the version.
    let mut written = Vec::with_capacity(updated.keys.len() + inserted.keys.len());
    for Keys { keys, counts } in [updated, inserted] {
        let counts = counts.chunks_exact(n_actions).map(|c| Some(c.into()));
        written.extend(keys.into_iter().zip(counts));
    }
    Ok((outcomes, Some(((domain_id, record.version), written))))
}

/// The batch's policies already stored, by policy id.
async fn stored_policies(
    tx: &mut Transaction<'static, Postgres>,
    domain_id: i64,
    batch: &[Result<Prepared, StoreError>],
) -> Result<HashMap<String, PolicyRecord>, StoreError> {
    let ids: Vec<&str> = batch
        .iter()
        .flatten()
        .map(|prepared| prepared.policy.policy_id.as_str())
        .collect();
    let sql = format!(
        "SELECT {POLICY_COLUMNS} FROM policies WHERE domain_id = $1 AND policy_id = ANY($2)"
    );
    let rows = sqlx::query(&sql)
        .bind(domain_id)
        .bind(&ids)
        .fetch_all(&mut **tx)
        .await?;
    rows.iter()
        .map(|row| policy_row(row).map(|policy| (policy.policy_id.clone(), policy)))
        .collect()
}

/// Inserts the counted policies' rows in one statement.
async fn insert_policies(
    tx: &mut Transaction<'static, Postgres>,
    domain_id: i64,
    counted: Vec<(PolicyRecord, Vec<u8>)>,
) -> Result<(), StoreError> {
    let (policies, contributions): (Vec<_>, Vec<_>) = counted.into_iter().unzip();
    fn column<'a, T>(policies: &'a [PolicyRecord], value: fn(&'a PolicyRecord) -> T) -> Vec<T> {
        policies.iter().map(value).collect()
    }
    sqlx::query(
        "INSERT INTO policies (domain_id, seq, policy_id, weight, label, fingerprint, \
         entry_count, submitted_at_ms, retracted, contributions) \
         SELECT $1, p.seq, p.policy_id, p.weight, p.label, p.fingerprint, p.entry_count, \
         p.submitted_at_ms, false, p.contributions \
         FROM unnest($2::int8[], $3::text[], $4::float8[], $5::text[], $6::bytea[], \
         $7::int8[], $8::int8[], $9::bytea[]) \
         AS p(seq, policy_id, weight, label, fingerprint, entry_count, submitted_at_ms, \
         contributions)",
    )
    .bind(domain_id)
    .bind(column(&policies, |policy| signed(policy.seq)))
    .bind(column(&policies, |policy| policy.policy_id.as_str()))
    .bind(column(&policies, |policy| policy.weight))
    .bind(column(&policies, |policy| policy.label.as_str()))
    .bind(column(&policies, |policy| &policy.fingerprint[..]))
    .bind(column(&policies, |policy| signed(policy.entry_count)))
    .bind(column(&policies, |policy| signed(policy.submitted_at_ms)))
    .bind(contributions)
    .execute(&mut **tx)
    .await?;
    Ok(())
}

/// The evidence of every key a batch may write, as stored, then as each
/// counted policy leaves it.
struct Evidence {
    n_actions: usize,
    /// Each key's slot; the map holds the batch's only copy of its keys.
    slots: HashMap<Vec<u8>, usize, FoldHasher>,
    /// `n_actions` counts per slot.
    counts: Vec<f64>,
    stored: Vec<bool>,
    written: Vec<bool>,
    /// A policy's new counts until all of its keys are checked.
    staged: Vec<(usize, usize)>,
    staged_counts: Vec<f64>,
}

impl Evidence {
    /// Reads the stored evidence at every key of `policies`, from the cache
    /// where it holds the domain at `at` (the version under the lock), else
    /// from the database.
    async fn read(
        tx: &mut Transaction<'static, Postgres>,
        cache: &PriorCache,
        domain: &DomainName,
        at: At,
        policies: impl Iterator<Item = &Prepared>,
        n_actions: usize,
    ) -> Result<Evidence, StoreError> {
        let mut slots = HashMap::with_hasher(FoldHasher::default());
        for prepared in policies {
            for entry in Contributions::parse(&prepared.contributions)? {
                let key = entry?.0;
                if !slots.contains_key(key) {
                    slots.insert(key.to_vec(), slots.len());
                }
            }
        }
        let mut evidence = Evidence {
            n_actions,
            counts: vec![0.0; slots.len() * n_actions],
            stored: vec![false; slots.len()],
            written: vec![false; slots.len()],
            slots,
            staged: Vec::new(),
            staged_counts: Vec::new(),
        };
        let mut keys = vec![&[][..]; evidence.slots.len()];
        for (key, &slot) in &evidence.slots {
            keys[slot] = &key[..];
        }
        let (held, cached) = cache.lookup(domain.as_str(), &keys);
        let mut found = Vec::new();
        let mut missing = Vec::new();
        for (slot, cached) in cached.into_iter().enumerate() {
            match cached.filter(|_| held == Some(at)) {
                Some(None) => {}
                Some(Some(counts)) if counts.len() == n_actions => found.push((slot, counts)),
                _ => missing.push(keys[slot]),
            }
        }
        let rows = match missing.is_empty() {
            true => Vec::new(),
            false => {
                sqlx::query(
                    "SELECT key, counts FROM evidence WHERE domain_id = $1 AND key = ANY($2)",
                )
                .bind(at.0)
                .bind(&missing)
                .fetch_all(&mut **tx)
                .await?
            }
        };
        for (slot, counts) in found {
            evidence.hold(slot, &counts);
        }
        for row in &rows {
            let key: Vec<u8> = row.try_get("key")?;
            let counts: Vec<f64> = row.try_get("counts")?;
            if counts.len() != n_actions {
                return Err(corrupt("evidence", format!("{} counts", counts.len())));
            }
            let slot = evidence.slot(&key)?;
            evidence.hold(slot, &counts);
        }
        Ok(evidence)
    }

    /// The evidence stored at a slot's key.
    fn hold(&mut self, slot: usize, counts: &[f64]) {
        let n = self.n_actions;
        self.counts[slot * n..][..n].copy_from_slice(counts);
        self.stored[slot] = true;
    }

    fn slot(&self, key: &[u8]) -> Result<usize, StoreError> {
        self.slots
            .get(key)
            .copied()
            .ok_or_else(|| corrupt("evidence", "a key the batch did not read"))
    }

    /// Adds a policy's contributions, or nothing when any key's evidence
    /// would leave its range.
    fn count(&mut self, contributions: &[u8]) -> Result<(), StoreError> {
        let n = self.n_actions;
        self.staged.clear();
        self.staged_counts.clear();
        let parsed = Contributions::parse(contributions)?;
        let weight = parsed.weight;
        for entry in parsed {
            let (key, hits) = entry?;
            let slot = self.slot(key)?;
            let start = self.staged_counts.len();
            self.staged_counts
                .extend_from_slice(&self.counts[slot * n..][..n]);
            let counts = &mut self.staged_counts[start..];
            contributions::add_hits(counts, weight, hits.iter())?;
            // The key's values are decoded only to name it in the refusal.
            check_evidence(&[], counts).or_else(|_| check_evidence(&whole_key(key)?.0, counts))?;
            self.staged.push((slot, start));
        }
        for &(slot, start) in &self.staged {
            self.counts[slot * n..][..n].copy_from_slice(&self.staged_counts[start..][..n]);
            self.written[slot] = true;
        }
        Ok(())
    }

    /// The keys written that held evidence already, and the new ones.
    fn written(self) -> (Keys, Keys) {
        let n = self.n_actions;
        let (mut updated, mut inserted) = (Keys::default(), Keys::default());
        let mut keys = vec![Vec::new(); self.slots.len()];
        for (key, slot) in self.slots {
            keys[slot] = key;
        }
        for (slot, key) in keys.into_iter().enumerate() {
            if !self.written[slot] {
                continue;
            }
            let written = match self.stored[slot] {
                true => &mut updated,
                false => &mut inserted,
            };
            written.keys.push(key);
            written
                .counts
                .extend_from_slice(&self.counts[slot * n..][..n]);
        }
        (updated, inserted)
    }
}

/// Keys whose evidence a batch writes, and their counts (`n_actions` a key,
/// in the keys' order).
#[derive(Default)]
struct Keys {
    keys: Vec<Vec<u8>>,
    counts: Vec<f64>,
}
