//! The shape of a cognitive map (the paper's section V: with imitation "the shape of the
//! cognitive map is more simple than without imitation which allows the robot to better optimize
//! its planning time"), measured on the maps a sweep's trials dumped (`maps/robot-<id>.json`).
//!
//! Per robot: its place cells, its transitions, the mean transitions per cell (out-degree), and,
//! for each goal type it has tagged, the path planning would follow from each of its places to a
//! place tagged with that goal: the robot's own rule (propagation to the max-product fixed point,
//! then at each place the out-edge of largest `W * a`), its length counted in transitions, against
//! the straight-line distance from where that place was recruited to the nearest goal of the type.
//! A place with no plan (activity below the scenario's `min_activity`, as the brain would see it,
//! or a greedy walk that loops or stalls) counts as unreachable.

use crate::readers::{ReadError, SweepData};
use crate::stats::{mann_whitney, mean_ci, welch_difference, Difference, MannWhitney, MeanCi};
use crate::sweep_stats::LEVEL;
use robot_agent::propagation::{dijkstra, DijkstraScratch};
use robot_agent::transitions::{TransitionGraph, TransitionRates};
use robot_agent::CognitiveMapDump;
use serde::Serialize;

/// The shape of one robot's map.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MapShape {
    pub place_cells: usize,
    pub transitions: usize,
    /// Transitions per place cell (mean out-degree); 0 for an empty map.
    pub transitions_per_cell: f64,
    /// One entry per goal type the robot has tagged a place with.
    pub goals: Vec<GoalPaths>,
}

/// The planned paths of one map to one goal type.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GoalPaths {
    pub goal_type: u32,
    /// Places with a plan to the goal (tagged places included, at 0 transitions).
    pub reachable: usize,
    /// Per place with a plan: (straight-line distance from where it was recruited to the
    /// nearest goal of the type (m), transitions the plan takes).
    #[serde(skip)]
    pub paths: Vec<(f64, u32)>,
    /// Mean transitions of a plan over the places that have one.
    pub mean_transitions: Option<f64>,
    /// Transitions of the plans per metre of straight line, summed over the places with a plan
    /// that lie at least [`MIN_DISTANCE`] from the goal: `sum(transitions) / sum(distance)`.
    pub transitions_per_metre: Option<f64>,
}

/// Places closer to the goal than this (m) are left out of `transitions_per_metre` (a tagged
/// place lies on the goal disc, where the ratio means nothing).
pub const MIN_DISTANCE: f64 = 1.0;

/// The hop count of the plan from every place to the nearest source, following the brain's rule:
/// activities propagated to the max-product fixed point, then at each place the out-edge of
/// largest `W * a` (ties to the lower target id). `None` where the start's activity is below
/// `min_activity`, or the walk stalls or comes back to a place it has passed.
pub fn planned_transitions(
    graph: &TransitionGraph,
    sources: &[bool],
    tick: u64,
    min_activity: f64,
) -> Vec<Option<u32>> {
    let n = graph.node_count().max(sources.len());
    let mut activity = Vec::new();
    dijkstra(
        graph,
        sources,
        tick,
        &mut activity,
        &mut DijkstraScratch::default(),
    );
    let is_source = |v: usize| sources.get(v) == Some(&true);
    let mut visited = vec![u32::MAX; n];
    (0..n)
        .map(|start| {
            if is_source(start) {
                return Some(0);
            }
            if activity[start] < min_activity || activity[start] <= 0.0 {
                return None;
            }
            let mut at = start;
            let mut hops = 0u32;
            visited[at] = start as u32;
            loop {
                let next = graph
                    .out_edges(at as u32)
                    .iter()
                    .map(|e| (e.to, graph.edge_weight(e, tick) * activity[e.to as usize]))
                    .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)));
                let (to, value) = next?;
                if value <= 0.0 || visited[to as usize] == start as u32 {
                    return None;
                }
                hops += 1;
                at = to as usize;
                if is_source(at) {
                    return Some(hops);
                }
                visited[at] = start as u32;
            }
        })
        .collect()
}

/// Measures a dumped map. `goals` are the scenario's goal discs `(type, x, y)`; `rates` and
/// `min_activity` are the scenario's (the weights are read at the map's tick).
pub fn measure(
    map: &CognitiveMapDump,
    rates: TransitionRates,
    min_activity: f64,
    goals: &[(u32, f64, f64)],
) -> MapShape {
    let n = map.place_cells.len();
    let mut graph = TransitionGraph::from_records(rates, &map.transitions, map.tick);
    graph.ensure_nodes(n);
    let mut tagged: Vec<u32> = map
        .place_cells
        .iter()
        .flat_map(|c| c.motivations.iter().copied())
        .collect();
    tagged.sort_unstable();
    tagged.dedup();
    let goal_paths = tagged
        .into_iter()
        .filter_map(|goal_type| {
            let centres: Vec<(f64, f64)> = goals
                .iter()
                .filter(|g| g.0 == goal_type)
                .map(|g| (g.1, g.2))
                .collect();
            if centres.is_empty() {
                return None;
            }
            let sources: Vec<bool> = map
                .place_cells
                .iter()
                .map(|c| c.motivations.contains(&goal_type))
                .collect();
            let plans = planned_transitions(&graph, &sources, map.tick, min_activity);
            let paths: Vec<(f64, u32)> = map
                .place_cells
                .iter()
                .zip(&plans)
                .filter_map(|(cell, plan)| {
                    let [x, y] = cell.recruited_at;
                    let distance = centres
                        .iter()
                        .map(|(gx, gy)| (gx - x).hypot(gy - y))
                        .fold(f64::INFINITY, f64::min);
                    plan.map(|hops| (distance, hops))
                })
                .collect();
            Some(GoalPaths::new(goal_type, paths))
        })
        .collect();
    MapShape {
        place_cells: n,
        transitions: map.transitions.len(),
        transitions_per_cell: if n == 0 {
            0.0
        } else {
            map.transitions.len() as f64 / n as f64
        },
        goals: goal_paths,
    }
}

impl GoalPaths {
    fn new(goal_type: u32, paths: Vec<(f64, u32)>) -> GoalPaths {
        let mean_transitions = (!paths.is_empty())
            .then(|| paths.iter().map(|p| f64::from(p.1)).sum::<f64>() / paths.len() as f64);
        let far: Vec<&(f64, u32)> = paths.iter().filter(|p| p.0 >= MIN_DISTANCE).collect();
        let metres: f64 = far.iter().map(|p| p.0).sum();
        let transitions_per_metre =
            (metres > 0.0).then(|| far.iter().map(|p| f64::from(p.1)).sum::<f64>() / metres);
        GoalPaths {
            goal_type,
            reachable: paths.len(),
            paths,
            mean_transitions,
            transitions_per_metre,
        }
    }
}

/// Distance bins of the figure (m): planned transitions against straight-line distance.
pub const DISTANCE_BIN: f64 = 1.0;
/// Bins of [`DISTANCE_BIN`] drawn (0 to 14 m: the 10 m arena's diagonal).
pub const DISTANCE_BINS: usize = 14;

/// Which robots' maps a measure is over.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Robots {
    /// Robots alive at the end: every map is the same age (the paper's fig. 4 shows a map at
    /// 20000 time steps).
    Survivors,
    /// Every robot with a map, a dead robot's map as it was at its death.
    Every,
}

impl Robots {
    pub fn name(self) -> &'static str {
        match self {
            Robots::Survivors => "survivors",
            Robots::Every => "every robot",
        }
    }
}

/// The map measures of one trial: means over its robots' maps.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrialMapShape {
    pub maps: usize,
    pub place_cells: Option<f64>,
    pub transitions: Option<f64>,
    pub transitions_per_cell: Option<f64>,
    /// Mean over the robots and goal types with a plan of the mean planned transitions.
    pub planned_transitions: Option<f64>,
    /// The same for transitions per metre of straight line.
    pub transitions_per_metre: Option<f64>,
    /// Mean planned transitions per distance bin, over every plan of the trial's maps.
    pub by_distance: Vec<Option<f64>>,
}

impl TrialMapShape {
    fn of(shapes: &[MapShape]) -> TrialMapShape {
        let mean =
            |xs: Vec<f64>| (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64);
        let goals = || shapes.iter().flat_map(|s| s.goals.iter());
        let mut sums = vec![(0.0, 0usize); DISTANCE_BINS];
        for (d, hops) in goals().flat_map(|g| g.paths.iter()) {
            let bin = (d / DISTANCE_BIN) as usize;
            if let Some(s) = sums.get_mut(bin) {
                s.0 += f64::from(*hops);
                s.1 += 1;
            }
        }
        TrialMapShape {
            maps: shapes.len(),
            place_cells: mean(shapes.iter().map(|s| s.place_cells as f64).collect()),
            transitions: mean(shapes.iter().map(|s| s.transitions as f64).collect()),
            transitions_per_cell: mean(shapes.iter().map(|s| s.transitions_per_cell).collect()),
            planned_transitions: mean(goals().filter_map(|g| g.mean_transitions).collect()),
            transitions_per_metre: mean(goals().filter_map(|g| g.transitions_per_metre).collect()),
            by_distance: sums
                .into_iter()
                .map(|(sum, n)| (n > 0).then(|| sum / n as f64))
                .collect(),
        }
    }
}

/// How a measure is read from a trial.
pub type TrialMeasure = fn(&TrialMapShape) -> Option<f64>;

/// The measures the report compares, by name, with how to read each from a trial.
pub const MEASURES: [(&str, TrialMeasure); 5] = [
    ("place cells", |t| t.place_cells),
    ("transitions", |t| t.transitions),
    ("transitions per cell", |t| t.transitions_per_cell),
    ("planned path, transitions", |t| t.planned_transitions),
    ("planned transitions per metre", |t| t.transitions_per_metre),
];

/// One arm's trials: each measure's mean over trials with its interval.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ArmMapShape {
    pub label: String,
    pub trials: usize,
    pub maps: usize,
    /// Per measure of [`MEASURES`], in order: the per-trial values and their mean.
    pub measures: Vec<(String, Option<MeanCi>)>,
    #[serde(skip)]
    pub values: Vec<Vec<f64>>,
    /// Per distance bin: the mean over trials of the trial's mean planned transitions.
    pub by_distance: Vec<Option<MeanCi>>,
}

impl ArmMapShape {
    fn of(label: String, trials: &[TrialMapShape]) -> ArmMapShape {
        let values: Vec<Vec<f64>> = MEASURES
            .iter()
            .map(|(_, read)| trials.iter().filter_map(read).collect())
            .collect();
        ArmMapShape {
            label,
            trials: trials.len(),
            maps: trials.iter().map(|t| t.maps).sum(),
            measures: MEASURES
                .iter()
                .zip(&values)
                .map(|((name, _), v)| (name.to_string(), mean_ci(v, LEVEL)))
                .collect(),
            by_distance: (0..DISTANCE_BINS)
                .map(|b| {
                    let v: Vec<f64> = trials.iter().filter_map(|t| t.by_distance[b]).collect();
                    mean_ci(&v, LEVEL)
                })
                .collect(),
            values,
        }
    }
}

/// A measure compared between the control arm and another: Welch's interval for the
/// difference of per-trial values (other minus control), Mann-Whitney on them.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MeasureComparison {
    pub measure: String,
    pub diff: Option<Difference>,
    pub test: Option<MannWhitney>,
}

/// One cell of the design (or the baseline cells pooled), for one set of robots.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CellMapShape {
    pub label: String,
    pub robots: Robots,
    pub arms: Vec<ArmMapShape>,
    /// The last arm against the first, measure by measure.
    pub comparisons: Vec<MeasureComparison>,
}

impl CellMapShape {
    fn of(label: String, robots: Robots, arms: Vec<ArmMapShape>) -> CellMapShape {
        let comparisons = match (arms.first(), arms.last()) {
            (Some(a), Some(b)) if arms.len() >= 2 => MEASURES
                .iter()
                .enumerate()
                .map(|(i, (name, _))| MeasureComparison {
                    measure: name.to_string(),
                    diff: welch_difference(&a.values[i], &b.values[i], LEVEL),
                    test: mann_whitney(&a.values[i], &b.values[i]),
                })
                .collect(),
            _ => Vec::new(),
        };
        CellMapShape {
            label,
            robots,
            arms,
            comparisons,
        }
    }
}

/// The shape of the maps of a sweep: every trial that dumped maps.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MapShapeAnalysis {
    /// Trials with maps, of the trials found.
    pub trials_with_maps: usize,
    /// The baseline cells pooled, survivors then every robot.
    pub pooled: Vec<CellMapShape>,
    /// Each baseline cell, survivors only.
    pub cells: Vec<CellMapShape>,
}

impl MapShapeAnalysis {
    /// Reads every dumped map of the sweep's baseline cells; `None` if no trial dumped maps.
    pub fn of(data: &SweepData) -> Result<Option<MapShapeAnalysis>, ReadError> {
        let plan = &data.plan;
        let baseline: Vec<_> = plan.cells.iter().filter(|c| c.variant.is_none()).collect();
        // Per condition: the survivors' and every robot's trial measures.
        let mut per_condition: Vec<(String, Vec<TrialMapShape>, Vec<TrialMapShape>)> = Vec::new();
        let mut with_maps = 0;
        for cell in &baseline {
            for arm in &cell.arms {
                if per_condition.iter().any(|c| &c.0 == arm) {
                    continue;
                }
                let mut survivors = Vec::new();
                let mut every = Vec::new();
                for trial in data.trials_of(std::slice::from_ref(arm)) {
                    if !trial.run.has_maps() {
                        continue;
                    }
                    with_maps += 1;
                    let scenario = trial.run.scenario()?;
                    let rates = TransitionRates {
                        gamma: scenario.brain.gamma,
                        lambda1: scenario.brain.lambda1,
                        lambda2: scenario.brain.lambda2,
                        w_min: scenario.brain.w_min,
                    };
                    let goals: Vec<(u32, f64, f64)> = scenario
                        .goals
                        .iter()
                        .map(|g| (g.goal_type, g.x, g.y))
                        .collect();
                    let (mut alive, mut all) = (Vec::new(), Vec::new());
                    for r in &trial.summary.robots_detail {
                        let Some(map) = trial.run.map(r.id)? else {
                            continue;
                        };
                        if !map.kind.has_map() {
                            continue;
                        }
                        let shape = measure(&map, rates, scenario.brain.min_activity, &goals);
                        if r.fate == "survived" {
                            alive.push(shape.clone());
                        }
                        all.push(shape);
                    }
                    survivors.push(TrialMapShape::of(&alive));
                    every.push(TrialMapShape::of(&all));
                }
                per_condition.push((arm.clone(), survivors, every));
            }
        }
        if with_maps == 0 {
            return Ok(None);
        }
        let trials_of = |arm: &String, robots: Robots| -> Vec<TrialMapShape> {
            per_condition
                .iter()
                .find(|c| &c.0 == arm)
                .map(|c| match robots {
                    Robots::Survivors => c.1.clone(),
                    Robots::Every => c.2.clone(),
                })
                .unwrap_or_default()
        };
        let arms_of = |arms: &[Vec<&String>], robots: Robots| -> Vec<ArmMapShape> {
            arms.iter()
                .filter_map(|ids| {
                    let first = ids.first()?;
                    let trials: Vec<TrialMapShape> =
                        ids.iter().flat_map(|id| trials_of(id, robots)).collect();
                    Some(ArmMapShape::of(data.arm_label(first), &trials))
                })
                .collect()
        };
        let width = baseline.iter().map(|c| c.arms.len()).max().unwrap_or(0);
        let pooled_arms: Vec<Vec<&String>> = (0..width)
            .map(|i| baseline.iter().filter_map(|c| c.arms.get(i)).collect())
            .collect();
        let pooled_label = baseline
            .iter()
            .map(|c| SweepData::cell_label(c))
            .collect::<Vec<_>>()
            .join(", ");
        let pooled = [Robots::Survivors, Robots::Every]
            .into_iter()
            .map(|robots| {
                CellMapShape::of(pooled_label.clone(), robots, arms_of(&pooled_arms, robots))
            })
            .collect();
        let cells = baseline
            .iter()
            .map(|c| {
                let arms: Vec<Vec<&String>> = c.arms.iter().map(|a| vec![a]).collect();
                CellMapShape::of(
                    SweepData::cell_label(c),
                    Robots::Survivors,
                    arms_of(&arms, Robots::Survivors),
                )
            })
            .collect();
        Ok(Some(MapShapeAnalysis {
            trials_with_maps: with_maps,
            pooled,
            cells,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use robot_agent::transitions::TransitionRecord;
    use robot_agent::PlaceCellRecord;

    const RATES: TransitionRates = TransitionRates {
        gamma: 0.9,
        lambda1: 0.7,
        lambda2: 0.0,
        w_min: 1e-3,
    };

    /// A map of `n` places recruited at `positions`, with the given directed edges (weight 0.9)
    /// and place `tagged` tagged with goal type 1.
    fn map(positions: &[[f64; 2]], edges: &[(u32, u32)], tagged: u32) -> CognitiveMapDump {
        CognitiveMapDump {
            robot_id: 0,
            kind: proto::RobotKind::Cognitive,
            tick: 0,
            goal_types: 1,
            place_cells: positions
                .iter()
                .enumerate()
                .map(|(i, p)| PlaceCellRecord {
                    id: i as u32,
                    pattern: vec![],
                    recruited_at: *p,
                    motivations: if i as u32 == tagged { vec![1] } else { vec![] },
                })
                .collect(),
            transitions: edges
                .iter()
                .map(|&(from, to)| TransitionRecord {
                    from,
                    to,
                    weight: 0.9,
                    action_heading: 0.0,
                    traversals: 1,
                })
                .collect(),
        }
    }

    fn both_ways(edges: &[(u32, u32)]) -> Vec<(u32, u32)> {
        edges.iter().flat_map(|&(a, b)| [(a, b), (b, a)]).collect()
    }

    #[test]
    fn a_chain_plans_its_length_and_has_degree_near_two() {
        // 0 - 1 - 2 - 3 - 4, one metre apart along x; the goal at place 0.
        let positions: Vec<[f64; 2]> = (0..5).map(|i| [i as f64, 0.0]).collect();
        let m = map(&positions, &both_ways(&[(0, 1), (1, 2), (2, 3), (3, 4)]), 0);
        let shape = measure(&m, RATES, 1e-6, &[(1, 0.0, 0.0)]);
        assert_eq!((shape.place_cells, shape.transitions), (5, 8));
        assert!((shape.transitions_per_cell - 8.0 / 5.0).abs() < 1e-12);
        let g = &shape.goals[0];
        assert_eq!(g.goal_type, 1);
        assert_eq!(g.reachable, 5);
        let hops: Vec<u32> = g.paths.iter().map(|p| p.1).collect();
        assert_eq!(hops, vec![0, 1, 2, 3, 4]);
        assert!((g.mean_transitions.unwrap() - 2.0).abs() < 1e-12);
        // One transition per metre along a straight chain.
        assert!((g.transitions_per_metre.unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_ring_plans_the_shorter_way_round() {
        // Eight places on a circle of radius 1, each joined to its two neighbours both ways.
        let n = 8u32;
        let positions: Vec<[f64; 2]> = (0..n)
            .map(|i| {
                let a = std::f64::consts::TAU * f64::from(i) / f64::from(n);
                [a.cos(), a.sin()]
            })
            .collect();
        let edges: Vec<(u32, u32)> = (0..n).map(|i| (i, (i + 1) % n)).collect();
        let m = map(&positions, &both_ways(&edges), 0);
        let shape = measure(&m, RATES, 1e-6, &[(1, 1.0, 0.0)]);
        assert_eq!(shape.transitions, 16);
        assert!((shape.transitions_per_cell - 2.0).abs() < 1e-12);
        let hops: Vec<u32> = shape.goals[0].paths.iter().map(|p| p.1).collect();
        assert_eq!(hops, vec![0, 1, 2, 3, 4, 3, 2, 1]);
    }

    #[test]
    fn a_grid_has_its_known_degrees_and_manhattan_paths() {
        // A 4 x 4 grid, one metre apart, 4-connected both ways: 2 * 2 * 4 * 3 = 48 transitions,
        // corner degree 2, edge 3, inner 4 (mean 3). The goal at the corner (0, 0).
        let side = 4u32;
        let id = |x: u32, y: u32| y * side + x;
        let positions: Vec<[f64; 2]> = (0..side * side)
            .map(|i| [f64::from(i % side), f64::from(i / side)])
            .collect();
        let mut edges = Vec::new();
        for y in 0..side {
            for x in 0..side {
                if x + 1 < side {
                    edges.push((id(x, y), id(x + 1, y)));
                }
                if y + 1 < side {
                    edges.push((id(x, y), id(x, y + 1)));
                }
            }
        }
        let m = map(&positions, &both_ways(&edges), id(0, 0));
        let shape = measure(&m, RATES, 1e-6, &[(1, 0.0, 0.0)]);
        assert_eq!((shape.place_cells, shape.transitions), (16, 48));
        assert!((shape.transitions_per_cell - 3.0).abs() < 1e-12);
        let g = &shape.goals[0];
        assert_eq!(g.reachable, 16);
        for (cell, path) in m.place_cells.iter().zip(&g.paths) {
            let [x, y] = cell.recruited_at;
            assert_eq!(f64::from(path.1), x + y, "Manhattan length from ({x}, {y})");
            assert!((path.0 - x.hypot(y)).abs() < 1e-12);
        }
        // Mean Manhattan distance to a corner of a 4 x 4 grid: 2 * mean(0..4) = 3.
        assert!((g.mean_transitions.unwrap() - 3.0).abs() < 1e-12);
    }

    #[test]
    fn places_without_a_plan_are_unreachable() {
        // A one-way chain 0 -> 1 -> 2 towards the goal at 2, and place 3 cut off.
        let positions = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [5.0, 5.0]];
        let m = map(&positions, &[(0, 1), (1, 2), (2, 1)], 2);
        let shape = measure(&m, RATES, 1e-6, &[(1, 2.0, 0.0)]);
        let g = &shape.goals[0];
        assert_eq!(g.reachable, 3);
        assert_eq!(
            g.paths.iter().map(|p| p.1).collect::<Vec<_>>(),
            vec![2, 1, 0]
        );
        // A min_activity above 0.9^2 leaves place 0 without a plan, as the brain would.
        let strict = measure(&m, RATES, 0.85, &[(1, 2.0, 0.0)]);
        assert_eq!(strict.goals[0].reachable, 2);
        // A goal type with no disc in the scenario is left out; an untagged map has no goals.
        assert!(measure(&m, RATES, 1e-6, &[(2, 0.0, 0.0)]).goals.is_empty());
        assert!(
            measure(&map(&positions, &[], 99), RATES, 1e-6, &[(1, 0.0, 0.0)])
                .goals
                .is_empty()
        );
    }
}
