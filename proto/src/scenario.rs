//! The scenario: world geometry, population, every model parameter and the seed, read from TOML.
//!
//! The embedded `paper` scenario (`scenarios/paper.toml`) is the one source of defaults: a
//! scenario file is laid over its TOML tree ([`Scenario::from_toml_str`]), table by table, so
//! every key a file leaves out takes the paper's value (a list, such as `walls`, `[[goal]]` or
//! `[[robots]]`, replaces the paper's whole). Unknown keys are errors, and
//! [`Scenario::validate`] checks every value's range, naming the key that is wrong.

use crate::faults::FaultPlan;
use crate::messages::{MAX_GOAL_TYPES, MAX_LANDMARKS, MAX_RAYS};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The embedded default scenario, also shipped as `scenarios/paper.toml`.
pub const PAPER_SCENARIO_TOML: &str = include_str!("../../scenarios/paper.toml");

/// Largest `steps` of a run (about 16 hours at the process engine's 1700 ticks/s).
pub const MAX_STEPS: u64 = 100_000_000;

/// Largest population of a run (all groups together).
pub const MAX_ROBOTS: usize = 10_000;

/// A scenario that cannot be used, with where and why.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{file}: cannot read: {source}")]
    Read {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: invalid TOML: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: `{key}`: {reason}")]
    Invalid {
        file: String,
        key: String,
        reason: String,
    },
}

/// A whole experiment: one world, one population, one set of parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in run directory names.
    pub name: String,
    /// The scenario seed: every random stream derives from (seed, trial, robot id).
    pub seed: u64,
    /// Trial number within a sweep (a second coordinate of every random stream).
    #[serde(default)]
    pub trial: u64,
    /// Ticks in a trial.
    pub steps: u64,
    pub arena: Arena,
    #[serde(default, rename = "goal")]
    pub goals: Vec<Goal>,
    #[serde(default, rename = "robots")]
    pub robot_groups: Vec<RobotGroup>,
    pub body: BodyParams,
    pub perception: PerceptionParams,
    pub brain: BrainParams,
    pub imitation: ImitationParams,
    /// Fault injection and recovery (left out of the TOML when it is the default: no fault).
    #[serde(default, skip_serializing_if = "FaultPlan::is_default")]
    pub faults: FaultPlan,
    /// How ticks are paced (left out of the TOML when it is the default: the lockstep).
    #[serde(default, skip_serializing_if = "ClockParams::is_default")]
    pub clock: ClockParams,
    /// Robots whose bodies are real, reached through a bridge (left out when there are none).
    #[serde(default, skip_serializing_if = "BridgeParams::is_default")]
    pub bridge: BridgeParams,
}

/// How the world paces its ticks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ClockMode {
    /// Each tick waits for every expected agent's command (deadlines only find the dead and the
    /// hung): the results do not depend on the machine's speed.
    #[default]
    Lockstep,
    /// A tick starts every `tick_ms` of wall-clock time: an agent whose command is late keeps
    /// its previous one, and a tick that starts late is counted as an overrun.
    Realtime,
}

impl ClockMode {
    pub fn name(self) -> &'static str {
        match self {
            ClockMode::Lockstep => "lockstep",
            ClockMode::Realtime => "realtime",
        }
    }
}

/// The world's clock (`[clock]`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockParams {
    #[serde(default)]
    pub mode: ClockMode,
    /// Period of a tick in real time (ms); also the period a bridge converts speeds with.
    #[serde(default = "defaults::tick_ms")]
    pub tick_ms: u64,
}

impl Default for ClockParams {
    fn default() -> ClockParams {
        ClockParams {
            mode: ClockMode::Lockstep,
            tick_ms: defaults::tick_ms(),
        }
    }
}

impl ClockParams {
    pub fn is_default(&self) -> bool {
        *self == ClockParams::default()
    }
}

/// Robots whose bodies are external (`[bridge]`): a bridge process reports each one's real pose
/// (a physical robot tracked from above, its odometry), the world computes its perception from
/// that pose instead of integrating its motion, and the bridge carries its command out.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeParams {
    /// The bridged robots' ids.
    #[serde(default)]
    pub robots: Vec<u32>,
    /// A bridged robot whose newest accepted pose is older than this is held: its command is
    /// zero until a fresh pose comes (ms of the world's clock). It is counted, never killed.
    #[serde(default = "defaults::pose_timeout_ms")]
    pub pose_timeout_ms: u64,
    /// A pose that implies a speed above this multiple of the top speed (`body.speed` per
    /// `clock.tick_ms`) since the last accepted one is refused as implausible.
    #[serde(default = "defaults::max_speed_factor")]
    pub max_speed_factor: f64,
    /// Tick 0 waits this long at most for a first accepted pose of every bridged robot (ms):
    /// a bridged body is never placed anywhere the world did not measure it. Expired, the run
    /// fails naming the robots without one.
    #[serde(default = "defaults::first_pose_timeout_ms")]
    pub first_pose_timeout_ms: u64,
}

impl Default for BridgeParams {
    fn default() -> BridgeParams {
        BridgeParams {
            robots: Vec::new(),
            pose_timeout_ms: defaults::pose_timeout_ms(),
            max_speed_factor: defaults::max_speed_factor(),
            first_pose_timeout_ms: defaults::first_pose_timeout_ms(),
        }
    }
}

impl BridgeParams {
    pub fn is_default(&self) -> bool {
        *self == BridgeParams::default()
    }

    /// Whether robot `id`'s body is external.
    pub fn is_bridged(&self, id: u32) -> bool {
        self.robots.contains(&id)
    }
}

/// The arena: an outer box centred on the origin, inner walls and landmarks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arena {
    /// Width of the outer box along x (m); the box spans [-width/2, width/2].
    pub width: f64,
    /// Height of the outer box along y (m).
    pub height: f64,
    /// Inner walls as segments `[x1, y1, x2, y2]`.
    #[serde(default)]
    pub walls: Vec<[f64; 4]>,
    /// Landmarks as points `[x, y]`; their ids are their order, after those of `landmark_ring`.
    #[serde(default)]
    pub landmarks: Vec<[f64; 2]>,
    /// Landmarks evenly spaced on a circle around the origin.
    #[serde(default)]
    pub landmark_ring: Option<LandmarkRing>,
}

/// `count` landmarks evenly spaced on a circle of `radius` centred on the origin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandmarkRing {
    pub count: usize,
    pub radius: f64,
    /// Angle of the first landmark (degrees).
    #[serde(default)]
    pub phase_deg: f64,
}

/// A goal disc of type `goal_type` (1..=K).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Goal {
    #[serde(rename = "type")]
    pub goal_type: u32,
    pub x: f64,
    pub y: f64,
    #[serde(default = "defaults::goal_radius")]
    pub radius: f64,
}

/// Which brain a robot carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RobotKind {
    /// The full cognitive map of the paper.
    #[default]
    Cognitive,
    /// No map: exploration, obstacle avoidance and imitation only.
    Reactive,
    /// A cognitive robot that starts with a learned map (its group's `map` file) and keeps
    /// learning: the paper's leader robots of section VI.
    Leader,
}

impl RobotKind {
    pub fn name(self) -> &'static str {
        match self {
            RobotKind::Cognitive => "cognitive",
            RobotKind::Reactive => "reactive",
            RobotKind::Leader => "leader",
        }
    }

    /// Whether this kind learns and plans with a cognitive map (cognitive robots and leaders).
    pub fn has_map(self) -> bool {
        matches!(self, RobotKind::Cognitive | RobotKind::Leader)
    }
}

/// Largest map file a leader may start from (bytes), checked before it is read.
pub const MAX_MAP_FILE_BYTES: u64 = 256 << 20;

/// `count` robots of one kind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotGroup {
    pub count: usize,
    #[serde(default)]
    pub kind: RobotKind,
    /// For `kind = "leader"`: the map file (`cogswarm run --save-maps`) every robot of the group
    /// starts with, relative to the scenario file; [`Scenario::from_file`] makes it absolute, so
    /// that the run directory's `scenario.toml` and an agent started elsewhere find it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<std::path::PathBuf>,
}

/// What happens to the body of a dead robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DeadBodies {
    /// It stays where it died, an obstacle to the living.
    Obstacle,
    /// It leaves the arena.
    Removed,
}

/// The robots' bodies: size, motion and metabolism.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyParams {
    /// Body radius (m).
    pub radius: f64,
    /// Top speed (m per tick).
    pub speed: f64,
    /// Largest turn per tick (rad).
    pub max_turn: f64,
    /// Decay rate alpha of every essential variable (per tick): e <- e * exp(-alpha).
    pub alpha: f64,
    /// A robot starves the first tick any e_k falls below this.
    pub death_threshold: f64,
    /// Initial essential variables are drawn uniformly in [1 - spread, 1] (0: all born at 1).
    pub initial_e_spread: f64,
    pub dead_bodies: DeadBodies,
}

/// What the sensors report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerceptionParams {
    /// Field of view of the landmark camera and robot sight, centred on the heading (degrees).
    pub fov_deg: f64,
    /// Landmarks farther than this are not seen (m; 0 means no limit).
    pub landmark_range: f64,
    /// Whether walls hide landmarks behind them.
    pub landmark_occlusion: bool,
    /// Whether inner walls hide robots (sight) and goals (goal sensing) behind them: a robot or
    /// goal whose centre lies beyond a wall, on the straight line from the robot, is not seen.
    pub occlusion: bool,
    /// Number of proximity rays, evenly spread around the body.
    pub n_proximity: usize,
    /// Range of a proximity ray (m).
    pub proximity_range: f64,
    /// Robots farther than this are not seen (m).
    pub robot_sight_range: f64,
    /// Goals whose centre is within this distance are sensed (m): the "accuracy radius".
    pub goal_sense_range: f64,
}

/// How propagation is computed; both give the same activities.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PropagationMethod {
    /// Exact max-product shortest path (Dijkstra on -ln W).
    Dijkstra,
    /// The paper's iterative flooding, run to its fixed point.
    Flooding,
}

/// The cognitive map and behaviour selection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BrainParams {
    /// Recruit a new place cell when the best activity is below this, in (0, 1].
    pub vigilance: f64,
    /// Cap on place cells; past it the best match wins without recruiting.
    pub max_place_cells: usize,
    /// Weight of a just-travelled transition, in (0, 1).
    pub gamma: f64,
    /// Active forgetting: a followed transition that failed is multiplied by (1 - lambda1).
    pub lambda1: f64,
    /// Passive forgetting per tick: every weight is multiplied by (1 - lambda2).
    pub lambda2: f64,
    /// A transition whose weight falls below this is forgotten.
    pub w_min: f64,
    /// Drive k is active while e_k is below this.
    pub motivation_threshold: f64,
    /// Smallest propagated value worth following.
    pub min_activity: f64,
    pub propagation: PropagationMethod,
    /// Standard deviation of the heading change of the correlated random walk (rad per tick).
    pub exploration_turn: f64,
    /// A proximity ray shorter than this triggers obstacle avoidance (m).
    pub avoid_distance: f64,
    /// Steer to a sensed goal of a type never discovered, even when not in need of it.
    pub approach_unknown_goals: bool,
}

/// Who may start imitating.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ImitatorRule {
    /// Any robot that is not planning (MODEL.md).
    NotPlanning,
    /// Only a robot with an active drive and no known path.
    Needy,
    /// Only a robot with no active drive.
    Satisfied,
}

/// How an imitator steers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FollowRule {
    /// Sum of the unit vector to the target and the target's direction of movement (MODEL.md).
    AzimuthAndHeading,
    /// Towards the target only.
    Azimuth,
    /// Along the target's direction of movement only.
    Heading,
}

/// Which visible robot becomes the target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TargetRule {
    /// The visible robot whose azimuth is closest to the imitator's heading (the paper).
    ClosestAzimuth,
    /// The nearest visible robot.
    Nearest,
}

/// Which visible robots an imitator prefers as a target, read from what they publish; the target
/// rule then chooses among the preferred ones, or among all visible robots when none is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PreferRule {
    /// No preference: every visible robot (the paper).
    Any,
    /// Robots that published the planning mode (on their way to a goal they know).
    Planning,
    /// Robots that published more discovered goal types than the imitator has.
    Knowing,
}

/// Imitation (eq. 4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImitationParams {
    pub enabled: bool,
    /// P = eta * exp(-rho * N_D) per tick.
    pub eta: f64,
    pub rho: f64,
    /// Stop after the target has been out of sight this many ticks.
    pub lost_ticks: u32,
    /// Stop after imitating this many ticks.
    pub max_ticks: u32,
    pub who: ImitatorRule,
    pub follow: FollowRule,
    pub target: TargetRule,
    pub prefer: PreferRule,
}

mod defaults {
    /// A goal's radius when its `[[goal]]` entry leaves it out (lists replace the paper's whole,
    /// so an entry's keys cannot come from the paper's tree): the paper's goals' radius.
    pub fn goal_radius() -> f64 {
        0.5
    }

    /// A tick of real time: 10 Hz, a usual rate for a mobile robot's velocity commands.
    pub fn tick_ms() -> u64 {
        100
    }

    /// Three ticks without a fresh pose hold a bridged robot.
    pub fn pose_timeout_ms() -> u64 {
        300
    }

    /// Three times the top speed: room for tracking noise, none for a teleport.
    pub fn max_speed_factor() -> f64 {
        3.0
    }

    /// Time to start a robot's ROS stack and its tracker after the bridge joined.
    pub fn first_pose_timeout_ms() -> u64 {
        30_000
    }
}

/// Lays `over` on `base`: a table present in both is laid over recursively, key by key; any
/// other value of `over` (a number, a string, a list) replaces the base's.
pub fn lay_over(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => lay_over(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// The key that scales an arena about the origin (see [`fold_arena_scale`]).
pub const ARENA_SCALE_KEY: &str = "arena.scale";
/// Largest `arena.scale`.
pub const MAX_ARENA_SCALE: f64 = 100.0;

/// Folds `arena.scale = s` into a scenario's TOML tree and removes the key: the outer box's
/// width and height, every inner wall's ends, every landmark, the landmark ring's radius, every
/// goal's centre and radius are multiplied by `s` (a similarity about the origin, so that every
/// place keeps the landmark azimuths it had: a map learned in the arena at one scale is a map
/// of it at any other). Bodies, speeds and perception ranges keep their sizes. A scenario read
/// back holds the scaled geometry and no `scale`, so scaling twice needs the key twice.
pub fn fold_arena_scale(tree: &mut toml::Table) -> Result<(), String> {
    let Some(toml::Value::Table(arena)) = tree.get_mut("arena") else {
        return Ok(());
    };
    let Some(value) = arena.remove("scale") else {
        return Ok(());
    };
    let s = match value {
        toml::Value::Float(f) => f,
        toml::Value::Integer(i) => i as f64,
        other => return Err(format!("{ARENA_SCALE_KEY}: must be a number, got {other}")),
    };
    if !(s.is_finite() && s > 0.0 && s <= MAX_ARENA_SCALE) {
        return Err(format!(
            "{ARENA_SCALE_KEY}: must lie in (0, {MAX_ARENA_SCALE}], got {s}"
        ));
    }
    fn scale(v: &mut toml::Value, s: f64) {
        match v {
            toml::Value::Float(f) => *f *= s,
            toml::Value::Integer(i) => {
                let scaled = *i as f64 * s;
                *v = toml::Value::Float(scaled);
            }
            toml::Value::Array(a) => a.iter_mut().for_each(|x| scale(x, s)),
            _ => {}
        }
    }
    for key in ["width", "height", "walls", "landmarks"] {
        if let Some(v) = arena.get_mut(key) {
            scale(v, s);
        }
    }
    if let Some(toml::Value::Table(ring)) = arena.get_mut("landmark_ring") {
        if let Some(r) = ring.get_mut("radius") {
            scale(r, s);
        }
    }
    if let Some(toml::Value::Array(goals)) = tree.get_mut("goal") {
        for g in goals {
            if let toml::Value::Table(g) = g {
                // A goal that leaves its radius out has the default one, scaled like the rest.
                g.entry("radius")
                    .or_insert(toml::Value::Float(defaults::goal_radius()));
                for key in ["x", "y", "radius"] {
                    if let Some(v) = g.get_mut(key) {
                        scale(v, s);
                    }
                }
            }
        }
    }
    Ok(())
}

/// Checks a name that becomes part of file names (a scenario's, a sweep's): non-empty, letters,
/// digits, '-' and '_' only. The error says what is wrong with it.
pub fn check_name(name: &str) -> Result<(), String> {
    if name.trim().is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(format!(
            "must be non-empty and use only letters, digits, '-' and '_', got {name:?}"
        ));
    }
    Ok(())
}

impl Scenario {
    /// The embedded `paper` scenario.
    pub fn paper() -> Scenario {
        Scenario::from_toml_str(PAPER_SCENARIO_TOML, "<embedded paper scenario>")
            .expect("the embedded paper scenario is valid")
    }

    /// Reads and validates a scenario file, leaders' map paths made absolute and checked
    /// ([`Scenario::resolve_maps`]).
    pub fn from_file(path: &Path) -> Result<Scenario, ScenarioError> {
        let mut scenario = Scenario::from_file_as_written(path)?;
        let base = path.parent().unwrap_or(Path::new("."));
        scenario.resolve_maps(base, &path.display().to_string())?;
        Ok(scenario)
    }

    /// Reads and validates a scenario file, leaving leaders' map paths as written and unchecked:
    /// what a reader of a finished run's `scenario.toml` needs (the maps may be gone by then).
    pub fn from_file_as_written(path: &Path) -> Result<Scenario, ScenarioError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            file: file.clone(),
            source,
        })?;
        Scenario::from_toml_str(&text, &file)
    }

    /// Makes every leader's map path absolute (a relative one is relative to `base`, the
    /// scenario file's directory) and checks the file is there, readable and at most
    /// [`MAX_MAP_FILE_BYTES`]; its content is checked by the brain's map reader
    /// (`robot_agent::maps`) before the run starts.
    pub fn resolve_maps(&mut self, base: &Path, file: &str) -> Result<(), ScenarioError> {
        for (i, g) in self.robot_groups.iter_mut().enumerate() {
            let Some(map) = &g.map else { continue };
            let bad = |reason: String| ScenarioError::Invalid {
                file: file.to_string(),
                key: format!("robots[{i}].map"),
                reason,
            };
            let joined = base.join(map);
            let absolute = std::fs::canonicalize(&joined)
                .map_err(|e| bad(format!("{}: {e}", joined.display())))?;
            let meta = std::fs::metadata(&absolute)
                .map_err(|e| bad(format!("{}: {e}", absolute.display())))?;
            if !meta.is_file() {
                return Err(bad(format!("{}: not a file", absolute.display())));
            }
            if meta.len() > MAX_MAP_FILE_BYTES {
                return Err(bad(format!(
                    "{}: {} bytes, more than a map may hold ({MAX_MAP_FILE_BYTES})",
                    absolute.display(),
                    meta.len()
                )));
            }
            g.map = Some(absolute);
        }
        Ok(())
    }

    /// Parses and validates scenario text; `file` names it in error messages. The text is laid
    /// over the embedded paper scenario's TOML tree ([`lay_over`]): every key it leaves out
    /// takes the paper's value.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Scenario, ScenarioError> {
        let parse_error = |message: String| ScenarioError::Parse {
            file: file.to_string(),
            message: message.trim_end().to_string(),
        };
        let user: toml::Table = toml::from_str(text).map_err(|e| parse_error(e.to_string()))?;
        let mut tree: toml::Table =
            toml::from_str(PAPER_SCENARIO_TOML).expect("the embedded paper scenario is TOML");
        lay_over(&mut tree, user);
        fold_arena_scale(&mut tree).map_err(parse_error)?;
        let scenario: Scenario = toml::Value::Table(tree)
            .try_into()
            .map_err(|e: toml::de::Error| parse_error(e.to_string()))?;
        scenario.validate(file)?;
        Ok(scenario)
    }

    /// The scenario as TOML (what a run directory keeps as `scenario.toml`).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("a scenario always serialises")
    }

    /// Number of robots in all groups (saturating: a validated scenario has at most
    /// [`MAX_ROBOTS`]; see [`Scenario::checked_robot_count`]).
    pub fn robot_count(&self) -> usize {
        self.checked_robot_count().unwrap_or(usize::MAX)
    }

    /// Number of robots in all groups, `None` when the sum overflows.
    pub fn checked_robot_count(&self) -> Option<usize> {
        self.robot_groups
            .iter()
            .try_fold(0usize, |sum, g| sum.checked_add(g.count))
    }

    /// The kind of every robot, in id order.
    pub fn robot_kinds(&self) -> Vec<RobotKind> {
        self.robot_groups
            .iter()
            .flat_map(|g| std::iter::repeat_n(g.kind, g.count))
            .collect()
    }

    /// Replaces the population by `n` robots of the first group's kind: what the override
    /// `robots = n` of the one grammar does ([`crate::overrides::population`]). Not validated
    /// (0 robots is then refused by [`Scenario::validate`]).
    pub fn set_robot_count(&mut self, n: usize) {
        self.robot_groups = crate::overrides::population(n, &self.robot_groups);
    }

    /// Number of goal types K (the largest goal type).
    pub fn goal_types(&self) -> u32 {
        self.goals.iter().map(|g| g.goal_type).max().unwrap_or(0)
    }

    /// Every goal as a drawing takes it: `[type, x, y, radius]` (the replay page, the live view).
    pub fn goal_discs(&self) -> Vec<[f64; 4]> {
        self.goals
            .iter()
            .map(|g| [f64::from(g.goal_type), g.x, g.y, g.radius])
            .collect()
    }

    /// All landmark positions, ring first, in id order.
    pub fn landmark_positions(&self) -> Vec<[f64; 2]> {
        let mut out = Vec::new();
        if let Some(ring) = &self.arena.landmark_ring {
            for i in 0..ring.count {
                let a = ring.phase_deg.to_radians()
                    + std::f64::consts::TAU * i as f64 / ring.count as f64;
                let (sin, cos) = crate::math::sin_cos(a);
                out.push([ring.radius * cos, ring.radius * sin]);
            }
        }
        out.extend(self.arena.landmarks.iter().copied());
        out
    }

    /// `[clock]` and `[bridge]`: a bridged body moves in real time, so it needs the real-time
    /// clock; every bridged id names a robot, once.
    fn validate_clock_and_bridge(
        &self,
        bad: &dyn Fn(&str, String) -> ScenarioError,
    ) -> Result<(), ScenarioError> {
        if !(1..=60_000).contains(&self.clock.tick_ms) {
            return Err(bad(
                "clock.tick_ms",
                format!("must lie in 1..=60000, got {}", self.clock.tick_ms),
            ));
        }
        let b = &self.bridge;
        if !(1..=600_000).contains(&b.pose_timeout_ms) {
            return Err(bad(
                "bridge.pose_timeout_ms",
                format!("must lie in 1..=600000, got {}", b.pose_timeout_ms),
            ));
        }
        if !(100..=3_600_000).contains(&b.first_pose_timeout_ms) {
            return Err(bad(
                "bridge.first_pose_timeout_ms",
                format!("must lie in 100..=3600000, got {}", b.first_pose_timeout_ms),
            ));
        }
        if !(b.max_speed_factor.is_finite() && (1.0..=1000.0).contains(&b.max_speed_factor)) {
            return Err(bad(
                "bridge.max_speed_factor",
                format!("must lie in [1, 1000], got {}", b.max_speed_factor),
            ));
        }
        let n = self.robot_count();
        for (i, &id) in b.robots.iter().enumerate() {
            if id as usize >= n {
                return Err(bad(
                    &format!("bridge.robots[{i}]"),
                    format!("no robot {id} in a population of {n}"),
                ));
            }
            if b.robots[..i].contains(&id) {
                return Err(bad(
                    &format!("bridge.robots[{i}]"),
                    format!("robot {id} is listed twice"),
                ));
            }
        }
        if !b.robots.is_empty() && self.clock.mode != ClockMode::Realtime {
            return Err(bad(
                "bridge.robots",
                "a bridged body moves in real time: it needs `clock.mode = \"realtime\"`".into(),
            ));
        }
        Ok(())
    }

    /// Checks every value's range; the error names the file, the key and the reason.
    pub fn validate(&self, file: &str) -> Result<(), ScenarioError> {
        let bad = |key: &str, reason: String| ScenarioError::Invalid {
            file: file.to_string(),
            key: key.to_string(),
            reason,
        };
        let finite_pos = |key: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(key, format!("must be a positive number, got {v}")))
            }
        };
        let finite_nonneg = |key: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(key, format!("must be zero or positive, got {v}")))
            }
        };
        let unit_open = |key: &str, v: f64| -> Result<(), ScenarioError> {
            if v > 0.0 && v < 1.0 {
                Ok(())
            } else {
                Err(bad(key, format!("must lie in (0, 1), got {v}")))
            }
        };
        let unit_closed = |key: &str, v: f64| -> Result<(), ScenarioError> {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(bad(key, format!("must lie in [0, 1], got {v}")))
            }
        };

        check_name(&self.name).map_err(|reason| bad("name", reason))?;
        if self.steps == 0 || self.steps > MAX_STEPS {
            return Err(bad(
                "steps",
                format!("must lie in 1..={MAX_STEPS}, got {}", self.steps),
            ));
        }
        // Arena.
        finite_pos("arena.width", self.arena.width)?;
        finite_pos("arena.height", self.arena.height)?;
        for (i, w) in self.arena.walls.iter().enumerate() {
            if w.iter().any(|v| !v.is_finite()) {
                return Err(bad(
                    &format!("arena.walls[{i}]"),
                    "coordinates must be finite".into(),
                ));
            }
            if (w[0] - w[2]).hypot(w[1] - w[3]) == 0.0 {
                return Err(bad(
                    &format!("arena.walls[{i}]"),
                    "a wall must have two distinct ends".into(),
                ));
            }
        }
        if let Some(ring) = &self.arena.landmark_ring {
            // Checked before the ring is expanded into positions.
            if ring.count > MAX_LANDMARKS {
                return Err(bad(
                    "arena.landmark_ring.count",
                    format!("at most {MAX_LANDMARKS} landmarks, got {}", ring.count),
                ));
            }
            finite_pos("arena.landmark_ring.radius", ring.radius)?;
            if !ring.phase_deg.is_finite() {
                return Err(bad(
                    "arena.landmark_ring.phase_deg",
                    "must be finite".into(),
                ));
            }
        }
        for (i, l) in self.arena.landmarks.iter().enumerate() {
            if l.iter().any(|v| !v.is_finite()) {
                return Err(bad(
                    &format!("arena.landmarks[{i}]"),
                    "coordinates must be finite".into(),
                ));
            }
        }
        if self.arena.landmarks.len() > MAX_LANDMARKS {
            return Err(bad(
                "arena.landmarks",
                format!(
                    "at most {MAX_LANDMARKS} landmarks, got {}",
                    self.arena.landmarks.len()
                ),
            ));
        }
        let landmarks = self.landmark_positions().len();
        if landmarks == 0 {
            return Err(bad(
                "arena.landmarks",
                "the arena needs at least one landmark".into(),
            ));
        }
        if landmarks > MAX_LANDMARKS {
            return Err(bad(
                "arena.landmarks",
                format!("at most {MAX_LANDMARKS} landmarks, got {landmarks}"),
            ));
        }
        // Goals.
        if self.goals.is_empty() {
            return Err(bad("goal", "the scenario needs at least one goal".into()));
        }
        let (hw, hh) = (self.arena.width / 2.0, self.arena.height / 2.0);
        for (i, g) in self.goals.iter().enumerate() {
            let key = |f: &str| format!("goal[{i}].{f}");
            if g.goal_type == 0 || g.goal_type as usize > MAX_GOAL_TYPES {
                return Err(bad(
                    &key("type"),
                    format!("must lie in 1..={MAX_GOAL_TYPES}, got {}", g.goal_type),
                ));
            }
            finite_pos(&key("radius"), g.radius)?;
            if !(g.x.is_finite() && g.y.is_finite())
                || g.x.abs() + g.radius > hw
                || g.y.abs() + g.radius > hh
            {
                return Err(bad(
                    &key("x"),
                    format!(
                        "goal disc at ({}, {}) of radius {} lies outside the arena [-{hw}, {hw}] x [-{hh}, {hh}]",
                        g.x, g.y, g.radius
                    ),
                ));
            }
        }
        let k = self.goal_types();
        for t in 1..=k {
            if !self.goals.iter().any(|g| g.goal_type == t) {
                return Err(bad(
                    "goal",
                    format!("goal types must be 1..={k} with none missing; type {t} has no goal"),
                ));
            }
        }
        // Robots: summed with checked arithmetic (counts whose sum wraps are refused).
        let Some(robots) = self.checked_robot_count().filter(|&n| n <= MAX_ROBOTS) else {
            let counts: Vec<String> = self
                .robot_groups
                .iter()
                .map(|g| g.count.to_string())
                .collect();
            return Err(bad(
                "robots",
                format!(
                    "at most {MAX_ROBOTS} robots, got {} ({})",
                    self.checked_robot_count()
                        .map_or("more than the counter holds".to_string(), |n| n.to_string()),
                    counts.join(" + ")
                ),
            ));
        };
        if robots == 0 {
            return Err(bad(
                "robots",
                "the population needs at least one robot".into(),
            ));
        }
        for (i, g) in self.robot_groups.iter().enumerate() {
            match (g.kind, &g.map) {
                (RobotKind::Leader, None) => {
                    return Err(bad(
                        &format!("robots[{i}].map"),
                        "a leader starts with a map: name its file (`cogswarm run --save-maps` \
                         writes them)"
                            .into(),
                    ))
                }
                (RobotKind::Leader, Some(_)) | (_, None) => {}
                (kind, Some(_)) => {
                    return Err(bad(
                        &format!("robots[{i}].map"),
                        format!(
                            "only a leader starts with a map, not a {} robot",
                            kind.name()
                        ),
                    ))
                }
            }
        }
        // Body.
        let b = &self.body;
        finite_pos("body.radius", b.radius)?;
        finite_pos("body.speed", b.speed)?;
        finite_pos("body.max_turn", b.max_turn)?;
        finite_nonneg("body.alpha", b.alpha)?;
        unit_open("body.death_threshold", b.death_threshold)?;
        if !(0.0..1.0).contains(&b.initial_e_spread) {
            return Err(bad(
                "body.initial_e_spread",
                format!("must lie in [0, 1), got {}", b.initial_e_spread),
            ));
        }
        if b.radius * 2.0 >= hw.min(hh) {
            return Err(bad(
                "body.radius",
                "robots are too large for the arena".into(),
            ));
        }
        // Perception.
        let p = &self.perception;
        if !(p.fov_deg > 0.0 && p.fov_deg <= 360.0) {
            return Err(bad(
                "perception.fov_deg",
                format!("must lie in (0, 360], got {}", p.fov_deg),
            ));
        }
        finite_nonneg("perception.landmark_range", p.landmark_range)?;
        if p.n_proximity > MAX_RAYS {
            return Err(bad(
                "perception.n_proximity",
                format!("at most {MAX_RAYS} rays, got {}", p.n_proximity),
            ));
        }
        finite_pos("perception.proximity_range", p.proximity_range)?;
        finite_nonneg("perception.robot_sight_range", p.robot_sight_range)?;
        finite_nonneg("perception.goal_sense_range", p.goal_sense_range)?;
        // Brain.
        let br = &self.brain;
        if !(br.vigilance > 0.0 && br.vigilance <= 1.0) {
            return Err(bad(
                "brain.vigilance",
                format!("must lie in (0, 1], got {}", br.vigilance),
            ));
        }
        if br.max_place_cells == 0 {
            return Err(bad("brain.max_place_cells", "must be at least 1".into()));
        }
        unit_open("brain.gamma", br.gamma)?;
        unit_closed("brain.lambda1", br.lambda1)?;
        if !(0.0..1.0).contains(&br.lambda2) {
            return Err(bad(
                "brain.lambda2",
                format!("must lie in [0, 1), got {}", br.lambda2),
            ));
        }
        unit_open("brain.w_min", br.w_min)?;
        if br.w_min >= br.gamma {
            return Err(bad(
                "brain.w_min",
                format!("must be below gamma ({}), got {}", br.gamma, br.w_min),
            ));
        }
        unit_closed("brain.motivation_threshold", br.motivation_threshold)?;
        unit_open("brain.min_activity", br.min_activity)?;
        finite_nonneg("brain.exploration_turn", br.exploration_turn)?;
        finite_nonneg("brain.avoid_distance", br.avoid_distance)?;
        // Imitation.
        let im = &self.imitation;
        unit_closed("imitation.eta", im.eta)?;
        finite_nonneg("imitation.rho", im.rho)?;
        if im.lost_ticks == 0 {
            return Err(bad("imitation.lost_ticks", "must be at least 1".into()));
        }
        if im.max_ticks == 0 {
            return Err(bad("imitation.max_ticks", "must be at least 1".into()));
        }
        self.validate_clock_and_bridge(&bad)?;
        // Faults.
        self.faults
            .validate(self.robot_count(), self.steps)
            .map_err(|e| bad(&format!("faults.{}", e.key), e.reason))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_leader_needs_a_map_only_a_leader_has_one_and_it_is_resolved_beside_the_scenario() {
        let group = |kind: &str, map: &str| {
            format!("name = \"t\"\n[[robots]]\ncount = 1\nkind = \"{kind}\"\n{map}")
        };
        let err = |text: String| {
            Scenario::from_toml_str(&text, "t.toml")
                .unwrap_err()
                .to_string()
        };
        assert!(err(group("leader", "")).contains("`robots[0].map`: a leader starts with a map"));
        assert!(err(group("reactive", "map = \"m.map\"\n"))
            .contains("only a leader starts with a map, not a reactive robot"));
        let dir = std::env::temp_dir().join(format!("cogswarm-scn-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("maps")).unwrap();
        let file = dir.join("s.toml");
        std::fs::write(&file, group("leader", "map = \"maps/l.map\"\n")).unwrap();
        let missing = Scenario::from_file(&file).unwrap_err().to_string();
        assert!(
            missing.contains("`robots[0].map`") && missing.contains("maps/l.map"),
            "{missing}"
        );
        std::fs::write(dir.join("maps/l.map"), b"x").unwrap();
        let s = Scenario::from_file(&file).unwrap();
        let map = s.robot_groups[0].map.as_ref().unwrap();
        assert!(
            map.is_absolute() && map.ends_with("maps/l.map"),
            "{}",
            map.display()
        );
        assert_eq!(s.robot_kinds(), vec![RobotKind::Leader]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn arena_scale_multiplies_the_geometry_about_the_origin_once() {
        let paper = Scenario::paper();
        let half =
            Scenario::from_toml_str("name = \"t\"\n[arena]\nscale = 0.5\n", "t.toml").unwrap();
        assert_eq!(half.arena.width, paper.arena.width * 0.5);
        assert_eq!(half.arena.height, paper.arena.height * 0.5);
        for (a, b) in half.arena.walls.iter().zip(&paper.arena.walls) {
            assert_eq!(*a, b.map(|v| v * 0.5));
        }
        let ring = |s: &Scenario| s.arena.landmark_ring.as_ref().unwrap().radius;
        assert_eq!(ring(&half), ring(&paper) * 0.5);
        for (a, b) in half.goals.iter().zip(&paper.goals) {
            assert_eq!((a.x, a.y, a.radius), (b.x * 0.5, b.y * 0.5, b.radius * 0.5));
        }
        assert_eq!(
            (half.body.radius, half.body.speed),
            (paper.body.radius, paper.body.speed)
        );
        // Every landmark keeps its azimuth from every scaled place.
        let (p, q) = (paper.landmark_positions(), half.landmark_positions());
        for (a, b) in p.iter().zip(&q) {
            let from = |l: &[f64; 2], at: [f64; 2]| (l[1] - at[1]).atan2(l[0] - at[0]);
            assert!((from(a, [1.0, -2.0]) - from(b, [0.5, -1.0])).abs() < 1e-12);
        }
        // Written back, the scenario holds the scaled geometry and no scale.
        let text = half.to_toml_string();
        assert!(!text.contains("scale"));
        assert_eq!(Scenario::from_toml_str(&text, "t.toml").unwrap(), half);
        // Bad values name the key.
        for bad in ["0", "-1", "1000", "\"big\""] {
            let e = Scenario::from_toml_str(
                &format!("name = \"t\"\n[arena]\nscale = {bad}\n"),
                "t.toml",
            )
            .unwrap_err()
            .to_string();
            assert!(e.contains("t.toml") && e.contains("arena.scale"), "{e}");
        }
    }

    #[test]
    fn a_file_holding_only_the_name_is_the_paper_scenario() {
        let only_name = Scenario::from_toml_str("name = \"paper\"\n", "n.toml").unwrap();
        assert_eq!(only_name, Scenario::paper());
        let empty_sections =
            "name = \"paper\"\n[arena]\n[body]\n[perception]\n[brain]\n[imitation]\n";
        assert_eq!(
            Scenario::from_toml_str(empty_sections, "e.toml").unwrap(),
            Scenario::paper()
        );
    }

    #[test]
    fn left_out_keys_take_the_paper_values_and_lists_replace_whole() {
        // No [arena] at all, and an [arena] without width: both accepted.
        let s = Scenario::from_toml_str("name = \"small\"\nsteps = 10\n", "a.toml").unwrap();
        assert_eq!(s.name, "small");
        assert_eq!(s.steps, 10);
        assert_eq!(s.arena, Scenario::paper().arena);
        let s = Scenario::from_toml_str(
            "name = \"narrow\"\n[arena]\nheight = 12.0\nwalls = []\n[body]\nalpha = 0.0005\n",
            "b.toml",
        )
        .unwrap();
        let paper = Scenario::paper();
        assert_eq!(s.arena.width, paper.arena.width);
        assert_eq!(s.arena.height, 12.0);
        assert!(s.arena.walls.is_empty(), "a list replaces the paper's");
        assert_eq!(s.arena.landmark_ring, paper.arena.landmark_ring);
        assert_eq!(s.body.alpha, 0.0005);
        assert_eq!(s.body.dead_bodies, paper.body.dead_bodies);
        assert_eq!(s.brain, paper.brain);
        assert_eq!(s.goals, paper.goals);
        // One goal given: the paper's three are replaced, its radius takes the paper's.
        let s = Scenario::from_toml_str(
            "name = \"one\"\n[[goal]]\ntype = 1\nx = 0.0\ny = 0.0\n",
            "c.toml",
        )
        .unwrap();
        assert_eq!(s.goals.len(), 1);
        assert_eq!(s.goals[0].radius, paper.goals[0].radius);
        // Unknown keys are still refused, by name.
        let e = Scenario::from_toml_str("[brain]\nvigilence = 0.9\n", "u.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("vigilence"), "{e}");
        let e = Scenario::from_toml_str("steps = \"many\"\n", "w.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("w.toml"), "{e}");
    }

    #[test]
    fn clock_and_bridge_default_to_the_lockstep_with_no_bridge_and_are_checked() {
        let paper = Scenario::paper();
        assert_eq!(paper.clock.mode, ClockMode::Lockstep);
        assert!(paper.bridge.robots.is_empty());
        let toml = paper.to_toml_string();
        assert!(
            !toml.contains("[clock]") && !toml.contains("[bridge]"),
            "{toml}"
        );
        let ok = Scenario::from_toml_str(
            "[clock]\nmode = \"realtime\"\ntick_ms = 50\n[bridge]\nrobots = [3]\n",
            "t.toml",
        )
        .unwrap();
        assert!(ok.bridge.is_bridged(3) && !ok.bridge.is_bridged(2));
        assert_eq!(ok.clock.tick_ms, 50);
        // A bridged body needs the real-time clock; ids must name robots, once.
        for (text, key) in [
            ("[bridge]\nrobots = [3]\n", "`bridge.robots`"),
            (
                "[clock]\nmode = \"realtime\"\n[bridge]\nrobots = [60]\n",
                "`bridge.robots[0]`",
            ),
            (
                "[clock]\nmode = \"realtime\"\n[bridge]\nrobots = [1, 1]\n",
                "`bridge.robots[1]`",
            ),
            ("[clock]\ntick_ms = 0\n", "`clock.tick_ms`"),
            (
                "[bridge]\nfirst_pose_timeout_ms = 50\n",
                "`bridge.first_pose_timeout_ms`",
            ),
            (
                "[bridge]\nmax_speed_factor = 0.5\n",
                "`bridge.max_speed_factor`",
            ),
        ] {
            let e = Scenario::from_toml_str(text, "t.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
    }

    #[test]
    fn the_paper_scenario_has_no_faults_and_keeps_them_out_of_its_toml() {
        let paper = Scenario::paper();
        assert!(paper.faults.is_default());
        assert!(!paper.to_toml_string().contains("faults"));
    }

    #[test]
    fn a_fault_section_round_trips_and_bad_keys_are_named() {
        let text = format!(
            "{PAPER_SCENARIO_TOML}\n[faults]\nrestart = \"on-failure\"\nkill_rate = 0.1\n\
             [[faults.kill]]\nrobot = 3\ntick = 500\n[[faults.hang]]\nrobot = 1\ntick = 9\nticks = 4\n"
        );
        let s = Scenario::from_toml_str(&text, "f.toml").unwrap();
        assert_eq!(s.faults.kill.len(), 1);
        let again = Scenario::from_toml_str(&s.to_toml_string(), "again").unwrap();
        assert_eq!(again, s);
        let unknown = format!("{PAPER_SCENARIO_TOML}\n[faults]\nkil_rate = 0.1\n");
        let e = Scenario::from_toml_str(&unknown, "u.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("kil_rate"), "{e}");
        let bad =
            format!("{PAPER_SCENARIO_TOML}\n[faults]\n[[faults.kill]]\nrobot = 60\ntick = 5\n");
        let e = Scenario::from_toml_str(&bad, "b.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`faults.kill[0].robot`"), "{e}");
        let bad = format!("{PAPER_SCENARIO_TOML}\n[faults]\nrestart = \"always\"\n");
        let e = Scenario::from_toml_str(&bad, "r.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("always"), "{e}");
    }

    /// The paper scenario with `extra` appended (tables and keys the paper's file leaves out)
    /// and `from` replaced by `to`.
    fn paper_with(from: &str, to: &str, extra: &str) -> String {
        assert!(PAPER_SCENARIO_TOML.contains(from), "{from}");
        format!("{}\n{extra}", PAPER_SCENARIO_TOML.replacen(from, to, 1))
    }

    fn refused(text: &str) -> ScenarioError {
        Scenario::from_toml_str(text, "big.toml").expect_err("refused")
    }

    #[test]
    fn a_wait_bound_out_of_range_is_refused_naming_its_key_and_range() {
        let e = refused(&paper_with("", "", "[faults]\nsupervisor_timeout_ms = 5\n")).to_string();
        assert!(
            e.contains("`faults.supervisor_timeout_ms`")
                && e.contains("100..=3600000")
                && e.contains("got 5"),
            "{e}"
        );
        let e = refused(&paper_with(
            "",
            "",
            "[faults]\nrecorder_linger_ms = 600001\n",
        ))
        .to_string();
        assert!(
            e.contains("`faults.recorder_linger_ms`") && e.contains("0..=600000"),
            "{e}"
        );
    }

    #[test]
    fn sizes_that_would_make_an_allocation_impossible_are_refused_by_their_key() {
        // A landmark ring is counted before it is expanded.
        let ring = PAPER_SCENARIO_TOML
            .lines()
            .find(|l| l.contains("landmark_ring"))
            .expect("the paper has a ring");
        let e = refused(&paper_with(
            ring,
            "landmark_ring = { count = 4000000000000000000, radius = 3.0 }",
            "",
        ))
        .to_string();
        assert!(
            e.contains("arena.landmark_ring.count") && e.contains("at most 64"),
            "{e}"
        );
        // Robot counts whose sum overflows a usize (a TOML integer is at most i64::MAX; three
        // of them pass usize::MAX, and wrapped used to pass the 10000 check).
        let big = i64::MAX;
        let text = format!(
            "{}\n[[robots]]\ncount = {big}\n[[robots]]\ncount = {big}\n[[robots]]\ncount = {big}\n",
            PAPER_SCENARIO_TOML
        );
        let e = refused(&text).to_string();
        assert!(e.contains("`robots`") && e.contains("at most 10000"), "{e}");
        // An unbounded run.
        let e = refused(&paper_with(
            "steps = 20000",
            &format!("steps = {}", u64::MAX >> 1),
            "",
        ))
        .to_string();
        assert!(e.contains("`steps`") && e.contains("1..=100000000"), "{e}");
        // A bound on the wait for a hung agent.
        let e = refused(&paper_with(
            "",
            "",
            "[faults]\nhang_ticks_to_crash = 4294967295\n",
        ))
        .to_string();
        assert!(e.contains("`faults.hang_ticks_to_crash`"), "{e}");
        let e = refused(&paper_with(
            "",
            "",
            "[faults]\n[[faults.hang]]\nrobot = 1\ntick = 5\nticks = 9223372036854775807\n",
        ))
        .to_string();
        assert!(e.contains("`faults.hang[0].ticks`"), "{e}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        /// Any robot counts: their sum is checked (never wraps), and a scenario is accepted
        /// exactly when the true sum lies in 1..=MAX_ROBOTS.
        #[test]
        fn robot_counts_are_summed_with_checked_arithmetic(
            counts in proptest::collection::vec(
                prop_oneof![0usize..6000, (i64::MAX as usize / 4)..=i64::MAX as usize], 1..6)
        ) {
            let mut text = PAPER_SCENARIO_TOML
                .split("[[robots]]")
                .next()
                .expect("text")
                .to_string();
            // The paper's sections after the robots, kept.
            let rest = PAPER_SCENARIO_TOML
                .split_once("[[robots]]")
                .map(|(_, r)| r.split_once("\n[").map_or("", |(_, r)| r))
                .unwrap_or("");
            for c in &counts {
                text.push_str(&format!("[[robots]]\ncount = {c}\n"));
            }
            if !rest.is_empty() {
                text.push_str(&format!("\n[{rest}"));
            }
            let sum: u128 = counts.iter().map(|&c| c as u128).sum();
            let result = Scenario::from_toml_str(&text, "counts.toml");
            if (1..=MAX_ROBOTS as u128).contains(&sum) {
                prop_assert!(result.is_ok(), "{:?}: {:?}", counts, result.err());
            } else {
                let e = result.expect_err("refused").to_string();
                prop_assert!(e.contains("`robots`"), "{}", e);
            }
        }
    }

    /// Keys a scenario may hold (and a few it may not), for the TOML-ish generator.
    const KEYS: &[&str] = &[
        "name",
        "seed",
        "trial",
        "steps",
        "width",
        "height",
        "walls",
        "landmarks",
        "count",
        "radius",
        "type",
        "x",
        "y",
        "kind",
        "speed",
        "alpha",
        "fov_deg",
        "vigilance",
        "gamma",
        "eta",
        "enabled",
        "kill",
        "kill_rate",
        "hang",
        "kill_world",
        "restart",
        "robot",
        "tick",
        "ticks",
        "max_restarts",
        "backoff_ticks",
        "checkpoint_every",
        "hang_ticks_to_crash",
        "deadline_ms",
        "bogus",
    ];
    const SECTIONS: &[&str] = &[
        "[arena]",
        "[[goal]]",
        "[[robots]]",
        "[body]",
        "[perception]",
        "[brain]",
        "[imitation]",
        "[faults]",
        "[[faults.kill]]",
        "[[faults.hang]]",
        "[arena.landmark_ring]",
        "[nope]",
    ];
    const VALUES: &[&str] = &[
        "1",
        "0",
        "-1",
        "1e308",
        "-0.0",
        "nan",
        "inf",
        "0.5",
        "18446744073709551615",
        "99999999999999999999",
        "\"x\"",
        "\"\"",
        "true",
        "[1, 2]",
        "[[1.0, 2.0, 3.0, 4.0]]",
        "{ count = 4, radius = 3.0 }",
        "\"on-failure\"",
        "\"never\"",
        "[",
        "{",
        "\"unterminated",
        "[{ robot = 1, tick = 2 }]",
    ];

    fn toml_ish() -> impl Strategy<Value = String> {
        let line = prop_oneof![
            (0..KEYS.len(), 0..VALUES.len())
                .prop_map(|(k, v)| format!("{} = {}", KEYS[k], VALUES[v])),
            (0..SECTIONS.len()).prop_map(|s| SECTIONS[s].to_string()),
            "[ -~]{0,20}",
        ];
        proptest::collection::vec(line, 0..40).prop_map(|lines| lines.join("\n"))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        /// Random TOML-ish text never makes the scenario reader panic.
        #[test]
        fn toml_ish_input_never_panics(text in toml_ish()) {
            let _ = Scenario::from_toml_str(&text, "fuzz.toml");
        }

        /// Nor does a valid scenario cut short or with bytes changed.
        #[test]
        fn mangled_scenarios_never_panic(
            cut in 0usize..PAPER_SCENARIO_TOML.len(),
            flips in proptest::collection::vec((0usize..PAPER_SCENARIO_TOML.len(), 32u8..127), 0..8),
        ) {
            let mut bytes = PAPER_SCENARIO_TOML.as_bytes()[..cut].to_vec();
            for (at, b) in flips {
                if at < bytes.len() {
                    bytes[at] = b;
                }
            }
            let text = String::from_utf8_lossy(&bytes);
            let _ = Scenario::from_toml_str(&text, "fuzz.toml");
        }
    }
}
