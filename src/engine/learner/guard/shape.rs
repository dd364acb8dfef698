//! Initial Q values shaped by the prior, beyond the paper: Q0(s, a) = q0 +
//! beta ln(alpha(a) / max alpha) at a state whose prior is not flat. Greedy
//! steps then follow the prior's favourite until a few of its costs outweigh
//! the shaping, where with Q0 = q0 only the exploratory draws use the prior.

use super::flat;
use crate::engine::learner::{ExplorationPrior, QTable};
use crate::engine::mdp::StateId;

/// The shaping's scale beta in units of Q (chosen by measurement,
/// docs/results.md).
pub const DEFAULT_SHAPING: f64 = 3.0;

/// The shaped initial value of each action of a state with prior counts
/// `alpha`; None for a flat prior (equal counts up to rounding), whose row
/// stays at q0, so that a uniform prior's learner stays the paper's bit for
/// bit.
fn shaping(alpha: &[f64], initial_q: f64, beta: f64) -> Option<impl Fn(usize) -> f64 + '_> {
    let most = alpha.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if most.is_nan() || most <= 0.0 || flat(alpha.iter().map(|&a| a / most)) {
        return None;
    }
    // Counts are positive; the floor keeps a vanishing one finite.
    Some(move |a: usize| initial_q + beta * (alpha[a] / most).max(f64::MIN_POSITIVE).ln())
}

/// Writes the shaped initial values of a state with prior counts `alpha`
/// into `row`; a flat prior leaves `row` as it is.
pub(super) fn shape_row(row: &mut [f64], alpha: &[f64], initial_q: f64, beta: f64) {
    if let Some(value) = shaping(alpha, initial_q, beta) {
        for (a, q) in row.iter_mut().enumerate() {
            *q = value(a);
        }
    }
}

/// Q0(s, a) of each action of a state with prior counts `alpha`: shaped by
/// `beta` where it is given and the prior is not flat, else q0.
pub(super) fn initial_value(
    alpha: &[f64],
    initial_q: f64,
    beta: Option<f64>,
) -> impl Fn(usize) -> f64 + '_ {
    let shaped = beta.and_then(|beta| shaping(alpha, initial_q, beta));
    move |a| shaped.as_ref().map_or(initial_q, |value| value(a))
}

/// Every row of `q` shaped by its state's prior counts.
pub(super) fn shape_table(q: &mut QTable, prior: &ExplorationPrior, initial_q: f64, beta: f64) {
    for state in 0..q.n_states() as StateId {
        shape_row(q.row_mut(state), prior.counts(state), initial_q, beta);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_close(got: &[f64], expected: &[f64]) {
        let close = got.len() == expected.len()
            && got.iter().zip(expected).all(|(g, e)| (g - e).abs() < 1e-6);
        assert!(close, "{got:?} against {expected:?}");
    }

    #[test]
    fn a_shaped_row_is_q0_plus_beta_times_the_log_of_each_counts_share_of_the_largest() {
        let mut row = [0.5; 3];
        shape_row(&mut row, &[4.0, 2.0, 1.0], 0.5, 3.0);
        // ln(1/2) = -0.693147..., ln(1/4) = -1.386294...
        assert_close(&row, &[0.5, 0.5 - 2.079442, 0.5 - 4.158883]);
    }

    #[test]
    fn a_flat_prior_leaves_its_row_as_it_was() {
        let mut row = [1.0, 2.0];
        shape_row(&mut row, &[7.0, 7.0], 0.0, 3.0);
        assert_eq!(row, [1.0, 2.0]);
        shape_row(&mut row, &[7.0, 7.0 * (1.0 + 1e-12)], 0.0, 3.0);
        assert_eq!(row, [1.0, 2.0]);
    }

    #[test]
    fn the_initial_value_is_the_shaped_one_where_the_prior_shapes_and_q0_elsewhere() {
        let mut row = [0.5; 3];
        shape_row(&mut row, &[4.0, 2.0, 1.0], 0.5, 3.0);
        let shaped = initial_value(&[4.0, 2.0, 1.0], 0.5, Some(3.0));
        assert_eq!([shaped(0), shaped(1), shaped(2)], row);
        let unshaped = initial_value(&[4.0, 2.0, 1.0], 0.5, None);
        assert_eq!([unshaped(0), unshaped(2)], [0.5, 0.5]);
        let flat = initial_value(&[7.0, 7.0], 0.5, Some(3.0));
        assert_eq!([flat(0), flat(1)], [0.5, 0.5]);
    }

    #[test]
    fn a_table_is_shaped_row_by_row_and_its_flat_rows_are_not() {
        let prior = ExplorationPrior::from_counts(3, 2, |state, c| {
            c.copy_from_slice(&[[1.0, 1.0], [1.0, 2.0], [3.0, 1.0]][state as usize])
        });
        let mut q = QTable::new(3, 2, -1.0);
        shape_table(&mut q, &prior, -1.0, 2.0);
        assert_eq!(q.row(0), [-1.0, -1.0]);
        // 2 ln(1/2) = -1.386294..., 2 ln(1/3) = -2.197225...
        assert_close(q.row(1), &[-2.386294, -1.0]);
        assert_close(q.row(2), &[-1.0, -3.197225]);
    }
}
