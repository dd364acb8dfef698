//! The memory the open sessions' learners may hold together
//! (`--max-session-memory-mib`). Each session reserves what its learner
//! holds as it grows, and gives it back when it ends; a session that would
//! take the budget past its size ends instead of the process running out.

use std::sync::Arc;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use crate::service::metrics;

/// The budget, counted in KiB: a semaphore's permits.
#[derive(Clone, Debug)]
pub struct MemoryBudget {
    kib: Arc<Semaphore>,
    mib: u64,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "the open sessions hold the server's {mib} MiB of session memory \
     (--max-session-memory-mib); this session needed {short_kib} KiB more"
)]
pub struct OverBudget {
    pub mib: u64,
    pub short_kib: usize,
}

impl MemoryBudget {
    pub fn new(mib: u64) -> Self {
        let kib = usize::try_from(mib.saturating_mul(1024)).unwrap_or(usize::MAX);
        MemoryBudget {
            // More permits than tokio's semaphore holds would panic it.
            kib: Arc::new(Semaphore::new(kib.min(Semaphore::MAX_PERMITS))),
            mib,
        }
    }

    /// An empty reservation, to grow as one session's learner does.
    pub fn reservation(&self) -> Reservation {
        Reservation {
            budget: self.clone(),
            held: None,
        }
    }
}

/// One session's share of the budget, given back when it is dropped.
#[derive(Debug)]
pub struct Reservation {
    budget: MemoryBudget,
    held: Option<OwnedSemaphorePermit>,
}

impl Reservation {
    /// Holds at least `bytes`. When it must draw more it draws an eighth
    /// beyond, so that a growing learner draws seldom, or just what it needs
    /// where the budget has no more.
    pub fn cover(&mut self, bytes: usize) -> Result<(), OverBudget> {
        let needed = bytes.div_ceil(1024);
        let short = needed.saturating_sub(self.kib());
        if short == 0 {
            return Ok(());
        }
        let drawn = [short.max(needed / 8), short]
            .into_iter()
            .filter_map(|kib| u32::try_from(kib).ok())
            .find_map(|kib| self.budget.kib.clone().try_acquire_many_owned(kib).ok())
            .ok_or(OverBudget {
                mib: self.budget.mib,
                short_kib: short,
            })?;
        metrics::session_memory_drawn(drawn.num_permits());
        match &mut self.held {
            Some(held) => held.merge(drawn),
            None => self.held = Some(drawn),
        }
        Ok(())
    }

    /// What the reservation holds, in KiB.
    pub fn kib(&self) -> usize {
        self.held
            .as_ref()
            .map_or(0, OwnedSemaphorePermit::num_permits)
    }
}

impl Drop for Reservation {
    fn drop(&mut self) {
        metrics::session_memory_returned(self.kib());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reservation_draws_an_eighth_ahead_and_gives_everything_back_when_dropped() {
        let budget = MemoryBudget::new(1);
        let mut first = budget.reservation();
        first.cover(800 * 1024).unwrap();
        assert_eq!(first.kib(), 800);
        // 801 KiB needed: a draw of at least 100 (an eighth of 801).
        first.cover(801 * 1024 - 1).unwrap();
        assert_eq!(first.kib(), 900);
        first.cover(850 * 1024).unwrap();
        assert_eq!(first.kib(), 900);
        drop(first);
        let mut second = budget.reservation();
        second.cover(1024 * 1024).unwrap();
        assert_eq!(second.kib(), 1024);
    }

    #[test]
    fn sessions_share_the_budget_and_one_past_it_is_refused_by_how_much() {
        let budget = MemoryBudget::new(1);
        let mut first = budget.reservation();
        first.cover(600 * 1024).unwrap();
        let mut second = budget.reservation();
        // An eighth ahead does not fit; what is needed does.
        second.cover(400 * 1024).unwrap();
        second.cover(410 * 1024).unwrap();
        assert_eq!(second.kib(), 410);
        let refused = second.cover(425 * 1024).unwrap_err();
        assert_eq!(
            refused,
            OverBudget {
                mib: 1,
                short_kib: 15
            }
        );
        assert!(refused.to_string().contains("--max-session-memory-mib"));
        // The refused draw took nothing: the 14 KiB left still fit.
        second.cover(424 * 1024).unwrap();
    }
}
