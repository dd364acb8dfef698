//! The layout version and the forward migrations (`migrations/sled/`).
//!
//! A store records its layout version under [`META_LAYOUT`]. Opening runs
//! [`STEPS`] from the stored version up to [`LAYOUT_VERSION`]; each step
//! returns its rewrites as one batch, applied together with the version bump
//! so that a crash leaves either the old or the new layout, never a mixture.

use std::collections::BTreeMap;

use serde::Deserialize;
use sled::{Batch, Db};

use super::codec::{self, CONTRIBUTIONS, DOMAIN, META_LAYOUT, POLICY, PolicyRecord, corrupt};
use super::contributions::{ContributionsWriter, Fold};
use super::durable::DurableDb;
use crate::engine::prior::KeyKind;
use crate::service::model::{DomainName, DomainRecord, DomainSpec};
use crate::service::store::StoreError;

/// The layout this build writes.
pub const LAYOUT_VERSION: u32 = 5;

type Step = fn(&Db) -> Result<Batch, StoreError>;

/// `STEPS[v - 1]` turns layout `v` into layout `v + 1`.
const STEPS: [Step; LAYOUT_VERSION as usize - 1] = [v1_to_v2, v2_to_v3, v3_to_v4, v4_to_v5];

/// Record tags of layouts 1 and 2 that layout 3 dropped
/// (`migrations/sled/0001-initial-layout.md`).
mod v2 {
    /// `E` dom key: the evidence at a key.
    pub const EVIDENCE: u8 = b'E';
    /// `C` dom key seq: one policy's contribution at a key.
    pub const CONTRIBUTION: u8 = b'C';
    /// `K` dom seq: the keys a policy contributed to.
    pub const POLICY_KEYS: u8 = b'K';
}

/// Brings the store to [`LAYOUT_VERSION`]: stamps an empty store, migrates an
/// older one, refuses a newer one.
pub(super) fn prepare(db: &DurableDb) -> Result<(), StoreError> {
    let Some(mut version) = stored_version(db)? else {
        if !db.is_empty() {
            return Err(StoreError::Corrupt(
                "the store holds data but no layout version".into(),
            ));
        }
        db.insert(META_LAYOUT, &LAYOUT_VERSION.to_le_bytes())?;
        db.flush()?;
        return Ok(());
    };
    if version > LAYOUT_VERSION {
        return Err(StoreError::UnsupportedLayout {
            found: version,
            supported: LAYOUT_VERSION,
        });
    }
    if version == 0 {
        return Err(corrupt("layout version", "0"));
    }
    while version < LAYOUT_VERSION {
        let mut batch = STEPS[version as usize - 1](db)?;
        version += 1;
        batch.insert(META_LAYOUT, &version.to_le_bytes());
        db.apply_batch(batch)?;
        db.flush()?;
        tracing::info!(layout_version = version, "migrated the store layout");
    }
    Ok(())
}

/// The layout version the store records, if any.
pub(super) fn stored_version(db: &Db) -> Result<Option<u32>, StoreError> {
    db.get(META_LAYOUT)?
        .map(|stored| {
            stored
                .as_ref()
                .try_into()
                .map(u32::from_le_bytes)
                .map_err(|_| corrupt("layout version", format!("{} bytes", stored.len())))
        })
        .transpose()
}

/// A v1 domain record (`migrations/sled/0001-initial-layout.md`): JSON of the
/// definition and the version. Spelled out here rather than reusing
/// `DomainSpec`'s serde form, so that model changes cannot change how old
/// stores read.
#[derive(Deserialize)]
struct V1Domain {
    spec: V1Spec,
    version: u64,
}

#[derive(Deserialize)]
struct V1Spec {
    name: String,
    actions: Vec<String>,
    key_kind: V1KeyKind,
    feature_names: Vec<String>,
    pseudocount: f64,
    key_scheme: String,
    description: String,
}

#[derive(Deserialize)]
enum V1KeyKind {
    State,
    Observation,
}

/// `migrations/sled/0002-binary-domain-records.md`: rewrites each domain record
/// in the binary encoding, with the policy and key counts v1 did not keep
/// (counted from the policy records and the evidence keys).
fn v1_to_v2(db: &Db) -> Result<Batch, StoreError> {
    const WHAT: &str = "v1 domain record";
    let mut batch = Batch::default();
    for item in db.scan_prefix([DOMAIN]) {
        let (key, value) = item?;
        let v1: V1Domain = serde_json::from_slice(&value).map_err(|e| corrupt(WHAT, e))?;
        let name = codec::domain_name_of(&key)?;
        if v1.spec.name != name.as_str() {
            return Err(corrupt(
                WHAT,
                format!("names {name} but holds {}", v1.spec.name),
            ));
        }
        let spec = DomainSpec {
            name: DomainName::parse("domain.name", &v1.spec.name).map_err(|e| corrupt(WHAT, e))?,
            actions: v1.spec.actions,
            key_kind: match v1.spec.key_kind {
                V1KeyKind::State => KeyKind::State,
                V1KeyKind::Observation => KeyKind::Observation,
            },
            feature_names: v1.spec.feature_names,
            pseudocount: v1.spec.pseudocount,
            key_scheme: v1.spec.key_scheme,
            description: v1.spec.description,
            key_width: None,
        };
        codec::check_spec(&spec, WHAT)?;
        let key_count = count(
            db.scan_prefix(codec::domain_prefix(v2::EVIDENCE, &name)),
            |_| Ok(true),
        )?;
        let policy_count = count(
            db.scan_prefix(codec::domain_prefix(POLICY, &name)),
            |(k, v)| Ok(!PolicyRecord::decode(codec::seq_suffix(k)?, v)?.retracted),
        )?;
        let record = DomainRecord {
            spec,
            version: v1.version,
            policy_count,
            key_count,
        };
        batch.insert(key, codec::encode_domain_v2(&record));
    }
    Ok(batch)
}

/// How many records of a scan satisfy `keep`.
fn count(
    scan: sled::Iter,
    keep: impl Fn((&[u8], &[u8])) -> Result<bool, StoreError>,
) -> Result<u64, StoreError> {
    let mut n = 0;
    for item in scan {
        let (key, value) = item?;
        n += u64::from(keep((&key, &value))?);
    }
    Ok(n)
}

/// `migrations/sled/0003-policy-contribution-records.md`: gathers each counted
/// policy's `C` records into one `B` record and drops every `E`, `C` and `K`
/// record; evidence is folded from the `B` records when the store opens.
fn v2_to_v3(db: &Db) -> Result<Batch, StoreError> {
    const WHAT: &str = "v2 contribution";
    let mut batch = Batch::default();
    for item in db.scan_prefix([DOMAIN]) {
        let name = codec::domain_name_of(&item?.0)?;
        let mut counted = BTreeMap::new();
        for item in db.scan_prefix(codec::domain_prefix(POLICY, &name)) {
            let (key, value) = item?;
            let policy = PolicyRecord::decode(codec::seq_suffix(&key)?, &value)?;
            if !policy.retracted {
                let writer = ContributionsWriter::new(policy.weight, 0);
                counted.insert(policy.seq, (policy.weight, writer));
            }
        }
        let prefix = codec::domain_prefix(v2::CONTRIBUTION, &name);
        let mut hits = Vec::new();
        for item in db.scan_prefix(&prefix) {
            let (key, value) = item?;
            let (key_bytes, seq) = codec::split_key(&key[prefix.len()..])?;
            let seq = <[u8; 8]>::try_from(seq)
                .map(u64::from_be_bytes)
                .map_err(|_| corrupt(WHAT, "key has no seq"))?;
            let (weight, writer) = counted
                .get_mut(&seq)
                .ok_or_else(|| corrupt(WHAT, format!("seq {seq} is not a counted policy")))?;
            // The v2 value: weight (f64), then (u8 action, u32 multiplicity)s.
            let (stored_weight, rest) = value
                .split_first_chunk::<8>()
                .filter(|(_, rest)| rest.len() % 5 == 0 && rest.len() / 5 <= 256)
                .ok_or_else(|| corrupt(WHAT, "bad length"))?;
            if f64::from_le_bytes(*stored_weight).to_bits() != weight.to_bits() {
                return Err(corrupt(WHAT, format!("weight differs from policy {seq}'s")));
            }
            hits.clear();
            hits.extend(rest.chunks_exact(5).map(|hit| {
                let multiplicity = u32::from_le_bytes(hit[1..].try_into().expect("4 bytes"));
                (hit[0], multiplicity)
            }));
            writer.push(codec::whole_key(key_bytes)?.values(), &hits);
        }
        for (seq, (_, writer)) in counted {
            batch.insert(codec::seq_key(CONTRIBUTIONS, &name, seq), writer.finish());
        }
    }
    // Store-wide rather than per domain, so that no v2 record survives.
    for tag in [v2::EVIDENCE, v2::CONTRIBUTION, v2::POLICY_KEYS] {
        for key in db.scan_prefix([tag]).keys() {
            batch.remove(key?);
        }
    }
    Ok(batch)
}

/// `migrations/sled/0004-run-records.md`: adds the `R` run records; a v3 store
/// has none, so there is nothing to rewrite.
fn v3_to_v4(_db: &Db) -> Result<Batch, StoreError> {
    Ok(Batch::default())
}

/// Layout 5 (`migrations/sled/0005-domain-key-width.md`): every domain
/// record ends with its key width: that of its evidence's keys when they
/// have one, else 0 (not fixed: keys of several widths were counted before
/// widths were fixed, and it takes any width as it did).
fn v4_to_v5(db: &Db) -> Result<Batch, StoreError> {
    let mut batch = Batch::default();
    for item in db.scan_prefix([DOMAIN]) {
        let (key, value) = item?;
        // A v4 record with a 0 appended is a v5 record of no width.
        let mut bytes = value.to_vec();
        bytes.push(0);
        let mut record = codec::decode_domain(&bytes)?;
        if record.spec.key_width.is_none() {
            let mut fold = Fold::new(record.spec.n_actions());
            for item in db.scan_prefix(codec::domain_prefix(CONTRIBUTIONS, &record.spec.name)) {
                fold.add(&item?.1)?;
            }
            let mut widths = fold.evidence.iter().map(|(key, _)| key.len());
            let first = widths.next();
            if widths.all(|width| Some(width) == first) {
                record.spec.key_width = first;
            } else {
                tracing::warn!(
                    domain = %record.spec.name,
                    "the domain holds keys of several widths: its key width stays unfixed"
                );
            }
        }
        batch.insert(key, codec::encode_domain(&record));
    }
    Ok(batch)
}
