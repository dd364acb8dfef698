//! Conversions between the generated `actionpriors.v1` types and the model,
//! one module per service. Everything a client sends is validated here, each
//! error naming the request field at fault; this module keeps what several
//! services share: keys and timestamps.

pub mod domains;
mod learning;
pub mod priors;
pub mod read_keys;
pub mod runs;
pub mod sessions;
pub mod submissions;

use super::proto;
use crate::engine::prior::Key;
use crate::service::model::{DomainSpec, ValidationError};
use crate::service::store::KeyRows;

/// A key checked against its domain; a missing key is an empty one.
pub fn key(
    field: &str,
    key: Option<proto::Key>,
    spec: &DomainSpec,
) -> Result<Key, ValidationError> {
    let key = unchecked_key(key);
    spec.check_key(field, key.values())?;
    Ok(key)
}

/// A key before its domain checks it; a missing key is an empty one.
pub fn unchecked_key(key: Option<proto::Key>) -> Key {
    Key(key.unwrap_or_default().values)
}

/// Checks a key against its domain, `field` naming it in an error
/// (formatted only then: a bulk request checks thousands).
pub(super) fn check_key(
    key: &[i64],
    spec: &DomainSpec,
    field: impl FnOnce() -> String,
) -> Result<(), ValidationError> {
    spec.check_key("", key).map_err(|error| ValidationError {
        field: field(),
        ..error
    })
}

/// A `packed_keys` column of `key_width` little-endian int64 per key, sent
/// in place of the list field `listed` (its name and how many it lists,
/// which must be none): its rows.
pub(super) fn key_column(
    listed: (&str, usize),
    key_width: u32,
    packed_keys: &[u8],
) -> Result<KeyRows, ValidationError> {
    if listed.1 != 0 {
        return Err(ValidationError::new(
            listed.0,
            format!("give {} or packed_keys, not both", listed.0),
        ));
    }
    let width = key_width as usize;
    if width == 0 {
        return Err(ValidationError::new(
            "key_width",
            "must be given with packed_keys",
        ));
    }
    let n = packed_keys.len() / (8 * width);
    let values = column::<8>("packed_keys", packed_keys, width, Some(n))?;
    let values = values.iter().map(|v| i64::from_le_bytes(*v)).collect();
    Ok(KeyRows::new(values, width).expect("the column holds whole rows"))
}

/// A little-endian column of `SIZE`-byte values (a numpy array's bytes),
/// `per_row` of them per row; its length sets the row count when `rows` is
/// None. `field` names it in errors.
pub(super) fn column<const SIZE: usize>(
    field: &str,
    bytes: &[u8],
    per_row: usize,
    rows: Option<usize>,
) -> Result<Vec<[u8; SIZE]>, ValidationError> {
    check_column::<SIZE>(field, bytes, per_row, rows)?;
    Ok(bytes.chunks_exact(SIZE).map(le_bytes).collect())
}

/// The checks of [`column`] alone, for a caller that reads the bytes in
/// place: the number of values.
pub(super) fn check_column<const SIZE: usize>(
    field: &str,
    bytes: &[u8],
    per_row: usize,
    rows: Option<usize>,
) -> Result<usize, ValidationError> {
    let error = |expected: String| {
        ValidationError::new(
            field,
            format!("holds {} bytes, expected {expected}", bytes.len()),
        )
    };
    if bytes.len() % SIZE != 0 {
        return Err(error(format!("a multiple of {SIZE}")));
    }
    let values = bytes.len() / SIZE;
    if let Some(n) = rows {
        if values != n * per_row {
            return Err(error(format!(
                "{} ({n} rows of {per_row} values of {SIZE} bytes)",
                n * per_row * SIZE
            )));
        }
    }
    Ok(values)
}

/// One value's bytes of a column checked by [`check_column`] (a chunk of
/// `SIZE` bytes).
pub(super) fn le_bytes<const SIZE: usize>(chunk: &[u8]) -> [u8; SIZE] {
    let mut value = [0; SIZE];
    value.copy_from_slice(chunk);
    value
}

/// Appends `values` to a little-endian float64 column.
pub(super) fn push_f64s(column: &mut Vec<u8>, values: &[f64]) {
    push_le(column, values, f64::to_le_bytes);
}

/// Appends `values` to a little-endian int64 column.
pub(super) fn push_i64s(column: &mut Vec<u8>, values: &[i64]) {
    push_le(column, values, i64::to_le_bytes);
}

/// Appends `values` as `bytes` encodes each, reserving once (an iterator
/// of bytes would check the capacity per byte).
fn push_le<T: Copy, const SIZE: usize>(
    column: &mut Vec<u8>,
    values: &[T],
    bytes: fn(T) -> [u8; SIZE],
) {
    column.reserve(SIZE * values.len());
    for &value in values {
        column.extend_from_slice(&bytes(value));
    }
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
