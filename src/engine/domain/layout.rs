//! A factory floor: terrain, stations, start, and the shortest-path distances
//! to every station that the hand-made priors need.

use std::collections::VecDeque;
use std::sync::{Arc, OnceLock};

use super::{Action, DomainError, N_COMPONENTS, Terrain};

/// The fixed factory of `docs/factory.md`, in the format of [`Layout::parse`].
const FIXED_MAP: &str = include_str!("fixed_factory.txt");

/// No open-cell index (a wall), or no path.
const NONE: u32 = u32::MAX;

/// A procurement or assembly point, by component.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Station {
    Procure(usize),
    Assemble(usize),
}

impl Station {
    fn index(self) -> usize {
        match self {
            Station::Procure(c) => c,
            Station::Assemble(c) => N_COMPONENTS + c,
        }
    }
}

/// A factory floor: a grid of terrain with one procurement point and one
/// assembly point per component and a start cell, every non-wall cell
/// reachable from every other.
///
/// The non-wall ("open") cells are numbered in row-major order from `y = 0`;
/// a learner state's cell is such an index.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layout {
    width: usize,
    height: usize,
    /// `terrain[y * width + x]`.
    terrain: Vec<Terrain>,
    procure: Vec<(i64, i64)>,
    assemble: Vec<(i64, i64)>,
    start: (i64, i64),
    open: Vec<(i64, i64)>,
    /// Per grid cell, its index in `open`, or NONE for a wall.
    open_index: Vec<u32>,
    /// Unit-cost path lengths over open cells, `distance[station * open + cell]`,
    /// computed once so that a hand-made prior costs a few lookups per key.
    distance: Vec<u32>,
}

impl Layout {
    /// The fixed factory, parsed once.
    pub fn fixed() -> Arc<Layout> {
        static FIXED: OnceLock<Arc<Layout>> = OnceLock::new();
        FIXED
            .get_or_init(|| Arc::new(Layout::parse(FIXED_MAP).expect("the shipped map is valid")))
            .clone()
    }

    /// Reads a map drawn as rows of symbols, the top row first (highest `y`),
    /// `x` from 0 at the left: `#` wall, `.` free, `=` express, `1`..`9` the
    /// procurement point and `A`..`I` the assembly point of components 0..8,
    /// `S` the (free) start. Each station and the start appear exactly once,
    /// and every non-wall cell must be reachable. Blank lines and trailing
    /// whitespace are ignored.
    pub fn parse(map: &str) -> Result<Layout, DomainError> {
        let rows: Vec<Vec<char>> = map
            .lines()
            .map(str::trim_end)
            .filter(|row| !row.is_empty())
            .map(|row| row.chars().collect())
            .collect();
        let height = rows.len();
        let width = rows.first().map_or(0, Vec::len);
        if width == 0 || rows.iter().any(|row| row.len() != width) {
            return Err(DomainError::MapShape);
        }
        let mut terrain = vec![Terrain::Wall; width * height];
        let mut procure = vec![Vec::new(); N_COMPONENTS];
        let mut assemble = vec![Vec::new(); N_COMPONENTS];
        let mut start = Vec::new();
        for (row, symbols) in rows.iter().enumerate() {
            let y = height - 1 - row;
            for (x, &symbol) in symbols.iter().enumerate() {
                let cell = (x as i64, y as i64);
                terrain[y * width + x] = match symbol {
                    '#' => Terrain::Wall,
                    '.' => Terrain::Free,
                    '=' => Terrain::Express,
                    'S' => {
                        start.push(cell);
                        Terrain::Free
                    }
                    '1'..='9' => {
                        procure[symbol as usize - '1' as usize].push(cell);
                        Terrain::Free
                    }
                    'A'..='I' => {
                        assemble[symbol as usize - 'A' as usize].push(cell);
                        Terrain::Free
                    }
                    _ => {
                        return Err(DomainError::MapSymbol {
                            symbol,
                            x: cell.0,
                            y: cell.1,
                        });
                    }
                };
            }
        }
        let exactly_one = |symbol: u8, cells: &[(i64, i64)]| match cells {
            [cell] => Ok(*cell),
            _ => Err(DomainError::MapSymbolCount {
                symbol: char::from(symbol),
                count: cells.len(),
            }),
        };
        let stations = |first: u8, marks: &[Vec<(i64, i64)>]| {
            (first..)
                .zip(marks)
                .map(|(symbol, cells)| exactly_one(symbol, cells))
                .collect::<Result<Vec<_>, _>>()
        };
        Layout::new(
            width,
            height,
            terrain,
            stations(b'1', &procure)?,
            stations(b'A', &assemble)?,
            exactly_one(b'S', &start)?,
        )
    }

    /// Puts the stations on the floor and indexes it. The callers place the
    /// stations and the start on distinct non-wall cells; connectivity is
    /// checked here.
    pub(super) fn new(
        width: usize,
        height: usize,
        mut terrain: Vec<Terrain>,
        procure: Vec<(i64, i64)>,
        assemble: Vec<(i64, i64)>,
        start: (i64, i64),
    ) -> Result<Layout, DomainError> {
        for (&(x, y), kind) in procure
            .iter()
            .map(|p| (p, Terrain::Procure))
            .chain(assemble.iter().map(|p| (p, Terrain::Assemble)))
        {
            terrain[y as usize * width + x as usize] = kind;
        }
        let mut open = Vec::new();
        let mut open_index = vec![NONE; width * height];
        for y in 0..height {
            for x in 0..width {
                if terrain[y * width + x] != Terrain::Wall {
                    open_index[y * width + x] = open.len() as u32;
                    open.push((x as i64, y as i64));
                }
            }
        }
        let mut layout = Layout {
            width,
            height,
            terrain,
            procure,
            assemble,
            start,
            open,
            open_index,
            distance: Vec::new(),
        };
        let from_start = layout.bfs(start);
        let reachable = from_start.iter().filter(|&&d| d != NONE).count();
        if reachable != layout.open.len() {
            return Err(DomainError::Disconnected {
                reachable,
                open: layout.open.len(),
            });
        }
        layout.distance = layout
            .procure
            .iter()
            .chain(&layout.assemble)
            .flat_map(|&station| layout.bfs(station))
            .collect();
        Ok(layout)
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// The width and height.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The terrain at a cell; outside the grid counts as wall.
    pub fn terrain(&self, x: i64, y: i64) -> Terrain {
        if (0..self.width as i64).contains(&x) && (0..self.height as i64).contains(&y) {
            self.terrain[y as usize * self.width + x as usize]
        } else {
            Terrain::Wall
        }
    }

    /// The number of non-wall cells.
    pub fn open_cells(&self) -> usize {
        self.open.len()
    }

    /// The coordinates of open cell `index` (row-major from `y = 0`).
    pub fn open_cell(&self, index: usize) -> (i64, i64) {
        self.open[index]
    }

    /// The open-cell index of `(x, y)`; None for a wall or outside the grid.
    pub fn open_index(&self, x: i64, y: i64) -> Option<usize> {
        (self.terrain(x, y) != Terrain::Wall)
            .then(|| self.open_index[y as usize * self.width + x as usize] as usize)
    }

    pub fn start(&self) -> (i64, i64) {
        self.start
    }

    /// The procurement point of component `component` (0..9).
    pub fn procure_point(&self, component: u8) -> (i64, i64) {
        self.procure[component as usize]
    }

    /// The assembly point of component `component` (0..9).
    pub fn assembly_point(&self, component: u8) -> (i64, i64) {
        self.assemble[component as usize]
    }

    /// The component whose procurement point is at `cell`, if any.
    pub fn procure_at(&self, cell: (i64, i64)) -> Option<u8> {
        self.procure
            .iter()
            .position(|&p| p == cell)
            .map(|c| c as u8)
    }

    /// The component whose assembly point is at `cell`, if any.
    pub fn assembly_at(&self, cell: (i64, i64)) -> Option<u8> {
        self.assemble
            .iter()
            .position(|&p| p == cell)
            .map(|c| c as u8)
    }

    /// The open cell that `action` moves to from open cell `cell`; None if it
    /// is not a move or runs into a wall.
    pub(super) fn neighbour(&self, cell: usize, action: Action) -> Option<usize> {
        let (dx, dy) = action.delta()?;
        let (x, y) = self.open[cell];
        self.open_index(x + dx, y + dy)
    }

    /// The path length from open cell `cell` to the nearest of `stations`;
    /// None when there are none.
    pub(super) fn nearest(
        &self,
        stations: impl IntoIterator<Item = Station>,
        cell: usize,
    ) -> Option<u32> {
        let n = self.open.len();
        stations
            .into_iter()
            .map(|station| self.distance[station.index() * n + cell])
            .min()
    }

    /// Unit-cost path lengths from `source` to every open cell (NONE if unreachable).
    fn bfs(&self, source: (i64, i64)) -> Vec<u32> {
        let mut distance = vec![NONE; self.open.len()];
        let Some(source) = self.open_index(source.0, source.1) else {
            return distance;
        };
        distance[source] = 0;
        let mut queue = VecDeque::from([source]);
        while let Some(cell) = queue.pop_front() {
            for action in Action::MOVES {
                if let Some(next) = self.neighbour(cell, action) {
                    if distance[next] == NONE {
                        distance[next] = distance[cell] + 1;
                        queue.push_back(next);
                    }
                }
            }
        }
        distance
    }
}
