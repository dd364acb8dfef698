//! The race, beyond the paper: each episode explores either with the prior's
//! draws or with uniform's, over one shared Q table, the arm chosen by
//! Thompson sampling on the logarithm of what the episodes of the last
//! [`WINDOW`] cost; a
//! prior episode that runs past C times the typical length of the window's
//! uniform episodes draws uniformly for the rest of it (the escape). What
//! uniform exploration costs on the same task is the signal no per-state
//! rule has before the first success.

use std::collections::VecDeque;

use rand::Rng;
use rand_distr::StandardNormal;

use super::super::EpisodeStats;

/// The escape's C: a prior episode explores with the prior for C times the
/// window's median uniform length, then uniformly (chosen on seeds 1 to 4
/// among 1.5, 2, 4 and no escape, decision 0015).
pub const DEFAULT_ESCAPE: f64 = 2.0;

/// Episodes whose costs the bandit weighs: a window in time, not per arm, so
/// that both arms are compared over the same stretch of learning while
/// costs fall. Set before measuring and not tuned: a tenth of the
/// figures' early episodes.
pub const WINDOW: usize = 100;

/// Plays of each arm the window must hold before the bandit chooses: fewer
/// and the arm is played, so that its costs stay current and the sample
/// variance is defined.
const MIN_PLAYS: usize = 2;

/// Which draws an episode explores with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arm {
    Prior,
    Uniform,
}

/// One episode as the bandit remembers it.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Played {
    arm: Arm,
    /// The negative return: what the figures measure and a user pays, and
    /// unlike the length right where a short episode is a failure.
    cost: f64,
    steps: u64,
}

/// An episode's arm, and from which step a prior episode draws uniformly.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Plan {
    pub arm: Arm,
    /// Steps after which exploratory draws are uniform: 0 for the uniform
    /// arm, the escape for the prior's.
    pub uniform_from: u64,
}

/// The bandit between the prior's draws and uniform's on one task.
#[derive(Clone, Debug, PartialEq)]
pub struct Race {
    escape: f64,
    window: usize,
    history: VecDeque<Played>,
}

impl Race {
    /// A race with the escape's C and a window of `window` episodes (at
    /// least twice [`MIN_PLAYS`], so that both arms fit).
    pub fn new(escape: f64, window: usize) -> Self {
        assert!(window >= 2 * MIN_PLAYS, "a window of {window} episodes");
        Race {
            escape,
            window,
            history: VecDeque::with_capacity(window + 1),
        }
    }

    /// The next episode's plan. While an arm has fewer than two plays in the
    /// window, the arm with fewer is played, uniform on a tie (so the race
    /// starts uniform, prior, uniform, prior); else each arm's mean log cost
    /// is drawn from its Gaussian posterior, N(mean, variance / plays) over
    /// the window, and the cheaper draw wins. Draws from `rng` only then,
    /// two numbers.
    ///
    /// Early costs spread over orders of magnitude: on raw costs a few
    /// costly plays leave an arm's mean so uncertain that the losing arm is
    /// drawn about one episode in ten, however far behind. Logs measure
    /// the arms' ratio, whatever the scale.
    pub fn plan<R: Rng>(&self, rng: &mut R) -> Plan {
        let (prior, uniform) = (self.costs(Arm::Prior), self.costs(Arm::Uniform));
        let arm = if prior.plays.min(uniform.plays) < MIN_PLAYS {
            match prior.plays < uniform.plays {
                true => Arm::Prior,
                false => Arm::Uniform,
            }
        } else {
            let drawn_prior = prior.draw(rng.sample(StandardNormal));
            let drawn_uniform = uniform.draw(rng.sample(StandardNormal));
            if drawn_prior < drawn_uniform {
                Arm::Prior
            } else {
                Arm::Uniform
            }
        };
        let uniform_from = match arm {
            Arm::Uniform => 0,
            Arm::Prior => self.escape_after(),
        };
        Plan { arm, uniform_from }
    }

    /// C times the median length of the window's uniform episodes, rounded
    /// up; unbounded before the first.
    pub fn escape_after(&self) -> u64 {
        let mut lengths: Vec<u64> = self
            .history
            .iter()
            .filter(|p| p.arm == Arm::Uniform)
            .map(|p| p.steps)
            .collect();
        if lengths.is_empty() {
            return u64::MAX;
        }
        lengths.sort_unstable();
        let n = lengths.len();
        let median = if n % 2 == 1 {
            lengths[n / 2] as f64
        } else {
            (lengths[n / 2 - 1] + lengths[n / 2]) as f64 / 2.0
        };
        (self.escape * median).ceil() as u64
    }

    /// Remembers what an episode played with `arm` cost, forgetting the
    /// episode that leaves the window.
    pub fn record(&mut self, arm: Arm, stats: &EpisodeStats) {
        self.history.push_back(Played {
            arm,
            cost: -stats.total_reward,
            steps: stats.steps,
        });
        if self.history.len() > self.window {
            self.history.pop_front();
        }
    }

    /// One arm's plays in the window, each cost as ln(1 + cost - least),
    /// `least` the window's smallest cost: positive whatever the rewards'
    /// sign (a return above zero is a negative cost).
    fn costs(&self, arm: Arm) -> Costs {
        let least = self
            .history
            .iter()
            .map(|p| p.cost)
            .fold(f64::INFINITY, f64::min);
        let (mut plays, mut sum, mut squares) = (0, 0.0, 0.0);
        for p in self.history.iter().filter(|p| p.arm == arm) {
            let cost = (p.cost - least).ln_1p();
            plays += 1;
            sum += cost;
            squares += cost * cost;
        }
        Costs {
            plays,
            sum,
            squares,
        }
    }
}

/// The log costs of one arm's plays in the window.
struct Costs {
    plays: usize,
    sum: f64,
    squares: f64,
}

impl Costs {
    /// The posterior mean log cost at `z` standard errors from the sample
    /// mean.
    fn draw(&self, z: f64) -> f64 {
        let n = self.plays as f64;
        let mean = self.sum / n;
        let variance = ((self.squares - n * mean * mean) / (n - 1.0)).max(0.0);
        mean + z * (variance / n).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;

    use super::*;

    fn episode(cost: f64, steps: u64) -> EpisodeStats {
        EpisodeStats {
            total_reward: -cost,
            steps,
            capped: false,
        }
    }

    /// Plays `costs(arm, episode)` for `episodes` episodes; the arms played.
    fn race(
        window: usize,
        episodes: usize,
        seed: u64,
        mut cost: impl FnMut(Arm, usize) -> f64,
    ) -> Vec<Arm> {
        let mut race = Race::new(DEFAULT_ESCAPE, window);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        (0..episodes)
            .map(|e| {
                let plan = race.plan(&mut rng);
                race.record(plan.arm, &episode(cost(plan.arm, e), 10));
                plan.arm
            })
            .collect()
    }

    fn share(arms: &[Arm], arm: Arm) -> f64 {
        arms.iter().filter(|&&a| a == arm).count() as f64 / arms.len() as f64
    }

    #[test]
    fn the_race_starts_uniform_then_prior_then_alternates_until_each_has_two_plays() {
        let arms = race(WINDOW, 4, 1, |_, _| 1.0);
        use Arm::{Prior, Uniform};
        assert_eq!(arms, [Uniform, Prior, Uniform, Prior]);
    }

    #[test]
    fn a_costlier_prior_is_played_little_and_a_cheaper_one_mostly() {
        // Costs whose spread is a third of their mean, the prior's twice
        // uniform's or half of it.
        let noisy = |mean: f64, e: usize| mean * (1.0 + 0.3 * ((e * 7919 % 13) as f64 / 6.0 - 1.0));
        let costly = race(WINDOW, 1000, 2, |arm, e| match arm {
            Arm::Prior => noisy(200.0, e),
            Arm::Uniform => noisy(100.0, e),
        });
        assert!(
            share(&costly, Arm::Prior) < 0.05,
            "{}",
            share(&costly, Arm::Prior)
        );
        let cheap = race(WINDOW, 1000, 2, |arm, e| match arm {
            Arm::Prior => noisy(50.0, e),
            Arm::Uniform => noisy(100.0, e),
        });
        assert!(
            share(&cheap, Arm::Prior) > 0.95,
            "{}",
            share(&cheap, Arm::Prior)
        );
    }

    #[test]
    fn an_arm_four_times_costlier_is_played_rarely_however_widely_its_costs_spread() {
        // Each cost anywhere from a fifth of its arm's typical cost to five
        // times it.
        let spread =
            |typical: f64, e: usize| typical * (1.6 * ((e * 7919 % 13) as f64 / 6.0 - 1.0)).exp();
        let arms = race(WINDOW, 1000, 5, |arm, e| match arm {
            Arm::Prior => spread(25.0, e),
            Arm::Uniform => spread(100.0, e),
        });
        let uniform = share(&arms, Arm::Uniform);
        assert!(uniform < 0.04, "{uniform}");
    }

    #[test]
    fn the_escape_is_c_times_the_median_uniform_length_in_the_window() {
        let mut race = Race::new(1.5, 6);
        assert_eq!(race.escape_after(), u64::MAX, "no uniform episode yet");
        for (arm, steps) in [
            (Arm::Uniform, 1000),
            (Arm::Prior, 5),
            (Arm::Uniform, 10),
            (Arm::Uniform, 21),
        ] {
            race.record(arm, &episode(1.0, steps));
        }
        // The median of 1,000, 10 and 21 is 21; 1.5 x 21 = 31.5.
        assert_eq!(race.escape_after(), 32);
        assert_eq!(
            race.plan(&mut Xoshiro256PlusPlus::seed_from_u64(1))
                .uniform_from,
            32
        );
        for _ in 0..3 {
            race.record(Arm::Prior, &episode(1.0, 5));
        }
        // The 1,000 left the window: the median of 10 and 21.
        assert_eq!(race.escape_after(), 24);
    }

    #[test]
    fn a_uniform_episode_draws_uniformly_from_its_first_step() {
        let race = Race::new(DEFAULT_ESCAPE, WINDOW);
        let plan = race.plan(&mut Xoshiro256PlusPlus::seed_from_u64(1));
        assert_eq!(
            plan,
            Plan {
                arm: Arm::Uniform,
                uniform_from: 0
            }
        );
    }

    proptest! {
        #[test]
        fn every_window_and_one_more_episode_hold_each_arm_twice(
            window in 4usize..24,
            costs in prop::collection::vec(-1e4..1e6f64, 200),
            seed in any::<u64>(),
        ) {
            let arms = race(window, costs.len(), seed, |arm, e| match arm {
                Arm::Prior => costs[e],
                Arm::Uniform => costs[costs.len() - 1 - e],
            });
            for span in arms.windows(window + 1) {
                for arm in [Arm::Prior, Arm::Uniform] {
                    prop_assert!(span.iter().filter(|&&a| a == arm).count() >= 2);
                }
            }
        }
    }
}
