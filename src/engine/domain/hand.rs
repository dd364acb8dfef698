//! The hand-made priors of the paper's Figure 2.

use super::features::Owed;
use super::layout::Station;
use super::{Action, Layout, N_ACTIONS, N_COMPONENTS};
use crate::engine::prior::Key;

/// Which hand-made prior.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum HandPrior {
    /// Heads for the procurement points while something is to procure, then
    /// for the assembly points.
    Expert,
    /// The expert with the two regions swapped: the critical mistake of Figure 2.
    Incorrect,
}

/// The hand-made prior at a [`KeyScheme::State`](super::KeyScheme::State)
/// key of `layout`, as Dirichlet counts: `pseudocount` for every action, plus
/// `weight` for each chosen movement action.
///
/// The expert chooses the moves that strictly reduce the shortest-path
/// distance (unit cost over non-wall cells) to the nearest procurement point
/// of a component still to be procured while any is, and otherwise to the
/// nearest assembly point of a held component. The incorrect prior heads for
/// the other station of the same components: their assembly points while any
/// is to be procured, otherwise the procurement points of the held ones. On a
/// target cell, or with nothing outstanding, no action is chosen. Only the
/// values 1 and 2 of the key's `o_i` count as outstanding.
///
/// # Panics
///
/// If `state_key` does not have the 11 values of a state key, or its cell is
/// not a non-wall cell of `layout`.
pub fn hand_prior_counts(
    layout: &Layout,
    kind: HandPrior,
    state_key: &Key,
    weight: f64,
    pseudocount: f64,
) -> Vec<f64> {
    let values = state_key.values();
    assert_eq!(
        values.len(),
        2 + N_COMPONENTS,
        "a hand-made prior needs a state key, got {values:?}"
    );
    let cell = layout
        .open_index(values[0], values[1])
        .unwrap_or_else(|| panic!("state key {values:?} is not on an open cell"));
    let owed: &Owed = values[2..].try_into().expect("length checked above");

    let procuring = owed.contains(&1);
    let outstanding = if procuring { 1 } else { 2 };
    let head_for_procurement = procuring == (kind == HandPrior::Expert);
    let targets = (0..N_COMPONENTS)
        .filter(|&c| owed[c] == outstanding)
        .map(|c| {
            if head_for_procurement {
                Station::Procure(c)
            } else {
                Station::Assemble(c)
            }
        });
    let distance = |cell| layout.nearest(targets.clone(), cell);

    let mut counts = vec![pseudocount; N_ACTIONS];
    // None when nothing is outstanding: no target, no direction.
    if let Some(here) = distance(cell) {
        for action in Action::MOVES {
            let closer = layout
                .neighbour(cell, action)
                .and_then(distance)
                .is_some_and(|there| there < here);
            if closer {
                counts[action.index()] += weight;
            }
        }
    }
    counts
}
