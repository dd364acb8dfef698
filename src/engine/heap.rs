//! What collections hold on the heap, estimated from their capacities: for
//! limits that count memory (a session's), where a count of entries would
//! let wide rows or long keys through.

use std::collections::HashMap;
use std::mem::size_of;

/// A hash table's slots (hashbrown's: one entry and one control byte each,
/// a bucket count 8/7 of the capacity) plus one group of control bytes.
pub fn map_bytes<K, V, S>(map: &HashMap<K, V, S>) -> usize {
    const GROUP: usize = 16;
    if map.capacity() == 0 {
        return 0;
    }
    map.capacity() * 8 / 7 * (size_of::<(K, V)>() + 1) + GROUP
}

/// A vector's buffer, its elements' own heap left out.
pub fn vec_bytes<T>(vec: &Vec<T>) -> usize {
    vec.capacity() * size_of::<T>()
}

/// What the allocator spends beside each allocation's bytes (glibc's
/// malloc: a size word, rounded to 16): counted for the allocations made
/// per entry, such as a key's values.
pub const ALLOCATION_OVERHEAD: usize = 16;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_map_holds_nothing_and_a_filled_one_at_least_its_entries() {
        let mut map: HashMap<u64, u64> = HashMap::new();
        assert_eq!(map_bytes(&map), 0);
        map.extend((0..100).map(|i| (i, i)));
        assert!(map_bytes(&map) >= 100 * 16, "{}", map_bytes(&map));
    }

    #[test]
    fn a_vector_holds_its_capacity() {
        let vec: Vec<f64> = Vec::with_capacity(10);
        assert_eq!(vec_bytes(&vec), 80);
    }
}
