use proptest::prelude::*;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

use super::*;

const N_ACTIONS: usize = 6;

/// A weighted policy: its weight and its (key, tied-best actions) entries.
type WeightedPolicy = (f64, Vec<(Key, Vec<usize>)>);

/// A policy entry on a small key space, with a non-empty set of best actions.
fn entry() -> impl Strategy<Value = (Key, Vec<usize>)> {
    (
        0i64..4,
        prop::collection::btree_set(0..N_ACTIONS, 1..=N_ACTIONS),
    )
        .prop_map(|(k, best)| (Key::new(vec![k]), best.into_iter().collect()))
}

/// Weights that are exact in binary (multiples of 1/8 up to 16), so sums in
/// any order are bit-identical and equality can be tested with ==.
fn dyadic_weight() -> impl Strategy<Value = f64> {
    (1u32..=128).prop_map(|n| f64::from(n) / 8.0)
}

fn policy() -> impl Strategy<Value = WeightedPolicy> {
    (dyadic_weight(), prop::collection::vec(entry(), 1..8))
}

fn table_of(policies: &[WeightedPolicy], pseudocount: f64) -> PriorTable {
    PriorTable::from_policies(
        N_ACTIONS,
        &Pseudocount::Uniform(pseudocount),
        policies.iter().map(|(w, entries)| (*w, entries.as_slice())),
    )
    .unwrap()
}

proptest! {
    #[test]
    fn the_order_of_policies_does_not_change_the_counts(
        policies in prop::collection::vec(policy(), 1..10),
        seed in any::<u64>(),
    ) {
        let mut shuffled = policies.clone();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        rand::seq::SliceRandom::shuffle(shuffled.as_mut_slice(), &mut rng);
        let a = table_of(&policies, 1.0);
        let b = table_of(&shuffled, 1.0);
        for k in 0..4 {
            let key = Key::new(vec![k]);
            prop_assert_eq!(a.counts(&key), b.counts(&key));
        }
    }

    #[test]
    fn counts_are_the_pseudocount_plus_the_weights_of_tied_best_entries(
        policies in prop::collection::vec(policy(), 0..10),
        pseudocount in dyadic_weight(),
    ) {
        let table = table_of(&policies, pseudocount);
        for k in 0..4 {
            let key = Key::new(vec![k]);
            let mut expected = vec![pseudocount; N_ACTIONS];
            for (weight, entries) in &policies {
                for (entry_key, best) in entries {
                    if *entry_key == key {
                        for &a in best {
                            expected[a] += weight;
                        }
                    }
                }
            }
            prop_assert_eq!(table.counts(&key), expected);
        }
    }

    #[test]
    fn every_tied_best_action_gets_the_full_weight(
        best in prop::collection::btree_set(0..N_ACTIONS, 1..=N_ACTIONS),
        weight in dyadic_weight(),
    ) {
        let best: Vec<usize> = best.into_iter().collect();
        let mut table = PriorTable::new(N_ACTIONS, &Pseudocount::Uniform(1.0)).unwrap();
        let key = Key::new(vec![7]);
        table.update(&key, &best, weight).unwrap();
        let counts = table.counts(&key);
        for (a, count) in counts.iter().enumerate() {
            let expected = if best.contains(&a) { 1.0 + weight } else { 1.0 };
            prop_assert_eq!(*count, expected);
        }
    }

    #[test]
    fn scaling_every_weight_scales_the_evidence(
        policies in prop::collection::vec(policy(), 1..8),
    ) {
        let doubled: Vec<_> = policies.iter().map(|(w, e)| (w * 2.0, e.clone())).collect();
        let single = table_of(&policies, 1.0);
        let double = table_of(&doubled, 1.0);
        for (key, evidence) in single.evidence() {
            let scaled: Vec<f64> = evidence.iter().map(|e| e * 2.0).collect();
            let other: Vec<f64> = double.evidence().find(|(k, _)| *k == key).unwrap().1.to_vec();
            prop_assert_eq!(scaled, other);
        }
    }

    #[test]
    fn q_values_tied_within_the_tolerance_are_all_best(
        q in prop::collection::vec(-100.0f64..100.0, N_ACTIONS),
        tolerance in 0.0f64..5.0,
    ) {
        let best = best_actions_from_q(&q, tolerance).unwrap();
        let max = q.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        for (a, value) in q.iter().enumerate() {
            prop_assert_eq!(best.contains(&a), *value >= max - tolerance);
        }
    }

    #[test]
    fn the_mean_and_a_dirichlet_draw_are_distributions(
        alpha in prop::collection::vec(1e-3f64..50.0, 2..12),
        seed in any::<u64>(),
    ) {
        let theta = mean(&alpha);
        prop_assert!((theta.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let draw = sample_dirichlet(&alpha, &mut rng);
        prop_assert!(draw.iter().all(|p| (0.0..=1.0).contains(p)));
        prop_assert!((draw.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }

    /// Every count the store can hold: a pseudocount from its range plus
    /// evidence from none to the most a key may hold, spread over decades.
    #[test]
    fn every_accepted_count_gives_a_distribution_and_draws_on_the_simplex(
        log_pseudocount in PSEUDOCOUNT_RANGE.start().log10()..=PSEUDOCOUNT_RANGE.end().log10(),
        log_evidence in prop::collection::vec(
            prop::option::of(-12.0f64..=MAX_EVIDENCE.log10()), 2..16),
        epsilon in 0.0f64..=1.0,
        q in prop::collection::vec(-1e300f64..1e300, 16),
        seed in any::<u64>(),
    ) {
        let pseudocount = 10f64.powf(log_pseudocount).clamp(
            *PSEUDOCOUNT_RANGE.start(),
            *PSEUDOCOUNT_RANGE.end(),
        );
        let counts: Vec<f64> = log_evidence
            .iter()
            .map(|e| pseudocount + e.map_or(0.0, |e| 10f64.powf(e).min(MAX_EVIDENCE)))
            .collect();
        let theta = mean(&counts);
        prop_assert!(theta.iter().all(|p| p.is_finite() && *p >= 0.0));
        prop_assert!((theta.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let mut sampler = Sampler::new(seed);
        let draw = sampler.dirichlet(&counts).unwrap();
        prop_assert!(draw.iter().all(|p| p.is_finite() && (0.0..=1.0).contains(p)));
        prop_assert!((draw.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        for dirichlet in [false, true] {
            let explored = sampler
                .explore(&counts, dirichlet, epsilon, Some(&q[..counts.len()]))
                .unwrap();
            prop_assert!(explored.action < counts.len());
        }
    }

    #[test]
    fn the_exploration_pmf_is_a_distribution(
        alpha in prop::collection::vec(0.1f64..50.0, N_ACTIONS),
        q in prop::collection::vec(-10i32..10, N_ACTIONS),
        epsilon in 0.0f64..=1.0,
    ) {
        let q: Vec<f64> = q.into_iter().map(f64::from).collect();
        let pmf = exploration_pmf(&mean(&alpha), epsilon, Some(&q)).unwrap();
        prop_assert!(pmf.iter().all(|p| *p >= 0.0));
        prop_assert!((pmf.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
}

#[test]
fn the_least_heap_of_a_table_is_no_more_than_any_table_of_as_many_keys_holds() {
    for (keys, width) in [(0, 1), (1, 1), (7, 1), (1_000, 1), (1_000, 5)] {
        let evidence = (0..keys).map(|k| (Key::new(vec![k; width]), vec![1.0; N_ACTIONS]));
        let table = PriorTable::from_evidence(N_ACTIONS, &Pseudocount::Uniform(1.0), evidence, 1);
        let least = PriorTable::least_heap_bytes(keys as usize, N_ACTIONS);
        let held = table.unwrap().heap_bytes();
        assert!(least <= held, "{keys} keys of {width}: {least} > {held}");
    }
}

#[test]
fn an_unseen_key_has_the_hyperprior() {
    let table = PriorTable::new(3, &Pseudocount::PerAction(vec![0.5, 1.0, 2.0])).unwrap();
    let key = Key::new(vec![1, 2]);
    assert!(!table.observed(&key));
    assert_eq!(table.counts(&key), vec![0.5, 1.0, 2.0]);
}

#[test]
fn the_online_update_equals_the_batch_form() {
    let policies = vec![
        (
            1.0,
            vec![
                (Key::new(vec![0]), vec![1, 2]),
                (Key::new(vec![1]), vec![0]),
            ],
        ),
        (2.5, vec![(Key::new(vec![0]), vec![2])]),
    ];
    let batch = table_of(&policies, 1.0);
    let mut online = PriorTable::new(N_ACTIONS, &Pseudocount::Uniform(1.0)).unwrap();
    for (weight, entries) in &policies {
        for (key, best) in entries {
            online.update(key, best, *weight).unwrap();
        }
    }
    for k in 0..2 {
        let key = Key::new(vec![k]);
        assert_eq!(online.counts(&key), batch.counts(&key));
    }
    assert_eq!(
        batch.counts(&Key::new(vec![0])),
        vec![1.0, 2.0, 4.5, 1.0, 1.0, 1.0]
    );
}

#[test]
fn invalid_weights_and_pseudocounts_are_rejected() {
    let mut table = PriorTable::new(N_ACTIONS, &Pseudocount::Uniform(1.0)).unwrap();
    let key = Key::new(vec![0]);
    for weight in [0.0, -1.0, f64::NAN, f64::INFINITY, MAX_EVIDENCE * 2.0] {
        assert!(table.update(&key, &[0], weight).is_err(), "weight {weight}");
    }
    for pseudocount in [0.0, -1.0, f64::NAN, f64::INFINITY, 5e-324, 1e308] {
        assert!(PriorTable::new(N_ACTIONS, &Pseudocount::Uniform(pseudocount)).is_err());
    }
    assert_eq!(
        PriorTable::new(N_ACTIONS, &Pseudocount::PerAction(vec![1.0; 2])).unwrap_err(),
        PriorError::PseudocountLength {
            expected: N_ACTIONS,
            got: 2
        }
    );
    assert_eq!(
        table.update(&key, &[N_ACTIONS], 1.0).unwrap_err(),
        PriorError::ActionOutOfRange {
            action: N_ACTIONS,
            n_actions: N_ACTIONS
        }
    );
    assert!(!table.observed(&key), "a rejected update counts nothing");
}

#[test]
fn a_policy_with_one_bad_entry_counts_nothing() {
    let mut table = PriorTable::new(N_ACTIONS, &Pseudocount::Uniform(1.0)).unwrap();
    let entries = vec![(Key::new(vec![0]), vec![1]), (Key::new(vec![1]), vec![99])];
    assert!(table.add_policy(&entries, 1.0).is_err());
    assert_eq!(table.key_count(), 0);
    assert_eq!(table.policy_count(), 0);
}

#[test]
fn the_exploration_pmf_follows_algorithm_one() {
    let theta = [0.5, 0.25, 0.25];
    let pmf = exploration_pmf(&theta, 0.2, Some(&[1.0, 3.0, 3.0])).unwrap();
    let expected = [0.2 * 0.5, 0.4 + 0.2 * 0.25, 0.4 + 0.2 * 0.25];
    for (p, e) in pmf.iter().zip(expected) {
        assert!((p - e).abs() < 1e-15);
    }
    assert_eq!(exploration_pmf(&theta, 0.3, None).unwrap(), theta.to_vec());
    assert_eq!(
        exploration_pmf(&theta, 1.5, None).unwrap_err(),
        PriorError::InvalidEpsilon(1.5)
    );
}

/// Pearson's chi-square statistic of observed counts against expected probabilities.
fn chi_square(observed: &[u64], probabilities: &[f64]) -> f64 {
    let n: u64 = observed.iter().sum();
    observed
        .iter()
        .zip(probabilities)
        .map(|(&o, &p)| {
            let e = p * n as f64;
            (o as f64 - e).powi(2) / e
        })
        .sum()
}

/// The chi-square critical value for 5 degrees of freedom at p = 1e-4
/// (tables: 25.74). A correct sampler fails one fixed seed with that probability.
const CHI_SQUARE_5_DOF_P_1E4: f64 = 25.74;

#[test]
fn an_action_drawn_through_a_dirichlet_draw_follows_the_mean() {
    // theta ~ Dir(alpha), a ~ Cat(theta) has marginal P(a) = alpha_a / sum(alpha):
    // the learner may therefore sample exploratory actions from the mean.
    let alpha = [0.3, 1.0, 2.0, 5.0, 0.7, 12.0];
    let expected = mean(&alpha);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(20261213);
    let mut through_dirichlet = [0u64; 6];
    let mut from_mean = [0u64; 6];
    let draws = 200_000;
    for _ in 0..draws {
        let theta = sample_dirichlet(&alpha, &mut rng);
        through_dirichlet[categorical(&theta, &mut rng)] += 1;
        from_mean[categorical(&expected, &mut rng)] += 1;
    }
    assert!(chi_square(&through_dirichlet, &expected) < CHI_SQUARE_5_DOF_P_1E4);
    assert!(chi_square(&from_mean, &expected) < CHI_SQUARE_5_DOF_P_1E4);
}

#[test]
fn dirichlet_draws_have_the_mean_and_variance_of_the_distribution() {
    // E[theta_i] = a_i / A and Var[theta_i] = a_i (A - a_i) / (A^2 (A + 1)).
    // With n draws the sample mean's standard error is sqrt(Var / n): allow 5 of them.
    let alpha = [0.2, 0.5, 1.0, 4.0];
    let total: f64 = alpha.iter().sum();
    let n = 100_000;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    let mut sums = [0.0; 4];
    for _ in 0..n {
        for (s, t) in sums.iter_mut().zip(sample_dirichlet(&alpha, &mut rng)) {
            *s += t;
        }
    }
    for (i, &a) in alpha.iter().enumerate() {
        let variance = a * (total - a) / (total * total * (total + 1.0));
        let standard_error = (variance / n as f64).sqrt();
        assert!(
            (sums[i] / n as f64 - a / total).abs() < 5.0 * standard_error,
            "component {i}"
        );
    }
}

#[test]
fn a_seeded_dirichlet_draw_is_reproducible() {
    let alpha = [1.0, 2.0, 3.0];
    let a = sample_dirichlet(&alpha, &mut Xoshiro256PlusPlus::seed_from_u64(3));
    let b = sample_dirichlet(&alpha, &mut Xoshiro256PlusPlus::seed_from_u64(3));
    assert_eq!(a, b);
}

#[test]
fn entropy_is_largest_for_the_uniform_distribution() {
    let uniform = entropy(&[0.25; 4]);
    assert!((uniform - 4f64.ln()).abs() < 1e-12);
    assert!(entropy(&[0.7, 0.1, 0.1, 0.1]) < uniform);
    assert_eq!(entropy(&[1.0, 0.0]), 0.0);
}

fn categorical(probabilities: &[f64], rng: &mut Xoshiro256PlusPlus) -> usize {
    let u: f64 = rand::Rng::random(rng);
    let mut cumulative = 0.0;
    for (i, p) in probabilities.iter().enumerate() {
        cumulative += p;
        if u < cumulative {
            return i;
        }
    }
    probabilities.len() - 1
}
