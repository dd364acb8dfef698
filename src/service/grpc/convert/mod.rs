//! Conversions between the generated `actionpriors.v1` types and the model,
//! one module per service. Everything a client sends is validated here, each
//! error naming the request field at fault; this module keeps what several
//! services share: keys and timestamps.

pub mod domains;
mod learning;
pub mod priors;
pub mod runs;
pub mod sessions;

use super::proto;
use crate::engine::prior::Key;
use crate::service::model::{DomainSpec, ValidationError};

/// A key checked against its domain; a missing key is an empty one.
pub fn key(
    field: &str,
    key: Option<proto::Key>,
    spec: &DomainSpec,
) -> Result<Key, ValidationError> {
    let key = Key(key.unwrap_or_default().values);
    spec.check_key(field, &key)?;
    Ok(key)
}

/// GetPriors' keys, each checked against the domain.
pub fn keys(keys: Vec<proto::Key>, spec: &DomainSpec) -> Result<Vec<Key>, ValidationError> {
    keys.into_iter()
        .enumerate()
        .map(|(i, k)| key(&format!("keys[{i}]"), Some(k), spec))
        .collect()
}

/// Milliseconds since the Unix epoch as a Timestamp.
pub(super) fn timestamp(ms: u64) -> prost_types::Timestamp {
    let millis = i64::try_from(ms).unwrap_or(i64::MAX);
    prost_types::Timestamp {
        seconds: millis / 1000,
        nanos: (millis % 1000) as i32 * 1_000_000,
    }
}

/// A Timestamp as milliseconds since the Unix epoch (0 before it).
pub(super) fn timestamp_ms(timestamp: prost_types::Timestamp) -> u64 {
    let millis = i128::from(timestamp.seconds) * 1000 + i128::from(timestamp.nanos / 1_000_000);
    u64::try_from(millis.max(0)).unwrap_or(u64::MAX)
}
