pub mod domain;
pub mod mdp;
pub mod model;
pub mod prior;
pub mod solver;
pub mod store;
