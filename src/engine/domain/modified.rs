//! The modified factory: a random floor per seed, built from a 3 x 3 lattice
//! of walled zones.

use std::collections::VecDeque;

use rand::seq::{IndexedRandom, SliceRandom, index};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

use super::{Action, Layout, Terrain};

/// Zones per side of the lattice.
const ZONES: usize = 3;
/// Cells per side of a zone.
const ZONE_SIZE: i64 = 6;
/// Zones, walls between them and the outer wall: 22 cells per side.
const SIZE: usize = ZONES * (ZONE_SIZE as usize + 1) + 1;
/// Internal wall segments per zone: 1 up to this many.
const MAX_SEGMENTS: usize = 3;
/// Cells per internal wall segment: 1 up to this many.
const MAX_SEGMENT_LEN: i64 = 4;

impl Layout {
    /// The width and height of every modified layout.
    pub fn modified_size() -> (usize, usize) {
        (SIZE, SIZE)
    }

    /// The modified factory for `seed`; the same seed gives the same layout.
    ///
    /// Zone `z` (0..9) covers the 6 x 6 cells from `(1 + 7 * (z % 3), 1 + 7 * (z / 3))`.
    /// The doorways (one cell each) open a random spanning tree of the zone
    /// lattice plus 0 to 3 of its 4 remaining walls, so the zones are
    /// connected and at least one inter-zone wall stays closed. Each zone
    /// then gets 1 to 3 straight wall segments of 1 to 4 cells, laid cell by
    /// cell; the segment ends at a cell outside the zone, already a wall, next
    /// to a doorway (so every doorway stays usable), or whose wall would
    /// disconnect the floor. Two random zones hold the procurement
    /// points and two others the assembly points, 4 in one zone of each pair
    /// and 5 in the other, on random free cells and bound to the components
    /// at random. The start is a random free cell that is not a station.
    pub fn modified(seed: u64) -> Layout {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let mut terrain = vec![Terrain::Wall; SIZE * SIZE];
        for zone in 0..ZONES * ZONES {
            for cell in zone_cells(zone) {
                terrain[at(cell)] = Terrain::Free;
            }
        }

        let mut protected = vec![false; SIZE * SIZE];
        for (a, b) in doorways(&mut rng) {
            let door = door_cells(a, b, rng.random_range(0..ZONE_SIZE));
            terrain[at(door[0])] = Terrain::Free;
            for cell in door {
                protected[at(cell)] = true;
            }
        }

        for zone in 0..ZONES * ZONES {
            for _ in 0..rng.random_range(1..=MAX_SEGMENTS) {
                let (x0, y0) = zone_origin(zone);
                let (x, y) = (
                    x0 + rng.random_range(0..ZONE_SIZE),
                    y0 + rng.random_range(0..ZONE_SIZE),
                );
                let (dx, dy) = Action::MOVES.choose(&mut rng).unwrap().delta().unwrap();
                for step in 0..rng.random_range(1..=MAX_SEGMENT_LEN) {
                    let cell = (x + step * dx, y + step * dy);
                    if zone_of(cell) != Some(zone)
                        || protected[at(cell)]
                        || terrain[at(cell)] == Terrain::Wall
                    {
                        break;
                    }
                    terrain[at(cell)] = Terrain::Wall;
                    if !connected(&terrain) {
                        terrain[at(cell)] = Terrain::Free;
                        break;
                    }
                }
            }
        }

        let zones = index::sample(&mut rng, ZONES * ZONES, 4).into_vec();
        let points = |rng: &mut Xoshiro256PlusPlus, pair: &[usize]| {
            let (first, second) = if rng.random_bool(0.5) { (4, 5) } else { (5, 4) };
            let mut points = free_cells(&terrain, pair[0], first, rng);
            points.extend(free_cells(&terrain, pair[1], second, rng));
            // The shuffle binds the points to components 0..9 at random.
            points.shuffle(rng);
            points
        };
        let procure = points(&mut rng, &zones[0..2]);
        let assemble = points(&mut rng, &zones[2..4]);

        let starts: Vec<(i64, i64)> = (0..SIZE * SIZE)
            .map(|i| ((i % SIZE) as i64, (i / SIZE) as i64))
            .filter(|&cell| terrain[at(cell)] == Terrain::Free)
            .filter(|cell| !procure.contains(cell) && !assemble.contains(cell))
            .collect();
        let start = *starts.choose(&mut rng).unwrap();

        Layout::new(SIZE, SIZE, terrain, procure, assemble, start)
            .expect("the generator keeps every open cell connected")
    }
}

fn at((x, y): (i64, i64)) -> usize {
    y as usize * SIZE + x as usize
}

fn zone_origin(zone: usize) -> (i64, i64) {
    let step = ZONE_SIZE + 1;
    (
        1 + step * (zone % ZONES) as i64,
        1 + step * (zone / ZONES) as i64,
    )
}

fn zone_cells(zone: usize) -> impl Iterator<Item = (i64, i64)> {
    let (x0, y0) = zone_origin(zone);
    (0..ZONE_SIZE).flat_map(move |dy| (0..ZONE_SIZE).map(move |dx| (x0 + dx, y0 + dy)))
}

/// The zone a cell lies in; None for the walls between and around zones.
fn zone_of((x, y): (i64, i64)) -> Option<usize> {
    let step = ZONE_SIZE + 1;
    let lattice = |v: i64| {
        let v = v - 1;
        (v >= 0 && v % step < ZONE_SIZE && v / step < ZONES as i64).then_some((v / step) as usize)
    };
    Some(lattice(y)? * ZONES + lattice(x)?)
}

/// The pairs of neighbouring zones whose wall gets a doorway: a random
/// spanning tree of the lattice (Kruskal over shuffled walls), then some but
/// not all of the walls the tree left closed.
fn doorways(rng: &mut Xoshiro256PlusPlus) -> Vec<(usize, usize)> {
    let mut walls: Vec<(usize, usize)> = (0..ZONES * ZONES)
        .flat_map(|z| {
            let east = (z % ZONES + 1 < ZONES).then_some((z, z + 1));
            let north = (z / ZONES + 1 < ZONES).then_some((z, z + ZONES));
            east.into_iter().chain(north)
        })
        .collect();
    walls.shuffle(rng);
    let mut root: Vec<usize> = (0..ZONES * ZONES).collect();
    let find = |root: &mut Vec<usize>, mut z: usize| {
        while root[z] != z {
            root[z] = root[root[z]];
            z = root[z];
        }
        z
    };
    let (mut open, mut closed) = (Vec::new(), Vec::new());
    for (a, b) in walls {
        let (ra, rb) = (find(&mut root, a), find(&mut root, b));
        if ra == rb {
            closed.push((a, b));
        } else {
            root[ra] = rb;
            open.push((a, b));
        }
    }
    let extra = rng.random_range(0..closed.len());
    open.extend_from_slice(&closed[..extra]);
    open
}

/// The doorway between neighbouring zones `a < b` at `offset` along their
/// wall, followed by the zone cells on either side of it.
fn door_cells(a: usize, b: usize, offset: i64) -> [(i64, i64); 3] {
    let (x0, y0) = zone_origin(a);
    if b == a + 1 {
        let (x, y) = (x0 + ZONE_SIZE, y0 + offset);
        [(x, y), (x - 1, y), (x + 1, y)]
    } else {
        let (x, y) = (x0 + offset, y0 + ZONE_SIZE);
        [(x, y), (x, y - 1), (x, y + 1)]
    }
}

/// `n` distinct random free cells of `zone`.
fn free_cells(
    terrain: &[Terrain],
    zone: usize,
    n: usize,
    rng: &mut Xoshiro256PlusPlus,
) -> Vec<(i64, i64)> {
    let free: Vec<(i64, i64)> = zone_cells(zone)
        .filter(|&cell| terrain[at(cell)] == Terrain::Free)
        .collect();
    index::sample(rng, free.len(), n)
        .into_iter()
        .map(|i| free[i])
        .collect()
}

/// Whether every non-wall cell is reachable from every other.
fn connected(terrain: &[Terrain]) -> bool {
    let open = terrain.iter().filter(|&&t| t != Terrain::Wall).count();
    let Some(first) = terrain.iter().position(|&t| t != Terrain::Wall) else {
        return true;
    };
    let mut seen = vec![false; terrain.len()];
    seen[first] = true;
    let mut queue = VecDeque::from([first]);
    let mut reached = 1;
    while let Some(cell) = queue.pop_front() {
        // The outer wall keeps every neighbour index inside the grid.
        for next in [cell + SIZE, cell - SIZE, cell + 1, cell - 1] {
            if terrain[next] != Terrain::Wall && !seen[next] {
                seen[next] = true;
                reached += 1;
                queue.push_back(next);
            }
        }
    }
    reached == open
}
