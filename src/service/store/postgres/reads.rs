//! The read paths: counts at keys, whole snapshots, policies; each at one
//! domain version.

use super::cache::{At, Evidence};
use super::*;

/// Attempts of a read whose domain is created again while it reads.
const READ_ATTEMPTS: usize = 3;

/// Hands `reader` each key's counts (its evidence plus the pseudocount)
/// and whether it is observed, in order.
fn visit<R: CountsReader + ?Sized>(spec: &DomainSpec, evidence: &[Evidence], reader: &mut R) {
    let alpha0 = spec.pseudocount;
    let mut counts = vec![alpha0; spec.n_actions()];
    for evidence in evidence {
        match evidence {
            Some(evidence) => {
                for (count, e) in counts.iter_mut().zip(evidence.iter()) {
                    *count = e + alpha0;
                }
                reader.visit(&counts, true);
            }
            None => {
                counts.fill(alpha0);
                reader.visit(&counts, false);
            }
        }
    }
}

/// Keys encoded as the evidence table stores them, one after another in
/// one buffer (not an allocation per key).
struct Encoded {
    bytes: Vec<u8>,
    ends: Vec<usize>,
}

impl Encoded {
    fn new<'k>(keys: impl ExactSizeIterator<Item = &'k [i64]>) -> Encoded {
        let mut encoded = Encoded {
            bytes: Vec::new(),
            ends: Vec::with_capacity(keys.len()),
        };
        for key in keys {
            // A key too long to be stored encodes as nothing, which matches
            // no row.
            codec::push_key(&mut encoded.bytes, key);
            encoded.ends.push(encoded.bytes.len());
        }
        encoded
    }

    fn get(&self, i: usize) -> &[u8] {
        let start = i.checked_sub(1).map_or(0, |i| self.ends[i]);
        &self.bytes[start..self.ends[i]]
    }

    fn all(&self) -> Vec<&[u8]> {
        (0..self.ends.len()).map(|i| self.get(i)).collect()
    }

    /// The keys of `which`, in that order.
    fn only(&self, which: &[usize]) -> Encoded {
        let mut only = Encoded {
            bytes: Vec::new(),
            ends: Vec::with_capacity(which.len()),
        };
        for &i in which {
            only.bytes.extend_from_slice(self.get(i));
            only.ends.push(only.bytes.len());
        }
        only
    }
}

/// What one statement found: the domain's identity at its version, and per
/// key asked for that holds evidence, packed (see [`fetch`]).
struct Fetched {
    at: At,
    found: Option<Vec<u8>>,
}

impl PgStore {
    /// The counts at `keys` at the domain's current version, visited by
    /// `reader` once it accepted the domain's definition (the version is
    /// returned): one statement on the store's
    /// runtime when this replica remembers the domain (as it does after any
    /// read or write of it). A remembered definition is confirmed by the
    /// domain id the statement returns; a refusal by it stands only once the
    /// domain is read again and found unchanged, so that a domain not found
    /// (or created again) is answered as such.
    pub(super) async fn read_into<R: CountsReader + ?Sized>(
        &self,
        name: &DomainName,
        keys: ReadKeys<'_>,
        reader: &mut R,
    ) -> Checked<u64> {
        let mut definition = self.remembered(name).map(|known| (known, false));
        for _ in 0..READ_ATTEMPTS {
            let ((id, spec), current) = match definition.take() {
                Some(definition) => definition,
                None => (self.definition(name).await?, true),
            };
            if let Err(refused) = reader.check(&spec) {
                if current {
                    return Ok(Err(refused));
                }
                let now = self.definition(name).await?;
                if now.0 == id {
                    return Ok(Err(refused));
                }
                definition = Some((now, true));
                continue;
            }
            let evidence = self.evidence(name, keys, id, spec.n_actions()).await?;
            if let Some((version, evidence)) = evidence {
                visit(&spec, &evidence, reader);
                return Ok(Ok(version));
            }
        }
        Err(StoreError::Unavailable(format!(
            "domain {name} was created again during each of {READ_ATTEMPTS} attempts to read it"
        )))
    }

    /// The version and the evidence at `keys` of the domain whose id is
    /// `id` (None when the name is now another domain's): what the cache
    /// holds at that version, the rest from the database; with every key
    /// held, the statement reads the version alone.
    async fn evidence(
        &self,
        name: &DomainName,
        keys: ReadKeys<'_>,
        id: i64,
        n_actions: usize,
    ) -> Result<Option<(u64, Vec<Evidence>)>, StoreError> {
        let encoded = Encoded::new(keys.iter());
        let (held_at, mut entries) = self.cache.lookup(name.as_str(), &encoded.all());
        let mut missing: Vec<usize> = (0..keys.len()).filter(|&i| entries[i].is_none()).collect();
        let mut fetched = self.fetch(name, encoded.only(&missing)).await?;
        if fetched.at.0 == id && held_at != Some(fetched.at) && missing.len() < keys.len() {
            // The version moved since the entries were read: none may be used.
            missing = (0..keys.len()).collect();
            fetched = self.fetch(name, encoded.only(&missing)).await?;
        }
        if fetched.at.0 != id {
            return Ok(None);
        }
        let mut evidence = vec![None; missing.len()];
        unpack(
            fetched.found.as_deref().unwrap_or_default(),
            n_actions,
            &mut evidence,
        )?;
        self.cache.count(keys.len() - missing.len(), missing.len());
        self.cache.store(
            name.as_str(),
            fetched.at,
            missing
                .iter()
                .zip(&evidence)
                .map(|(&i, evidence)| (encoded.get(i).to_vec(), evidence.clone())),
        );
        for (i, evidence) in missing.into_iter().zip(evidence) {
            entries[i] = Some(evidence);
        }
        // Every entry the cache lacked was fetched.
        Ok(Some((
            fetched.at.1,
            entries.into_iter().map(Option::flatten).collect(),
        )))
    }

    /// One statement: the domain's id and version, with the evidence at
    /// `keys` packed by the server into one value (per key holding evidence,
    /// its ordinal then its counts as `array_send` writes them); with no
    /// keys, the id and version alone, binding nothing but the name.
    async fn fetch(&self, name: &DomainName, keys: Encoded) -> Result<Fetched, StoreError> {
        let owned = name.clone();
        let fetched = self.spawned(|pool| async move {
            let row = match keys.ends.is_empty() {
                true => {
                    sqlx::query("SELECT id, version, NULL::bytea AS found FROM domains WHERE name = $1")
                        .bind(owned.as_str())
                        .fetch_optional(&pool)
                        .await?
                }
                false => {
                    let slices = keys.all();
                    sqlx::query(
                        "SELECT d.id, d.version, \
                         (SELECT string_agg(int4send(k.i::int4) || array_send(e.counts), ''::bytea) \
                          FROM unnest($2::bytea[]) WITH ORDINALITY AS k(key, i) \
                          JOIN evidence e ON e.domain_id = d.id AND e.key = k.key) AS found \
                         FROM domains d WHERE d.name = $1",
                    )
                    .bind(owned.as_str())
                    .bind(&slices)
                    .fetch_optional(&pool)
                    .await?
                }
            };
            let Some(row) = row else {
                return Err(not_found(&owned));
            };
            Ok(Fetched {
                at: (row.try_get("id")?, unsigned(&row, "version")?),
                found: row.try_get("found")?,
            })
        })
        .await;
        if let Err(StoreError::DomainNotFound(_)) = fetched {
            self.forget(name);
        }
        fetched
    }
}

/// Reads [`PgStore::fetch`]'s packed value into `evidence`, by ordinal
/// (from 1).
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
