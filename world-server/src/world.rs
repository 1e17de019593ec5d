//! The world: bodies in the arena, the clock, and one tick of physics and metabolism.

use crate::arena::Arena;
use crate::body::{Body, Death, Discovery, Fate, TickEvents};
use crate::geometry::{dist2_point_segment, dist2_segments, exp, sin_cos, wrap_angle, Segment};
use crate::grid::Grid;
use proto::seeds::{stream_seed, Stream};
use proto::{BodyParams, Command, Goal, Perception, PerceptionParams, Scenario, ScenarioError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};

/// Clearance between a newborn body and every wall, beyond its radius (m).
pub const BIRTH_WALL_CLEARANCE: f64 = 0.05;
/// Random spots tried for one body at birth before giving up.
pub const PLACEMENT_TRIES: u32 = 10_000;

/// A world that cannot be built or a request it cannot honour.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(
        "no room for a robot of radius {radius} m in a {width} x {height} m arena: a body must \
         keep {clearance} m beyond its radius from every wall"
    )]
    NoRoom {
        width: f64,
        height: f64,
        radius: f64,
        clearance: f64,
    },
    #[error(
        "the arena is too crowded: robot {robot} of {robots} found no free spot after {tries} \
         tries ({width} x {height} m arena, {walls} inner walls, {goals} goal discs, robot \
         radius {radius} m, {clearance} m clearance from walls)"
    )]
    Crowded {
        robot: u32,
        robots: usize,
        tries: u32,
        width: f64,
        height: f64,
        walls: usize,
        goals: usize,
        radius: f64,
        clearance: f64,
    },
    #[error("no robot {id}: the world holds {robots}")]
    UnknownRobot { id: u32, robots: usize },
    #[error("robot {id} cannot stand at ({x}, {y}): {reason}")]
    Blocked {
        id: u32,
        x: f64,
        y: f64,
        reason: String,
    },
}

/// The simulated world of one trial.
#[derive(Clone, Debug)]
pub struct World {
    pub(crate) body: BodyParams,
    pub(crate) perception: PerceptionParams,
    pub(crate) arena: Arena,
    pub(crate) goal_types: u32,
    pub(crate) bodies: Vec<Body>,
    pub(crate) tick: u64,
    /// exp(-alpha): the per-tick decay factor of every essential variable.
    pub(crate) decay: f64,
    /// (cos, sin) of the proximity rays' angles relative to the heading.
    pub(crate) ray_offsets: Vec<[f64; 2]>,
    /// Half the field of view (rad); `None` for a full 360-degree view.
    pub(crate) half_fov: Option<f64>,
    /// The bodies binned by position, rebuilt whenever a body moves (end of every step).
    pub(crate) grid: Grid,
    /// By robot id: whether its body is external (`bridge.robots`): its pose comes from
    /// [`World::set_external_pose`], a step does not move it.
    pub(crate) external: Vec<bool>,
}

impl World {
    /// Builds the world of `scenario`: validates it, then places every robot at random (stream
    /// `Stream::World`) in the box, at least `radius + BIRTH_WALL_CLEARANCE` from every wall,
    /// overlapping no other body and no goal disc, with a heading uniform in [-pi, pi). Then, in a
    /// second pass so that the spread never moves anyone, draws e_k = 1 - U(0,1) * spread.
    pub fn new(scenario: &Scenario) -> Result<World, WorldError> {
        scenario.validate(&scenario.name)?;
        let arena = Arena::from_scenario(scenario);
        let body = scenario.body.clone();
        let perception = scenario.perception.clone();
        let goal_types = scenario.goal_types();
        let k = goal_types as usize;
        let n = scenario.robot_count();
        let mut rng =
            ChaCha8Rng::from_seed(stream_seed(scenario.seed, scenario.trial, Stream::World));

        let r = body.radius;
        let clearance = r + BIRTH_WALL_CLEARANCE;
        let (lo_x, hi_x) = (-arena.half_w + clearance, arena.half_w - clearance);
        let (lo_y, hi_y) = (-arena.half_h + clearance, arena.half_h - clearance);
        if lo_x > hi_x || lo_y > hi_y {
            return Err(WorldError::NoRoom {
                width: scenario.arena.width,
                height: scenario.arena.height,
                radius: r,
                clearance: BIRTH_WALL_CLEARANCE,
            });
        }
        let mut bodies: Vec<Body> = Vec::with_capacity(n);
        for id in 0..n as u32 {
            let mut placed = None;
            for _ in 0..PLACEMENT_TRIES {
                let x = lo_x + (hi_x - lo_x) * rng.random::<f64>();
                let y = lo_y + (hi_y - lo_y) * rng.random::<f64>();
                if spot_is_free([x, y], r, clearance, &arena, &bodies) {
                    placed = Some((x, y));
                    break;
                }
            }
            let Some((x, y)) = placed else {
                return Err(WorldError::Crowded {
                    robot: id,
                    robots: n,
                    tries: PLACEMENT_TRIES,
                    width: scenario.arena.width,
                    height: scenario.arena.height,
                    walls: arena.walls.len() - arena.inner_start,
                    goals: arena.goals.len(),
                    radius: r,
                    clearance: BIRTH_WALL_CLEARANCE,
                });
            };
            let heading = wrap_angle(-PI + TAU * rng.random::<f64>());
            bodies.push(Body {
                id,
                x,
                y,
                heading,
                essential: vec![1.0; k],
                fate: Fate::Alive,
                died_at: None,
                discovered_at: vec![None; k],
                satisfied_mask: 0,
            });
        }
        for b in &mut bodies {
            for e in &mut b.essential {
                *e = 1.0 - rng.random::<f64>() * body.initial_e_spread;
            }
        }

        let rays = perception.n_proximity;
        let ray_offsets = (0..rays)
            .map(|i| {
                let (s, c) = sin_cos(TAU * i as f64 / rays as f64);
                [c, s]
            })
            .collect();
        let half_fov = (perception.fov_deg < 360.0).then(|| perception.fov_deg.to_radians() / 2.0);
        tracing::debug!(
            robots = n,
            goal_types,
            walls = arena.walls.len(),
            landmarks = arena.landmarks.len(),
            "world created"
        );
        let mut grid = Grid::new(
            arena.half_w,
            arena.half_h,
            World::largest_reach(&body, &perception),
            n,
        );
        grid.rebuild(&bodies);
        let mut external = vec![false; n];
        for &id in &scenario.bridge.robots {
            if let Some(e) = external.get_mut(id as usize) {
                *e = true;
            }
        }
        Ok(World {
            external,
            grid,
            decay: exp(-body.alpha),
            body,
            perception,
            arena,
            goal_types,
            bodies,
            tick: 0,
            ray_offsets,
            half_fov,
        })
    }

    /// The farthest any query of the grid reaches: robot sight, a proximity ray's reach to a
    /// body's centre, a move's collision check (plus the move of a body already moved this tick).
    fn largest_reach(body: &BodyParams, perception: &PerceptionParams) -> f64 {
        let r = body.radius;
        perception
            .robot_sight_range
            .max(2.0 * r + perception.proximity_range)
            .max(2.0 * r + 2.0 * body.speed)
    }

    /// Bins the bodies again after they moved.
    pub(crate) fn rebuild_grid(&mut self) {
        self.grid.rebuild(&self.bodies);
    }

    /// The tick whose perceptions are now ready (starts at 0).
    pub fn tick(&self) -> u64 {
        self.tick
    }

    pub fn robot_count(&self) -> usize {
        self.bodies.len()
    }

    /// Number of goal types K.
    pub fn goal_types(&self) -> u32 {
        self.goal_types
    }

    /// Every body, in id order (dead ones included).
    pub fn bodies(&self) -> &[Body] {
        &self.bodies
    }

    /// Every wall, the outer box's four sides first.
    pub fn walls(&self) -> &[Segment] {
        &self.arena.walls
    }

    /// The landmarks, in id order.
    pub fn landmarks(&self) -> &[[f64; 2]] {
        &self.arena.landmarks
    }

    pub fn goals(&self) -> &[Goal] {
        &self.arena.goals
    }

    pub fn arena(&self) -> &Arena {
        &self.arena
    }

    /// Fills `out` with what robot `id` perceives at the start of the current tick. Needs only
    /// `&self`, so many threads may call it at once; allocates nothing. For a dead body, or an id
    /// the world does not hold, `alive` is 0 and every list is empty.
    pub fn perceive(&self, id: u32, out: &mut Perception) {
        crate::perception::perceive(self, id, out);
    }

    /// Applies the commands of the current tick (indexed by robot id; `None`, a missing entry or
    /// a dead robot's entry: stand still), then moves the clock on by one. See [`World::step_into`].
    pub fn step(&mut self, commands: &[Option<Command>]) -> TickEvents {
        let mut events = TickEvents::default();
        self.step_into(commands, &mut events);
        events
    }

    /// [`World::step`] writing into a reused `events` (cleared first): allocation-free once its
    /// vectors have grown.
    ///
    /// Live robots are taken in id order. Each turns towards `command.heading` by at most
    /// `max_turn` the shortest way round, then moves `speed * clamp(command.speed, 0, 1)` along
    /// the new heading, unless the move would bring it within `radius` of a wall or within
    /// `2 * radius` of an obstacle body (robots of lower id have already moved); a blocked move is
    /// not made but the turn is kept (and the robot is listed in `events.collisions`). An
    /// external body is not moved (its bridge carries the command out; its next pose comes from
    /// [`World::set_external_pose`]). The whole path is checked, so no speed tunnels through a
    /// wall. A non-finite heading keeps the current one; a non-finite speed is 0. Then every live
    /// body decays, refuels on the goal discs it touches (discovering their type the first time)
    /// and starves if any e_k is below `death_threshold`.
    pub fn step_into(&mut self, commands: &[Option<Command>], events: &mut TickEvents) {
        events.clear();
        let t = self.tick;
        for i in 0..self.bodies.len() {
            let b = &self.bodies[i];
            if b.fate != Fate::Alive || self.external[i] {
                continue;
            }
            let Some(cmd) = commands.get(i).copied().flatten() else {
                continue;
            };
            let heading = if cmd.heading.is_finite() {
                let delta = wrap_angle(cmd.heading - b.heading);
                let turn = delta.max(-self.body.max_turn).min(self.body.max_turn);
                wrap_angle(b.heading + turn)
            } else {
                b.heading
            };
            let fraction = if cmd.speed.is_finite() {
                cmd.speed.clamp(0.0, 1.0)
            } else {
                0.0
            };
            let dist = self.body.speed * fraction;
            let p = b.pos();
            let mut q = p;
            if dist > 0.0 {
                let (s, c) = sin_cos(heading);
                let target = [p[0] + dist * c, p[1] + dist * s];
                if self.move_is_free(i, p, target, dist) {
                    q = target;
                } else {
                    events.collisions.push(b.id);
                }
            }
            let b = &mut self.bodies[i];
            b.heading = heading;
            b.x = q[0];
            b.y = q[1];
            self.grid.moved(i, q);
        }

        let r = self.body.radius;
        for b in &mut self.bodies {
            if b.fate != Fate::Alive {
                continue;
            }
            for e in &mut b.essential {
                *e *= self.decay;
            }
            let mut mask = 0u32;
            for g in &self.arena.goals {
                let (dx, dy) = (g.x - b.x, g.y - b.y);
                let reach = g.radius + r;
                if dx * dx + dy * dy > reach * reach {
                    continue;
                }
                // Goal types are 1..=K (validated); the checks only keep a bad one harmless.
                let Some(k) = (g.goal_type as usize).checked_sub(1) else {
                    continue;
                };
                if let Some(e) = b.essential.get_mut(k) {
                    *e = 1.0;
                }
                mask |= 1u32.checked_shl(k as u32).unwrap_or(0);
                if let Some(d) = b.discovered_at.get_mut(k) {
                    if d.is_none() {
                        *d = Some(t);
                        events.discoveries.push(Discovery {
                            robot: b.id,
                            goal_type: g.goal_type,
                            tick: t,
                        });
                    }
                }
            }
            b.satisfied_mask = mask;
            if b.essential.iter().any(|&e| e < self.body.death_threshold) {
                b.fate = Fate::Starved;
                b.died_at = Some(t);
                tracing::debug!(robot = b.id, tick = t, "body starved");
                events.deaths.push(Death {
                    robot: b.id,
                    tick: t,
                    fate: Fate::Starved,
                });
            }
        }
        self.grid.rebuild(&self.bodies);
        self.tick = t + 1;
    }

    /// Whether robot `id`'s body is external (`bridge.robots`).
    pub fn is_external(&self, id: u32) -> bool {
        self.external.get(id as usize).copied().unwrap_or(false)
    }

    /// Sets the measured pose of external body `id` (checked by the caller:
    /// [`crate::external::ExternalBodies`]): reality wins, so no collision is checked. Ignored
    /// for a simulated body, a dead one or an unknown id (returns false).
    pub fn set_external_pose(&mut self, id: u32, x: f64, y: f64, heading: f64) -> bool {
        let i = id as usize;
        if !self.is_external(id) || !self.bodies[i].is_alive() {
            return false;
        }
        let b = &mut self.bodies[i];
        b.x = x;
        b.y = y;
        b.heading = wrap_angle(heading);
        self.grid.rebuild(&self.bodies);
        true
    }

    /// Whether body `i` may move from `p` to `q` (`len` = |q - p| > 0): the path keeps `radius`
    /// from every wall and `2 * radius` from every other obstacle body. The end point is tested
    /// with the very formula the invariant is stated in, so an accepted end is never too close.
    fn move_is_free(&self, i: usize, p: [f64; 2], q: [f64; 2], len: f64) -> bool {
        let r = self.body.radius;
        let r2 = r * r;
        let reach = r + len;
        let reach2 = reach * reach;
        for w in &self.arena.walls {
            if w.dist2_to_point(p) > reach2 {
                continue;
            }
            if w.dist2_to_point(q) < r2 || dist2_segments(p, q, w.a, w.b) < r2 {
                return false;
            }
        }
        let d = 2.0 * r;
        let d2 = d * d;
        let reach = d + len;
        let reach2 = reach * reach;
        let dead = self.body.dead_bodies;
        // A body is binned where it stood at the start of the tick; one already moved this tick
        // is at most `speed` from there (the grid's copy of its position is current: `moved`).
        let mut free = true;
        self.grid.for_each_near(p, reach + self.body.speed, |j, o| {
            if !free || j == i {
                return;
            }
            let (sx, sy) = (o[0] - p[0], o[1] - p[1]);
            if sx * sx + sy * sy > reach2 || !self.bodies[j].is_obstacle(dead) {
                return;
            }
            let (ex, ey) = (o[0] - q[0], o[1] - q[1]);
            if ex * ex + ey * ey < d2 || dist2_point_segment(o, p, q) < d2 {
                free = false;
            }
        });
        free
    }

    /// The process of robot `id` disappeared: its body becomes `Crashed` at the current tick and
    /// stays where it is, a still obstacle (whatever `dead_bodies` says). A body already dead, or
    /// an unknown id, is left alone and gives `None`.
    pub fn crash(&mut self, id: u32) -> Option<Death> {
        let tick = self.tick;
        let b = self.bodies.get_mut(id as usize)?;
        if b.fate != Fate::Alive {
            return None;
        }
        b.fate = Fate::Crashed;
        b.died_at = Some(tick);
        b.satisfied_mask = 0;
        tracing::debug!(robot = id, tick, "body crashed");
        Some(Death {
            robot: id,
            tick,
            fate: Fate::Crashed,
        })
    }

    /// Moves body `id` to `(x, y)` facing `heading` (wrapped), if that spot keeps `radius` from
    /// every wall and `2 * radius` from every other obstacle body. For tests and set-ups (a
    /// leader's start, a bridge's real pose); the ordinary way to move is [`World::step`].
    pub fn place_body(&mut self, id: u32, x: f64, y: f64, heading: f64) -> Result<(), WorldError> {
        let robots = self.bodies.len();
        if id as usize >= robots {
            return Err(WorldError::UnknownRobot { id, robots });
        }
        let blocked = |reason: String| WorldError::Blocked { id, x, y, reason };
        if !(x.is_finite() && y.is_finite() && heading.is_finite()) {
            return Err(blocked("the pose must be finite".into()));
        }
        let r = self.body.radius;
        if x.abs() > self.arena.half_w - r || y.abs() > self.arena.half_h - r {
            return Err(blocked("outside the box".into()));
        }
        if let Some(w) = self
            .arena
            .walls
            .iter()
            .position(|w| w.dist2_to_point([x, y]) < r * r)
        {
            return Err(blocked(format!("within {r} m of wall {w}")));
        }
        let dead = self.body.dead_bodies;
        let d2 = 4.0 * r * r;
        if let Some(o) = self.bodies.iter().find(|o| {
            o.id != id && o.is_obstacle(dead) && {
                let (dx, dy) = (o.x - x, o.y - y);
                dx * dx + dy * dy < d2
            }
        }) {
            return Err(blocked(format!("overlaps robot {}", o.id)));
        }
        let b = &mut self.bodies[id as usize];
        b.x = x;
        b.y = y;
        b.heading = wrap_angle(heading);
        self.rebuild_grid();
        Ok(())
    }
}

/// Whether a newborn body of radius `r` may stand at `p`.
fn spot_is_free(p: [f64; 2], r: f64, clearance: f64, arena: &Arena, bodies: &[Body]) -> bool {
    let c2 = clearance * clearance;
    if arena.walls.iter().any(|w| w.dist2_to_point(p) < c2) {
        return false;
    }
    let on_goal = arena.goals.iter().any(|g| {
        let (dx, dy) = (g.x - p[0], g.y - p[1]);
        let reach = g.radius + r;
        dx * dx + dy * dy <= reach * reach
    });
    if on_goal {
        return false;
    }
    let d2 = 4.0 * r * r;
    !bodies.iter().any(|b| {
        let (dx, dy) = (b.x - p[0], b.y - p[1]);
        dx * dx + dy * dy < d2
    })
}
