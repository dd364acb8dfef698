//! The read paths: counts at keys, whole snapshots, policies; each at one
//! domain version.

use super::cache::{At, Evidence, PriorCache};
use super::*;

/// A domain's version with the evidence at some of its keys, read in one
/// statement, so at one snapshot.
struct Fetched {
    at: At,
    alpha0: f64,
    n_actions: usize,
    /// In the order of the keys asked for.
    evidence: Vec<Evidence>,
}

/// The counts at `keys` at the domain's current version: what the cache
/// holds at that version, the rest from the database.
pub(super) async fn get_counts(
    pool: PgPool,
    cache: Arc<PriorCache>,
    name: DomainName,
    keys: Vec<Key>,
) -> Result<(u64, Vec<KeyCounts>), StoreError> {
    let encoded: Vec<Vec<u8>> = keys.iter().map(encoded).collect();
    let (held_at, mut entries) = cache.lookup(name.as_str(), &encoded);
    let mut missing: Vec<usize> = (0..keys.len()).filter(|&i| entries[i].is_none()).collect();
    let mut fetched = fetch(&pool, &cache, &name, &encoded, &missing).await?;
    if held_at != Some(fetched.at) && missing.len() < keys.len() {
        // The version moved since the entries were read: none may be used.
        missing = (0..keys.len()).collect();
        fetched = fetch(&pool, &cache, &name, &encoded, &missing).await?;
    }
    cache.count(keys.len() - missing.len(), missing.len());
    cache.store(
        name.as_str(),
        fetched.at,
        missing
            .iter()
            .zip(&fetched.evidence)
            .map(|(&i, evidence)| (encoded[i].clone(), evidence.clone())),
    );
    for (i, evidence) in missing.into_iter().zip(fetched.evidence) {
        entries[i] = Some(evidence);
    }
    let (alpha0, n_actions) = (fetched.alpha0, fetched.n_actions);
    let counts = keys
        .into_iter()
        .zip(entries)
        .map(|(key, entry)| {
            let evidence = entry.expect("every key is cached or fetched");
            KeyCounts {
                key,
                observed: evidence.is_some(),
                counts: match evidence {
                    Some(evidence) => evidence.iter().map(|e| e + alpha0).collect(),
                    None => vec![alpha0; n_actions],
                },
            }
        })
        .collect();
    Ok((fetched.at.1, counts))
}

/// The domain's version with the evidence at `encoded[i]` for each `i` of
/// `wanted`, packed by the server into one value: per key holding evidence,
/// its ordinal then its counts as `array_send` writes them.
async fn fetch(
    pool: &PgPool,
    cache: &PriorCache,
    name: &DomainName,
    encoded: &[Vec<u8>],
    wanted: &[usize],
) -> Result<Fetched, StoreError> {
    let keys: Vec<&[u8]> = wanted.iter().map(|&i| &encoded[i][..]).collect();
    let row = sqlx::query(
        "SELECT d.id, d.version, d.pseudocount, cardinality(d.actions) AS n_actions, \
         (SELECT string_agg(int4send(k.i::int4) || array_send(e.counts), ''::bytea) \
          FROM unnest($2::bytea[]) WITH ORDINALITY AS k(key, i) \
          JOIN evidence e ON e.domain_id = d.id AND e.key = k.key) AS found \
         FROM domains d WHERE d.name = $1",
    )
    .bind(name.as_str())
    .bind(&keys)
    .fetch_optional(pool)
    .await?;
    let Some(row) = row else {
        cache.forget(name.as_str());
        return Err(not_found(name));
    };
    let n_actions = row.try_get::<i32, _>("n_actions")? as usize;
    let mut evidence = vec![None; wanted.len()];
    let found: Option<Vec<u8>> = row.try_get("found")?;
    unpack(
        found.as_deref().unwrap_or_default(),
        n_actions,
        &mut evidence,
    )?;
    Ok(Fetched {
        at: (row.try_get("id")?, unsigned(&row, "version")?),
        alpha0: row.try_get("pseudocount")?,
        n_actions,
        evidence,
    })
}

/// Reads `fetch`'s packed value into `evidence`, by ordinal (from 1).
fn unpack(
    mut packed: &[u8],
    n_actions: usize,
    evidence: &mut [Evidence],
) -> Result<(), StoreError> {
    const WHAT: &str = "packed evidence";
    let next = |packed: &mut &[u8]| -> Result<i32, StoreError> {
        let (word, rest) = packed
            .split_first_chunk::<4>()
            .ok_or_else(|| corrupt(WHAT, "truncated"))?;
        *packed = rest;
        Ok(i32::from_be_bytes(*word))
    };
    while !packed.is_empty() {
        let i = next(&mut packed)?;
        // array_send: dimensions, null flag, element type, then per
        // dimension its length and lower bound.
        let (dims, _nulls, _type) = (next(&mut packed)?, next(&mut packed)?, next(&mut packed)?);
        let (len, _lower) = (next(&mut packed)?, next(&mut packed)?);
        if dims != 1 || usize::try_from(len).ok() != Some(n_actions) {
            return Err(corrupt(
                "evidence",
                format!("{len} counts in {dims} dimensions"),
            ));
        }
        let mut counts = Vec::with_capacity(n_actions);
        for _ in 0..n_actions {
            if next(&mut packed)? != 8 {
                return Err(corrupt(WHAT, "a count is not a float8"));
            }
            let (value, rest) = packed
                .split_first_chunk::<8>()
                .ok_or_else(|| corrupt(WHAT, "truncated"))?;
            packed = rest;
            counts.push(f64::from_be_bytes(*value));
        }
        let slot = usize::try_from(i - 1)
            .ok()
            .and_then(|i| evidence.get_mut(i))
            .ok_or_else(|| corrupt(WHAT, format!("key ordinal {i}")))?;
        *slot = Some(counts.into());
    }
    Ok(())
}

/// Starts a read-only transaction that sees one snapshot throughout.
pub(super) async fn read_snapshot(
    pool: &PgPool,
) -> Result<sqlx::Transaction<'static, sqlx::Postgres>, StoreError> {
    Ok(pool
        .begin_with("BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY")
        .await?)
}

pub(super) async fn snapshot(
    pool: PgPool,
    name: DomainName,
) -> Result<(DomainRecord, PriorTable), StoreError> {
    let mut tx = read_snapshot(&pool).await?;
    let (domain_id, record) = fetch_domain(&mut tx, &name, false).await?;
    let rows = sqlx::query("SELECT key, counts FROM evidence WHERE domain_id = $1")
        .bind(domain_id)
        .fetch_all(&mut *tx)
        .await?;
    tx.commit().await?;
    let evidence = rows
        .iter()
        .map(|row| {
            let key: Vec<u8> = row.try_get("key")?;
            Ok((codec::whole_key(&key)?, row.try_get("counts")?))
        })
        .collect::<Result<Vec<(Key, Vec<f64>)>, StoreError>>()?;
    let table = PriorTable::from_evidence(
        record.spec.n_actions(),
        &Pseudocount::Uniform(record.spec.pseudocount),
        evidence,
        record.policy_count,
    )
    .map_err(|e| corrupt("evidence", e))?;
    Ok((record, table))
}

pub(super) async fn list_policies(
    pool: PgPool,
    name: DomainName,
) -> Result<Vec<PolicyInfo>, StoreError> {
    let sql = format!(
        "SELECT {} FROM domains d LEFT JOIN policies p ON p.domain_id = d.id \
         WHERE d.name = $1 ORDER BY p.seq",
        POLICY_COLUMNS
            .split(", ")
            .map(|column| format!("p.{column}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let rows = sqlx::query(&sql)
        .bind(name.as_str())
        .fetch_all(&pool)
        .await?;
    if rows.is_empty() {
        return Err(not_found(&name));
    }
    let mut policies = Vec::with_capacity(rows.len());
    for row in &rows {
        // The one row of a domain without policies has no seq.
        if row.try_get::<Option<i64>, _>("seq")?.is_some() {
            policies.push(policy_row(row)?.info());
        }
    }
    Ok(policies)
}
