//! The pure core: the prior mathematics, the factory domains, the solver, the
//! epsilon-QSAP learner, learning runs and the paper's experiments.
//! Deterministic given a seed; no async, no network, no store.

pub mod domain;
pub mod experiment;
pub mod heap;
pub mod learner;
pub mod mdp;
pub mod prior;
pub mod run;
pub mod solver;
