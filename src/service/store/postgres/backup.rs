//! Backup and restore of a [`PgStore`] in the backup file format, as the
//! records of the sled layout this build writes: a PostgreSQL backup
//! restores into sled and a sled backup into PostgreSQL, value for value.

use std::collections::{BTreeMap, HashMap};
use std::io::{Read, Write};

use sqlx::{PgPool, Row};

use super::{
    EvidenceWrite, PgStore, corrupt, domain_row, encoded, insert_domain, policy_row, write_evidence,
};
use crate::service::model::{DomainName, RunRecord};
use crate::service::store::StoreError;
use crate::service::store::backup::{self, Backup, BackupFileError, BackupSummary, Snapshot, Tree};
use crate::service::store::sled_store::codec::{
    self, CONTRIBUTIONS, DOMAIN, META_LAYOUT, POLICY, POLICY_ID, PolicyRecord, RUN,
};
use crate::service::store::sled_store::contributions::Fold;
use crate::service::store::sled_store::{LAYOUT_VERSION, current_records};

/// sled's default tree, the only one its store uses.
const SLED_TREE: &[u8] = b"__sled__default";

/// Rows written per statement when restoring.
const RESTORE_BATCH: usize = 10_000;

impl Backup for PgStore {
    fn backup(&self, out: &mut dyn Write) -> Result<BackupSummary, StoreError> {
        let snapshot = self.run(gather)?;
        backup::write(&snapshot, out)
            .map_err(|e| StoreError::Io(format!("cannot write the backup: {e}")))
    }
}

/// Every row as of one snapshot, encoded as sled records in key order.
async fn gather(pool: PgPool) -> Result<Snapshot<Vec<u8>>, StoreError> {
    let mut tx = super::read_snapshot(&pool).await?;
    let mut records = BTreeMap::new();
    records.insert(META_LAYOUT.to_vec(), LAYOUT_VERSION.to_le_bytes().to_vec());
    let sql = format!("SELECT {} FROM domains", super::DOMAIN_COLUMNS);
    let mut names = HashMap::new();
    for row in sqlx::query(&sql).fetch_all(&mut *tx).await? {
        let (id, record) = domain_row(&row)?;
        records.insert(
            codec::domain_key(&record.spec.name),
            codec::encode_domain(&record),
        );
        names.insert(id, record.spec.name);
    }
    let sql = format!(
        "SELECT domain_id, contributions, {} FROM policies",
        super::POLICY_COLUMNS
    );
    for row in sqlx::query(&sql).fetch_all(&mut *tx).await? {
        let domain_id: i64 = row.try_get("domain_id")?;
        let name = names
            .get(&domain_id)
            .ok_or_else(|| corrupt("policy row", format!("unknown domain {domain_id}")))?;
        let policy = policy_row(&row)?;
        let mut id_key = codec::domain_prefix(POLICY_ID, name);
        id_key.extend_from_slice(policy.policy_id.as_bytes());
        records.insert(id_key, policy.seq.to_le_bytes().to_vec());
        if let Some(contributions) = row.try_get::<Option<Vec<u8>>, _>("contributions")? {
            records.insert(
                codec::seq_key(CONTRIBUTIONS, name, policy.seq),
                contributions,
            );
        }
        records.insert(codec::seq_key(POLICY, name, policy.seq), policy.encode());
    }
    for row in sqlx::query("SELECT id, record::text AS record FROM runs")
        .fetch_all(&mut *tx)
        .await?
    {
        let id: String = row.try_get("id")?;
        let json: String = row.try_get("record")?;
        records.insert(codec::run_key(&id), json.into_bytes());
    }
    tx.commit().await?;
    Ok(Snapshot {
        layout_version: LAYOUT_VERSION,
        trees: vec![Tree {
            name: SLED_TREE.to_vec(),
            records: records.into_iter().collect(),
        }],
    })
}

/// A backup's records sorted into what the tables hold.
#[derive(Default)]
struct Restored {
    domains: Vec<crate::service::model::DomainRecord>,
    /// Per domain, by seq.
    policies: HashMap<DomainName, BTreeMap<u64, RestoredPolicy>>,
    /// Each run's record and its JSON, in key (creation) order.
    runs: Vec<(RunRecord, String)>,
}

/// A policy's record and, if it is counted, its contributions.
type RestoredPolicy = (Option<PolicyRecord>, Option<Vec<u8>>);

/// The domain and seq of a `P` or `B` key.
fn domain_seq(key: &[u8]) -> Result<(DomainName, u64), StoreError> {
    let len = usize::from(
        *key.get(1)
            .ok_or_else(|| corrupt("record key", "truncated"))?,
    );
    if key.len() != 2 + len + 8 {
        return Err(corrupt("record key", "not a domain and a seq"));
    }
    let name = std::str::from_utf8(&key[2..2 + len]).map_err(|e| corrupt("record key", e))?;
    let name = DomainName::parse("record key", name).map_err(|e| corrupt("record key", e))?;
    Ok((name, codec::seq_suffix(key)?))
}

fn sort(snapshot: Snapshot<sled::IVec>) -> Result<Restored, StoreError> {
    let mut restored = Restored::default();
    for tree in snapshot.trees {
        if tree.records.is_empty() {
            continue;
        }
        if tree.name != SLED_TREE {
            return Err(corrupt("backup", "a tree the store does not use"));
        }
        for (key, value) in tree.records {
            match key.first().copied() {
                _ if key == META_LAYOUT => {}
                Some(DOMAIN) => restored.domains.push(codec::decode_domain(&value)?),
                Some(POLICY) => {
                    let (name, seq) = domain_seq(&key)?;
                    let slot = restored.policies.entry(name).or_default();
                    slot.entry(seq).or_default().0 = Some(PolicyRecord::decode(seq, &value)?);
                }
                Some(CONTRIBUTIONS) => {
                    let (name, seq) = domain_seq(&key)?;
                    let slot = restored.policies.entry(name).or_default();
                    slot.entry(seq).or_default().1 = Some(value.to_vec());
                }
                // The id index follows from the policy records.
                Some(POLICY_ID) => {}
                Some(RUN) => {
                    let record = codec::decode_run(&value)?;
                    let json =
                        String::from_utf8(value.to_vec()).map_err(|e| corrupt("run record", e))?;
                    restored.runs.push((record, json));
                }
                _ => return Err(corrupt("backup", "a record of an unknown kind")),
            }
        }
    }
    Ok(restored)
}

impl PgStore {
    /// Restores a backup (of any layout this build reads) into the database
    /// at `url`, which must hold no domain and no run unless `force`, when
    /// everything there is replaced. The whole backup is read and checked
    /// (as opening a sled store checks it) before anything is written, and
    /// written in one transaction.
    pub fn restore(
        url: &str,
        input: &mut dyn Read,
        force: bool,
    ) -> Result<(PgStore, BackupSummary), BackupFileError> {
        let (snapshot, summary) = backup::read(input)?;
        let restored = sort(current_records(snapshot)?)?;
        let store = PgStore::connect(url)?;
        if !force {
            let occupied: bool = store.run(|pool| async move {
                Ok(sqlx::query_scalar(
                    "SELECT EXISTS (SELECT 1 FROM domains) OR EXISTS (SELECT 1 FROM runs)",
                )
                .fetch_one(&pool)
                .await?)
            })?;
            if occupied {
                return Err(BackupFileError::DatabaseNotEmpty);
            }
        }
        store.run(|pool| install(pool, restored))?;
        Ok((store, summary))
    }
}

async fn install(pool: PgPool, restored: Restored) -> Result<(), StoreError> {
    let mut tx = pool.begin().await?;
    sqlx::query("TRUNCATE domains, policies, evidence, runs")
        .execute(&mut *tx)
        .await?;
    let mut policies = restored.policies;
    for record in &restored.domains {
        let domain_id = insert_domain(&mut tx, record).await?;
        let n_actions = record.spec.n_actions();
        let mut fold = Fold::new(n_actions);
        let rows = policies.remove(&record.spec.name).unwrap_or_default();
        let mut rows: Vec<_> = rows
            .into_iter()
            .map(|(seq, (policy, contributions))| {
                let policy = policy
                    .ok_or_else(|| corrupt("backup", format!("seq {seq} has no policy record")))?;
                if let Some(bytes) = &contributions {
                    fold.add(bytes)?;
                }
                Ok((policy, contributions))
            })
            .collect::<Result<_, StoreError>>()?;
        while !rows.is_empty() {
            let rest = rows.split_off(rows.len().min(RESTORE_BATCH));
            insert_policies(&mut tx, domain_id, std::mem::replace(&mut rows, rest)).await?;
        }
        let evidence: Vec<_> = fold.evidence.iter().collect();
        for chunk in evidence.chunks(RESTORE_BATCH) {
            let keys: Vec<Vec<u8>> = chunk.iter().map(|(key, _)| encoded(key)).collect();
            let counts: Vec<f64> = chunk.iter().flat_map(|(_, c)| c.iter().copied()).collect();
            write_evidence(
                &mut tx,
                EvidenceWrite::Insert,
                domain_id,
                &keys,
                &counts,
                n_actions,
            )
            .await?;
        }
    }
    if let Some(name) = policies.keys().next() {
        return Err(corrupt(
            "backup",
            format!("policies of unknown domain {name}"),
        ));
    }
    super::runs::restore_runs(&mut tx, restored.runs).await?;
    tx.commit().await?;
    Ok(())
}

async fn insert_policies(
    conn: &mut sqlx::PgConnection,
    domain_id: i64,
    rows: Vec<(PolicyRecord, Option<Vec<u8>>)>,
) -> Result<(), StoreError> {
    let mut columns = PolicyColumns::default();
    for (policy, contributions) in rows {
        columns.seq.push(super::signed(policy.seq));
        columns.policy_id.push(policy.policy_id);
        columns.weight.push(policy.weight);
        columns.label.push(policy.label);
        columns.fingerprint.push(policy.fingerprint.to_vec());
        columns.entry_count.push(super::signed(policy.entry_count));
        columns
            .submitted_at_ms
            .push(super::signed(policy.submitted_at_ms));
        columns.retracted.push(policy.retracted);
        columns.contributions.push(contributions);
    }
    sqlx::query(
        "INSERT INTO policies (domain_id, seq, policy_id, weight, label, fingerprint, \
         entry_count, submitted_at_ms, retracted, contributions) \
         SELECT $1, * FROM unnest($2::bigint[], $3::text[], $4::float8[], $5::text[], \
         $6::bytea[], $7::bigint[], $8::bigint[], $9::bool[], $10::bytea[])",
    )
    .bind(domain_id)
    .bind(columns.seq)
    .bind(columns.policy_id)
    .bind(columns.weight)
    .bind(columns.label)
    .bind(columns.fingerprint)
    .bind(columns.entry_count)
    .bind(columns.submitted_at_ms)
    .bind(columns.retracted)
    .bind(columns.contributions)
    .execute(conn)
    .await?;
    Ok(())
}

/// Policy rows column by column, for `unnest`.
#[derive(Default)]
struct PolicyColumns {
    seq: Vec<i64>,
    policy_id: Vec<String>,
    weight: Vec<f64>,
    label: Vec<String>,
    fingerprint: Vec<Vec<u8>>,
    entry_count: Vec<i64>,
    submitted_at_ms: Vec<i64>,
    retracted: Vec<bool>,
    contributions: Vec<Option<Vec<u8>>>,
}
