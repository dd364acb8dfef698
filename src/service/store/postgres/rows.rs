//! Rows to records and back, and the queries the writers share.

use super::*;

pub(super) fn not_found(name: &DomainName) -> StoreError {
    StoreError::DomainNotFound(name.to_string())
}

pub(super) fn corrupt(what: &str, problem: impl std::fmt::Display) -> StoreError {
    codec::corrupt(what, problem)
}

/// A stored count or version, which is never negative.
pub(super) fn unsigned(row: &PgRow, column: &str) -> Result<u64, StoreError> {
    let value: i64 = row.try_get(column)?;
    u64::try_from(value).map_err(|_| corrupt(column, value))
}

pub(super) fn signed(value: u64) -> i64 {
    i64::try_from(value).unwrap_or(i64::MAX)
}

pub(super) fn encoded(key: &[i64]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(1 + 8 * key.len());
    // A key too long to be stored encodes as nothing, which matches no row.
    codec::push_key(&mut bytes, key);
    bytes
}

pub(super) const DOMAIN_COLUMNS: &str = "id, name, actions, key_kind, feature_names, pseudocount, \
                              key_scheme, description, version, policy_count, key_count, key_width";

/// A `domains` row: its id and the record.
pub(super) fn domain_row(row: &PgRow) -> Result<(i64, DomainRecord), StoreError> {
    const WHAT: &str = "domain row";
    let name: String = row.try_get("name")?;
    let key_kind = match row.try_get::<i16, _>("key_kind")? {
        0 => KeyKind::State,
        1 => KeyKind::Observation,
        other => return Err(corrupt(WHAT, format!("unknown key kind {other}"))),
    };
    let key_width = match row.try_get::<Option<i16>, _>("key_width")? {
        None => None,
        Some(width) => match usize::try_from(width) {
            Ok(width @ 1..=MAX_KEY_LEN) => Some(width),
            _ => return Err(corrupt(WHAT, format!("key width {width}"))),
        },
    };
    let feature_names: Vec<String> = row.try_get("feature_names")?;
    let spec = DomainSpec {
        name: DomainName::parse("name", &name).map_err(|e| corrupt(WHAT, e))?,
        actions: row.try_get("actions")?,
        key_kind,
        key_width: DomainSpec::stored_key_width(key_width, &feature_names),
        feature_names,
        pseudocount: row.try_get("pseudocount")?,
        key_scheme: row.try_get("key_scheme")?,
        description: row.try_get("description")?,
    };
    codec::check_spec(&spec, WHAT)?;
    let record = DomainRecord {
        spec,
        version: unsigned(row, "version")?,
        policy_count: unsigned(row, "policy_count")?,
        key_count: unsigned(row, "key_count")?,
    };
    Ok((row.try_get("id")?, record))
}

pub(super) async fn fetch_domain(
    conn: &mut PgConnection,
    name: &DomainName,
    lock: bool,
) -> Result<(i64, DomainRecord), StoreError> {
    let suffix = if lock { " FOR UPDATE" } else { "" };
    let sql = format!("SELECT {DOMAIN_COLUMNS} FROM domains WHERE name = $1{suffix}");
    let row = sqlx::query(&sql)
        .bind(name.as_str())
        .fetch_optional(conn)
        .await?
        .ok_or_else(|| not_found(name))?;
    domain_row(&row)
}

/// Inserts a domain row, returning its id.
pub(super) async fn insert_domain(
    conn: &mut PgConnection,
    record: &DomainRecord,
) -> Result<i64, StoreError> {
    let spec = &record.spec;
    let key_kind: i16 = match spec.key_kind {
        KeyKind::State => 0,
        KeyKind::Observation => 1,
    };
    let row = sqlx::query(
        "INSERT INTO domains (name, actions, key_kind, feature_names, pseudocount, key_scheme, \
         description, version, policy_count, key_count, key_width) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11) \
         ON CONFLICT (name) DO NOTHING RETURNING id",
    )
    .bind(spec.name.as_str())
    .bind(&spec.actions)
    .bind(key_kind)
    .bind(&spec.feature_names)
    .bind(spec.pseudocount)
    .bind(&spec.key_scheme)
    .bind(&spec.description)
    .bind(signed(record.version))
    .bind(signed(record.policy_count))
    .bind(signed(record.key_count))
    .bind(stored_width(spec))
    .fetch_optional(conn)
    .await?;
    row.map(|row| row.try_get("id"))
        .transpose()?
        .ok_or_else(|| StoreError::DomainConflict(spec.name.to_string()))
}

/// How [`write_evidence`] writes a key's evidence.
pub(super) enum EvidenceWrite {
    /// For keys holding none yet.
    Insert,
    /// For keys holding some, known to exist under the domain's lock: a
    /// plain update writes half the WAL records of an upsert (no
    /// speculative insertion) and, on pages with room, no index entry.
    Update,
}

/// Writes the evidence of many keys in one statement: `counts` holds
/// `n_actions` values per key, in the keys' order.
pub(super) async fn write_evidence(
    conn: &mut PgConnection,
    how: EvidenceWrite,
    domain_id: i64,
    keys: &[Vec<u8>],
    counts: &[f64],
    n_actions: usize,
) -> Result<(), StoreError> {
    if keys.is_empty() {
        return Ok(());
    }
    let sql = match how {
        EvidenceWrite::Insert => {
            "INSERT INTO evidence (domain_id, key, counts) \
             SELECT $1, k.key, ($3::float8[])[((k.i - 1) * $4 + 1)::int : (k.i * $4)::int] \
             FROM unnest($2::bytea[]) WITH ORDINALITY AS k(key, i)"
        }
        EvidenceWrite::Update => {
            "UPDATE evidence e \
             SET counts = ($3::float8[])[((k.i - 1) * $4 + 1)::int : (k.i * $4)::int] \
             FROM unnest($2::bytea[]) WITH ORDINALITY AS k(key, i) \
             WHERE e.domain_id = $1 AND e.key = k.key"
        }
    };
    let written = sqlx::query(sql)
        .bind(domain_id)
        .bind(keys)
        .bind(counts)
        .bind(n_actions as i64)
        .execute(conn)
        .await?;
    if written.rows_affected() != keys.len() as u64 {
        return Err(corrupt(
            "evidence",
            format!("{} of {} keys written", written.rows_affected(), keys.len()),
        ));
    }
    Ok(())
}

/// Sets the domain's figures after a change.
pub(super) async fn update_domain(
    conn: &mut PgConnection,
    domain_id: i64,
    record: &DomainRecord,
) -> Result<(), StoreError> {
    sqlx::query(
        "UPDATE domains SET version = $2, policy_count = $3, key_count = $4, key_width = $5 \
         WHERE id = $1",
    )
    .bind(domain_id)
    .bind(signed(record.version))
    .bind(signed(record.policy_count))
    .bind(signed(record.key_count))
    .bind(stored_width(&record.spec))
    .execute(conn)
    .await?;
    Ok(())
}

/// The `key_width` column of `spec`: NULL while not fixed.
fn stored_width(spec: &DomainSpec) -> Option<i16> {
    // At most MAX_KEY_LEN (64).
    spec.key_width.map(|width| width as i16)
}

pub(super) const POLICY_COLUMNS: &str =
    "seq, policy_id, weight, label, fingerprint, entry_count, submitted_at_ms, retracted";

pub(super) fn policy_row(row: &PgRow) -> Result<PolicyRecord, StoreError> {
    let fingerprint: Vec<u8> = row.try_get("fingerprint")?;
    Ok(PolicyRecord {
        seq: unsigned(row, "seq")?,
        policy_id: row.try_get("policy_id")?,
        weight: row.try_get("weight")?,
        label: row.try_get("label")?,
        fingerprint: fingerprint
            .try_into()
            .map_err(|_| corrupt("policy row", "fingerprint is not 32 bytes"))?,
        entry_count: unsigned(row, "entry_count")?,
        submitted_at_ms: unsigned(row, "submitted_at_ms")?,
        retracted: row.try_get("retracted")?,
    })
}

pub(super) async fn find_policy(
    conn: &mut PgConnection,
    domain_id: i64,
    policy_id: &str,
) -> Result<Option<PolicyRecord>, StoreError> {
    let sql =
        format!("SELECT {POLICY_COLUMNS} FROM policies WHERE domain_id = $1 AND policy_id = $2");
    sqlx::query(&sql)
        .bind(domain_id)
        .bind(policy_id)
        .fetch_optional(conn)
        .await?
        .map(|row| policy_row(&row))
        .transpose()
}
