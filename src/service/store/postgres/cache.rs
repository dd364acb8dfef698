//! The replica's cache of evidence, keyed by domain version.
//!
//! Every write of a domain's evidence moves its version in the same
//! transaction, and a domain created again gets a new id, so the evidence
//! at a key is a function of (domain id, version, key): an entry read at
//! the version the database reports now is what the database holds now.
//! A read therefore asks the database for the version (with the keys the
//! cache lacks) and serves the rest from here only at that same version;
//! a moved version discards the domain's entries. Bounded by a number of
//! keys over all domains; when full it starts over.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use foldhash::fast::RandomState as FoldHasher;

/// A domain's identity at one version: ids grow with every creation and
/// versions with every write, so a larger pair is a later state.
pub(super) type At = (i64, u64);

/// A key's evidence: `None` where none is held.
pub(super) type Evidence = Option<Arc<[f64]>>;

pub(super) struct PriorCache {
    capacity: usize,
    inner: Mutex<Inner>,
    hits: AtomicU64,
    misses: AtomicU64,
}

#[derive(Default)]
struct Inner {
    /// Keys held over all domains.
    len: usize,
    domains: HashMap<String, Domain>,
}

struct Domain {
    at: At,
    /// foldhash rather than SipHash: a 10,000-key submission looks up and
    /// stores every key here.
    evidence: HashMap<Vec<u8>, Evidence, FoldHasher>,
}

impl PriorCache {
    /// A cache of at most `capacity` keys; 0 turns it off.
    pub(super) fn new(capacity: usize) -> PriorCache {
        PriorCache {
            capacity,
            inner: Mutex::default(),
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
        }
    }

    /// Counts a read's keys served from the cache and fetched.
    pub(super) fn count(&self, hits: usize, misses: usize) {
        self.hits.fetch_add(hits as u64, Ordering::Relaxed);
        self.misses.fetch_add(misses as u64, Ordering::Relaxed);
    }

    /// Keys served from the cache and fetched, since it was made.
    pub(super) fn counts(&self) -> (u64, u64) {
        (
            self.hits.load(Ordering::Relaxed),
            self.misses.load(Ordering::Relaxed),
        )
    }

    fn inner(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The version the domain's entries were read at, and the entry of each
    /// key (`None` where the cache has none).
    pub(super) fn lookup<K: AsRef<[u8]>>(
        &self,
        domain: &str,
        keys: &[K],
    ) -> (Option<At>, Vec<Option<Evidence>>) {
        let inner = self.inner();
        match inner.domains.get(domain) {
            Some(cached) => (
                Some(cached.at),
                keys.iter()
                    .map(|key| cached.evidence.get(key.as_ref()).cloned())
                    .collect(),
            ),
            None => (None, vec![None; keys.len()]),
        }
    }

    /// Keeps what a read found at `at`, unless the cache already holds a
    /// later state of the domain.
    pub(super) fn store(
        &self,
        domain: &str,
        at: At,
        found: impl ExactSizeIterator<Item = (Vec<u8>, Evidence)>,
    ) {
        if self.capacity == 0 {
            return;
        }
        let mut inner = self.inner();
        let held = inner.domains.get(domain).map(|cached| cached.at);
        if held.is_some_and(|held| held > at) {
            return;
        }
        if held.is_some_and(|held| held < at) {
            forget_domain(&mut inner, domain);
        }
        if inner.len + found.len() > self.capacity {
            inner.domains.clear();
            inner.len = 0;
        }
        let room = self.capacity - inner.len;
        let Inner { len, domains } = &mut *inner;
        let cached = domains.entry(domain.to_owned()).or_insert_with(|| Domain {
            at,
            evidence: HashMap::default(),
        });
        for (key, evidence) in found.take(room) {
            if cached.evidence.insert(key, evidence).is_none() {
                *len += 1;
            }
        }
    }

    /// Drops a domain's entries (it was not found).
    pub(super) fn forget(&self, domain: &str) {
        forget_domain(&mut self.inner(), domain);
    }

    /// Keys held now, over all domains.
    #[cfg(test)]
    fn len(&self) -> usize {
        self.inner().len
    }
}

fn forget_domain(inner: &mut Inner, domain: &str) {
    if let Some(cached) = inner.domains.remove(domain) {
        inner.len -= cached.evidence.len();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(range: std::ops::Range<u8>) -> Vec<Vec<u8>> {
        range.map(|i| vec![i]).collect()
    }

    fn found(range: std::ops::Range<u8>) -> impl ExactSizeIterator<Item = (Vec<u8>, Evidence)> {
        range.map(|i| (vec![i], Some(Arc::from([f64::from(i)]))))
    }

    #[test]
    fn entries_are_served_with_the_version_they_were_read_at() {
        let cache = PriorCache::new(10);
        cache.store("d", (1, 4), found(0..2));
        let (at, entries) = cache.lookup("d", &keys(0..3));
        assert_eq!(at, Some((1, 4)));
        assert_eq!(entries[1], Some(Some(Arc::from([1.0]))));
        assert_eq!(entries[2], None);
    }

    #[test]
    fn a_later_version_replaces_the_domains_entries_and_an_earlier_one_is_ignored() {
        let cache = PriorCache::new(10);
        cache.store("d", (1, 4), found(0..3));
        cache.store("d", (1, 5), found(5..6));
        assert_eq!(cache.lookup("d", &keys(0..1)), (Some((1, 5)), vec![None]));
        assert_eq!(cache.len(), 1);
        cache.store("d", (1, 3), found(0..3));
        assert_eq!(cache.lookup("d", &keys(0..1)), (Some((1, 5)), vec![None]));
        // A domain created again has a larger id, at version 0.
        cache.store("d", (2, 0), found(0..1));
        assert_eq!(cache.lookup("d", &keys(5..6)), (Some((2, 0)), vec![None]));
    }

    #[test]
    fn the_cache_never_holds_more_keys_than_its_capacity() {
        let cache = PriorCache::new(4);
        cache.store("a", (1, 1), found(0..3));
        cache.store("b", (2, 1), found(0..3));
        assert_eq!(cache.len(), 3);
        assert_eq!(cache.lookup("a", &keys(0..1)).0, None);
        cache.store("b", (2, 1), found(3..9));
        assert!(cache.len() <= 4);
        cache.forget("b");
        assert_eq!(cache.len(), 0);
    }

    #[test]
    fn a_cache_of_capacity_zero_holds_nothing() {
        let cache = PriorCache::new(0);
        cache.store("d", (1, 1), found(0..3));
        assert_eq!(cache.lookup("d", &keys(0..1)), (None, vec![None]));
    }
}
