//! GetPriors' keys: decoded from the request before its domain is known,
//! checked against the domain's definition once the store has it.

use super::{check_key, key_column, push_i64s};
use crate::engine::prior::Key;
use crate::service::grpc::proto;
use crate::service::model::{DomainSpec, ValidationError};
use crate::service::store::KeyRows;

/// How many keys a GetPriors request names, before they are decoded (for
/// the limit on keys per request).
pub fn key_count(request: &proto::GetPriorsRequest) -> usize {
    match request.key_width {
        0 => request.keys.len(),
        width => request.packed_keys.len() / (8 * width as usize),
    }
}

/// GetPriors' keys for an answer per key, from `keys` or the `packed_keys`
/// column, decoded but not yet checked: [`RequestedKeys::check`] checks
/// them once the domain's definition is known (so that an unknown domain
/// is reported as such, whatever is wrong with the keys).
pub fn requested_keys(request: &mut proto::GetPriorsRequest) -> RequestedKeys {
    if sends_key_list(request) {
        return listed_keys(request);
    }
    match packed_key_rows(request) {
        Ok(rows) => RequestedKeys {
            keys: rows.iter().map(Key::from).collect(),
            field: "packed_keys",
            refused: None,
        },
        Err(refused) => RequestedKeys::refused(refused),
    }
}

/// A GetPriors request's keys, one by one, and what checks them.
#[derive(Debug)]
pub struct RequestedKeys {
    pub keys: Vec<Key>,
    /// The field that named them, for an error about one.
    field: &'static str,
    /// Why the request's keys cannot be read, once its domain is found.
    refused: Option<ValidationError>,
}

impl RequestedKeys {
    fn refused(refused: ValidationError) -> Self {
        RequestedKeys {
            keys: Vec::new(),
            field: "keys",
            refused: Some(refused),
        }
    }

    /// Each key checked against the domain, in order.
    pub fn check(&self, spec: &DomainSpec) -> Result<(), ValidationError> {
        if let Some(refused) = &self.refused {
            return Err(refused.clone());
        }
        for (i, key) in self.keys.iter().enumerate() {
            check_key(key.values(), spec, || format!("{}[{i}]", self.field))?;
        }
        Ok(())
    }
}

/// GetPriors' keys for a packed answer, decoded but not yet checked (as
/// [`requested_keys`]), and the column of their bytes to send back.
pub fn requested_key_rows(request: &mut proto::GetPriorsRequest) -> (RequestedRows, Vec<u8>) {
    if sends_key_list(request) {
        let listed = listed_keys(request);
        let width = listed.keys.first().map_or(0, |k| k.0.len());
        if listed.keys.iter().any(|k| k.0.len() != width) {
            let rows = RequestedRows {
                rows: KeyRows::default(),
                check: RowsCheck::Mixed(listed),
            };
            return (rows, Vec::new());
        }
        let first = listed.keys.first().cloned();
        let values: Vec<i64> = listed.keys.into_iter().flat_map(|k| k.0).collect();
        let mut column = Vec::with_capacity(8 * values.len());
        push_i64s(&mut column, &values);
        let rows = RequestedRows {
            rows: KeyRows::new(values, width).expect("keys of one width are whole rows"),
            check: RowsCheck::First(first, "keys[0]"),
        };
        return (rows, column);
    }
    match packed_key_rows(request) {
        Ok(rows) => {
            let first = rows.iter().next().map(Key::from);
            let rows = RequestedRows {
                rows,
                check: RowsCheck::First(first, "packed_keys[0]"),
            };
            (rows, std::mem::take(&mut request.packed_keys))
        }
        Err(refused) => {
            let rows = RequestedRows {
                rows: KeyRows::default(),
                check: RowsCheck::Refused(refused),
            };
            (rows, Vec::new())
        }
    }
}

/// A GetPriors request's keys as rows of one width, and what checks them.
#[derive(Debug)]
pub struct RequestedRows {
    pub rows: KeyRows,
    check: RowsCheck,
}

#[derive(Debug)]
enum RowsCheck {
    /// Every key has the same width, so the first (if any), named so,
    /// stands for all (an empty one too, which holds no values).
    First(Option<Key>, &'static str),
    /// Listed keys of more than one width: each is checked, then refused.
    Mixed(RequestedKeys),
    /// Why the request's keys cannot be read, once its domain is found.
    Refused(ValidationError),
}

impl RequestedRows {
    pub fn check(&self, spec: &DomainSpec) -> Result<(), ValidationError> {
        match &self.check {
            RowsCheck::First(Some(first), field) => {
                check_key(first.values(), spec, || (*field).to_owned())
            }
            RowsCheck::First(None, _) => Ok(()),
            RowsCheck::Mixed(keys) => {
                keys.check(spec)?;
                Err(ValidationError::new(
                    "keys",
                    "a packed answer needs keys of one width",
                ))
            }
            RowsCheck::Refused(refused) => Err(refused.clone()),
        }
    }
}

/// Whether the request names its keys one message each (or none at all).
fn sends_key_list(request: &proto::GetPriorsRequest) -> bool {
    request.key_width == 0 && request.packed_keys.is_empty()
}

fn listed_keys(request: &mut proto::GetPriorsRequest) -> RequestedKeys {
    let keys = std::mem::take(&mut request.keys).into_iter();
    RequestedKeys {
        keys: keys.map(|k| Key(k.values)).collect(),
        field: "keys",
        refused: None,
    }
}

/// The `packed_keys` column as rows of `key_width` values.
fn packed_key_rows(request: &proto::GetPriorsRequest) -> Result<KeyRows, ValidationError> {
    key_column(
        ("keys", request.keys.len()),
        request.key_width,
        &request.packed_keys,
    )
}
