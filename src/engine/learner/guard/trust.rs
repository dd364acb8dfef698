//! How far a state's prior is trusted: its evidence, whether it is flat,
//! and how far the state's Q values confirm it.

/// Agreement below this is rounding in theta, not evidence.
const ROUNDING: f64 = 1e-9;

/// The counts of a prior row beyond its flat part, `sum(alpha - min alpha)`:
/// the evidence that tells its actions apart.
pub fn evidence(alpha: &[f64]) -> f64 {
    let least = alpha.iter().copied().fold(f64::INFINITY, f64::min);
    alpha.iter().map(|a| a - least).sum()
}

/// Whether theta is uniform up to rounding: nothing to distrust.
pub(super) fn flat(theta: impl IntoIterator<Item = f64>) -> bool {
    let (least, most) = theta
        .into_iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, m), t| {
            (l.min(t), m.max(t))
        });
    most - least <= ROUNDING
}

/// The weight the prior keeps at a state (the rest goes to uniform): the
/// larger of how far the state's Q values confirm it and `decay`, what the
/// counts leave it ([`Guard::decay`]). Confirmation compares, over the
/// actions tried (whose Q left `initial_q`: an untried action's optimistic
/// value is no evidence), the prior's expectation of their Q with their plain
/// mean: 1 once it lies half their spread above, 0 at or below it. The
/// caller keeps a flat prior whole ([`Guard::weight`]): it has nothing to
/// distrust.
pub fn trust(q: &[f64], theta: impl IntoIterator<Item = f64>, initial_q: f64, decay: f64) -> f64 {
    let (mut tried, mut sum, mut mass, mut weighted) = (0usize, 0.0, 0.0, 0.0);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (&v, t) in q.iter().zip(theta) {
        if v != initial_q {
            tried += 1;
            sum += v;
            mass += t;
            weighted += t * v;
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if tried < 2 || hi <= lo || mass <= 0.0 {
        return decay;
    }
    let agreement = (weighted / mass - sum / tried as f64) / (hi - lo);
    (2.0 * agreement).clamp(0.0, 1.0).max(decay)
}
