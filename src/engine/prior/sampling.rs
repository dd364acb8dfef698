//! Sampling at keys as a client asks for it: GetPriors' Dirichlet draws and
//! Explore's action, from one generator seeded by the caller, drawing in
//! order. Counts are checked before a draw, so that damaged counts give an
//! error rather than a panic.

use rand::SeedableRng;
use rand::distr::Distribution;
use rand::distr::weighted::WeightedIndex;
use rand_xoshiro::Xoshiro256PlusPlus;

use super::{PriorError, exploration_pmf, mean, sample_dirichlet};

/// How far a pmf's total may stray from 1 through rounding.
const PMF_TOLERANCE: f64 = 1e-9;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SamplingError {
    /// The caller's epsilon or Q values make no exploration pmf.
    #[error(transparent)]
    Request(#[from] PriorError),
    /// Counts that are no concentration: whatever holds them is damaged.
    #[error("counts {0:?} are not a valid Dirichlet concentration")]
    Concentration(Vec<f64>),
    #[error("exploration pmf {0:?} is not a distribution")]
    Pmf(Vec<f64>),
}

/// What exploring at a key gave.
#[derive(Clone, Debug, PartialEq)]
pub struct Explored {
    pub pmf: Vec<f64>,
    pub action: usize,
}

/// One generator for a whole call.
pub struct Sampler {
    rng: Xoshiro256PlusPlus,
}

impl Sampler {
    pub fn new(seed: u64) -> Self {
        Sampler {
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
        }
    }

    /// theta ~ Dir(counts).
    pub fn dirichlet(&mut self, counts: &[f64]) -> Result<Vec<f64>, SamplingError> {
        check_concentration(counts)?;
        Ok(sample_dirichlet(counts, &mut self.rng))
    }

    /// Explore's answer at a key with `counts`: theta (their mean, or a
    /// draw), the epsilon-QSAP pmf over it, and an action drawn from that.
    pub fn explore(
        &mut self,
        counts: &[f64],
        dirichlet: bool,
        epsilon: f64,
        q_values: Option<&[f64]>,
    ) -> Result<Explored, SamplingError> {
        let theta = if dirichlet {
            self.dirichlet(counts)?
        } else {
            check_concentration(counts)?;
            mean(counts)
        };
        let pmf = exploration_pmf(&theta, epsilon, q_values)?;
        let total: f64 = pmf.iter().sum();
        let valid =
            pmf.iter().all(|p| p.is_finite() && *p >= 0.0) && (total - 1.0).abs() <= PMF_TOLERANCE;
        let weights = WeightedIndex::new(&pmf).ok().filter(|_| valid);
        let Some(weights) = weights else {
            return Err(SamplingError::Pmf(pmf));
        };
        let action = weights.sample(&mut self.rng);
        Ok(Explored { pmf, action })
    }
}

fn check_concentration(counts: &[f64]) -> Result<(), SamplingError> {
    if counts.is_empty() || counts.iter().any(|c| !(c.is_finite() && *c > 0.0)) {
        return Err(SamplingError::Concentration(counts.to_vec()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn damaged_counts_and_bad_requests_are_errors_not_panics() {
        let mut sampler = Sampler::new(1);
        assert!(matches!(
            sampler.dirichlet(&[1.0, f64::NAN]),
            Err(SamplingError::Concentration(_))
        ));
        assert!(matches!(
            sampler.explore(&[], false, 0.5, None),
            Err(SamplingError::Concentration(_))
        ));
        assert!(matches!(
            sampler.explore(&[1.0, 1.0], false, 1.5, None),
            Err(SamplingError::Request(PriorError::InvalidEpsilon(_)))
        ));
    }

    #[test]
    fn the_same_seed_explores_the_same_way() {
        let explore =
            |seed| Sampler::new(seed).explore(&[1.0, 2.0, 3.0], true, 0.3, Some(&[0.0, 1.0, 0.5]));
        assert_eq!(explore(7), explore(7));
        let explored = explore(7).unwrap();
        assert!((explored.pmf.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(explored.action < 3);
    }
}
