//! The factory domains of the paper: the fixed factory, the modified-factory
//! generator, tasks compiled to a [`DenseMdp`](crate::engine::mdp::DenseMdp), the prior
//! keys of every scheme, and the hand-made priors of Figure 2.
//!
//! The rules are those of `docs/factory.md`; this module is their only
//! implementation. Pure code: no I/O, randomness only through a seed or the
//! caller's RNG.
//!
//! # Coordinates and components
//!
//! `x` runs west to east, `y` south to north; North is `y + 1`. Component `i`
//! of the rules (1..=9) is index `i - 1` here.
//!
//! # Key formats
//!
//! Keys travel on the wire and into the store, so their layout is fixed.
//! Terrain values are the [`Terrain`] codes: free 0, wall 1, procurement point
//! 2, assembly point 3, express 4 (the start cell is free; only the fixed
//! factory has express cells). Cells outside the grid read as wall. The flag
//! is 0 while some task component is unprocured, 1 when all are procured but
//! some are not assembled, 2 when all are assembled.
//!
//! | scheme | name | values |
//! |---|---|---|
//! | [`KeyScheme::State`] | `factory.state` | `[x, y, o_1, ..., o_9]` |
//! | [`KeyScheme::CellFlag`] | `factory.cell_flag` | `[x, y, flag]` |
//! | [`KeyScheme::Phi1`] | `factory.phi1` | `[t(cell), flag]` |
//! | [`KeyScheme::Phi2`] | `factory.phi2` | `[t(N), t(S), t(E), t(W)]` |
//! | [`KeyScheme::Phi3`] | `factory.phi3` | `[t(cell), t(N), t(S), t(E), t(W), flag]` |
//! | [`KeyScheme::Phi4`] | `factory.phi4` | the 3 x 3 window, then flag (10 values) |
//! | [`KeyScheme::Rich`] | `factory.rich` | `[t(cell), t(N), t(S), t(E), t(W), t(NE), t(NW), t(SE), t(SW), flag, work_dx, work_dy]` |
//! | [`KeyScheme::RichSubset`] | (none) | the rich values of the subset, in that order |
//!
//! In a state key, `o_i` is 1 if component `i` is in the task and still to be
//! procured, 2 if it is held (procured, not yet assembled), and 0 if nothing is
//! owed on it (not in the task, or already assembled): two tasks share a key
//! exactly when the agent stands in the same cell with the same work
//! outstanding. The phi4 window is row-major from the north row (`y + 1`) to
//! the south row (`y - 1`), west to east within each row. `work_dx` and
//! `work_dy` are the signs (-1, 0, 1) of the offset from the cell to the
//! nearest station where work is owed: a procurement point of a component
//! still to procure while there is one, else an assembly point of a held
//! component (nearest by Manhattan distance, ties to the lower component;
//! both 0 with nothing owed).

mod features;
mod hand;
mod layout;
mod modified;
mod task;

pub use features::{KeyScheme, RICH_FEATURES, RichFeatures};
pub use hand::{HandPrior, hand_prior_counts};
pub use layout::Layout;
pub use task::{FactoryState, FactoryTask, SolvedTask, Status, Task};

pub const N_ACTIONS: usize = 6;
/// The actions' names in id order, as a factory domain definition lists them.
pub const ACTION_NAMES: [&str; N_ACTIONS] =
    ["north", "south", "east", "west", "procure", "assemble"];
pub const N_COMPONENTS: usize = 9;

/// Reward for moving onto a free, station or start cell.
pub const MOVE_REWARD: f64 = -2.0;
/// Reward for moving onto an express route cell.
pub const EXPRESS_REWARD: f64 = -1.0;
/// Reward for moving into a wall (the agent stays put).
pub const COLLISION_REWARD: f64 = -100.0;
/// Reward for a Procure or Assemble that does its job.
pub const SUCCESS_REWARD: f64 = 10.0;
/// Reward for a Procure or Assemble that does nothing.
pub const FAILURE_REWARD: f64 = -10.0;
/// Paid on top of [`SUCCESS_REWARD`] by the assembly that completes the task.
pub const COMPLETION_BONUS: f64 = 100.0;

/// The six actions; the discriminant is the action id on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Action {
    North = 0,
    South = 1,
    East = 2,
    West = 3,
    Procure = 4,
    Assemble = 5,
}

impl Action {
    pub const ALL: [Action; N_ACTIONS] = [
        Action::North,
        Action::South,
        Action::East,
        Action::West,
        Action::Procure,
        Action::Assemble,
    ];

    /// The four movement actions, in id order.
    pub const MOVES: [Action; 4] = [Action::North, Action::South, Action::East, Action::West];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn from_index(index: usize) -> Option<Action> {
        Action::ALL.get(index).copied()
    }

    /// The action's name as a domain definition lists it.
    pub fn name(self) -> &'static str {
        ACTION_NAMES[self.index()]
    }

    /// The cell offset of a movement action; None for Procure and Assemble.
    pub fn delta(self) -> Option<(i64, i64)> {
        match self {
            Action::North => Some((0, 1)),
            Action::South => Some((0, -1)),
            Action::East => Some((1, 0)),
            Action::West => Some((-1, 0)),
            Action::Procure | Action::Assemble => None,
        }
    }
}

/// The terrain class of a cell; the discriminant is its value in keys.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Terrain {
    Free = 0,
    Wall = 1,
    Procure = 2,
    Assemble = 3,
    Express = 4,
}

impl Terrain {
    /// The terrain's value in a key.
    pub fn code(self) -> i64 {
        self as i64
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DomainError {
    #[error("a task needs at least one component")]
    EmptyTask,
    #[error("component {0} is out of range (components are 0..{N_COMPONENTS})")]
    ComponentOutOfRange(u8),
    #[error("component {0} appears more than once")]
    DuplicateComponent(u8),
    #[error("unknown key scheme {0:?}")]
    UnknownKeyScheme(String),
    #[error("map rows must be non-empty and all of one length")]
    MapShape,
    #[error("map symbol {symbol:?} at ({x}, {y}) is not one of # . = 1-9 A-I S")]
    MapSymbol { symbol: char, x: i64, y: i64 },
    #[error("map has {count} cells marked {symbol:?}, exactly one is required")]
    MapSymbolCount { symbol: char, count: usize },
    #[error("only {reachable} of the {open} non-wall cells are reachable from the start")]
    Disconnected { reachable: usize, open: usize },
    #[error("cell ({x}, {y}) is not a non-wall cell of the layout")]
    NotOpen { x: i64, y: i64 },
    #[error("{got} statuses given for a task of {expected} components")]
    StatusCount { expected: usize, got: usize },
}
