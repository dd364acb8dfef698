//! A lifelong run's accumulated prior held densely: where every task is on
//! a floor of one size and the scheme's keys are a cell's coordinates and a
//! key group ([`KeyScheme::groups`]), each solved policy is counted in place
//! at its keys' indices, and a task's prior is read from them, with no key
//! built, hashed or compared. The experiments count their training policies
//! the same way and build the table's keys once at the end.

use std::ops::Range;
use std::sync::{Arc, OnceLock};

use crate::engine::domain::{FactoryTask, KeyScheme, Layout, SolvedTask};
use crate::engine::learner::ExplorationPrior;
use crate::engine::prior::{Key, PriorTable, Pseudocount};

/// A group no policy has counted in yet.
const UNSEEN: u32 = u32::MAX;

/// The evidence of a [`PriorTable`](crate::engine::prior::PriorTable) that
/// starts empty and gains a solved policy per task with weight 1, over its
/// pseudocount: the same counts, bit for bit (sums of whole weights are
/// exact in any order, and an unseen key reads as the pseudocount alone).
#[derive(Clone, Debug)]
pub struct DenseEvidence {
    scheme: KeyScheme,
    n_actions: usize,
    /// A floor of the tasks' size, whose width makes a grid cell's index
    /// `y * width + x`.
    floor: Arc<Layout>,
    /// The floor's grid cells, walls included: the length of a group's page.
    cells: usize,
    pseudocount: Vec<f64>,
    /// The solved policies counted.
    policies: u64,
    /// The table the counts stand for, built once for the runs that need it.
    table: OnceLock<PriorTable>,
    /// The page of each key group, or [`UNSEEN`].
    page_of: Vec<u32>,
    /// Pages of `cells * n_actions` counts, a group's grid cells in order.
    evidence: Vec<f64>,
}

impl DenseEvidence {
    /// Empty evidence under `scheme` for tasks on floors the size of
    /// `floor`; None for a scheme without key groups.
    pub fn new(
        scheme: KeyScheme,
        floor: Arc<Layout>,
        n_actions: usize,
        pseudocount: &[f64],
    ) -> Option<Self> {
        Some(DenseEvidence {
            scheme,
            n_actions,
            cells: floor.width() * floor.height(),
            floor,
            pseudocount: pseudocount.to_vec(),
            policies: 0,
            table: OnceLock::new(),
            page_of: vec![UNSEEN; scheme.groups()?],
            evidence: Vec::new(),
        })
    }

    /// Where the counts of `cell` sit in `page`.
    fn row(&self, page: u32, cell: usize) -> Range<usize> {
        let start = (page as usize * self.cells + cell) * self.n_actions;
        start..start + self.n_actions
    }

    /// The key group of each status combination of `task`, and the grid
    /// cell of each of its open cells.
    fn indices(&self, task: &FactoryTask) -> (Vec<u32>, Vec<usize>) {
        let layout = task.layout();
        assert_eq!(
            layout.size(),
            self.floor_size(),
            "a task on a floor of another size"
        );
        let groups = task
            .key_groups(self.scheme)
            .expect("dense evidence is kept only under schemes with groups");
        let grid_cells = (0..layout.open_cells())
            .map(|open| {
                let (x, y) = layout.open_cell(open);
                y as usize * self.floor.width() + x as usize
            })
            .collect();
        (groups, grid_cells)
    }

    /// Eq. (5) with weight 1 at every non-terminal state of `task`, for its
    /// tied-best actions in `solved`.
    pub fn add_solved(&mut self, task: &FactoryTask, solved: &SolvedTask) {
        let (groups, grid_cells) = self.indices(task);
        self.policies += 1;
        self.table = OnceLock::new();
        let mdp = task.mdp();
        let n_actions = self.n_actions;
        for state in 0..mdp.n_states() as u32 {
            if mdp.is_terminal(state) {
                continue;
            }
            let (cell, group) = split(task, state, &groups, &grid_cells);
            let page = match self.page_of[group as usize] {
                UNSEEN => {
                    let page = (self.evidence.len() / (self.cells * n_actions)) as u32;
                    self.evidence
                        .resize(self.evidence.len() + self.cells * n_actions, 0.0);
                    self.page_of[group as usize] = page;
                    page
                }
                page => page,
            };
            let row = self.row(page, cell);
            let counts = &mut self.evidence[row];
            let mask = solved.best_mask(state);
            for (a, count) in counts.iter_mut().enumerate() {
                if mask & 1 << a != 0 {
                    *count += 1.0;
                }
            }
        }
    }

    /// The prior `task` explores with: what
    /// [`PriorSource::Learned`](super::PriorSource::Learned) compiles from
    /// the table these counts stand for.
    pub(super) fn compile(&self, task: &FactoryTask) -> ExplorationPrior {
        let (groups, grid_cells) = self.indices(task);
        let mdp = task.mdp();
        ExplorationPrior::from_counts(mdp.n_states(), self.n_actions, |state, counts| {
            let (cell, group) = split(task, state, &groups, &grid_cells);
            match self.page_of[group as usize] {
                UNSEEN => counts.copy_from_slice(&self.pseudocount),
                page => {
                    let evidence = &self.evidence[self.row(page, cell)];
                    for ((c, e), p) in counts.iter_mut().zip(evidence).zip(&self.pseudocount) {
                        *c = e + p;
                    }
                }
            }
        })
    }

    /// The counts as a table's evidence: each key a counted state had, with
    /// its counts.
    pub fn evidence(&self) -> Vec<(Key, Vec<f64>)> {
        let width = self.floor.width();
        let mut evidence = Vec::new();
        for (group, &page) in self.page_of.iter().enumerate() {
            if page == UNSEEN {
                continue;
            }
            for cell in 0..self.cells {
                let counts = &self.evidence[self.row(page, cell)];
                // Every counted state adds its tied-best actions, at least one.
                if counts.iter().any(|&c| c != 0.0) {
                    let (x, y) = ((cell % width) as i64, (cell / width) as i64);
                    let key = self
                        .scheme
                        .group_key(&self.floor, (x, y), group as u32)
                        .expect("dense evidence is kept only under schemes with groups");
                    evidence.push((key, counts.to_vec()));
                }
            }
        }
        evidence
    }

    /// The table these counts stand for, built on first use.
    pub fn table(&self) -> &PriorTable {
        self.table.get_or_init(|| self.build_table())
    }

    /// [`DenseEvidence::table`], owned.
    pub fn into_table(mut self) -> PriorTable {
        self.table.take().unwrap_or_else(|| self.build_table())
    }

    fn build_table(&self) -> PriorTable {
        let pseudocount = Pseudocount::PerAction(self.pseudocount.clone());
        PriorTable::from_evidence(self.n_actions, &pseudocount, self.evidence(), self.policies)
            .expect("the pseudocount came from a table or was validated")
    }

    pub fn scheme(&self) -> KeyScheme {
        self.scheme
    }

    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// The width and height of the floors whose tasks are counted and read
    /// here.
    pub fn floor_size(&self) -> (usize, usize) {
        self.floor.size()
    }
}

/// The grid cell and the key group of `state` of `task`, from its
/// [`DenseEvidence::indices`].
fn split(task: &FactoryTask, state: u32, groups: &[u32], grid_cells: &[usize]) -> (usize, u32) {
    let (cell, digits) = task.cell_and_digits(state);
    (grid_cells[cell], groups[digits as usize])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::domain::{N_ACTIONS, Task};
    use crate::engine::run::PriorSource;

    /// After each of a few overlapping tasks on `floors` (in turn), the
    /// dense counts compile to the prior the table of the same policies
    /// compiles to; at the end they are the table's evidence, key for key.
    fn matches_the_table_under(scheme: KeyScheme, floors: &[Arc<Layout>]) {
        let pseudocount = Pseudocount::Uniform(0.5);
        let mut table = PriorTable::new(N_ACTIONS, &pseudocount).unwrap();
        let mut dense =
            DenseEvidence::new(scheme, floors[0].clone(), N_ACTIONS, table.pseudocount()).unwrap();
        let components = [&[0, 3][..], &[3, 5, 8], &[0, 3], &[1, 5]];
        for (components, floor) in components.into_iter().zip(floors.iter().cycle()) {
            let task = FactoryTask::new(floor.clone(), Task::new(components).unwrap());
            let learned = PriorSource::Learned {
                table: &table,
                scheme,
            };
            assert_eq!(dense.compile(&task), learned.compile(&task));
            let solved = task.solve(0.99);
            dense.add_solved(&task, &solved);
            let entries = task.solved_policy_entries(&solved, scheme);
            table.add_policy(&entries, 1.0).unwrap();
        }
        assert_eq!(dense.table(), &table);
        let mut evidence = dense.evidence();
        let mut expected: Vec<_> = table
            .evidence()
            .map(|(k, c)| (k.clone(), c.to_vec()))
            .collect();
        evidence.sort_by(|a, b| a.0.cmp(&b.0));
        expected.sort_by(|a, b| a.0.cmp(&b.0));
        assert_eq!(evidence, expected);
    }

    fn modified_floors() -> Vec<Arc<Layout>> {
        (3..6)
            .map(|seed| Arc::new(Layout::modified(seed)))
            .collect()
    }

    #[test]
    fn dense_state_key_counts_compile_to_the_tables_prior() {
        matches_the_table_under(KeyScheme::State, &[Layout::fixed()]);
    }

    #[test]
    fn dense_cell_flag_counts_compile_to_the_tables_prior() {
        matches_the_table_under(KeyScheme::CellFlag, &[Layout::fixed()]);
    }

    #[test]
    fn dense_counts_over_floors_of_one_size_and_other_walls_are_the_tables() {
        matches_the_table_under(KeyScheme::State, &modified_floors());
        matches_the_table_under(KeyScheme::CellFlag, &modified_floors());
    }
}
