//! Tasks, and one task on one layout compiled to a dense MDP.

use std::sync::Arc;

use rand::Rng;
use rand::seq::index;

use super::features::Owed;
use super::{
    Action, COLLISION_REWARD, COMPLETION_BONUS, DomainError, EXPRESS_REWARD, FAILURE_REWARD,
    KeyScheme, Layout, MOVE_REWARD, N_COMPONENTS, SUCCESS_REWARD, Terrain,
};
use crate::engine::mdp::{DenseMdp, StateId};
use crate::engine::prior::Key;
use crate::engine::solver::{Solution, value_iteration};

/// The components to procure and assemble: non-empty, distinct, each in
/// 0..9, kept sorted.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Task {
    components: Vec<u8>,
}

impl Task {
    /// The task of these components, in any order.
    pub fn new(components: &[u8]) -> Result<Task, DomainError> {
        if components.is_empty() {
            return Err(DomainError::EmptyTask);
        }
        if let Some(&c) = components.iter().find(|&&c| c as usize >= N_COMPONENTS) {
            return Err(DomainError::ComponentOutOfRange(c));
        }
        let mut components = components.to_vec();
        components.sort_unstable();
        if let Some(pair) = components.windows(2).find(|pair| pair[0] == pair[1]) {
            return Err(DomainError::DuplicateComponent(pair[0]));
        }
        Ok(Task { components })
    }

    /// A task of `size` components, uniform among the tasks of that size.
    ///
    /// # Panics
    ///
    /// If `size` is not in 1..=9.
    pub fn random<R: Rng + ?Sized>(size: usize, rng: &mut R) -> Task {
        assert!(
            (1..=N_COMPONENTS).contains(&size),
            "a task has 1 to {N_COMPONENTS} components, not {size}"
        );
        let mut components: Vec<u8> = index::sample(rng, N_COMPONENTS, size)
            .into_iter()
            .map(|c| c as u8)
            .collect();
        components.sort_unstable();
        Task { components }
    }

    /// The components, sorted.
    pub fn components(&self) -> &[u8] {
        &self.components
    }

    /// The component's position in [`Task::components`], if it is in the task.
    fn position(&self, component: u8) -> Option<usize> {
        self.components.binary_search(&component).ok()
    }
}

/// Where a task component stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Status {
    Unprocured = 0,
    Procured = 1,
    Assembled = 2,
}

impl Status {
    const ALL: [Status; 3] = [Status::Unprocured, Status::Procured, Status::Assembled];
}

/// A learner state spelled out: the agent's cell and the status of each task
/// component, in the order of [`Task::components`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FactoryState {
    pub cell: (i64, i64),
    pub status: Vec<Status>,
}

/// One task on one layout, compiled to a [`DenseMdp`].
///
/// State ids are `digits * open_cells + cell` for the open-cell index `cell`
/// (see [`Layout`]) and `digits = sum_j status_j * 3^j`, the statuses of the
/// `k` task components as base-3 digits (unprocured 0, procured 1,
/// assembled 2), so a task of `k` components has `open_cells * 3^k` states.
/// The statuses change only at stations, so an episode spends long
/// stretches among the states of one `digits`: numbered together, their
/// rows of transitions and Q values share a few kilobytes of cache instead
/// of lying 3^k rows apart. A state is terminal when every
/// component is assembled; the start is the layout's start with nothing done.
#[derive(Clone, Debug)]
pub struct FactoryTask {
    layout: Arc<Layout>,
    task: Task,
    /// 3^k: the number of status combinations.
    combinations: u32,
    mdp: DenseMdp,
}

impl FactoryTask {
    pub fn new(layout: Arc<Layout>, task: Task) -> FactoryTask {
        let combinations = 3u32.pow(task.components().len() as u32);
        let mdp = compile(&layout, &task, combinations);
        FactoryTask {
            layout,
            task,
            combinations,
            mdp,
        }
    }

    pub fn mdp(&self) -> &DenseMdp {
        &self.mdp
    }

    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The task's floor, to share.
    pub fn shared_layout(&self) -> &Arc<Layout> {
        &self.layout
    }

    pub fn task(&self) -> &Task {
        &self.task
    }

    /// The id of the state with the agent at `cell` and the given statuses.
    pub fn state_id(&self, cell: (i64, i64), status: &[Status]) -> Result<StateId, DomainError> {
        let expected = self.task.components().len();
        if status.len() != expected {
            return Err(DomainError::StatusCount {
                expected,
                got: status.len(),
            });
        }
        let index = self
            .layout
            .open_index(cell.0, cell.1)
            .ok_or(DomainError::NotOpen {
                x: cell.0,
                y: cell.1,
            })?;
        let digits = status.iter().rev().fold(0, |acc, &s| acc * 3 + s as u32);
        Ok(number(self.layout.open_cells(), index, digits))
    }

    /// The state `state` spelled out.
    pub fn state(&self, state: StateId) -> FactoryState {
        let (cell, digits) = self.split(state);
        FactoryState {
            cell,
            status: self.statuses(digits).collect(),
        }
    }

    /// The prior key of a learner state under `scheme` (formats in the
    /// [module docs](super)).
    pub fn key(&self, state: StateId, scheme: KeyScheme) -> Key {
        let mut key = Key(Vec::with_capacity(scheme.feature_names().len()));
        self.write_key(state, scheme, &mut key);
        key
    }

    /// [`FactoryTask::key`] written over `key`, reusing its allocation.
    pub fn write_key(&self, state: StateId, scheme: KeyScheme, key: &mut Key) {
        let (cell, digits) = self.split(state);
        scheme.write_key(&self.layout, cell, &self.owed(digits), key);
    }

    /// The key group ([`KeyScheme::group`]) of each combination of statuses,
    /// in the order of their digits: state `s` has the key of group
    /// `groups[s / open_cells]` at open cell `s % open_cells`.
    /// None for the schemes without groups.
    pub fn key_groups(&self, scheme: KeyScheme) -> Option<Vec<u32>> {
        (0..self.combinations)
            .map(|digits| scheme.group(&self.owed(digits)))
            .collect()
    }

    fn owed(&self, digits: u32) -> Owed {
        let mut owed: Owed = [0; N_COMPONENTS];
        for (&component, status) in self.task.components().iter().zip(self.statuses(digits)) {
            owed[component as usize] = match status {
                Status::Unprocured => 1,
                Status::Procured => 2,
                Status::Assembled => 0,
            };
        }
        owed
    }

    /// Every non-terminal state's key under `scheme` with its tied-best
    /// actions from `solution` (a solution of this task's MDP). Entries of
    /// states that share a key each appear.
    pub fn policy_entries(&self, solution: &Solution, scheme: KeyScheme) -> Vec<(Key, Vec<usize>)> {
        self.entries(scheme, |s| solution.best_actions(s))
    }

    /// [`FactoryTask::policy_entries`] from what [`FactoryTask::solve`] kept.
    pub fn solved_policy_entries(
        &self,
        solved: &SolvedTask,
        scheme: KeyScheme,
    ) -> Vec<(Key, Vec<usize>)> {
        self.entries(scheme, |s| solved.best_actions(s))
    }

    /// Solves the task by value iteration, keeping only what runs read.
    pub fn solve(&self, gamma: f64) -> SolvedTask {
        let solution = value_iteration(&self.mdp, gamma);
        let best = (0..self.mdp.n_states() as StateId)
            .map(|s| {
                solution
                    .best_actions(s)
                    .iter()
                    .fold(0u8, |mask, &a| mask | 1 << a)
            })
            .collect();
        SolvedTask {
            best,
            optimal_return: solution.optimal_return(),
        }
    }

    /// Calls `f` with the keys of the task's non-terminal states under
    /// `scheme`, each with how many of its states have each action among
    /// their tied-best in `solved`: summed, the evidence that
    /// [`FactoryTask::solved_policy_entries`] adds with weight 1. A key is
    /// built once per cell and per class of statuses that it cannot tell
    /// apart (all those of one flag, say), not once per state; keys that
    /// pool cells come once per cell.
    pub fn for_each_solved_key(
        &self,
        solved: &SolvedTask,
        scheme: KeyScheme,
        mut f: impl FnMut(&Key, &[f64]),
    ) {
        // Combinations whose keys the scheme cannot tell apart on a cell share
        // a class; each class's key is built from its first combination.
        let mut first_of_class: Vec<u32> = Vec::new();
        let mut new_class = |digits| {
            first_of_class.push(digits);
            first_of_class.len() - 1
        };
        let mut pooled_classes = [None; 3];
        let class_of: Vec<usize> = (0..self.combinations)
            .map(|digits| match scheme.owed_class(&self.owed(digits)) {
                Some(c) => *pooled_classes[c as usize].get_or_insert_with(|| new_class(digits)),
                None => new_class(digits),
            })
            .collect();
        let cells = self.layout.open_cells();
        let n_actions = Action::ALL.len();
        let mut counts = vec![0.0; first_of_class.len() * cells * n_actions];
        for state in (0..self.mdp.n_states() as StateId).filter(|&s| !self.mdp.is_terminal(s)) {
            let (cell, digits) = self.cell_and_digits(state);
            let row = (class_of[digits as usize] * cells + cell) * n_actions;
            for a in solved.best_actions_iter(state) {
                counts[row + a] += 1.0;
            }
        }
        let mut key = Key(Vec::with_capacity(scheme.feature_names().len()));
        for (row, counts) in counts.chunks_exact(n_actions).enumerate() {
            // A counted state has at least one best action.
            if counts.iter().any(|&c| c != 0.0) {
                let (class, cell) = (row / cells, row % cells);
                self.write_key(number(cells, cell, first_of_class[class]), scheme, &mut key);
                f(&key, counts);
            }
        }
    }

    fn entries(
        &self,
        scheme: KeyScheme,
        best_actions: impl Fn(StateId) -> Vec<usize>,
    ) -> Vec<(Key, Vec<usize>)> {
        (0..self.mdp.n_states() as StateId)
            .filter(|&s| !self.mdp.is_terminal(s))
            .map(|s| (self.key(s, scheme), best_actions(s)))
            .collect()
    }

    fn split(&self, state: StateId) -> ((i64, i64), u32) {
        let (cell, digits) = self.cell_and_digits(state);
        (self.layout.open_cell(cell), digits)
    }

    /// The open-cell index and the status digits of `state`: the inverse of
    /// its numbering.
    pub(crate) fn cell_and_digits(&self, state: StateId) -> (usize, u32) {
        let cells = self.layout.open_cells() as u32;
        ((state % cells) as usize, state / cells)
    }

    fn statuses(&self, digits: u32) -> impl Iterator<Item = Status> + use<> {
        let k = self.task.components().len() as u32;
        (0..k).map(move |j| Status::ALL[(digits / 3u32.pow(j) % 3) as usize])
    }
}

/// A solved task as runs keep it: the tied-best actions of every state as
/// one bit per action (a fiftieth of the [`Solution`]'s size, so that many
/// can be kept) and the optimal return.
#[derive(Clone, Debug, PartialEq)]
pub struct SolvedTask {
    best: Vec<u8>,
    optimal_return: f64,
}

const _: () = assert!(Action::ALL.len() <= u8::BITS as usize);

impl SolvedTask {
    /// [`Solution::optimal_return`].
    pub fn optimal_return(&self) -> f64 {
        self.optimal_return
    }

    /// [`Solution::best_actions`].
    pub fn best_actions(&self, state: StateId) -> Vec<usize> {
        self.best_actions_iter(state).collect()
    }

    /// The tied-best actions at `state` as one bit per action.
    pub fn best_mask(&self, state: StateId) -> u8 {
        self.best[state as usize]
    }

    fn best_actions_iter(&self, state: StateId) -> impl Iterator<Item = usize> + use<> {
        let mask = self.best_mask(state);
        (0..Action::ALL.len()).filter(move |&a| mask & 1 << a != 0)
    }
}

/// The id of the state at open cell `cell` with status digits `digits`, on
/// a layout of `cells` open cells (see [`FactoryTask`]).
fn number(cells: usize, cell: usize, digits: u32) -> StateId {
    digits * cells as u32 + cell as u32
}

/// A cell's moves (the cell reached and its reward, in [`Action::MOVES`]
/// order), and the place values of the status digits of the components
/// procured and assembled there.
struct CellDynamics {
    moves: [(usize, f64); 4],
    procure_digit: Option<u32>,
    assemble_digit: Option<u32>,
}

/// The dynamics and rewards of `docs/factory.md` over every state.
fn compile(layout: &Layout, task: &Task, combinations: u32) -> DenseMdp {
    let all_assembled = combinations - 1;
    let n_states = layout.open_cells() * combinations as usize;
    let mut next = Vec::with_capacity(n_states * Action::ALL.len());
    let mut reward = Vec::with_capacity(n_states * Action::ALL.len());
    let mut terminal = Vec::with_capacity(n_states);
    let cells = layout.open_cells();
    let id = |cell: usize, digits: u32| number(cells, cell, digits);
    // The place value of the status digit of the task component whose
    // station a cell is, if any.
    let digit_of = |component: Option<u8>| {
        let position = task.position(component?)?;
        Some(3u32.pow(position as u32))
    };
    // What a cell does whatever the statuses, worked out once rather than
    // once per combination.
    let dynamics: Vec<CellDynamics> = (0..cells)
        .map(|cell| {
            let here = layout.open_cell(cell);
            let moves = Action::MOVES.map(|action| match layout.neighbour(cell, action) {
                Some(to) => {
                    let (x, y) = layout.open_cell(to);
                    let r = if layout.terrain(x, y) == Terrain::Express {
                        EXPRESS_REWARD
                    } else {
                        MOVE_REWARD
                    };
                    (to, r)
                }
                None => (cell, COLLISION_REWARD),
            });
            CellDynamics {
                moves,
                procure_digit: digit_of(layout.procure_at(here)),
                assemble_digit: digit_of(layout.assembly_at(here)),
            }
        })
        .collect();
    for digits in 0..combinations {
        for (cell, here) in dynamics.iter().enumerate() {
            terminal.push(digits == all_assembled);
            for (to, r) in here.moves {
                next.push(id(to, digits));
                reward.push(r);
            }
            let (to, r) = match here.procure_digit {
                Some(d) if digits / d % 3 == Status::Unprocured as u32 => {
                    (id(cell, digits + d), SUCCESS_REWARD)
                }
                _ => (id(cell, digits), FAILURE_REWARD),
            };
            next.push(to);
            reward.push(r);
            let (to, r) = match here.assemble_digit {
                Some(d) if digits / d % 3 == Status::Procured as u32 => {
                    let after = digits + d;
                    let bonus = if after == all_assembled {
                        COMPLETION_BONUS
                    } else {
                        0.0
                    };
                    (id(cell, after), SUCCESS_REWARD + bonus)
                }
                _ => (id(cell, digits), FAILURE_REWARD),
            };
            next.push(to);
            reward.push(r);
        }
    }
    let start = layout.start();
    let start_cell = layout
        .open_index(start.0, start.1)
        .expect("a layout's start is an open cell");
    DenseMdp::new(Action::ALL.len(), id(start_cell, 0), next, reward, terminal)
}
