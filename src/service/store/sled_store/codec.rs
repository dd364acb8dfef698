//! Byte encodings of the current layout (`migrations/sled/0003-policy-contribution-records.md`,
//! with the run records of `migrations/sled/0004-run-records.md`).
//!
//! Keys start with a one-byte tag and sort so that one domain's records of a
//! kind form a contiguous prefix range. Integers in keys are big-endian (i64
//! with the sign bit flipped) so that byte order is numeric order; integers and
//! floats in values are little-endian. Every decoder returns
//! [`StoreError::Corrupt`] instead of panicking on bad bytes.

use crate::engine::prior::{Key, KeyKind, MAX_KEY_LEN};
use crate::service::model::{
    DomainName, DomainRecord, DomainSpec, PolicyInfo, PolicySubmission, RunRecord, SubmitOutcome,
};
use crate::service::store::StoreError;

/// The layout version, a u32 little-endian value.
pub(crate) const META_LAYOUT: &[u8] = b"\x00layout_version";

/// `D` name: the domain record.
pub(crate) const DOMAIN: u8 = b'D';
/// `P` domain seq: a policy record.
pub(crate) const POLICY: u8 = b'P';
/// `I` domain policy-id: the policy's seq.
pub(crate) const POLICY_ID: u8 = b'I';
/// `B` domain seq: a counted policy's contributions ([`Contributions`](super::contributions::Contributions)).
pub(crate) const CONTRIBUTIONS: u8 = b'B';

/// `R` run-id: a learning run's record, JSON ([`encode_run`]).
pub(crate) const RUN: u8 = b'R';

/// Every tag holding per-domain data behind a [`domain_prefix`].
pub(crate) const DOMAIN_DATA_TAGS: [u8; 3] = [POLICY, POLICY_ID, CONTRIBUTIONS];

pub(crate) fn corrupt(what: &str, problem: impl std::fmt::Display) -> StoreError {
    StoreError::Corrupt(format!("{what}: {problem}"))
}

/// `D` followed by the bare name: domains list in name order.
pub(crate) fn domain_key(name: &DomainName) -> Vec<u8> {
    let mut key = Vec::with_capacity(1 + name.as_str().len());
    key.push(DOMAIN);
    key.extend_from_slice(name.as_str().as_bytes());
    key
}

/// `R` followed by the bare run id.
pub(crate) fn run_key(id: &str) -> Vec<u8> {
    let mut key = Vec::with_capacity(1 + id.len());
    key.push(RUN);
    key.extend_from_slice(id.as_bytes());
    key
}

/// A run record as JSON (floats in shortest round-trip form).
pub(crate) fn encode_run(record: &RunRecord) -> Result<Vec<u8>, StoreError> {
    serde_json::to_vec(record).map_err(|e| corrupt("run record", e))
}

pub(crate) fn decode_run(bytes: &[u8]) -> Result<RunRecord, StoreError> {
    serde_json::from_slice(bytes).map_err(|e| corrupt("run record", e))
}

/// The domain name from a `D` key.
pub(crate) fn domain_name_of(key: &[u8]) -> Result<DomainName, StoreError> {
    let name = key
        .get(1..)
        .and_then(|bytes| std::str::from_utf8(bytes).ok())
        .ok_or_else(|| corrupt("domain key", "not a UTF-8 name"))?;
    DomainName::parse("domain key", name).map_err(|e| corrupt("domain key", e))
}

/// `tag`, the name's length as one byte, the name: no name is a prefix of
/// another's range. Names are at most 64 bytes (validated by `DomainName`).
pub(crate) fn domain_prefix(tag: u8, name: &DomainName) -> Vec<u8> {
    let name = name.as_str().as_bytes();
    // Room for a short key and a seq, which callers usually append.
    let mut prefix = Vec::with_capacity(2 + name.len() + 48);
    prefix.push(tag);
    prefix.push(name.len() as u8);
    prefix.extend_from_slice(name);
    prefix
}

/// Appends a key: its length as one byte, then each value big-endian with the
/// sign bit flipped. Returns false (appending nothing) for a key too long to
/// be stored, which therefore cannot be present.
pub(crate) fn push_key(buf: &mut Vec<u8>, key: &[i64]) -> bool {
    let Ok(len) = u8::try_from(key.len()) else {
        return false;
    };
    buf.push(len);
    for &value in key {
        buf.extend_from_slice(&((value as u64) ^ (1 << 63)).to_be_bytes());
    }
    true
}

/// Splits one encoded key from the front of `bytes`: the key, the rest.
pub(crate) fn split_key(bytes: &[u8]) -> Result<(&[u8], &[u8]), StoreError> {
    let len = *bytes
        .first()
        .ok_or_else(|| corrupt("key", "missing length"))?;
    let size = 1 + usize::from(len) * 8;
    if bytes.len() < size {
        return Err(corrupt("key", "truncated"));
    }
    Ok(bytes.split_at(size))
}

/// Decodes a key that must fill `bytes` exactly into `values` (cleared
/// first), so that a caller can reuse one buffer for many keys.
pub(crate) fn decode_key_into(bytes: &[u8], values: &mut Vec<i64>) -> Result<(), StoreError> {
    match split_key(bytes)? {
        (key, []) => {
            values.clear();
            values.extend(key[1..].chunks_exact(8).map(|chunk| {
                let bits = u64::from_be_bytes(chunk.try_into().expect("chunks of 8"));
                (bits ^ (1 << 63)) as i64
            }));
            Ok(())
        }
        _ => Err(corrupt("key", "trailing bytes")),
    }
}

/// Decodes a key that must fill `bytes` exactly.
pub(crate) fn whole_key(bytes: &[u8]) -> Result<Key, StoreError> {
    let mut values = Vec::new();
    decode_key_into(bytes, &mut values)?;
    Ok(Key(values))
}

/// The key of a domain's record `tag` for one seq (`P`, `B`).
pub(crate) fn seq_key(tag: u8, name: &DomainName, seq: u64) -> Vec<u8> {
    let mut key = domain_prefix(tag, name);
    key.extend_from_slice(&seq.to_be_bytes());
    key
}

/// The seq that ends a `P` or `B` key (and a v2 `C` key).
pub(crate) fn seq_suffix(key: &[u8]) -> Result<u64, StoreError> {
    key.len()
        .checked_sub(8)
        .and_then(|start| key[start..].try_into().ok())
        .map(u64::from_be_bytes)
        .ok_or_else(|| corrupt("record key", "no seq"))
}

/// Reads little-endian fields from a value, failing on truncation.
pub(crate) struct Reader<'a> {
    bytes: &'a [u8],
    what: &'static str,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(bytes: &'a [u8], what: &'static str) -> Self {
        Reader { bytes, what }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], StoreError> {
        if self.bytes.len() < n {
            return Err(corrupt(self.what, "truncated"));
        }
        let (head, tail) = self.bytes.split_at(n);
        self.bytes = tail;
        Ok(head)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], StoreError> {
        Ok(self.take(N)?.try_into().expect("took N bytes"))
    }

    pub(crate) fn u8(&mut self) -> Result<u8, StoreError> {
        Ok(self.array::<1>()?[0])
    }

    pub(crate) fn u32(&mut self) -> Result<u32, StoreError> {
        self.array().map(u32::from_le_bytes)
    }

    pub(crate) fn u64(&mut self) -> Result<u64, StoreError> {
        self.array().map(u64::from_le_bytes)
    }

    pub(crate) fn f64(&mut self) -> Result<f64, StoreError> {
        self.array().map(f64::from_le_bytes)
    }

    /// A u32 length, then that many bytes of UTF-8.
    pub(crate) fn string(&mut self) -> Result<String, StoreError> {
        let len = self.u32()? as usize;
        let bytes = self.take(len)?;
        String::from_utf8(bytes.to_vec()).map_err(|e| corrupt(self.what, e))
    }

    pub(crate) fn strings(&mut self) -> Result<Vec<String>, StoreError> {
        let count = self.u32()?;
        (0..count).map(|_| self.string()).collect()
    }

    /// Whatever remains.
    pub(crate) fn rest_bytes(&mut self) -> &'a [u8] {
        std::mem::take(&mut self.bytes)
    }

    /// Whatever remains, as UTF-8.
    pub(crate) fn rest_string(&mut self) -> Result<String, StoreError> {
        let bytes = std::mem::take(&mut self.bytes);
        String::from_utf8(bytes.to_vec()).map_err(|e| corrupt(self.what, e))
    }

    pub(crate) fn finish(self) -> Result<(), StoreError> {
        if self.bytes.is_empty() {
            Ok(())
        } else {
            Err(corrupt(self.what, "trailing bytes"))
        }
    }
}

fn push_string(buf: &mut Vec<u8>, s: &str) {
    buf.extend_from_slice(&(s.len() as u32).to_le_bytes());
    buf.extend_from_slice(s.as_bytes());
}

fn push_strings(buf: &mut Vec<u8>, strings: &[String]) {
    buf.extend_from_slice(&(strings.len() as u32).to_le_bytes());
    for s in strings {
        push_string(buf, s);
    }
}

/// A v5 domain record: the v2 record ([`encode_domain_v2`]), then the key
/// width (u8, 0 while not fixed).
pub(crate) fn encode_domain(record: &DomainRecord) -> Vec<u8> {
    let mut buf = encode_domain_v2(record);
    // At most MAX_KEY_LEN (64), checked when the width was fixed.
    buf.push(record.spec.key_width.map_or(0, |width| width as u8));
    buf
}

/// A v2 domain record (layouts 2 to 4): version, policy_count, key_count
/// (u64), pseudocount (f64), key kind (u8: 0 state, 1 observation), then the
/// strings name, actions, feature names, key scheme, description.
pub(crate) fn encode_domain_v2(record: &DomainRecord) -> Vec<u8> {
    let spec = &record.spec;
    let mut buf = Vec::with_capacity(64 + spec.actions.len() * 16);
    buf.extend_from_slice(&record.version.to_le_bytes());
    buf.extend_from_slice(&record.policy_count.to_le_bytes());
    buf.extend_from_slice(&record.key_count.to_le_bytes());
    buf.extend_from_slice(&spec.pseudocount.to_le_bytes());
    buf.push(match spec.key_kind {
        KeyKind::State => 0,
        KeyKind::Observation => 1,
    });
    push_string(&mut buf, spec.name.as_str());
    push_strings(&mut buf, &spec.actions);
    push_strings(&mut buf, &spec.feature_names);
    push_string(&mut buf, &spec.key_scheme);
    push_string(&mut buf, &spec.description);
    buf
}

pub(crate) fn decode_domain(bytes: &[u8]) -> Result<DomainRecord, StoreError> {
    const WHAT: &str = "domain record";
    let mut r = Reader::new(bytes, WHAT);
    let version = r.u64()?;
    let policy_count = r.u64()?;
    let key_count = r.u64()?;
    let pseudocount = r.f64()?;
    let key_kind = match r.u8()? {
        0 => KeyKind::State,
        1 => KeyKind::Observation,
        other => return Err(corrupt(WHAT, format!("unknown key kind {other}"))),
    };
    let name = DomainName::parse("domain.name", &r.string()?).map_err(|e| corrupt(WHAT, e))?;
    let actions = r.strings()?;
    let feature_names = r.strings()?;
    let key_scheme = r.string()?;
    let description = r.string()?;
    let key_width = match r.u8()? {
        0 => None,
        width if usize::from(width) <= MAX_KEY_LEN => Some(usize::from(width)),
        width => return Err(corrupt(WHAT, format!("key width {width}"))),
    };
    r.finish()?;
    let spec = DomainSpec {
        key_width: DomainSpec::stored_key_width(key_width, &feature_names),
        name,
        actions,
        key_kind,
        feature_names,
        pseudocount,
        key_scheme,
        description,
    };
    check_spec(&spec, WHAT)?;
    Ok(DomainRecord {
        spec,
        version,
        policy_count,
        key_count,
    })
}

/// What the store relies on to index safely: an action count that fits the
/// one-byte action numbers of contributions, and a usable pseudocount.
pub(crate) fn check_spec(spec: &DomainSpec, what: &str) -> Result<(), StoreError> {
    if spec.actions.is_empty() || spec.actions.len() > crate::service::model::MAX_ACTIONS {
        return Err(corrupt(what, format!("{} actions", spec.actions.len())));
    }
    if !(spec.pseudocount.is_finite() && spec.pseudocount > 0.0) {
        return Err(corrupt(what, format!("pseudocount {}", spec.pseudocount)));
    }
    Ok(())
}

/// Milliseconds since the Unix epoch, as policy records keep their time.
pub(crate) fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// A stored policy; its seq is the domain version its submission produced.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct PolicyRecord {
    pub seq: u64,
    pub policy_id: String,
    pub weight: f64,
    pub label: String,
    pub fingerprint: [u8; 32],
    pub entry_count: u64,
    pub submitted_at_ms: u64,
    pub retracted: bool,
}

impl PolicyRecord {
    /// The record of `policy`, counted now as the domain's version `seq`.
    pub(crate) fn submitted(seq: u64, policy: &PolicySubmission) -> Self {
        PolicyRecord {
            seq,
            entry_count: policy.entries.len() as u64,
            policy_id: policy.policy_id.clone(),
            weight: policy.weight,
            label: policy.label.clone(),
            fingerprint: policy.fingerprint,
            submitted_at_ms: now_ms(),
            retracted: false,
        }
    }

    /// fingerprint (32 bytes), weight (f64), entry_count, submitted_at_ms
    /// (u64), retracted (u8 0/1), policy id (u32 length + UTF-8), label (the
    /// rest, UTF-8). The seq lives in the key.
    pub(crate) fn encode(&self) -> Vec<u8> {
        let mut buf = Vec::with_capacity(70 + self.policy_id.len() + self.label.len());
        buf.extend_from_slice(&self.fingerprint);
        buf.extend_from_slice(&self.weight.to_le_bytes());
        buf.extend_from_slice(&self.entry_count.to_le_bytes());
        buf.extend_from_slice(&self.submitted_at_ms.to_le_bytes());
        buf.push(u8::from(self.retracted));
        push_string(&mut buf, &self.policy_id);
        buf.extend_from_slice(self.label.as_bytes());
        buf
    }

    pub(crate) fn decode(seq: u64, bytes: &[u8]) -> Result<Self, StoreError> {
        const WHAT: &str = "policy record";
        let mut r = Reader::new(bytes, WHAT);
        let fingerprint = r.array()?;
        let weight = r.f64()?;
        let entry_count = r.u64()?;
        let submitted_at_ms = r.u64()?;
        let retracted = match r.u8()? {
            0 => false,
            1 => true,
            other => return Err(corrupt(WHAT, format!("retracted flag {other}"))),
        };
        let policy_id = r.string()?;
        let label = r.rest_string()?;
        Ok(PolicyRecord {
            seq,
            policy_id,
            weight,
            label,
            fingerprint,
            entry_count,
            submitted_at_ms,
            retracted,
        })
    }

    /// The answer to `policy` submitted again with this record's id: the
    /// first outcome, marked duplicate, if it is the same policy.
    pub(crate) fn resubmitted(
        &self,
        policy: PolicySubmission,
    ) -> Result<SubmitOutcome, StoreError> {
        if self.retracted {
            Err(StoreError::PolicyRetracted {
                domain: policy.domain.to_string(),
                policy_id: policy.policy_id,
            })
        } else if !policy.matches(&self.fingerprint) {
            Err(StoreError::PolicyConflict {
                domain: policy.domain.to_string(),
                policy_id: policy.policy_id,
            })
        } else {
            Ok(SubmitOutcome {
                duplicate: true,
                ..self.first_outcome()
            })
        }
    }

    /// What the first submission returned: its seq is the version it made.
    pub(crate) fn first_outcome(&self) -> SubmitOutcome {
        SubmitOutcome {
            domain_version: self.seq,
            entries_applied: self.entry_count,
            duplicate: false,
        }
    }

    pub(crate) fn info(self) -> PolicyInfo {
        PolicyInfo {
            policy_id: self.policy_id,
            weight: self.weight,
            label: self.label,
            entry_count: self.entry_count,
            submitted_at_ms: self.submitted_at_ms,
            retracted: self.retracted,
        }
    }
}

/// A u64 value (the `I` index's seq), little-endian.
pub(crate) fn decode_u64(bytes: &[u8], what: &str) -> Result<u64, StoreError> {
    bytes
        .try_into()
        .map(u64::from_le_bytes)
        .map_err(|_| corrupt(what, format!("{} bytes, expected 8", bytes.len())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::store::sled_store::contributions::{
        Contributions, ContributionsWriter, add_hits,
    };

    #[test]
    fn keys_sort_numerically_and_round_trip() {
        let keys = [
            Key::new([i64::MIN]),
            Key::new([-1]),
            Key::new([0]),
            Key::new([1]),
            Key::new([i64::MAX]),
        ];
        let encoded: Vec<Vec<u8>> = keys
            .iter()
            .map(|k| {
                let mut buf = Vec::new();
                assert!(push_key(&mut buf, k.values()));
                buf
            })
            .collect();
        assert!(encoded.windows(2).all(|w| w[0] < w[1]));
        for (key, bytes) in keys.iter().zip(&encoded) {
            assert_eq!(&whole_key(bytes).unwrap(), key);
        }
    }

    #[test]
    fn contributions_round_trip() {
        let mut writer = ContributionsWriter::new(0.25, 2);
        writer.push(&[-3, 4], &[(0, 2), (3, 1)]);
        writer.push(&[9], &[(1, 1)]);
        let bytes = writer.finish();
        let parsed = Contributions::parse(&bytes).unwrap();
        assert_eq!(parsed.weight, 0.25);
        let entries: Vec<_> = parsed
            .map(|item| {
                let (key, hits) = item.unwrap();
                (whole_key(key).unwrap(), hits.iter().collect::<Vec<_>>())
            })
            .collect();
        assert_eq!(
            entries,
            [
                (Key::new([-3, 4]), vec![(0, 2), (3, 1)]),
                (Key::new([9]), vec![(1, 1)])
            ]
        );
    }

    #[test]
    fn bad_bytes_are_corrupt_not_a_panic() {
        assert!(whole_key(&[3, 0, 0]).is_err());
        assert!(decode_domain(&[1, 2, 3]).is_err());
        assert!(PolicyRecord::decode(1, &[0; 40]).is_err());
        assert!(Contributions::parse(&[0; 7]).is_err());

        let mut writer = ContributionsWriter::new(1.0, 1);
        writer.push(&[1], &[(7, 1)]);
        let bytes = writer.finish();
        // Every truncation is an error, then the iteration ends.
        for len in 9..bytes.len() {
            let mut items = Contributions::parse(&bytes[..len]).unwrap();
            assert!(items.next().unwrap().is_err());
            assert!(items.next().is_none());
        }
        let (_, hits) = Contributions::parse(&bytes)
            .unwrap()
            .next()
            .unwrap()
            .unwrap();
        assert!(add_hits(&mut [0.0; 2], 1.0, hits.iter()).is_err());
    }
}
