//! Limits on what one call, or one caller, may ask of the server. Going over
//! one names the limit: a request too big is `OUT_OF_RANGE`, a caller over
//! its rate `RESOURCE_EXHAUSTED` (`grpc::status`).

use std::collections::HashMap;
use std::num::NonZeroU32;
use std::sync::{Mutex, PoisonError};
use std::time::Instant;

use crate::service::config::ServeSettings;

#[derive(Debug, thiserror::Error)]
pub enum LimitError {
    #[error("{count} keys requested; --max-keys-per-request allows {limit}")]
    KeysPerRequest { count: usize, limit: usize },
    #[error("{count} policy entries; --max-policy-entries allows {limit}")]
    PolicyEntries { count: usize, limit: usize },
    #[error("{count} trajectory steps; --max-policy-entries allows {limit}")]
    TrajectorySteps { count: usize, limit: usize },
    #[error(
        "token {principal:?} is over --rate-limit-per-second ({per_second} calls/s, burst {burst})"
    )]
    Rate {
        principal: String,
        per_second: u32,
        burst: u32,
    },
}

/// Sizes a single request may have.
#[derive(Clone, Copy, Debug)]
pub struct RequestLimits {
    pub max_keys_per_request: usize,
    pub max_policy_entries: usize,
}

impl RequestLimits {
    pub fn from_settings(settings: &ServeSettings) -> Self {
        RequestLimits {
            max_keys_per_request: settings.max_keys_per_request,
            max_policy_entries: settings.max_policy_entries,
        }
    }

    pub fn keys(&self, count: usize) -> Result<(), LimitError> {
        check(count, self.max_keys_per_request)
            .map_err(|limit| LimitError::KeysPerRequest { count, limit })
    }

    pub fn policy_entries(&self, count: usize) -> Result<(), LimitError> {
        check(count, self.max_policy_entries)
            .map_err(|limit| LimitError::PolicyEntries { count, limit })
    }

    pub fn trajectory_steps(&self, count: usize) -> Result<(), LimitError> {
        check(count, self.max_policy_entries)
            .map_err(|limit| LimitError::TrajectorySteps { count, limit })
    }
}

fn check(count: usize, limit: usize) -> Result<(), usize> {
    if count <= limit { Ok(()) } else { Err(limit) }
}

/// A token bucket per caller: `burst` calls at once, refilled at
/// `per_second`. Buckets are keyed by token name, so there are as many as
/// the tokens file has lines.
#[derive(Debug)]
pub struct RateLimiter {
    per_second: NonZeroU32,
    burst: NonZeroU32,
    buckets: Mutex<HashMap<String, Bucket>>,
}

#[derive(Debug)]
struct Bucket {
    tokens: f64,
    refilled: Instant,
}

impl RateLimiter {
    /// The limiter the settings ask for, if any (the burst defaults to the rate).
    pub fn from_settings(settings: &ServeSettings) -> Option<Self> {
        settings.rate_limit_per_second.map(|per_second| {
            RateLimiter::new(per_second, settings.rate_limit_burst.unwrap_or(per_second))
        })
    }

    pub fn new(per_second: NonZeroU32, burst: NonZeroU32) -> Self {
        RateLimiter {
            per_second,
            burst,
            buckets: Mutex::new(HashMap::new()),
        }
    }

    /// Takes one call from `principal`'s bucket.
    pub fn admit(&self, principal: &str) -> Result<(), LimitError> {
        let now = Instant::now();
        let burst = f64::from(self.burst.get());
        // A panic elsewhere cannot leave a bucket half-updated: every update
        // below is a plain store, so a poisoned lock is still consistent.
        let mut buckets = self.buckets.lock().unwrap_or_else(PoisonError::into_inner);
        let bucket = buckets.entry(principal.to_owned()).or_insert(Bucket {
            tokens: burst,
            refilled: now,
        });
        let elapsed = now.duration_since(bucket.refilled).as_secs_f64();
        bucket.tokens = (bucket.tokens + elapsed * f64::from(self.per_second.get())).min(burst);
        bucket.refilled = now;
        if bucket.tokens < 1.0 {
            return Err(LimitError::Rate {
                principal: principal.to_owned(),
                per_second: self.per_second.get(),
                burst: self.burst.get(),
            });
        }
        bucket.tokens -= 1.0;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bucket_admits_its_burst_then_refuses_and_buckets_are_per_caller() {
        let limiter = RateLimiter::new(NonZeroU32::MIN, NonZeroU32::new(3).unwrap());
        for _ in 0..3 {
            limiter.admit("a").unwrap();
        }
        assert!(matches!(limiter.admit("a"), Err(LimitError::Rate { .. })));
        limiter.admit("b").unwrap();
    }

    #[test]
    fn request_limits_allow_up_to_the_limit() {
        let limits = RequestLimits {
            max_keys_per_request: 2,
            max_policy_entries: 1,
        };
        assert!(limits.keys(2).is_ok());
        assert!(matches!(
            limits.keys(3),
            Err(LimitError::KeysPerRequest { count: 3, limit: 2 })
        ));
        assert!(limits.policy_entries(1).is_ok());
        assert!(limits.policy_entries(2).is_err());
    }
}
