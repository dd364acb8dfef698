//! Draws from Dir(alpha) for any number of actions.
//!
//! rand_distr's `Dirichlet` fixes the dimension at compile time, so this uses
//! its `Gamma` directly: theta_i = g_i / sum g, g_i ~ Gamma(alpha_i, 1). Small
//! concentrations are drawn in log space (Gamma(a) = Gamma(a + 1) * U^(1/a)) so
//! that they cannot all underflow to zero.

use rand::Rng;
use rand_distr::{Distribution, Gamma};

/// theta ~ Dir(alpha). Every alpha must be finite and positive.
pub fn sample_dirichlet<R: Rng + ?Sized>(alpha: &[f64], rng: &mut R) -> Vec<f64> {
    let log_gammas: Vec<f64> = alpha.iter().map(|&a| log_gamma_draw(a, rng)).collect();
    let max = log_gammas.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let weights: Vec<f64> = log_gammas.iter().map(|lg| (lg - max).exp()).collect();
    let total: f64 = weights.iter().sum();
    weights.iter().map(|w| w / total).collect()
}

fn log_gamma_draw<R: Rng + ?Sized>(shape: f64, rng: &mut R) -> f64 {
    assert!(
        shape.is_finite() && shape > 0.0,
        "dirichlet concentration must be finite and positive, got {shape}"
    );
    if shape >= 1.0 {
        let gamma = Gamma::new(shape, 1.0).expect("shape checked above");
        return gamma.sample(rng).ln();
    }
    let gamma = Gamma::new(shape + 1.0, 1.0).expect("shape checked above");
    let u: f64 = rng.random::<f64>();
    // u is in [0, 1): map 0 to the smallest positive value so ln stays finite.
    let u = u.max(f64::MIN_POSITIVE);
    gamma.sample(rng).ln() + u.ln() / shape
}
