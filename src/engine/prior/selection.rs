//! Observation features chosen by prior entropy (the journal version of the
//! paper, and ICDL 2014).
//!
//! A feature set is scored by the count-weighted entropy of its priors,
//! `H = sum_j P(phi_j) H[P(a | phi_j)]`, in nats (natural log), where `phi_j`
//! runs over the keys holding evidence and both distributions come from the
//! evidence alone, without the domain's pseudocount:
//!
//! - `P(a | phi_j) = c_j(a) / n_j`, the evidence `c_j(a)` of action `a` at
//!   key `j` over its total `n_j = sum_a c_j(a)`;
//! - `P(phi_j) = n_j / N`, with `N` the total evidence of every key.
//!
//! Without the pseudocount, `H` is the conditional entropy of the evidence's
//! actions given the key, so it lies in `[0, ln n_actions]` and pooling keys
//! never lowers it. Removing feature `f` projects every key onto the other
//! features and sums the evidence of the keys that merge; `delta_f =
//! H_without_f - H_full` is what `f` tells about the action beyond the
//! others, and the rule keeps `f` when `delta_f` reaches a threshold (by
//! default the mean `delta_f`, as ICDL 2014).

use super::{Key, PriorTable, entropy};

/// A delta this far below the threshold still reaches it: the mean of equal
/// deltas can round above each of them.
const ROUNDING: f64 = 1e-12;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SelectionError {
    #[error("the domain has no named features to choose from")]
    NoFeatures,
    #[error("the domain holds no evidence to score its features by")]
    NoEvidence,
    #[error("key {key:?} has {got} values but the domain has {expected} features")]
    KeyLength {
        key: Vec<i64>,
        expected: usize,
        got: usize,
    },
    #[error("must be a finite number of nats, at least 0, got {0}")]
    Threshold(f64),
}

/// One feature's score.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureScore {
    /// The weighted entropy of the priors over the other features.
    pub entropy_without: f64,
    /// `entropy_without - H_full`; never negative.
    pub delta: f64,
    /// Whether the rule keeps the feature.
    pub kept: bool,
}

/// The scores of every feature of a table, in key order.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureAnalysis {
    /// The weighted entropy of the priors over every feature.
    pub entropy: f64,
    pub features: Vec<FeatureScore>,
    /// The threshold the rule used: the given one, or the mean delta.
    pub threshold: f64,
}

impl FeatureAnalysis {
    /// The indices of the kept features, in key order.
    pub fn kept(&self) -> Vec<usize> {
        (0..self.features.len())
            .filter(|&f| self.features[f].kept)
            .collect()
    }
}

/// Checks a threshold given by a caller.
pub fn validate_threshold(threshold: f64) -> Result<f64, SelectionError> {
    if threshold.is_finite() && threshold >= 0.0 {
        Ok(threshold)
    } else {
        Err(SelectionError::Threshold(threshold))
    }
}

/// The count-weighted entropy of `table`'s evidence, in nats (see the
/// module docs). Zero when the table holds no evidence.
pub fn weighted_entropy(table: &PriorTable) -> f64 {
    let totals: Vec<f64> = table.evidence().map(|(_, c)| c.iter().sum()).collect();
    let n: f64 = sorted_sum(totals.clone());
    if n <= 0.0 {
        return 0.0;
    }
    let terms = table
        .evidence()
        .zip(totals)
        .filter(|&(_, total)| total > 0.0)
        .map(|((_, counts), total)| {
            let p: Vec<f64> = counts.iter().map(|c| c / total).collect();
            total / n * entropy(&p)
        })
        .collect();
    sorted_sum(terms)
}

/// `key` without its value `feature`.
fn without(key: &Key, feature: usize) -> Key {
    let values = key.values();
    Key(values[..feature]
        .iter()
        .chain(&values[feature + 1..])
        .copied()
        .collect())
}

/// Scores each of `n_features` features of `table`'s keys and applies the
/// rule with `threshold` (the mean delta when None).
pub fn analyze_features(
    table: &PriorTable,
    n_features: usize,
    threshold: Option<f64>,
) -> Result<FeatureAnalysis, SelectionError> {
    if n_features == 0 {
        return Err(SelectionError::NoFeatures);
    }
    let threshold = threshold.map(validate_threshold).transpose()?;
    if let Some((key, _)) = table
        .evidence()
        .find(|(k, _)| k.values().len() != n_features)
    {
        return Err(SelectionError::KeyLength {
            key: key.values().to_vec(),
            expected: n_features,
            got: key.values().len(),
        });
    }
    if !table.evidence().any(|(_, c)| c.iter().any(|&c| c > 0.0)) {
        return Err(SelectionError::NoEvidence);
    }
    let full = weighted_entropy(table);
    let without: Vec<f64> = (0..n_features)
        .map(|f| weighted_entropy(&table.pooled(|key| Some(without(key, f)))))
        .collect();
    // Pooling never lowers the entropy; a smaller value is rounding.
    let deltas: Vec<f64> = without.iter().map(|h| (h - full).max(0.0)).collect();
    let threshold = threshold.unwrap_or_else(|| sorted_sum(deltas.clone()) / n_features as f64);
    let features = without
        .into_iter()
        .zip(deltas)
        .map(|(entropy_without, delta)| FeatureScore {
            entropy_without,
            delta,
            kept: delta >= threshold - ROUNDING,
        })
        .collect();
    Ok(FeatureAnalysis {
        entropy: full,
        features,
        threshold,
    })
}

/// A sum that does not depend on the table's hash order.
fn sorted_sum(mut values: Vec<f64>) -> f64 {
    values.sort_unstable_by(f64::total_cmp);
    values.iter().sum()
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;
    use crate::engine::prior::Pseudocount;

    fn table(n_actions: usize, evidence: Vec<(Vec<i64>, Vec<f64>)>) -> PriorTable {
        let evidence = evidence.into_iter().map(|(k, c)| (Key(k), c));
        PriorTable::from_evidence(n_actions, &Pseudocount::Uniform(1.0), evidence, 1).unwrap()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn a_hand_computed_table_scores_its_two_features() {
        // Feature 0 decides the action; feature 1 is noise.
        let t = table(
            2,
            vec![
                (vec![0, 0], vec![2.0, 0.0]),
                (vec![0, 1], vec![2.0, 0.0]),
                (vec![1, 0], vec![0.0, 1.0]),
                (vec![1, 1], vec![1.0, 2.0]),
            ],
        );
        let analysis = analyze_features(&t, 2, None).unwrap();
        let h = |p: &[f64]| entropy(p);
        // Full: only key [1, 1] is mixed, holding 3 of the 8 counts.
        let full = 3.0 / 8.0 * h(&[1.0 / 3.0, 2.0 / 3.0]);
        assert!(close(analysis.entropy, full));
        // Without feature 0: [_, 0] holds (2, 1), [_, 1] holds (3, 2).
        let without_0 = 3.0 / 8.0 * h(&[2.0 / 3.0, 1.0 / 3.0]) + 5.0 / 8.0 * h(&[0.6, 0.4]);
        // Without feature 1: [0, _] holds (4, 0), [1, _] holds (1, 3).
        let without_1 = 4.0 / 8.0 * h(&[0.25, 0.75]);
        assert!(close(analysis.features[0].entropy_without, without_0));
        assert!(close(analysis.features[1].entropy_without, without_1));
        assert!(close(analysis.features[0].delta, without_0 - full));
        assert!(close(
            analysis.threshold,
            (without_0 + without_1) / 2.0 - full
        ));
        assert_eq!(analysis.kept(), vec![0]);
    }

    #[test]
    fn a_given_threshold_replaces_the_mean() {
        let t = table(
            2,
            vec![(vec![0, 0], vec![1.0, 0.0]), (vec![1, 0], vec![0.0, 1.0])],
        );
        let analysis = analyze_features(&t, 2, Some(0.0)).unwrap();
        assert_eq!(analysis.threshold, 0.0);
        assert_eq!(analysis.kept(), vec![0, 1]);
        assert!(close(analysis.features[0].delta, 2f64.ln()));
        assert_eq!(analysis.features[1].delta, 0.0);
    }

    #[test]
    fn equal_deltas_all_reach_their_mean() {
        // Symmetric features: removing any one merges [0, 0, 0] with one other key.
        let t = table(
            4,
            vec![
                (vec![0, 0, 0], vec![0.0, 0.0, 0.0, 1.0]),
                (vec![1, 0, 0], vec![1.0, 0.0, 0.0, 0.0]),
                (vec![0, 1, 0], vec![0.0, 1.0, 0.0, 0.0]),
                (vec![0, 0, 1], vec![0.0, 0.0, 1.0, 0.0]),
            ],
        );
        let analysis = analyze_features(&t, 3, None).unwrap();
        assert!(close(analysis.features[0].delta, 2f64.ln() / 2.0));
        assert_eq!(analysis.kept(), vec![0, 1, 2], "{analysis:?}");
    }

    #[test]
    fn tables_without_features_evidence_or_a_good_threshold_are_refused() {
        let t = table(2, vec![(vec![0, 0], vec![1.0, 0.0])]);
        assert_eq!(
            analyze_features(&t, 0, None),
            Err(SelectionError::NoFeatures)
        );
        assert_eq!(
            analyze_features(&table(2, vec![]), 2, None),
            Err(SelectionError::NoEvidence)
        );
        assert!(matches!(
            analyze_features(&t, 3, None),
            Err(SelectionError::KeyLength {
                expected: 3,
                got: 2,
                ..
            })
        ));
        for bad in [f64::NAN, f64::INFINITY, -0.5] {
            assert!(matches!(
                analyze_features(&t, 2, Some(bad)),
                Err(SelectionError::Threshold(_))
            ));
        }
    }

    /// Tables over keys of `n_features` small values and 2 to 5 actions.
    fn tables() -> impl Strategy<Value = (PriorTable, usize)> {
        (1usize..5, 2usize..6).prop_flat_map(|(n_features, n_actions)| {
            let entry = (
                prop::collection::vec(0i64..3, n_features),
                prop::collection::vec(prop_oneof![Just(0.0), 0.0..5.0], n_actions),
            );
            prop::collection::vec(entry, 1..30).prop_map(move |entries| {
                let mut entries = entries;
                // A count in the last entry, which no repeated key replaces,
                // so the table holds evidence.
                let last = entries.len() - 1;
                entries[last].1[0] += 1.0;
                (table(n_actions, entries), n_features)
            })
        })
    }

    proptest! {
        #[test]
        fn entropies_lie_between_zero_and_the_log_of_the_actions((t, n) in tables()) {
            let analysis = analyze_features(&t, n, None).unwrap();
            let top = (t.n_actions() as f64).ln() + 1e-12;
            prop_assert!((0.0..=top).contains(&analysis.entropy));
            for f in &analysis.features {
                prop_assert!((0.0..=top).contains(&f.entropy_without));
            }
        }

        #[test]
        fn removing_a_feature_never_lowers_the_entropy((t, n) in tables()) {
            let analysis = analyze_features(&t, n, None).unwrap();
            for f in &analysis.features {
                prop_assert!(f.entropy_without >= analysis.entropy - 1e-12);
                prop_assert!(f.delta >= 0.0);
            }
        }

        #[test]
        fn a_feature_that_copies_another_has_delta_zero((t, n) in tables(), copied in 0usize..4) {
            let copied = copied % n;
            let doubled = table(
                t.n_actions(),
                t.evidence()
                    .map(|(k, c)| {
                        let mut values = k.values().to_vec();
                        values.push(values[copied]);
                        (values, c.to_vec())
                    })
                    .collect(),
            );
            let analysis = analyze_features(&doubled, n + 1, None).unwrap();
            prop_assert_eq!(analysis.features[n].delta, 0.0);
            prop_assert_eq!(analysis.features[copied].delta, 0.0);
            prop_assert!(close(analysis.entropy, weighted_entropy(&t)));
        }

        #[test]
        fn the_analysis_ignores_the_pseudocount((t, n) in tables()) {
            let other = PriorTable::from_evidence(
                t.n_actions(),
                &Pseudocount::Uniform(50.0),
                t.evidence().map(|(k, c)| (k.clone(), c.to_vec())),
                1,
            )
            .unwrap();
            prop_assert_eq!(analyze_features(&t, n, None), analyze_features(&other, n, None));
        }
    }
}
