//! The session learner's settings the engine's tests start from: the
//! paper's epsilon-QSAP as a session runs it, for up to 100,000 states.

use action_priors::engine::learner::{
    Exploration, ExplorationDraw, OnlineConfig, Schedule, TieBreak,
};

pub fn config() -> OnlineConfig {
    OnlineConfig {
        epsilon: Schedule::Exponential {
            start: 0.9,
            decay: 0.995,
            floor: 0.1,
        },
        learning_rate: Schedule::Constant(0.5),
        gamma: 0.99,
        initial_q: 0.0,
        tie_break: TieBreak::Uniform,
        draw: ExplorationDraw::Mean,
        exploration: Exploration::Paper,
        max_states: 100_000,
    }
}
