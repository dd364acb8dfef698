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

/// The candidate features of [`KeyScheme::Rich`], in key order.
pub const RICH_FEATURES: [&str; 12] = [
    "terrain",
    "terrain_n",
    "terrain_s",
    "terrain_e",
    "terrain_w",
    "terrain_ne",
    "terrain_nw",
    "terrain_se",
    "terrain_sw",
    "flag",
    "work_dx",
    "work_dy",
];

/// A non-empty subset of [`RICH_FEATURES`], one bit per feature.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct RichFeatures(u16);

impl RichFeatures {
    /// The features at `indices` of [`RICH_FEATURES`]; None if there are
    /// none or one is out of range.
    pub fn new(indices: impl IntoIterator<Item = usize>) -> Option<RichFeatures> {
        let mut bits = 0u16;
        for i in indices {
            if i >= RICH_FEATURES.len() {
                return None;
            }
            bits |= 1 << i;
        }
        (bits != 0).then_some(RichFeatures(bits))
    }

    pub fn contains(self, index: usize) -> bool {
        self.0 >> index & 1 == 1
    }

    /// The names of the features, in key order.
    pub fn names(self) -> Vec<&'static str> {
        (0..RICH_FEATURES.len())
            .filter(|&i| self.contains(i))
            .map(|i| RICH_FEATURES[i])
            .collect()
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
    /// Candidates for feature selection (beyond the paper).
    Rich,
    /// The rich key projected onto some of its features; not a domain's
    /// scheme, so not in [`KeyScheme::ALL`].
    RichSubset(RichFeatures),
}

impl KeyScheme {
    /// The schemes a domain definition may name.
    pub const ALL: [KeyScheme; 7] = [
        KeyScheme::State,
        KeyScheme::CellFlag,
        KeyScheme::Phi1,
        KeyScheme::Phi2,
        KeyScheme::Phi3,
        KeyScheme::Phi4,
        KeyScheme::Rich,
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
            KeyScheme::Rich => "factory.rich",
            KeyScheme::RichSubset(_) => "factory.rich_subset",
        }
    }

    /// The name of each value of a key, in order; their number is the key's length.
    pub fn feature_names(&self) -> Vec<&'static str> {
        let names: &[&str] = match self {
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
            KeyScheme::Rich => &RICH_FEATURES,
            KeyScheme::RichSubset(features) => return features.names(),
        };
        names.to_vec()
    }

    /// State keys identify domain states; the others pool states into observations.
    pub fn key_kind(&self) -> KeyKind {
        match self {
            KeyScheme::State => KeyKind::State,
            _ => KeyKind::Observation,
        }
    }

    /// How many key groups the scheme's keys fall in, where a key is the
    /// agent's cell and a group of what is owed ([`KeyScheme::group`]): on
    /// one layout such a key has the dense index `group * open_cells +
    /// cell`, found with no key built. None for the other schemes.
    pub fn groups(self) -> Option<usize> {
        match self {
            KeyScheme::State => Some(3usize.pow(N_COMPONENTS as u32)),
            KeyScheme::CellFlag => Some(3),
            _ => None,
        }
    }

    /// The group of `owed` (below [`KeyScheme::groups`]): its digits in base
    /// 3 for the state key, the flag for the cell-flag key.
    pub(super) fn group(self, owed: &Owed) -> Option<u32> {
        match self {
            KeyScheme::State => Some(owed.iter().rev().fold(0, |acc, &o| acc * 3 + o as u32)),
            KeyScheme::CellFlag => Some(flag(owed) as u32),
            _ => None,
        }
    }

    /// The class of `owed` that the scheme's key tells apart, on one cell:
    /// the flag, or one class for all; None where the key reads more of
    /// `owed` than its flag. Within one task a key is a function of the
    /// cell and this class.
    pub(super) fn owed_class(self, owed: &Owed) -> Option<u32> {
        let reads_flag = match self {
            KeyScheme::CellFlag | KeyScheme::Phi1 | KeyScheme::Phi3 | KeyScheme::Phi4 => true,
            KeyScheme::Phi2 => false,
            KeyScheme::State | KeyScheme::Rich => return None,
            KeyScheme::RichSubset(features) => {
                let [flag_at, work_dx, work_dy] = ["flag", "work_dx", "work_dy"].map(|name| {
                    RICH_FEATURES
                        .iter()
                        .position(|&f| f == name)
                        .expect("a rich feature")
                });
                if features.contains(work_dx) || features.contains(work_dy) {
                    return None;
                }
                features.contains(flag_at)
            }
        };
        Some(if reads_flag { flag(owed) as u32 } else { 0 })
    }

    /// The key of the agent at `(x, y)` on `layout` with what is owed in
    /// `group` (below [`KeyScheme::groups`]); None for the schemes without
    /// groups, whose keys alone read the terrain.
    pub fn group_key(self, layout: &Layout, cell: (i64, i64), group: u32) -> Option<Key> {
        let mut owed: Owed = [0; N_COMPONENTS];
        match self {
            // The digits of the group in base 3, lowest first.
            KeyScheme::State => {
                let mut rest = group;
                for o in &mut owed {
                    *o = (rest % 3) as i64;
                    rest /= 3;
                }
            }
            // Any owed of that flag: something to procure, held, or nothing.
            KeyScheme::CellFlag => owed[0] = [1, 2, 0][group as usize],
            _ => return None,
        }
        let mut key = Key(Vec::with_capacity(self.feature_names().len()));
        self.write_key(layout, cell, &owed, &mut key);
        Some(key)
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
            KeyScheme::Rich => values.extend(rich_values(layout, (x, y), owed)),
            KeyScheme::RichSubset(features) => values.extend(
                rich_values(layout, (x, y), owed)
                    .into_iter()
                    .enumerate()
                    .filter(|&(i, _)| features.contains(i))
                    .map(|(_, v)| v),
            ),
        }
    }
}

/// The values of [`RICH_FEATURES`] for the agent at `(x, y)`: the 3 x 3
/// window's terrain, the flag, and the sign of the offset to the nearest
/// station where work is owed (by Manhattan distance, through walls).
fn rich_values(layout: &Layout, (x, y): (i64, i64), owed: &Owed) -> [i64; 12] {
    let t = |dx: i64, dy: i64| layout.terrain(x + dx, y + dy).code();
    let (dx, dy) = work_direction(layout, (x, y), owed);
    [
        t(0, 0),
        t(0, 1),
        t(0, -1),
        t(1, 0),
        t(-1, 0),
        t(1, 1),
        t(-1, 1),
        t(1, -1),
        t(-1, -1),
        flag(owed),
        dx,
        dy,
    ]
}

/// While something is to procure, towards the nearest procurement point of
/// such a component, then towards the nearest assembly point of a held one;
/// (0, 0) on it or with nothing owed. Ties go to the lower component.
fn work_direction(layout: &Layout, (x, y): (i64, i64), owed: &Owed) -> (i64, i64) {
    let procuring = owed.contains(&1);
    let outstanding = if procuring { 1 } else { 2 };
    (0..N_COMPONENTS as u8)
        .filter(|&c| owed[c as usize] == outstanding)
        .map(|c| {
            if procuring {
                layout.procure_point(c)
            } else {
                layout.assembly_point(c)
            }
        })
        .min_by_key(|&(tx, ty)| (tx - x).abs() + (ty - y).abs())
        .map_or((0, 0), |(tx, ty)| ((tx - x).signum(), (ty - y).signum()))
}

impl fmt::Display for KeyScheme {
    /// The name, and a subset's features: `factory.rich_subset(terrain_n,flag)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())?;
        match self {
            KeyScheme::RichSubset(features) => write!(f, "({})", features.names().join(",")),
            _ => Ok(()),
        }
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
