//! The walk the session benches step: 64 environments cycling through 1000
//! int keys, each one's episode ending every 50 steps.

use action_priors::service::grpc::proto::SessionSteps;

pub const ENVIRONMENTS: usize = 64;
/// Distinct states each environment cycles through, and its episode length.
pub const STATES: u64 = 1000;
pub const EPISODE: u64 = 50;

/// Environment `e`'s state at step `clock`, and whether its episode ends.
pub fn position(clock: u64, e: u64) -> (i64, bool) {
    let t = clock + e * 7;
    ((t % STATES) as i64, t % EPISODE == EPISODE - 1)
}

/// The 64-environment message of step `clock`, a reward of -1 each.
pub fn steps(clock: u64) -> SessionSteps {
    let positions: Vec<(i64, bool)> = (0..ENVIRONMENTS as u64)
        .map(|e| position(clock, e))
        .collect();
    SessionSteps {
        state_width: 1,
        states: positions.iter().flat_map(|p| p.0.to_le_bytes()).collect(),
        rewards: (0..ENVIRONMENTS)
            .flat_map(|_| (-1.0f64).to_le_bytes())
            .collect(),
        terminated: positions.iter().map(|p| u8::from(p.1)).collect(),
        ..Default::default()
    }
}
