//! The plain read the tests compare stores by: every key taken as it is.

use action_priors::engine::prior::Key;
use action_priors::service::model::{DomainName, DomainSpec, KeyCounts, ValidationError};
use action_priors::service::store::{CountsReader, PriorStore, ReadKeys, StoreError};

/// Collects each key's counts, refusing nothing.
struct Collect<'k> {
    keys: std::slice::Iter<'k, Key>,
    counts: Vec<KeyCounts>,
}

impl CountsReader for Collect<'_> {
    fn check(&mut self, _: &DomainSpec) -> Result<(), ValidationError> {
        Ok(())
    }

    fn visit(&mut self, counts: &[f64], observed: bool) {
        let key = self.keys.next().expect("a count per key asked for");
        self.counts.push(KeyCounts {
            key: key.clone(),
            counts: counts.to_vec(),
            observed,
        });
    }
}

/// The counts at each key (in order), read at one domain version.
pub fn get_counts<S: PriorStore + ?Sized>(
    store: &S,
    domain: &DomainName,
    keys: &[Key],
) -> Result<(u64, Vec<KeyCounts>), StoreError> {
    let mut collect = Collect {
        keys: keys.iter(),
        counts: Vec::with_capacity(keys.len()),
    };
    let version = store
        .read_counts(domain, ReadKeys::Listed(keys), &mut collect)?
        .expect("a reader that refuses nothing");
    assert!(collect.keys.next().is_none(), "every key visited");
    Ok((version, collect.counts))
}
