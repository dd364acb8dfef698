//! What collections hold on the heap, estimated from their capacities, now
//! or after they grow: for limits that count memory (a session's), where a
//! count of entries would let wide rows or long keys through.

use std::collections::HashMap;
use std::mem::size_of;

/// What the allocator spends beside each allocation's bytes (glibc's
/// malloc: a size word, rounded to 16): counted for the allocations made
/// per entry, such as a key's values.
pub const ALLOCATION_OVERHEAD: usize = 16;

/// A hash table's slots (hashbrown's: one entry and one control byte per
/// bucket) plus one group of control bytes.
pub fn map_bytes<K, V, S>(map: &HashMap<K, V, S>) -> usize {
    table_bytes::<K, V>(map.capacity())
}

/// `map_bytes` once `count` new keys are inserted one by one.
pub fn map_bytes_after<K, V, S>(map: &HashMap<K, V, S>, count: usize) -> usize {
    let mut capacity = map.capacity();
    // Full, hashbrown grows to the buckets of one more than it held.
    while map.len() + count > capacity {
        capacity = capacity_of(buckets_for(capacity + 1));
    }
    table_bytes::<K, V>(capacity)
}

fn table_bytes<K, V>(capacity: usize) -> usize {
    const GROUP: usize = 16;
    match capacity {
        0 => 0,
        _ => buckets_of(capacity) * (size_of::<(K, V)>() + 1) + GROUP,
    }
}

/// hashbrown's bucket count for a capacity: 7/8 of the buckets are usable,
/// all but one below 8.
fn buckets_for(capacity: usize) -> usize {
    match capacity {
        0..4 => 4,
        4..8 => 8,
        _ => (capacity * 8 / 7).next_power_of_two(),
    }
}

fn capacity_of(buckets: usize) -> usize {
    if buckets < 8 {
        buckets - 1
    } else {
        buckets / 8 * 7
    }
}

fn buckets_of(capacity: usize) -> usize {
    if capacity < 8 {
        capacity + 1
    } else {
        capacity / 7 * 8
    }
}

/// A vector's buffer, its elements' own heap left out.
pub fn vec_bytes<T>(vec: &Vec<T>) -> usize {
    vec.capacity() * size_of::<T>()
}

/// `vec_bytes` once `count` pushes of `per` elements each follow.
pub fn vec_bytes_after<T>(vec: &Vec<T>, per: usize, count: usize) -> usize {
    grown(vec.capacity(), vec.len(), per, count) * size_of::<T>()
}

/// `vec_bytes` once the vector is cleared and `count` elements are pushed.
pub fn vec_bytes_refilled<T>(vec: &Vec<T>, count: usize) -> usize {
    grown(vec.capacity(), 0, 1, count) * size_of::<T>()
}

/// std's amortised growth, push by push: to at least double, and to at
/// least 4 elements.
fn grown(mut capacity: usize, mut len: usize, per: usize, count: usize) -> usize {
    if len + per * count > capacity {
        for _ in 0..count {
            len += per;
            if len > capacity {
                capacity = (2 * capacity).max(len).max(4);
            }
        }
    }
    capacity
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_maps_growth_is_foreseen_key_by_key() {
        let mut map: HashMap<u64, u64> = HashMap::new();
        assert_eq!(map_bytes(&map), 0);
        for key in 0..3_000 {
            let foreseen = map_bytes_after(&map, 1);
            map.insert(key, key);
            assert_eq!(map_bytes(&map), foreseen, "at {key}");
        }
        assert!(map_bytes(&map) >= 3_000 * 17);
    }

    #[test]
    fn a_maps_growth_over_many_keys_is_foreseen_at_once() {
        let mut map: HashMap<u64, u64> = HashMap::new();
        for (start, count) in [(0, 5), (5, 100), (105, 1), (106, 3_000)] {
            let foreseen = map_bytes_after(&map, count);
            map.extend((start..start + count).map(|key| (key as u64, 0)));
            assert_eq!(map_bytes(&map), foreseen, "{count} from {start}");
        }
    }

    #[test]
    fn a_vectors_growth_is_foreseen_push_by_push_and_at_once() {
        let mut vec: Vec<f64> = Vec::new();
        for (per, count) in [(6, 1), (6, 9), (6, 200), (6, 1), (6, 5_000)] {
            let foreseen = vec_bytes_after(&vec, per, count);
            for _ in 0..count {
                vec.resize(vec.len() + per, 0.0);
            }
            assert_eq!(vec_bytes(&vec), foreseen, "{count} of {per}");
        }
        let mut pushed: Vec<u64> = Vec::with_capacity(10);
        let foreseen = vec_bytes_after(&pushed, 1, 11);
        for i in 0..11 {
            pushed.push(i);
        }
        assert_eq!(vec_bytes(&pushed), foreseen);
    }
}
