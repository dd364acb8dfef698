//! The factory domains and the solver against the rules of `docs/factory.md`.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap, VecDeque};
use std::sync::Arc;

use action_priors::engine::domain::{
    Action, DomainError, FactoryState, FactoryTask, HandPrior, KeyScheme, Layout, N_ACTIONS,
    N_COMPONENTS, RICH_FEATURES, RichFeatures, Status, Task, Terrain, hand_prior_counts,
};
use action_priors::engine::mdp::DenseMdp;
use action_priors::engine::prior::Key;
use action_priors::engine::solver::value_iteration;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

use Status::{Assembled, Procured, Unprocured};

// Landmarks of the fixed map (component i of the map is index i - 1).
const START: (i64, i64) = (3, 1);
const PROCURE_2: (i64, i64) = (12, 16);
const PROCURE_1: (i64, i64) = (15, 17);
const ASSEMBLE_1: (i64, i64) = (1, 14);
const ASSEMBLE_2: (i64, i64) = (4, 14);
const ASSEMBLE_5: (i64, i64) = (2, 10);

/// Components 2 and 5 of the map (indices 1 and 4) on the fixed factory.
fn two_component_task() -> FactoryTask {
    FactoryTask::new(Layout::fixed(), Task::new(&[4, 1]).unwrap())
}

/// One step of `task` from the state (cell, status).
fn step(
    task: &FactoryTask,
    cell: (i64, i64),
    status: &[Status],
    action: Action,
) -> (FactoryState, f64, bool) {
    let state = task.state_id(cell, status).unwrap();
    let (next, reward) = task.mdp().step(state, action.index());
    (task.state(next), reward, task.mdp().is_terminal(next))
}

fn state(cell: (i64, i64), status: &[Status]) -> FactoryState {
    FactoryState {
        cell,
        status: status.to_vec(),
    }
}

/// Unit-cost path lengths from the nearest of `sources` over non-wall cells.
fn bfs(layout: &Layout, sources: &[(i64, i64)]) -> HashMap<(i64, i64), u32> {
    let mut distance: HashMap<(i64, i64), u32> = sources.iter().map(|&s| (s, 0)).collect();
    let mut queue: VecDeque<(i64, i64)> = sources.iter().copied().collect();
    while let Some((x, y)) = queue.pop_front() {
        for next in [(x, y + 1), (x, y - 1), (x + 1, y), (x - 1, y)] {
            if layout.terrain(next.0, next.1) != Terrain::Wall && !distance.contains_key(&next) {
                distance.insert(next, distance[&(x, y)] + 1);
                queue.push_back(next);
            }
        }
    }
    distance
}

fn cells(layout: &Layout) -> impl Iterator<Item = (i64, i64)> + '_ {
    (0..layout.height() as i64).flat_map(move |y| (0..layout.width() as i64).map(move |x| (x, y)))
}

fn assert_all_open_cells_connected(layout: &Layout) {
    let reached = bfs(layout, &[layout.start()]).len();
    assert_eq!(reached, layout.open_cells());
    let open = cells(layout)
        .filter(|&(x, y)| layout.terrain(x, y) != Terrain::Wall)
        .count();
    assert_eq!(open, layout.open_cells());
}

// --- The dynamics table, row by row ---

#[test]
fn moving_onto_a_free_station_or_start_cell_costs_2_and_moves() {
    let task = two_component_task();
    let status = [Unprocured, Procured];
    for (from, action, to) in [
        ((2, 2), Action::East, (3, 2)),
        ((11, 16), Action::East, PROCURE_2),
        ((3, 2), Action::South, START),
    ] {
        assert_eq!(
            step(&task, from, &status, action),
            (state(to, &status), -2.0, false)
        );
    }
}

#[test]
fn moving_onto_an_express_cell_costs_1_and_moves() {
    let task = two_component_task();
    let status = [Unprocured, Unprocured];
    for (from, action, to) in [
        ((3, 3), Action::East, (4, 3)),
        ((9, 5), Action::North, (9, 6)),
    ] {
        assert_eq!(
            step(&task, from, &status, action),
            (state(to, &status), -1.0, false)
        );
    }
}

#[test]
fn moving_into_a_wall_costs_100_and_stays_put() {
    let task = two_component_task();
    let status = [Procured, Unprocured];
    for (from, action) in [
        (START, Action::South),
        ((8, 15), Action::West),
        ((1, 1), Action::West),
    ] {
        assert_eq!(
            step(&task, from, &status, action),
            (state(from, &status), -100.0, false)
        );
    }
}

#[test]
fn procuring_at_the_point_of_an_unprocured_task_component_earns_10_and_holds_it() {
    let task = two_component_task();
    assert_eq!(
        step(&task, PROCURE_2, &[Unprocured, Procured], Action::Procure),
        (state(PROCURE_2, &[Procured, Procured]), 10.0, false)
    );
}

#[test]
fn procuring_anywhere_else_costs_10_and_changes_nothing() {
    let task = two_component_task();
    for (cell, status) in [
        (PROCURE_1, [Unprocured, Unprocured]), // component 1 is not in the task
        (PROCURE_2, [Procured, Unprocured]),   // already procured
        (PROCURE_2, [Assembled, Unprocured]),  // already assembled
        (START, [Unprocured, Unprocured]),     // not at a point
        (ASSEMBLE_2, [Unprocured, Unprocured]), // an assembly point
    ] {
        assert_eq!(
            step(&task, cell, &status, Action::Procure),
            (state(cell, &status), -10.0, false)
        );
    }
}

#[test]
fn assembling_at_the_point_of_a_held_task_component_earns_10_and_assembles_it() {
    let task = two_component_task();
    assert_eq!(
        step(&task, ASSEMBLE_2, &[Procured, Unprocured], Action::Assemble),
        (state(ASSEMBLE_2, &[Assembled, Unprocured]), 10.0, false)
    );
}

#[test]
fn assembling_anywhere_else_costs_10_and_changes_nothing() {
    let task = two_component_task();
    for (cell, status) in [
        (ASSEMBLE_2, [Unprocured, Procured]), // not procured yet
        (ASSEMBLE_2, [Assembled, Procured]),  // already assembled
        (ASSEMBLE_1, [Procured, Procured]),   // component 1 is not in the task
        (START, [Procured, Procured]),        // not at a point
        (PROCURE_2, [Procured, Procured]),    // a procurement point
    ] {
        assert_eq!(
            step(&task, cell, &status, Action::Assemble),
            (state(cell, &status), -10.0, false)
        );
    }
}

#[test]
fn assembling_the_last_component_earns_110_and_ends_the_episode() {
    let task = two_component_task();
    assert_eq!(
        step(&task, ASSEMBLE_5, &[Assembled, Procured], Action::Assemble),
        (state(ASSEMBLE_5, &[Assembled, Assembled]), 110.0, true)
    );
    let single = FactoryTask::new(Layout::fixed(), Task::new(&[1]).unwrap());
    assert_eq!(
        step(&single, ASSEMBLE_2, &[Procured], Action::Assemble),
        (state(ASSEMBLE_2, &[Assembled]), 110.0, true)
    );
}

#[test]
fn every_episode_starts_at_s_with_nothing_done() {
    let task = two_component_task();
    assert_eq!(
        task.state(task.mdp().start()),
        state(START, &[Unprocured, Unprocured])
    );
    assert_eq!(task.mdp().n_states(), 294 * 9);
}

// --- The fixed factory ---

#[test]
fn the_fixed_map_has_294_connected_open_cells_9_and_9_stations_and_a_start() {
    let layout = Layout::fixed();
    assert_eq!((layout.width(), layout.height()), (20, 20));
    assert_eq!(layout.open_cells(), 294);
    assert_all_open_cells_connected(&layout);

    let count = |terrain| {
        cells(&layout)
            .filter(|&(x, y)| layout.terrain(x, y) == terrain)
            .count()
    };
    assert_eq!(count(Terrain::Procure), 9);
    assert_eq!(count(Terrain::Assemble), 9);
    for c in 0..N_COMPONENTS as u8 {
        let (px, py) = layout.procure_point(c);
        let (ax, ay) = layout.assembly_point(c);
        assert_eq!(layout.terrain(px, py), Terrain::Procure);
        assert_eq!(layout.terrain(ax, ay), Terrain::Assemble);
        assert_eq!(layout.procure_at((px, py)), Some(c));
        assert_eq!(layout.assembly_at((ax, ay)), Some(c));
    }
    assert_eq!(layout.procure_point(1), PROCURE_2);
    assert_eq!(layout.assembly_point(4), ASSEMBLE_5);
    assert_eq!(layout.start(), START);
    assert_eq!(layout.terrain(START.0, START.1), Terrain::Free);
    assert_eq!(layout.terrain(-1, 5), Terrain::Wall);
    assert_eq!(layout.terrain(5, 20), Terrain::Wall);
}

#[test]
fn the_optimal_return_of_component_2_matches_the_route_worked_out_by_hand() {
    // S (3,1) to procurement point 2 (12,16), the cost of entering each cell:
    //   (3,2) 2, (3,3) 2, east on the express (4,3)..(9,3) 6 x 1,
    //   north on the express spine (9,4)..(9,16) 13 x 1, east (10,16) (11,16)
    //   (12,16) 3 x 2: 2 + 2 + 6 + 13 + 6 = 29.
    // Procurement point 2 to assembly point B (4,14):
    //   west (11,16) (10,16) 2 x 2, (9,16) express 1, (8,16) (7,16) 2 x 2,
    //   (6,16) express 1, south on the hook (6,15) (6,14) 2 x 1,
    //   west (5,14) (4,14) 2 x 2: 4 + 1 + 4 + 1 + 2 + 4 = 16.
    // Return: -29 + 10 (procure) - 16 + 110 (assemble, completing) = 75.
    let task = FactoryTask::new(Layout::fixed(), Task::new(&[1]).unwrap());
    let solution = value_iteration(task.mdp(), 0.99);
    assert_eq!(solution.optimal_return(), 75.0);
}

/// The cheapest movement cost to each cell.
type TravelCosts = HashMap<(i64, i64), u32>;

/// The cheapest movement cost from `from` to every cell: entering an express
/// cell costs 1, any other open cell 2.
fn travel_costs(layout: &Layout, from: (i64, i64)) -> TravelCosts {
    let mut cost = HashMap::from([(from, 0)]);
    let mut queue = BinaryHeap::from([Reverse((0, from))]);
    while let Some(Reverse((c, (x, y)))) = queue.pop() {
        if c > cost[&(x, y)] {
            continue;
        }
        for next in [(x, y + 1), (x, y - 1), (x + 1, y), (x - 1, y)] {
            let step = match layout.terrain(next.0, next.1) {
                Terrain::Wall => continue,
                Terrain::Express => 1,
                _ => 2,
            };
            if cost.get(&next).is_none_or(|&old| c + step < old) {
                cost.insert(next, c + step);
                queue.push(Reverse((c + step, next)));
            }
        }
    }
    cost
}

/// The cheapest way from `at` through every component's remaining stations
/// (`legs`: procurement point, then assembly point), in any order.
fn cheapest_route(
    costs: &HashMap<(i64, i64), TravelCosts>,
    at: (i64, i64),
    legs: &[&[(i64, i64)]],
) -> u32 {
    (0..legs.len())
        .filter(|&i| !legs[i].is_empty())
        .map(|i| {
            let mut rest = legs.to_vec();
            rest[i] = &legs[i][1..];
            costs[&at][&legs[i][0]] + cheapest_route(costs, legs[i][0], &rest)
        })
        .min()
        .unwrap_or(0)
}

#[test]
fn the_optimal_return_of_four_component_tasks_is_that_of_the_cheapest_order_of_visits() {
    let layout = Layout::fixed();
    let stations: Vec<(i64, i64)> = (0..N_COMPONENTS as u8)
        .flat_map(|c| [layout.procure_point(c), layout.assembly_point(c)])
        .chain([START])
        .collect();
    let costs = stations
        .iter()
        .map(|&s| (s, travel_costs(&layout, s)))
        .collect();
    for components in [[0, 3, 5, 8], [1, 2, 4, 7], [0, 1, 2, 3]] {
        let legs: Vec<[(i64, i64); 2]> = components
            .iter()
            .map(|&c| [layout.procure_point(c), layout.assembly_point(c)])
            .collect();
        let legs: Vec<&[(i64, i64)]> = legs.iter().map(|leg| leg.as_slice()).collect();
        // 4 x (10 procure + 10 assemble) + 100 for completing, less the moves.
        let expected = 180.0 - f64::from(cheapest_route(&costs, START, &legs));
        let task = FactoryTask::new(layout.clone(), Task::new(&components).unwrap());
        let solution = value_iteration(task.mdp(), 0.99);
        assert_eq!(solution.optimal_return(), expected, "{components:?}");
    }
}

// --- The modified factory ---

/// The zone (0..9) of a cell of the 22 x 22 modified factory, if any.
fn zone_of((x, y): (i64, i64)) -> Option<usize> {
    let lattice = |v: i64| ((v - 1) % 7 < 6 && (1..21).contains(&v)).then_some((v - 1) / 7);
    Some((lattice(y)? * 3 + lattice(x)?) as usize)
}

/// The six cells of each of the 12 walls between neighbouring zones.
fn inter_zone_walls() -> Vec<Vec<(i64, i64)>> {
    let mut walls = Vec::new();
    for wall in [7, 14] {
        for band in 0..3 {
            let along = |i: i64| 1 + 7 * band + i;
            walls.push((0..6).map(|i| (wall, along(i))).collect());
            walls.push((0..6).map(|i| (along(i), wall)).collect());
        }
    }
    walls
}

/// Checks a modified layout against the generator's rules.
fn check_modified(layout: &Layout) {
    assert_eq!((layout.width(), layout.height()), (22, 22));
    assert_all_open_cells_connected(layout);
    let walls = inter_zone_walls();
    for (x, y) in cells(layout) {
        let terrain = layout.terrain(x, y);
        assert_ne!(terrain, Terrain::Express);
        if zone_of((x, y)).is_none() && terrain != Terrain::Wall {
            // Outside the zones only doorways are open, and they are free.
            assert_eq!(terrain, Terrain::Free);
            assert!(walls.iter().any(|wall| wall.contains(&(x, y))));
        }
    }

    let doors = walls
        .iter()
        .filter(|wall| {
            wall.iter()
                .any(|&(x, y)| layout.terrain(x, y) != Terrain::Wall)
        })
        .count();
    assert!((8..12).contains(&doors), "{doors} of 12 walls have doors");

    let zones = |points: Vec<(i64, i64)>, terrain: Terrain| {
        let mut per_zone = HashMap::new();
        for &(x, y) in &points {
            assert_eq!(layout.terrain(x, y), terrain);
            *per_zone.entry(zone_of((x, y)).unwrap()).or_insert(0) += 1;
        }
        let mut counts: Vec<usize> = per_zone.values().copied().collect();
        counts.sort_unstable();
        assert_eq!(counts, [4, 5]);
        per_zone.into_keys().collect::<Vec<_>>()
    };
    let procure = zones(
        (0..9).map(|c| layout.procure_point(c)).collect(),
        Terrain::Procure,
    );
    let assemble = zones(
        (0..9).map(|c| layout.assembly_point(c)).collect(),
        Terrain::Assemble,
    );
    assert!(procure.iter().all(|zone| !assemble.contains(zone)));

    let (sx, sy) = layout.start();
    assert_eq!(layout.terrain(sx, sy), Terrain::Free);
}

#[test]
fn the_modified_generator_follows_the_rules_over_1000_seeds() {
    for seed in 0..1000 {
        check_modified(&Layout::modified(seed));
    }
}

#[test]
fn the_modified_generator_gives_the_same_layout_for_the_same_seed() {
    for seed in [0, 1, 42, u64::MAX] {
        assert_eq!(Layout::modified(seed), Layout::modified(seed));
    }
    assert_ne!(Layout::modified(0), Layout::modified(1));
}

#[test]
fn the_modified_factory_has_internal_walls() {
    let zone_walls = (0..100)
        .map(Layout::modified)
        .map(|layout| {
            cells(&layout)
                .filter(|&cell| zone_of(cell).is_some())
                .filter(|&(x, y)| layout.terrain(x, y) == Terrain::Wall)
                .count()
        })
        .min()
        .unwrap();
    assert!(zone_walls >= 9, "every zone has at least one wall cell");
}

// --- Hand-made priors ---

/// The targets of a hand-made prior at a state key, by the rules.
fn hand_targets(layout: &Layout, kind: HandPrior, key: &Key) -> Vec<(i64, i64)> {
    let owed = &key.values()[2..];
    let procuring = owed.contains(&1);
    let outstanding = if procuring { 1 } else { 2 };
    (0..N_COMPONENTS as u8)
        .filter(|&c| owed[c as usize] == outstanding)
        .map(|c| {
            if procuring == (kind == HandPrior::Expert) {
                layout.procure_point(c)
            } else {
                layout.assembly_point(c)
            }
        })
        .collect()
}

/// At every state of a few tasks on `layout`, a hand-made prior adds its
/// weight to exactly the moves that reduce the distance to its targets.
fn check_hand_prior(layout: Arc<Layout>, kind: HandPrior, seed: u64) {
    let (weight, pseudocount) = (35.0, 1.0);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut distances = HashMap::new();
    let mut directed = 0;
    for size in [1, 3] {
        let task = FactoryTask::new(layout.clone(), Task::random(size, &mut rng));
        for s in 0..task.mdp().n_states() as u32 {
            let key = task.key(s, KeyScheme::State);
            let counts = hand_prior_counts(&layout, kind, &key, weight, pseudocount);
            let targets = hand_targets(&layout, kind, &key);
            let distance = distances
                .entry(targets.clone())
                .or_insert_with(|| bfs(&layout, &targets));
            let cell = (key.values()[0], key.values()[1]);
            let here = distance.get(&cell).copied();
            let expected: Vec<f64> = Action::ALL
                .iter()
                .map(|action| {
                    let closer = action.delta().is_some_and(|(dx, dy)| {
                        let there = distance.get(&(cell.0 + dx, cell.1 + dy)).copied();
                        there.is_some() && there < here
                    });
                    pseudocount + if closer { weight } else { 0.0 }
                })
                .collect();
            assert_eq!(counts, expected, "{kind:?} at {key:?}");
            // Away from a target some move always gets closer.
            let chosen = counts.iter().filter(|&&c| c > pseudocount).count();
            assert_eq!(chosen > 0, here.is_some_and(|d| d > 0));
            directed += chosen.min(1);
        }
    }
    assert!(directed > 0);
}

#[test]
fn the_expert_prior_chooses_the_moves_that_reduce_the_distance_to_the_right_stations() {
    check_hand_prior(Layout::fixed(), HandPrior::Expert, 1);
    check_hand_prior(Arc::new(Layout::modified(7)), HandPrior::Expert, 2);
}

#[test]
fn the_incorrect_prior_heads_for_the_other_region() {
    check_hand_prior(Layout::fixed(), HandPrior::Incorrect, 3);
    check_hand_prior(Arc::new(Layout::modified(8)), HandPrior::Incorrect, 4);
}

#[test]
fn hand_priors_give_only_the_pseudocount_when_nothing_is_outstanding() {
    let task = two_component_task();
    let done = task.key(
        task.state_id(START, &[Assembled, Assembled]).unwrap(),
        KeyScheme::State,
    );
    for kind in [HandPrior::Expert, HandPrior::Incorrect] {
        assert_eq!(
            hand_prior_counts(task.layout(), kind, &done, 35.0, 0.5),
            vec![0.5; N_ACTIONS]
        );
    }
}

// --- Keys ---

#[test]
fn each_key_scheme_gives_the_documented_values_at_a_hand_checked_state() {
    // (5,14): free, a wall to the north, express to the east, assembly point
    // B (component 2) to the west; component 2 held, component 5 to procure.
    let task = two_component_task();
    let s = task.state_id((5, 14), &[Procured, Unprocured]).unwrap();
    // Component 5's procurement point is at (17, 14), due east.
    let expected: [(KeyScheme, &[i64]); 8] = [
        (KeyScheme::State, &[5, 14, 0, 2, 0, 0, 1, 0, 0, 0, 0]),
        (KeyScheme::CellFlag, &[5, 14, 0]),
        (KeyScheme::Phi1, &[0, 0]),
        (KeyScheme::Phi2, &[1, 0, 4, 3]),
        (KeyScheme::Phi3, &[0, 1, 0, 4, 3, 0]),
        (KeyScheme::Phi4, &[1, 1, 4, 3, 0, 4, 0, 0, 4, 0]),
        (KeyScheme::Rich, &[0, 1, 0, 4, 3, 4, 1, 4, 0, 0, 1, 0]),
        (
            KeyScheme::RichSubset(RichFeatures::new([1, 9, 11]).unwrap()),
            &[1, 0, 0],
        ),
    ];
    for (scheme, values) in expected {
        assert_eq!(task.key(s, scheme), Key::new(values), "{scheme}");
        assert_eq!(values.len(), scheme.feature_names().len(), "{scheme}");
    }
}

#[test]
fn the_flag_counts_what_is_left_to_procure_and_to_assemble() {
    let task = two_component_task();
    let key =
        |cell, status: &[Status], scheme| task.key(task.state_id(cell, status).unwrap(), scheme);
    assert_eq!(
        key(PROCURE_2, &[Assembled, Procured], KeyScheme::Phi1),
        Key::new([2, 1])
    );
    assert_eq!(
        key(ASSEMBLE_5, &[Assembled, Procured], KeyScheme::State),
        Key::new([2, 10, 0, 0, 0, 0, 2, 0, 0, 0, 0])
    );
    assert_eq!(
        key(ASSEMBLE_5, &[Assembled, Assembled], KeyScheme::CellFlag),
        Key::new([2, 10, 2])
    );
}

#[test]
fn every_key_has_its_schemes_length() {
    let task = two_component_task();
    for scheme in KeyScheme::ALL {
        let lengths: Vec<usize> = (0..task.mdp().n_states() as u32)
            .map(|s| task.key(s, scheme).values().len())
            .collect();
        assert!(lengths.iter().all(|&n| n == scheme.feature_names().len()));
    }
    let lengths = KeyScheme::ALL.map(|scheme| scheme.feature_names().len());
    assert_eq!(lengths, [11, 3, 2, 4, 6, 10, 12]);
}

#[test]
fn the_rich_key_projected_onto_phi3s_features_is_phi3() {
    let task = two_component_task();
    let phi3 = KeyScheme::Phi3.feature_names();
    let indices = phi3
        .iter()
        .map(|name| RICH_FEATURES.iter().position(|f| f == name).unwrap());
    let subset = KeyScheme::RichSubset(RichFeatures::new(indices).unwrap());
    assert_eq!(subset.feature_names(), phi3);
    assert_eq!(
        subset.to_string(),
        "factory.rich_subset(terrain,terrain_n,terrain_s,terrain_e,terrain_w,flag)"
    );
    for s in 0..task.mdp().n_states() as u32 {
        assert_eq!(task.key(s, subset), task.key(s, KeyScheme::Phi3));
    }
}

#[test]
fn the_work_direction_points_to_the_procurement_then_the_assembly_station() {
    // Component 2 (B) is procured at (12, 16) and assembled at (4, 14).
    let task = two_component_task();
    let work = |cell, status: &[Status]| {
        let key = task.key(task.state_id(cell, status).unwrap(), KeyScheme::Rich);
        key.values()[10..].to_vec()
    };
    assert_eq!(work((5, 14), &[Unprocured, Assembled]), [1, 1]);
    assert_eq!(work((5, 14), &[Procured, Assembled]), [-1, 0]);
    assert_eq!(work((4, 14), &[Procured, Assembled]), [0, 0]);
    assert_eq!(work((5, 14), &[Assembled, Assembled]), [0, 0]);
}

#[test]
fn rich_feature_sets_hold_one_to_twelve_known_features() {
    assert_eq!(RichFeatures::new([]), None);
    assert_eq!(RichFeatures::new([0, 12]), None);
    assert_eq!(
        RichFeatures::new([3, 1, 3]).unwrap().names(),
        ["terrain_n", "terrain_e"]
    );
}

#[test]
fn key_schemes_parse_from_full_and_short_names() {
    for scheme in KeyScheme::ALL {
        assert_eq!(scheme.name().parse::<KeyScheme>(), Ok(scheme));
        assert_eq!(scheme.to_string(), scheme.name());
    }
    assert_eq!("phi3".parse(), Ok(KeyScheme::Phi3));
    assert_eq!("state".parse(), Ok(KeyScheme::State));
    assert_eq!("cell_flag".parse(), Ok(KeyScheme::CellFlag));
    assert_eq!(
        "phi5".parse::<KeyScheme>(),
        Err(DomainError::UnknownKeyScheme("phi5".into()))
    );
}

#[test]
fn policy_entries_cover_every_non_terminal_state_with_its_best_actions() {
    let task = FactoryTask::new(Layout::fixed(), Task::new(&[1]).unwrap());
    let solution = value_iteration(task.mdp(), 0.99);
    let entries = task.policy_entries(&solution, KeyScheme::State);
    assert_eq!(entries.len(), 294 * 2);
    let at_p2 = Key::new([12, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0]);
    let best = entries
        .iter()
        .find(|(key, _)| *key == at_p2)
        .map(|(_, best)| best);
    assert_eq!(best, Some(&vec![Action::Procure.index()]));
}

// --- Tasks ---

#[test]
fn tasks_are_sorted_and_reject_empty_duplicate_or_unknown_components() {
    assert_eq!(Task::new(&[5, 0, 3]).unwrap().components(), [0, 3, 5]);
    assert_eq!(Task::new(&[]), Err(DomainError::EmptyTask));
    assert_eq!(Task::new(&[2, 2]), Err(DomainError::DuplicateComponent(2)));
    assert_eq!(Task::new(&[9]), Err(DomainError::ComponentOutOfRange(9)));
}

#[test]
fn random_tasks_have_the_asked_size_and_cover_every_task_of_it() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    let mut seen = std::collections::HashSet::new();
    for _ in 0..5000 {
        let task = Task::random(4, &mut rng);
        assert_eq!(Task::new(task.components()).as_ref(), Ok(&task));
        assert_eq!(task.components().len(), 4);
        seen.insert(task);
    }
    assert_eq!(seen.len(), 126);
}

#[test]
#[should_panic(expected = "1 to 9 components")]
fn a_random_task_of_ten_components_panics() {
    Task::random(10, &mut Xoshiro256PlusPlus::seed_from_u64(0));
}

#[test]
fn maps_with_unknown_symbols_missing_stations_or_unreachable_cells_are_rejected() {
    assert_eq!(
        Layout::parse("#?#"),
        Err(DomainError::MapSymbol {
            symbol: '?',
            x: 1,
            y: 0
        })
    );
    assert_eq!(
        Layout::parse("#####\n#S1A#\n#####\n"),
        Err(DomainError::MapSymbolCount {
            symbol: '2',
            count: 0
        })
    );
    assert_eq!(Layout::parse("##\n#"), Err(DomainError::MapShape));
    let island = "\
######################
#S123456789ABCDEFGHI##
####################.#
######################";
    assert_eq!(
        Layout::parse(island),
        Err(DomainError::Disconnected {
            reachable: 19,
            open: 20
        })
    );
    assert!(Layout::parse(&island.replace(".#\n", "##\n")).is_ok());
}

// --- Solver ---

/// 0 -a0-> 1 and 0 -a1-> 2 (both -1); 1 and 2 reach the terminal 3 with a0
/// (+10); a1 loops back at a cost. With gamma 0.9 both actions at 0 are worth
/// -1 + 0.9 * 10 = 8.
fn tiny_mdp() -> DenseMdp {
    DenseMdp::new(
        2,
        0,
        vec![1, 2, 3, 0, 3, 2, 3, 3],
        vec![-1.0, -1.0, 10.0, -1.0, 10.0, -5.0, 0.0, 0.0],
        vec![false, false, false, true],
    )
}

#[test]
fn value_iteration_solves_a_tiny_mdp_and_reports_ties_as_ties() {
    let solution = value_iteration(&tiny_mdp(), 0.9);
    let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
    assert!(close(solution.v[0], 8.0) && close(solution.v[1], 10.0) && close(solution.v[2], 10.0));
    assert_eq!(solution.v[3], 0.0);
    assert!(close(solution.q_values(1)[1], -1.0 + 0.9 * 8.0));
    assert!(close(solution.q_values(2)[1], -5.0 + 0.9 * 10.0));
    assert_eq!(solution.best_actions(0), [0, 1]);
    assert_eq!(solution.best_actions(1), [0]);
    assert_eq!(solution.best_actions(2), [0]);
    // Undiscounted: -1 then +10.
    assert_eq!(solution.optimal_return(), 9.0);
}

#[test]
fn value_iteration_values_states_that_never_end_by_their_rewards_forever() {
    // 1 -> 2 -> 3 -> terminal 0 (-1 each, +4 on arrival); 4 earns 1 forever
    // by looping, or -3 forever by going to 5, which loops at -3.
    let mdp = DenseMdp::new(
        2,
        1,
        vec![0, 0, 2, 2, 3, 3, 0, 0, 4, 5, 5, 5],
        vec![
            0.0, 0.0, -1.0, -1.0, -1.0, -1.0, 4.0, 4.0, 1.0, -3.0, -3.0, -3.0,
        ],
        vec![true, false, false, false, false, false],
    );
    let solution = value_iteration(&mdp, 0.5);
    let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
    assert!(close(solution.v[3], 4.0));
    assert!(close(solution.v[2], -1.0 + 0.5 * 4.0));
    assert!(close(solution.v[1], -1.0 + 0.5 * (-1.0 + 0.5 * 4.0)));
    assert!(close(solution.v[4], 2.0), "{}", solution.v[4]);
    assert!(close(solution.v[5], -6.0), "{}", solution.v[5]);
    assert_eq!(solution.best_actions(4), [0]);
}

#[test]
fn the_optimal_return_is_negative_infinity_when_no_terminal_state_is_reachable() {
    let mdp = DenseMdp::new(1, 0, vec![0, 1], vec![-1.0, 0.0], vec![false, true]);
    assert_eq!(
        value_iteration(&mdp, 0.5).optimal_return(),
        f64::NEG_INFINITY
    );
}
