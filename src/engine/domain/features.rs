//! The key schemes: how a state becomes a prior key (formats in the module
//! docs of [`crate::engine::domain`]).

use std::fmt;
use std::str::FromStr;

use super::{DomainError, Layout, N_COMPONENTS};
use crate::engine::prior::Key;
use crate::engine::prior::KeyKind;

/// What is owed on each component: 1 still to procure, 2 held, 0 nothing.
/// The tail of a state key, and all that the flag and the hand-made priors
/// need to know about the task.
pub(super) type Owed = [i64; N_COMPONENTS];

/// The ternary flag: 0 while something is to procure, 1 while something is
/// held, else 2.
pub(super) fn flag(owed: &Owed) -> i64 {
    if owed.contains(&1) {
        0
    } else if owed.contains(&2) {
        1
    } else {
        2
    }
}

/// How a state is turned into a prior key.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum KeyScheme {
    State,
    CellFlag,
    Phi1,
    Phi2,
    Phi3,
    Phi4,
}

impl KeyScheme {
    pub const ALL: [KeyScheme; 6] = [
        KeyScheme::State,
        KeyScheme::CellFlag,
        KeyScheme::Phi1,
        KeyScheme::Phi2,
        KeyScheme::Phi3,
        KeyScheme::Phi4,
    ];

    /// The scheme's name as a domain definition records it.
    pub fn name(&self) -> &'static str {
        match self {
            KeyScheme::State => "factory.state",
            KeyScheme::CellFlag => "factory.cell_flag",
            KeyScheme::Phi1 => "factory.phi1",
            KeyScheme::Phi2 => "factory.phi2",
            KeyScheme::Phi3 => "factory.phi3",
            KeyScheme::Phi4 => "factory.phi4",
        }
    }

    /// The name of each value of a key, in order; their number is the key's length.
    pub fn feature_names(&self) -> &'static [&'static str] {
        match self {
            KeyScheme::State => &[
                "x", "y", "o1", "o2", "o3", "o4", "o5", "o6", "o7", "o8", "o9",
            ],
            KeyScheme::CellFlag => &["x", "y", "flag"],
            KeyScheme::Phi1 => &["terrain", "flag"],
            KeyScheme::Phi2 => &["terrain_n", "terrain_s", "terrain_e", "terrain_w"],
            KeyScheme::Phi3 => &[
                "terrain",
                "terrain_n",
                "terrain_s",
                "terrain_e",
                "terrain_w",
                "flag",
            ],
            KeyScheme::Phi4 => &[
                "terrain_nw",
                "terrain_n",
                "terrain_ne",
                "terrain_w",
                "terrain",
                "terrain_e",
                "terrain_sw",
                "terrain_s",
                "terrain_se",
                "flag",
            ],
        }
    }

    /// State keys identify domain states; the others pool states into observations.
    pub fn key_kind(&self) -> KeyKind {
        match self {
            KeyScheme::State => KeyKind::State,
            _ => KeyKind::Observation,
        }
    }

    /// The (cell, flag) key that pools a state key's states, for guarded
    /// exploration's backoff; None for the schemes that are already pooled,
    /// or a key of another length.
    pub fn pooled_key(self, key: &Key) -> Option<Key> {
        match (self, key.values()) {
            (KeyScheme::State, [x, y, owed @ ..]) => {
                let owed: &Owed = owed.try_into().ok()?;
                Some(Key(vec![*x, *y, flag(owed)]))
            }
            _ => None,
        }
    }

    /// Writes the key of the agent at `(x, y)` with `owed` outstanding over
    /// `key` (reusing its allocation).
    pub(super) fn write_key(self, layout: &Layout, (x, y): (i64, i64), owed: &Owed, key: &mut Key) {
        let t = |dx: i64, dy: i64| layout.terrain(x + dx, y + dy).code();
        let flag = flag(owed);
        let values = &mut key.0;
        values.clear();
        match self {
            KeyScheme::State => values.extend([x, y].into_iter().chain(owed.iter().copied())),
            KeyScheme::CellFlag => values.extend([x, y, flag]),
            KeyScheme::Phi1 => values.extend([t(0, 0), flag]),
            KeyScheme::Phi2 => values.extend([t(0, 1), t(0, -1), t(1, 0), t(-1, 0)]),
            KeyScheme::Phi3 => {
                values.extend([t(0, 0), t(0, 1), t(0, -1), t(1, 0), t(-1, 0), flag]);
            }
            KeyScheme::Phi4 => values.extend(
                [1, 0, -1]
                    .into_iter()
                    .flat_map(|dy| [-1, 0, 1].map(|dx| t(dx, dy)))
                    .chain([flag]),
            ),
        }
    }
}

impl fmt::Display for KeyScheme {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for KeyScheme {
    type Err = DomainError;

    /// Accepts the full name (`factory.phi3`) or the short one (`phi3`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let short = s.strip_prefix("factory.").unwrap_or(s);
        KeyScheme::ALL
            .into_iter()
            .find(|scheme| scheme.name().strip_prefix("factory.") == Some(short))
            .ok_or_else(|| DomainError::UnknownKeyScheme(s.to_owned()))
    }
}
