//! A session learner's own estimate of its memory against what it really
//! allocated, counted by the allocator. One test in its own binary, so that
//! no other test allocates while it counts.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::Arc;
use std::sync::atomic::{AtomicIsize, Ordering};

use action_priors::engine::heap::ALLOCATION_OVERHEAD;
use action_priors::engine::learner::{Observation, OnlineQsap};
use action_priors::engine::prior::{Key, PriorTable, Pseudocount};

#[path = "support/online_config.rs"]
mod online_config;
use online_config::config;

/// The system allocator, keeping the bytes live (allocated, not freed),
/// each allocation with the 16 bytes of its own that the estimate assumes.
struct Counting;

static LIVE: AtomicIsize = AtomicIsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LIVE.fetch_add(spent(layout.size()), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(spent(layout.size()), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE.fetch_add(
            new_size as isize - layout.size() as isize,
            Ordering::Relaxed,
        );
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn spent(size: usize) -> isize {
    (size + ALLOCATION_OVERHEAD) as isize
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn live() -> usize {
    LIVE.load(Ordering::Relaxed) as usize
}

const ACTIONS: usize = 6;

#[test]
fn a_learners_heap_estimate_is_what_it_allocated_within_a_percent() {
    let before = live();
    // A prior of 5,000 observation keys, each with evidence.
    let evidence = (0..5_000).map(|i| (Key::new([i, i % 7, 3]), vec![1.0; ACTIONS]));
    let prior = PriorTable::from_evidence(ACTIONS, &Pseudocount::Uniform(1.0), evidence, 1);
    let mut learner = OnlineQsap::new(config(), Arc::new(prior.unwrap()), 7).unwrap();
    // 20,000 states of 4 values; every fourth seen again under another
    // observation, which replaces the key the learner keeps.
    for i in 0..20_000i64 {
        let observation = |salt: i64| Some(Key::new([i % 5_000, salt, 3]));
        let at = |observation| Observation {
            state: Key::new([i, i % 11, i % 13, 1]),
            observation,
            reward: -1.0,
            terminal: false,
            truncated: false,
            allowed: None,
        };
        learner.step(at(observation(0))).unwrap();
        if i % 4 == 0 {
            learner.step(at(observation(1))).unwrap();
        }
    }
    let allocated = live() - before;
    let estimate = learner.heap_bytes();
    // Left out of the estimate: the overhead of the dozen allocations that
    // are not per key, and the prior's own struct. The smallest table, the
    // visit counts, is 3% of the whole.
    assert!(
        estimate.abs_diff(allocated) <= allocated / 100,
        "allocated {allocated}, estimated {estimate}"
    );
}
