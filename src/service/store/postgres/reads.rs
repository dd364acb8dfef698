//! The read paths: counts at keys, whole snapshots, policies; each at one
//! domain version.

use super::*;

/// One statement, so one snapshot: the domain's version with the counts.
pub(super) async fn get_counts(
    pool: PgPool,
    name: DomainName,
    keys: Vec<Key>,
) -> Result<(u64, Vec<KeyCounts>), StoreError> {
    let encoded: Vec<Vec<u8>> = keys.iter().map(encoded).collect();
    let rows = sqlx::query(
        "SELECT d.version, d.pseudocount, cardinality(d.actions) AS n_actions, x.i, x.counts \
         FROM domains d LEFT JOIN LATERAL ( \
             SELECT k.i, e.counts FROM unnest($2::bytea[]) WITH ORDINALITY AS k(key, i) \
             LEFT JOIN evidence e ON e.domain_id = d.id AND e.key = k.key \
         ) x ON true \
         WHERE d.name = $1",
    )
    .bind(name.as_str())
    .bind(&encoded)
    .fetch_all(&pool)
    .await?;
    let first = rows.first().ok_or_else(|| not_found(&name))?;
    let version = unsigned(first, "version")?;
    let alpha0: f64 = first.try_get("pseudocount")?;
    let n_actions = first.try_get::<i32, _>("n_actions")? as usize;
    let mut stored = vec![None; keys.len()];
    for row in &rows {
        let Some(i) = row.try_get::<Option<i64>, _>("i")? else {
            continue;
        };
        let slot = usize::try_from(i - 1)
            .ok()
            .and_then(|i| stored.get_mut(i))
            .ok_or_else(|| corrupt("evidence", format!("key ordinal {i}")))?;
        *slot = row.try_get::<Option<Vec<f64>>, _>("counts")?;
    }
    let counts = keys
        .into_iter()
        .zip(stored)
        .map(|(key, evidence)| KeyCounts {
            key,
            observed: evidence.is_some(),
            counts: match evidence {
                Some(evidence) => evidence.iter().map(|e| e + alpha0).collect(),
                None => vec![alpha0; n_actions],
            },
        })
        .collect();
    Ok((version, counts))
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
