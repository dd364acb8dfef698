//! Exploratory draws weighed by what the learner has learnt, beyond the
//! paper: theta(a) exp((Q(s, a) - Q0(s, a)) / T), Q0 the state's initial
//! values (shaped by the prior or not). An action whose value fell since the
//! start (a wall, a wrong procurement, a loop the prior keeps drawing) loses
//! its share whatever the prior says; untried actions keep theirs. With Q0
//! shaped by beta = T the draw is a softmax of Q / T, and theta itself until
//! something is learnt. The rule is the learner's, not the prior's: a flat
//! prior is weighed too, so that the uniform arm explores by it as well.
//! (Under the Dirichlet draw theta is the draw, so the softmax holds for
//! the mean draw only.)

use super::DEFAULT_SHAPING;

/// The temperature T in units of Q: the shaping's beta, so that together
/// they draw a softmax of Q / beta (chosen by measurement, docs/results.md).
pub const DEFAULT_TEMPERATURE: f64 = DEFAULT_SHAPING;

/// Each action's weight theta(a) exp((learnt(a) - most) / t), not
/// normalised, where `learnt(a)` is Q(s, a) - Q0(s, a), asked once per
/// action, and `most` the largest of them among the actions theta leaves
/// any mass, so that the weights stay finite and one of them is theta's.
pub(super) fn weights(
    theta: impl IntoIterator<Item = f64>,
    learnt: impl Fn(usize) -> f64,
    t: f64,
) -> Vec<f64> {
    let mut weights: Vec<f64> = theta.into_iter().collect();
    let learnt: Vec<f64> = (0..weights.len()).map(learnt).collect();
    let most = weights
        .iter()
        .zip(&learnt)
        .filter(|&(&p, _)| p > 0.0)
        .map(|(_, &l)| l)
        .fold(f64::NEG_INFINITY, f64::max);
    // An action theta leaves no mass keeps none, however much it learnt.
    for (w, l) in weights.iter_mut().zip(learnt).filter(|(w, _)| **w > 0.0) {
        *w *= ((l - most) / t).exp();
    }
    weights
}

/// The action whose share of `weights` holds `u` in [0, 1); None when
/// they leave nothing to draw from (every theta zero).
pub(super) fn action_at(weights: &[f64], u: f64) -> Option<usize> {
    let target = u * drawable_total(weights)?;
    let mut cumulative = 0.0;
    let mut last = None;
    for (a, &w) in weights.iter().enumerate().filter(|&(_, &w)| w > 0.0) {
        cumulative += w;
        last = Some(a);
        if target < cumulative {
            break;
        }
    }
    // Past the last share only by rounding: the last action with weight.
    last
}

/// `theta` (a pmf) reweighed in place; left as it is when the weights leave
/// nothing to draw from.
pub(super) fn reweigh(theta: &mut [f64], learnt: impl Fn(usize) -> f64, t: f64) {
    let weighed = weights(theta.iter().copied(), learnt, t);
    if let Some(total) = drawable_total(&weighed) {
        for (p, w) in theta.iter_mut().zip(weighed) {
            *p = w / total;
        }
    }
}

/// The sum of `weights`, where it leaves something to draw from.
fn drawable_total(weights: &[f64]) -> Option<f64> {
    let total: f64 = weights.iter().sum();
    (total.is_finite() && total > 0.0).then_some(total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn with_nothing_learnt_the_weights_are_theta() {
        let theta = [0.5, 0.3, 0.2];
        assert_eq!(weights(theta, |_| -4.0, 3.0), theta);
    }

    #[test]
    fn an_action_whose_value_fell_by_t_keeps_a_share_e_times_smaller() {
        let weights = weights([0.5, 0.5], |a| [-2.0, 1.0][a], 3.0);
        assert_eq!(weights[1], 0.5);
        assert!((weights[0] - 0.5 * (-1.0f64).exp()).abs() < 1e-15);
    }

    #[test]
    fn an_action_theta_leaves_no_mass_cannot_underflow_the_others() {
        // Action 0 learnt far more than the others but theta excludes it:
        // measured from it, every other weight would underflow to 0.
        let weights = weights([0.0, 0.5, 0.5], |a| [1e6, 0.0, -3.0][a], 3.0);
        assert_eq!(weights[..2], [0.0, 0.5]);
        assert!((weights[2] - 0.5 * (-1.0f64).exp()).abs() < 1e-15);
    }

    #[test]
    fn the_drawn_action_is_the_one_whose_share_holds_u() {
        let weights = [2.0, 0.0, 1.0, 1.0];
        let drawn: Vec<Option<usize>> = [0.0, 0.49, 0.5, 0.74, 0.75, 1.0 - 1e-16]
            .iter()
            .map(|&u| action_at(&weights, u))
            .collect();
        assert_eq!(drawn, [0, 0, 2, 2, 3, 3].map(Some));
        assert_eq!(action_at(&[0.0, 0.0], 0.3), None);
    }

    #[test]
    fn reweighing_keeps_a_pmf_and_leaves_one_with_nothing_to_draw_as_it_was() {
        let mut theta = [0.25, 0.75];
        reweigh(&mut theta, |a| [0.0, -3.0f64.ln()][a], 1.0);
        assert!((theta[0] - 0.5).abs() < 1e-12 && (theta[1] - 0.5).abs() < 1e-12);
        let mut nothing = [0.0, 0.0];
        reweigh(&mut nothing, |_| 0.0, 1.0);
        assert_eq!(nothing, [0.0, 0.0]);
    }
}
