//! A lifelong run's accumulated prior held densely: where every task is on
//! one floor and the scheme's keys are a cell and a key group
//! ([`KeyScheme::groups`]), each solved policy is counted in place at its
//! keys' indices, and a task's prior is read from them, with no key built,
//! hashed or compared. The experiments count their training policies the
//! same way and build the table's keys once at the end.

use std::ops::Range;

use crate::engine::domain::{FactoryTask, KeyScheme, Layout, SolvedTask};
use crate::engine::learner::ExplorationPrior;
use crate::engine::prior::Key;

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
    /// The floor's open cells: the length of a group's page.
    cells: usize,
    pseudocount: Vec<f64>,
    /// The page of each key group, or [`UNSEEN`].
    page_of: Vec<u32>,
    /// Pages of `cells * n_actions` counts, a group's cells in order.
    evidence: Vec<f64>,
}

impl DenseEvidence {
    /// Empty evidence under `scheme` on a floor of `cells` open cells;
    /// None for a scheme without key groups.
    pub fn new(
        scheme: KeyScheme,
        cells: usize,
        n_actions: usize,
        pseudocount: &[f64],
    ) -> Option<Self> {
        Some(DenseEvidence {
            scheme,
            n_actions,
            cells,
            pseudocount: pseudocount.to_vec(),
            page_of: vec![UNSEEN; scheme.groups()?],
            evidence: Vec::new(),
        })
    }

    /// Where the counts of `cell` sit in `page`.
    fn row(&self, page: u32, cell: usize) -> Range<usize> {
        let start = (page as usize * self.cells + cell) * self.n_actions;
        start..start + self.n_actions
    }

    fn groups(&self, task: &FactoryTask) -> Vec<u32> {
        task.key_groups(self.scheme)
            .expect("dense evidence is kept only under schemes with groups")
    }

    /// Eq. (5) with weight 1 at every non-terminal state of `task`, for its
    /// tied-best actions in `solved`.
    pub fn add_solved(&mut self, task: &FactoryTask, solved: &SolvedTask) {
        let groups = self.groups(task);
        let mdp = task.mdp();
        let n_actions = self.n_actions;
        for state in 0..mdp.n_states() as u32 {
            if mdp.is_terminal(state) {
                continue;
            }
            let (cell, group) = split(task, state, &groups);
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
        let groups = self.groups(task);
        let mdp = task.mdp();
        ExplorationPrior::from_counts(mdp.n_states(), self.n_actions, |state, counts| {
            let (cell, group) = split(task, state, &groups);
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

    /// The counts as a table's evidence on `layout`, the floor of every task
    /// counted: each key a counted state had, with its counts.
    pub fn into_evidence(self, layout: &Layout) -> Vec<(Key, Vec<f64>)> {
        let mut evidence = Vec::new();
        for (group, &page) in self.page_of.iter().enumerate() {
            if page == UNSEEN {
                continue;
            }
            for cell in 0..self.cells {
                let counts = &self.evidence[self.row(page, cell)];
                // Every counted state adds its tied-best actions, at least one.
                if counts.iter().any(|&c| c != 0.0) {
                    let key = self
                        .scheme
                        .group_key(layout, cell, group as u32)
                        .expect("dense evidence is kept only under schemes with groups");
                    evidence.push((key, counts.to_vec()));
                }
            }
        }
        evidence
    }
}

/// The open cell and the key group of `state` of `task`.
fn split(task: &FactoryTask, state: u32, groups: &[u32]) -> (usize, u32) {
    let (cell, digits) = task.cell_and_digits(state);
    (cell, groups[digits as usize])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::domain::{Layout, N_ACTIONS, Task};
    use crate::engine::prior::{PriorTable, Pseudocount};
    use crate::engine::run::PriorSource;

    /// After each of a few overlapping tasks, the dense counts compile to the
    /// prior the table of the same policies compiles to; at the end they are
    /// the table's evidence, key for key.
    fn matches_the_table_under(scheme: KeyScheme) {
        let pseudocount = Pseudocount::Uniform(0.5);
        let mut table = PriorTable::new(N_ACTIONS, &pseudocount).unwrap();
        let cells = Layout::fixed().open_cells();
        let mut dense = DenseEvidence::new(scheme, cells, N_ACTIONS, table.pseudocount()).unwrap();
        for components in [&[0, 3][..], &[3, 5, 8], &[0, 3], &[1, 5]] {
            let task = FactoryTask::new(Layout::fixed(), Task::new(components).unwrap());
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
        let mut evidence = dense.into_evidence(&Layout::fixed());
        let mut expected: Vec<_> = table
            .evidence()
            .map(|(k, c)| (k.clone(), c.to_vec()))
            .collect();
        evidence.sort_by(|a, b| a.0.cmp(&b.0));
        expected.sort_by(|a, b| a.0.cmp(&b.0));
        assert_eq!(evidence, expected);
    }

    #[test]
    fn dense_state_key_counts_compile_to_the_tables_prior() {
        matches_the_table_under(KeyScheme::State);
    }

    #[test]
    fn dense_cell_flag_counts_compile_to_the_tables_prior() {
        matches_the_table_under(KeyScheme::CellFlag);
    }
}
