//! One robot's brain: perception in, command and published pose out, one tick at a time.
//!
//! Behaviour selection each tick, in MODEL.md's order: obstacle avoidance overrides the heading
//! when something is close; planning when a drive is active and the map (or the goal sensor)
//! gives a way; imitation otherwise; exploration last.

use crate::angles::{heading_of, unit};
use crate::imitation::{
    choose_target, follow_heading, imitation_probability, preferred_targets, Imitation, StopReason,
};
use crate::place_cells::{LandmarkPattern, PlaceCell, PlaceCellMap};
use crate::propagation::{dijkstra, flood, DijkstraScratch};
use crate::transitions::{TransitionGraph, TransitionRates, TransitionRecord};
use proto::math::wrap_angle;
use proto::seeds::{stream_seed, Stream};
use proto::{
    BrainParams, Command, ImitationParams, ImitatorRule, Mode, PeerBoard, PeerPose, Perception,
    PropagationMethod, RobotKind, Scenario,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// Ticks between two sweeps that drop forgotten transitions (reading a weight is exact anyway).
const PRUNE_EVERY: u64 = 256;

/// What a brain needs from the scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BrainConfig {
    pub kind: RobotKind,
    pub goal_types: u32,
    pub brain: BrainParams,
    pub imitation: ImitationParams,
}

impl BrainConfig {
    /// The configuration of robot `id` in `scenario`.
    pub fn for_robot(scenario: &Scenario, id: u32) -> BrainConfig {
        BrainConfig {
            kind: scenario
                .robot_kinds()
                .get(id as usize)
                .copied()
                .unwrap_or_default(),
            goal_types: scenario.goal_types(),
            brain: scenario.brain.clone(),
            imitation: scenario.imitation.clone(),
        }
    }
}

/// What one step produces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutput {
    pub command: Command,
    pub pose: PeerPose,
}

/// Counters of one brain's life.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BrainStats {
    pub imitation_ticks: u64,
    pub imitation_episodes: u64,
    pub planning_ticks: u64,
    pub failed_transitions: u64,
}

/// A place cell as dumped, its motivation tags spelled out as goal types.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaceCellRecord {
    pub id: u32,
    pub pattern: Vec<(u8, f64)>,
    pub recruited_at: [f64; 2],
    pub motivations: Vec<u32>,
}

/// A robot's cognitive map as written to `maps/robot-<id>.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CognitiveMapDump {
    pub robot_id: u32,
    pub kind: RobotKind,
    pub tick: u64,
    pub goal_types: u32,
    pub place_cells: Vec<PlaceCellRecord>,
    pub transitions: Vec<TransitionRecord>,
}

/// Most place cells a dumped map read back may hold.
pub const MAX_DUMPED_PLACE_CELLS: usize = 1 << 20;

impl CognitiveMapDump {
    /// Checks a map read back (`maps/robot-<id>.json`) before anything is sized by it: it is
    /// robot `robot`'s, every place cell's id is its index (at most
    /// [`MAX_DUMPED_PLACE_CELLS`]), every transition joins two of its cells, its numbers are
    /// finite. The reason names the first entry that is wrong.
    pub fn check(&self, robot: u32) -> Result<(), String> {
        if self.robot_id != robot {
            return Err(format!("robot_id is {}, not {robot}", self.robot_id));
        }
        if self.goal_types as usize > proto::MAX_GOAL_TYPES {
            return Err(format!(
                "goal_types: at most {}, got {}",
                proto::MAX_GOAL_TYPES,
                self.goal_types
            ));
        }
        let n = self.place_cells.len();
        if n > MAX_DUMPED_PLACE_CELLS {
            return Err(format!(
                "place_cells: at most {MAX_DUMPED_PLACE_CELLS}, got {n}"
            ));
        }
        for (i, c) in self.place_cells.iter().enumerate() {
            if c.id as usize != i {
                return Err(format!("place_cells[{i}].id: must be {i}, got {}", c.id));
            }
            if !c.recruited_at.iter().all(|v| v.is_finite())
                || !c.pattern.iter().all(|p| p.1.is_finite())
            {
                return Err(format!("place_cells[{i}]: a number is not finite"));
            }
        }
        for (i, t) in self.transitions.iter().enumerate() {
            if t.from as usize >= n || t.to as usize >= n {
                return Err(format!(
                    "transitions[{i}]: {} -> {} joins no two of the {n} place cells",
                    t.from, t.to
                ));
            }
            if !(t.weight.is_finite() && t.action_heading.is_finite()) {
                return Err(format!("transitions[{i}]: a number is not finite"));
            }
        }
        Ok(())
    }
}

/// What a robot learned, as saved to and read from a map file ([`crate::maps`]).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LearnedMap {
    pub(crate) goal_types: u32,
    /// Bit k-1 set once goal type k was discovered.
    pub(crate) discovered: u32,
    pub(crate) places: PlaceCellMap,
    pub(crate) graph: TransitionGraph,
}

/// The mask of goal types 1..=k.
fn goal_mask(k: u32) -> u32 {
    1u32.checked_shl(k).map_or(u32::MAX, |b| b - 1)
}

impl LearnedMap {
    pub fn goal_types(&self) -> u32 {
        self.goal_types
    }

    pub fn place_cells(&self) -> &PlaceCellMap {
        &self.places
    }

    pub fn transitions(&self) -> &TransitionGraph {
        &self.graph
    }

    /// Checks a decoded map before it is used: every index points into it, every number that
    /// steers is finite, the goal types are bounded. The reason names what is wrong.
    pub fn check(&self) -> Result<(), String> {
        if self.goal_types as usize > proto::MAX_GOAL_TYPES {
            return Err(format!(
                "{} goal types (at most {})",
                self.goal_types,
                proto::MAX_GOAL_TYPES
            ));
        }
        if self.discovered & !goal_mask(self.goal_types) != 0 {
            return Err(format!(
                "discovered goal types {:#b} beyond its {} goal types",
                self.discovered, self.goal_types
            ));
        }
        self.places.check()?;
        self.graph.check(self.places.len())
    }
}

/// The brain of one robot: its private cognitive map and its behaviour state.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Brain {
    id: u32,
    config: BrainConfig,
    places: PlaceCellMap,
    graph: TransitionGraph,
    winner: Option<u32>,
    /// Sum of the unit vectors of the headings moved with since entering the winner.
    dwell_heading: [f64; 2],
    /// The transition being followed by planning (from, to).
    following: Option<(u32, u32)>,
    /// Bit k-1 set once goal type k was discovered.
    discovered: u32,
    imitation: Option<Imitation>,
    wander_heading: Option<f64>,
    rng: ChaCha8Rng,
    tags_version: u64,
    /// Key of the propagation now held in `activity`: (winner, active drives, graph, tags).
    propagated_for: Option<(u32, u32, u64, u64)>,
    activity: Vec<f64>,
    #[serde(skip)]
    sources: Vec<bool>,
    #[serde(skip)]
    scratch: DijkstraScratch,
    stats: BrainStats,
    last_tick: u64,
}

impl Brain {
    /// A newborn brain with an empty map, its random stream seeded from (seed, trial, id).
    pub fn new(id: u32, config: BrainConfig, seed: u64, trial: u64) -> Brain {
        let rates = TransitionRates {
            gamma: config.brain.gamma,
            lambda1: config.brain.lambda1,
            lambda2: config.brain.lambda2,
            w_min: config.brain.w_min,
        };
        Brain {
            id,
            places: PlaceCellMap::new(),
            graph: TransitionGraph::new(rates),
            winner: None,
            dwell_heading: [0.0, 0.0],
            following: None,
            discovered: 0,
            imitation: None,
            wander_heading: None,
            rng: ChaCha8Rng::from_seed(stream_seed(seed, trial, Stream::Robot(id))),
            tags_version: 0,
            propagated_for: None,
            activity: Vec::new(),
            sources: Vec::new(),
            scratch: DijkstraScratch::default(),
            stats: BrainStats::default(),
            last_tick: 0,
            config,
        }
    }

    /// What this brain has learned, as saved to a map file ([`crate::maps`]): the place cells,
    /// the transitions as they stand at its last tick, the goal types it has discovered.
    pub fn learned_map(&self) -> LearnedMap {
        LearnedMap {
            goal_types: self.config.goal_types,
            discovered: self.discovered,
            places: self.places.clone(),
            graph: self.graph.clone(),
        }
    }

    /// The tick this brain last stepped.
    pub fn last_tick(&self) -> u64 {
        self.last_tick
    }

    /// A brain that starts with `map` (saved at tick `saved_at`) and goes on learning: a leader.
    /// The transitions keep their weights of `saved_at`, now set at tick 0 under this
    /// scenario's rates; the goal types the map's robot had discovered count as discovered.
    /// The map must have been checked ([`LearnedMap::check`]).
    pub fn with_map(
        id: u32,
        config: BrainConfig,
        seed: u64,
        trial: u64,
        map: LearnedMap,
        saved_at: u64,
    ) -> Brain {
        let mut brain = Brain::new(id, config, seed, trial);
        let rates = brain.graph.rates();
        brain.graph = map.graph.rebased(saved_at, rates);
        brain.places = map.places;
        brain.graph.ensure_nodes(brain.places.len());
        brain.discovered = map.discovered & goal_mask(brain.config.goal_types);
        brain
    }

    /// Number of the structured corruptions [`Brain::forged`] knows.
    #[cfg(test)]
    pub(crate) const FORGERIES: u8 = 10;

    /// A copy of this brain made unsound in one way (`case` < [`Brain::FORGERIES`], `value`
    /// how far out of range): what a checkpoint with a valid checksum but wrong content holds.
    #[cfg(test)]
    pub(crate) fn forged(&self, case: u8, value: u32) -> Brain {
        let mut b = self.clone();
        let n = b.places.len() as u32;
        match case {
            0 => b.winner = Some(n + value),
            1 => b.following = Some((0, n + value)),
            2 => {
                let (cells, _, _) = b.places.parts_mut();
                cells[0].id = value + 1;
            }
            3 => {
                let (cells, flat, _) = b.places.parts_mut();
                let lm = (proto::MAX_LANDMARKS as u32 + value % 192) as u8;
                cells[0].pattern.push((lm, 0.0));
                flat.push(lm);
            }
            4 => {
                let (_, _, starts) = b.places.parts_mut();
                starts.pop();
            }
            5 => {
                let (out, edges) = b.graph.parts_mut();
                out[0].push(crate::transitions::TransitionCell::forged(n + value));
                *edges += 1;
            }
            6 => b.dwell_heading[value as usize % 2] = f64::NAN,
            7 => b.config.goal_types = proto::MAX_GOAL_TYPES as u32 + 1 + value,
            8 => {
                let (out, _) = b.graph.parts_mut();
                out.resize_with(n as usize + 1 + value as usize, Vec::new);
            }
            _ => {
                // A cached propagation that does not cover the graph.
                b.graph.learn(0, n - 1, None, 0);
                b.propagated_for = Some((0, 0, b.graph.version(), b.tags_version));
                b.activity.truncate((value as usize).min(n as usize - 1));
            }
        }
        b
    }

    /// Checks a decoded brain (a checkpoint's whose checksum is valid) before it is used: every
    /// index points into its map (cells, transitions, the winner, the transition followed, the
    /// cached propagation), every number that steers is finite, the goal types are bounded.
    /// The reason names what is wrong.
    pub fn check(&self) -> Result<(), String> {
        let n = self.places.len();
        if self.config.goal_types as usize > proto::MAX_GOAL_TYPES {
            return Err(format!(
                "{} goal types (at most {})",
                self.config.goal_types,
                proto::MAX_GOAL_TYPES
            ));
        }
        self.places.check()?;
        self.graph.check(n)?;
        if let Some(w) = self.winner.filter(|&w| w as usize >= n) {
            return Err(format!("the winner is place cell {w}, of {n}"));
        }
        if let Some((a, b)) = self.following {
            if a as usize >= n || b as usize >= n {
                return Err(format!("follows transition {a} -> {b}, of {n} place cells"));
            }
        }
        let finite = self.dwell_heading.iter().all(|v| v.is_finite())
            && self.wander_heading.is_none_or(f64::is_finite)
            && self
                .imitation
                .as_ref()
                .is_none_or(|i| i.last_azimuth.is_finite());
        if !finite {
            return Err("a heading is not finite".into());
        }
        if let Some((w, _, graph, tags)) = self.propagated_for {
            // The cached activity is used while its key holds: it must cover every edge.
            if graph == self.graph.version() && tags == self.tags_version {
                if w as usize >= n {
                    return Err(format!("the propagation is for place cell {w}, of {n}"));
                }
                if self.activity.len() < self.graph.max_target_bound()
                    || !self.activity.iter().all(|v| v.is_finite())
                {
                    return Err(format!(
                        "the cached activity ({} values) does not cover the graph",
                        self.activity.len()
                    ));
                }
            }
        }
        Ok(())
    }

    pub fn id(&self) -> u32 {
        self.id
    }

    pub fn config(&self) -> &BrainConfig {
        &self.config
    }

    pub fn place_cells(&self) -> &PlaceCellMap {
        &self.places
    }

    pub fn transitions(&self) -> &TransitionGraph {
        &self.graph
    }

    pub fn stats(&self) -> &BrainStats {
        &self.stats
    }

    /// The current place (winner place cell), if any.
    pub fn current_place(&self) -> Option<u32> {
        self.winner
    }

    /// N_D: how many goal types this robot has discovered.
    pub fn discovered_count(&self) -> u32 {
        self.discovered.count_ones()
    }

    /// The robot being imitated, if any.
    pub fn imitation_target(&self) -> Option<u32> {
        self.imitation.as_ref().map(|i| i.target)
    }

    /// The propagated activity of every place cell for the given active drives, computed now.
    pub fn propagate(&mut self, active_drives: u32, tick: u64) -> &[f64] {
        self.graph.ensure_nodes(self.places.len());
        self.sources.clear();
        self.sources.extend(
            self.places
                .cells()
                .iter()
                .map(|c| c.tags & active_drives != 0),
        );
        match self.config.brain.propagation {
            PropagationMethod::Dijkstra => dijkstra(
                &self.graph,
                &self.sources,
                tick,
                &mut self.activity,
                &mut self.scratch,
            ),
            PropagationMethod::Flooding => {
                flood(&self.graph, &self.sources, tick, &mut self.activity)
            }
        }
        &self.activity
    }

    /// One tick: learn from the perception, choose a behaviour, steer. `peers[k]` is what robot
    /// k published for the previous tick.
    pub fn step(&mut self, perception: &Perception, peers: &[PeerPose]) -> StepOutput {
        self.step_reading(perception, peers)
    }

    /// [`Brain::step`], reading the peers' published poses from any [`PeerBoard`].
    pub fn step_reading<B: PeerBoard + ?Sized>(
        &mut self,
        perception: &Perception,
        peers: &B,
    ) -> StepOutput {
        let tick = perception.tick;
        self.last_tick = tick;
        if perception.alive == 0 {
            self.imitation = None;
            return self.output(perception, Mode::Exploring, perception.compass, 0.0);
        }
        self.discovered |= perception.satisfied_mask;
        if self.config.kind.has_map() {
            self.learn(perception);
        }
        let active = self.active_drives(perception);

        let (mode, heading) = if let Some(heading) = self.plan(perception, active) {
            if self.imitation.take().is_some() {
                tracing::trace!(robot = self.id, tick, reason = ?StopReason::Planning, "imitation stops");
            }
            (Mode::Planning, heading)
        } else if let Some(heading) = self.approach_unknown_goal(perception) {
            if self.imitation.take().is_some() {
                tracing::trace!(robot = self.id, tick, reason = ?StopReason::UnknownGoal, "imitation stops");
            }
            (Mode::Exploring, heading)
        } else if let Some(heading) = self.imitate(perception, peers, active) {
            (Mode::Imitating, heading)
        } else {
            (Mode::Exploring, self.random_walk(perception))
        };
        if mode != Mode::Planning {
            self.following = None;
        }
        let avoided = self.avoid_obstacles(perception, heading);
        let avoiding = avoided != heading;
        let heading = avoided;
        if mode == Mode::Exploring {
            self.wander_heading = Some(heading);
        } else {
            self.wander_heading = None;
        }
        match mode {
            Mode::Imitating => self.stats.imitation_ticks += 1,
            Mode::Planning => self.stats.planning_ticks += 1,
            Mode::Exploring => {}
        }
        let mut out = self.output(perception, mode, heading, 1.0);
        out.command.avoiding = u8::from(avoiding);
        out
    }

    fn output(&self, p: &Perception, mode: Mode, heading: f64, speed: f64) -> StepOutput {
        let command = Command {
            tick: p.tick,
            robot_id: self.id,
            mode: mode.to_byte(),
            avoiding: 0,
            _pad: [0; 2],
            heading: wrap_angle(heading),
            speed,
        };
        let pose = PeerPose {
            tick: p.tick,
            robot_id: self.id,
            alive: u8::from(p.alive != 0),
            mode: mode.to_byte(),
            _pad: [0; 2],
            x: p.odometry[0],
            y: p.odometry[1],
            heading: p.odometry[2],
            move_heading: command.heading,
            discovered: self.discovered_count(),
            place_cells: self.places.len() as u32,
            transition_cells: self.graph.len() as u32,
            imitation_target: self.imitation_target().map_or(-1, |t| t as i32),
        };
        StepOutput { command, pose }
    }

    /// Place recognition, transition learning, active forgetting and motivation tagging.
    fn learn(&mut self, p: &Perception) {
        let tick = p.tick;
        if self.winner.is_some() {
            // The heading the body moved with on the last tick, which ended here.
            let u = unit(p.compass);
            self.dwell_heading[0] += u[0];
            self.dwell_heading[1] += u[1];
        }
        let pattern = LandmarkPattern::from_sightings(p.landmarks());
        if !pattern.is_empty() {
            let b = &self.config.brain;
            let position = [p.odometry[0], p.odometry[1]];
            let recognition = self.places.recognise(
                &pattern,
                b.vigilance,
                b.max_place_cells,
                position,
                self.winner,
            );
            let now = recognition.winner;
            if let Some(before) = self.winner.filter(|&w| w != now) {
                self.graph
                    .learn(before, now, heading_of(self.dwell_heading), tick);
                if let Some((from, to)) = self.following.take() {
                    if from == before && to != now {
                        self.graph.punish(from, to, tick);
                        self.stats.failed_transitions += 1;
                    }
                }
                self.dwell_heading = [0.0, 0.0];
            }
            self.winner = Some(now);
        }
        // Without any landmark in view the robot cannot recognise a place: it keeps the last one.
        if let (Some(w), true) = (self.winner, p.satisfied_mask != 0) {
            if self.places.tag(w, p.satisfied_mask) {
                self.tags_version += 1;
            }
        }
        if tick.is_multiple_of(PRUNE_EVERY) {
            self.graph.prune(tick);
        }
    }

    fn active_drives(&self, p: &Perception) -> u32 {
        p.essential()
            .iter()
            .enumerate()
            .filter(|(_, &e)| e < self.config.brain.motivation_threshold)
            .fold(0, |mask, (k, _)| mask | 1 << k)
    }

    /// Planning: the heading to a needed goal, by the goal sensor or the propagated map.
    fn plan(&mut self, p: &Perception, active: u32) -> Option<f64> {
        if active == 0 {
            return None;
        }
        let sensed = p
            .goals()
            .iter()
            .find(|g| g.goal_type >= 1 && active & (1 << (g.goal_type - 1)) != 0);
        if let Some(goal) = sensed {
            // The goal sensor takes over, for every kind (it is not the map): the transition
            // being followed (if any) is abandoned, not failed, so it must not be punished at
            // the next change of place.
            self.following = None;
            return Some(goal.azimuth);
        }
        if !self.config.kind.has_map() {
            return None;
        }
        if self.unknown_goal_sensed(p).is_some() {
            // A goal of a type never found is in sense: it is approached first (in every mode).
            return None;
        }
        let here = self.winner?;
        let key = (here, active, self.graph.version(), self.tags_version);
        if self.propagated_for != Some(key) {
            self.propagate(active, p.tick);
            self.propagated_for = Some(key);
        }
        let min = self.config.brain.min_activity;
        let best = self
            .graph
            .out_edges(here)
            .iter()
            .map(|e| {
                (
                    e,
                    self.graph.edge_weight(e, p.tick) * self.activity[e.to as usize],
                )
            })
            .filter(|&(_, v)| v > min)
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.to.cmp(&a.0.to)));
        match best {
            Some((edge, _)) => {
                self.following = Some((here, edge.to));
                Some(edge.action_heading())
            }
            None if self.places.cell(here).tags & active != 0 => {
                // On the tagged place, the goal out of sense: walk randomly around it.
                self.following = None;
                Some(self.random_walk(p))
            }
            None => None,
        }
    }

    /// Imitation: go on following the target, or start with probability eta*exp(-rho*N_D).
    fn imitate<B: PeerBoard + ?Sized>(
        &mut self,
        p: &Perception,
        peers: &B,
        active: u32,
    ) -> Option<f64> {
        let params = &self.config.imitation;
        if !params.enabled {
            return None;
        }
        let published = |target: u32| {
            peers.published(target).filter(|pose| {
                pose.robot_id == target && pose.tick + 1 == p.tick && pose.alive != 0
            })
        };
        if let Some(episode) = self.imitation.as_mut() {
            let sighting = p.robots().iter().find(|r| r.id == episode.target);
            let stop = match published(episode.target) {
                None => Some(StopReason::TargetDead),
                Some(_) if episode.ticks >= params.max_ticks => Some(StopReason::MaxTicks),
                Some(_) => {
                    if let Some(s) = sighting {
                        episode.unseen_ticks = 0;
                        episode.last_azimuth = s.azimuth;
                    } else {
                        episode.unseen_ticks += 1;
                    }
                    (episode.unseen_ticks >= params.lost_ticks).then_some(StopReason::Lost)
                }
            };
            if let Some(reason) = stop {
                tracing::trace!(robot = self.id, tick = p.tick, ?reason, "imitation stops");
                self.imitation = None;
                return None;
            }
            episode.ticks += 1;
            let motion = published(episode.target).map(|pose| pose.move_heading);
            return Some(follow_heading(params.follow, episode.last_azimuth, motion));
        }
        let eligible = match params.who {
            ImitatorRule::NotPlanning => true,
            ImitatorRule::Needy => active != 0,
            ImitatorRule::Satisfied => active == 0,
        };
        if !eligible || p.robots().is_empty() {
            return None;
        }
        let probability = imitation_probability(params.eta, params.rho, self.discovered_count());
        if self.rng.random::<f64>() >= probability {
            return None;
        }
        let candidates =
            preferred_targets(p.robots(), params.prefer, self.discovered_count(), |id| {
                published(id)
            });
        let target = choose_target(&candidates, p.compass, params.target)?;
        let sighting = p.robots().iter().find(|r| r.id == target)?;
        let pose = published(target)?;
        self.stats.imitation_episodes += 1;
        self.imitation = Some(Imitation {
            target,
            ticks: 1,
            unseen_ticks: 0,
            last_azimuth: sighting.azimuth,
        });
        Some(follow_heading(
            params.follow,
            sighting.azimuth,
            Some(pose.move_heading),
        ))
    }

    /// With `approach_unknown_goals`, the azimuth of the nearest sensed goal of a type this robot
    /// has never discovered.
    fn unknown_goal_sensed(&self, p: &Perception) -> Option<f64> {
        if !self.config.brain.approach_unknown_goals {
            return None;
        }
        p.goals()
            .iter()
            .find(|g| g.goal_type >= 1 && self.discovered & (1 << (g.goal_type - 1)) == 0)
            .map(|g| g.azimuth)
    }

    /// `approach_unknown_goals`, in every mode: a sensed goal of a type never found draws the
    /// robot in, before map planning and imitation (only a sensed goal of a needed type, which
    /// planning takes, comes first). The followed transition, if any, is abandoned.
    fn approach_unknown_goal(&mut self, p: &Perception) -> Option<f64> {
        let azimuth = self.unknown_goal_sensed(p)?;
        self.following = None;
        Some(azimuth)
    }

    /// Exploration, and the walk around a tagged place: a correlated random walk (a sensed goal
    /// that is needed was taken by planning, for every kind).
    fn random_walk(&mut self, p: &Perception) -> f64 {
        let base = self.wander_heading.unwrap_or(p.compass);
        let sigma = self.config.brain.exploration_turn;
        let turn = if sigma > 0.0 {
            Normal::new(0.0, sigma)
                .map(|n| n.sample(&mut self.rng))
                .unwrap_or(0.0)
        } else {
            0.0
        };
        wrap_angle(base + turn)
    }

    /// Obstacle avoidance: close proximity rays push the heading away from what they hit. A
    /// heading returned changed is an avoidance turn (`Command.avoiding`).
    fn avoid_obstacles(&self, p: &Perception, heading: f64) -> f64 {
        let rays = p.rays();
        let range = self.config.brain.avoid_distance;
        if rays.is_empty() || range <= 0.0 {
            return heading;
        }
        let n = rays.len() as f64;
        let mut push = [0.0, 0.0];
        for (i, &d) in rays.iter().enumerate() {
            if d < range {
                let strength = 1.0 - d / range;
                let u = unit(p.compass + TAU * i as f64 / n);
                push[0] -= strength * u[0];
                push[1] -= strength * u[1];
            }
        }
        if push == [0.0, 0.0] {
            return heading;
        }
        let want = unit(heading);
        heading_of([want[0] + 2.0 * push[0], want[1] + 2.0 * push[1]]).unwrap_or(heading)
    }

    /// The cognitive map as dumped to `maps/robot-<id>.json`.
    pub fn dump(&self) -> CognitiveMapDump {
        let tick = self.last_tick;
        CognitiveMapDump {
            robot_id: self.id,
            kind: self.config.kind,
            tick,
            goal_types: self.config.goal_types,
            place_cells: self
                .places
                .cells()
                .iter()
                .map(|c: &PlaceCell| PlaceCellRecord {
                    id: c.id,
                    pattern: c.pattern.clone(),
                    recruited_at: c.recruited_at,
                    motivations: (0..32)
                        .filter(|k| c.tags & (1 << k) != 0)
                        .map(|k| k + 1)
                        .collect(),
                })
                .collect(),
            transitions: self.graph.records(tick),
        }
    }
}
