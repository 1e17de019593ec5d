//! The world's side of a tick, written once for every way of reaching agents.
//!
//! A [`Route`] reaches some of a run's agents and knows nothing else: how to send them a tick,
//! what came back, how to wait for more, whether an agent still lives, how to answer a join.
//! There is one per way of reaching agents:
//! - [`crate::local::LocalAgents`]: agents on the world's host, over iceoryx2 and the doorbell;
//! - [`crate::socket::SocketRoute`]: the socket peer, over Unix domain streams;
//! - [`crate::hosts::HostGate`]: agents on other hosts, over Zenoh, one relay per host.
//!
//! [`Exchange`] drives the routes of a run: it owns the [`Admission`] (who may drive which
//! robot, over which route), answers joins, sends each tick, gathers the commands, checks them,
//! gives up a dead or hung agent at its deadline, and closes the real-time clock's window (a late
//! agent keeps its previous command). It knows nothing of the world: each robot's perception is
//! filled by the caller's closure, and what a lost agent means is the lockstep's to decide.

use crate::hub::{Admission, AgentId, HubError};
use crate::pace::Pacer;
use crate::TransportError;
use proto::faults::{FaultAction, LostAgent};
use proto::wire::{AgentMessage, ClockReport, DropCounts, FaultReply, KIND_COMMAND, KIND_JOIN};
use proto::{ClockMode, ClockParams, Command, PeerPose, Perception};
use std::time::{Duration, Instant};

/// The longest a tick waits on its routes before it looks at what else came: an agent whose
/// join answer was lost (overwritten in its control queue while it waited for a core) sends its
/// join again, and is answered within this even while the first tick waits for it.
const JOIN_POLL: Duration = Duration::from_millis(20);

/// What an agent proves its right to join with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Proof {
    /// The secret it showed (local agents, the socket peer).
    Secret(u64),
    /// Its join was sealed with the run's key, made from the secret of agents started by hand
    /// (remote agents: the secret itself is never sent).
    Sealed,
    /// Its join was not sealed with the run's key: its agent holds another secret.
    Unsealed,
}

/// A message an agent sent, as its route received it.
#[derive(Clone, Copy, Debug)]
pub enum Arrival {
    /// A join: the exchange decides, the route answers.
    Join {
        message: AgentMessage,
        /// The agent's node (its identity for liveness).
        node: u128,
        /// Where its commands will come from (its command publisher, its stream, its node).
        origin: u128,
        proof: Proof,
    },
    /// A message of the tick protocol (a command and published pose), from `origin`.
    Command { message: AgentMessage, origin: u128 },
    /// The agent of `robot` is lost, as the route found it (an agent host's relay gave it up):
    /// dead, or hung and already killed there.
    Lost {
        robot: u32,
        origin: u128,
        lost: LostAgent,
    },
}

/// The exchange's answer to a join, for the route to send.
#[derive(Clone, Copy, Debug)]
pub enum JoinAnswer<'a> {
    /// The agent drives its robot from `tick` on; its brain is built from the scenario.
    Accepted { tick: u64, scenario_toml: &'a str },
    /// Refused, with the reason.
    Refused(&'a str),
}

/// One way of reaching some of a run's agents: the seam under [`Exchange`].
pub trait Route {
    /// A short name for logs and errors (`iceoryx2`, `socket`, `zenoh`).
    fn name(&self) -> &'static str;

    /// How much longer than the hang bound the exchange waits for a robot of this route before
    /// it declares the agent hung (a route that finds hung agents itself reports them first).
    fn hang_slack(&self, _deadline: Duration) -> Duration {
        Duration::ZERO
    }

    /// Carries out a fault action on an agent of this route (kill, stop, resume, restart), if
    /// this route does that itself rather than the run's supervisor; `None`: the supervisor
    /// does it.
    fn act(
        &mut self,
        _action: FaultAction,
        _within: Duration,
        _drops: &mut DropCounts,
    ) -> Option<Result<FaultReply, TransportError>> {
        None
    }

    /// Whether the `admitted` agents of this route have connected their ports (admission waits
    /// for it before tick 0). Default: joined is connected.
    fn connected(&self, _admitted: usize) -> bool {
        true
    }

    /// Sends tick `tick` to this route's robots (`mine`): each `expected` one gets its
    /// perception (filled by `perceive` from an empty one) with the poses the robots published
    /// for the previous tick; `awaited` of them are expected to answer. A robot whose body died
    /// is told once (its perception says `alive == 0`).
    #[allow(clippy::too_many_arguments)]
    fn send_tick(
        &mut self,
        tick: u64,
        mine: &[bool],
        expected: &[bool],
        awaited: usize,
        perceive: &mut dyn FnMut(usize, &mut Perception),
        goal_types: u32,
        published: &[PeerPose],
    ) -> Result<(), TransportError>;

    /// Whatever the agents sent since the last call, without waiting (the oldest first).
    fn receive(
        &mut self,
        out: &mut Vec<Arrival>,
        drops: &mut DropCounts,
    ) -> Result<(), TransportError>;

    /// Waits up to `timeout` for more answers to `tick`; returns `false` at once when this
    /// route has nothing to wait on (its agents all said they answered, yet a command is
    /// missing: the exchange then polls).
    fn wait(&mut self, tick: u64, timeout: Duration, drops: &mut DropCounts) -> bool;

    /// Waits up to `timeout` for a join (admission and restarts). Default: sleeps.
    fn wait_joins(&mut self, timeout: Duration) {
        std::thread::sleep(timeout);
    }

    /// Looks afresh at which agents live (once per deadline check: it may cost milliseconds).
    fn refresh_liveness(&mut self);

    /// Whether `agent` lived at the last [`Route::refresh_liveness`]; `None`: cannot tell (the
    /// agent is then not taken for dead).
    fn alive(&self, agent: AgentId) -> Option<bool>;

    /// The agent of `robot` was given up at `tick`: its answer will not come.
    fn gave_up(&mut self, _robot: usize, _tick: u64) {}

    /// Answers the join `message` of the agent `node` for its robot.
    fn answer_join(
        &mut self,
        message: &AgentMessage,
        node: u128,
        answer: JoinAnswer<'_>,
    ) -> Result<(), TransportError>;

    /// Tells every agent of this route that the run is over after `ticks` ticks.
    fn end(&mut self, ticks: u64, goal_types: u32) -> Result<(), TransportError>;
}

/// How an exchange is set up: the run's population and the admission's rules and bounds. A
/// world hub's options hold one ([`crate::hub::HubOptions::exchange`]).
#[derive(Clone)]
pub struct ExchangeOptions {
    pub robots: usize,
    /// The scenario each accepted agent builds its brain from.
    pub scenario_toml: String,
    /// The secret of the agents the orchestrator starts (`None`: any agent is admitted).
    pub secret: Option<u64>,
    /// The secret of agents started by hand (and of remote agents, whose joins it seals).
    pub external_secret: Option<u64>,
    /// The robots agents started by hand may drive (remote robots among them).
    pub external: Vec<u32>,
    /// How long to wait for a robot's command before checking that its agent lives.
    pub deadline: Duration,
    /// A live agent silent for this long is declared hung.
    pub hang: Duration,
    /// The lockstep, or the real-time clock.
    pub clock: ClockParams,
    /// The robots whose agents join this exchange (`None`: every robot). An agent host's relay
    /// serves its host's robots only.
    pub serves: Option<Vec<u32>>,
}

/// The world's side of every tick of a run, over its routes.
pub struct Exchange {
    robots: usize,
    tag: u64,
    scenario_toml: String,
    external_secret: Option<u64>,
    deadline: Duration,
    hang: Duration,
    routes: Vec<Box<dyn Route>>,
    /// Which route reaches each robot's agent (an index into `routes`).
    route_of: Vec<usize>,
    /// Per route, which robots it reaches.
    mine: Vec<Vec<bool>>,
    admission: Admission,
    /// Per robot: whether its agent joins this exchange.
    here: Vec<bool>,
    drops: DropCounts,
    /// The tick an agent accepted now starts at.
    join_tick: u64,
    /// Joins refused since the last [`Exchange::take_refusals`], for the event stream.
    refused: Vec<(u32, String)>,
    /// The real-time clock, in a real-time run.
    pacer: Option<Pacer>,
    clock: ClockParams,
    /// Real-time runs: each robot's last command and pose (a late robot keeps them), and since
    /// when it has been late.
    held: Vec<Option<(Command, PeerPose)>>,
    late_since: Vec<Option<Instant>>,
    arrivals: Vec<Arrival>,
    awaited: Vec<usize>,
    refreshed: Vec<bool>,
}

impl Exchange {
    /// An exchange of the run tagged `tag` (every message carries it) whose robots are all
    /// reached by `first`, but those `others` name.
    pub fn new(
        tag: u64,
        options: ExchangeOptions,
        first: Box<dyn Route>,
        others: Vec<(Box<dyn Route>, Vec<u32>)>,
    ) -> Result<Exchange, TransportError> {
        let n = options.robots;
        let mut routes = vec![first];
        let mut route_of = vec![0; n];
        for (route, robots) in others {
            let index = routes.len();
            for k in robots {
                match route_of.get_mut(k as usize) {
                    None => {
                        return Err(TransportError::Protocol(format!(
                            "{} robot {k}: no such robot (robots are 0..{n})",
                            route.name()
                        )))
                    }
                    Some(r) if *r != 0 => {
                        return Err(TransportError::Protocol(format!(
                            "robot {k} is given to two routes"
                        )))
                    }
                    Some(r) => *r = index,
                }
            }
            routes.push(route);
        }
        let mine = (0..routes.len())
            .map(|r| route_of.iter().map(|&of| of == r).collect())
            .collect();
        let pacer = (options.clock.mode == ClockMode::Realtime).then(|| Pacer::new(&options.clock));
        let mut here = vec![options.serves.is_none(); n];
        for &k in options.serves.iter().flatten() {
            if let Some(h) = here.get_mut(k as usize) {
                *h = true;
            }
        }
        Ok(Exchange {
            here,
            robots: n,
            tag,
            external_secret: options.external_secret,
            deadline: options.deadline,
            hang: options.hang,
            admission: Admission::new(n, options.secret, options.external_secret, options.external),
            awaited: vec![0; routes.len()],
            refreshed: vec![false; routes.len()],
            routes,
            route_of,
            mine,
            drops: DropCounts::default(),
            join_tick: 0,
            refused: Vec::new(),
            pacer,
            clock: options.clock,
            held: vec![None; n],
            late_since: vec![None; n],
            arrivals: Vec::new(),
            scenario_toml: options.scenario_toml,
        })
    }

    /// What was dropped so far.
    pub fn drops(&self) -> &DropCounts {
        &self.drops
    }

    /// The drop counts, for a caller that checks messages of its own (the bridges').
    pub fn drops_mut(&mut self) -> &mut DropCounts {
        &mut self.drops
    }

    /// How many robots have an agent.
    pub fn joined(&self) -> usize {
        self.admission.joined()
    }

    /// How many robots' agents join this exchange.
    pub fn served(&self) -> usize {
        self.here.iter().filter(|&&h| h).count()
    }

    /// The robots served here without an agent.
    pub fn missing(&self) -> Vec<u32> {
        (0..self.robots)
            .filter(|&k| self.here[k] && self.admission.owner(k).is_none())
            .map(|k| k as u32)
            .collect()
    }

    /// Whether every admitted agent has connected its ports.
    pub fn connected(&self) -> bool {
        self.routes.iter().enumerate().all(|(r, route)| {
            let admitted = (0..self.robots)
                .filter(|&k| self.route_of[k] == r && self.admission.owner(k).is_some())
                .count();
            route.connected(admitted)
        })
    }

    /// The agent driving `robot`, if any.
    pub fn owner(&self, robot: usize) -> Option<AgentId> {
        self.admission.owner(robot)
    }

    /// Forgets the agent of `robot` (it died or was killed).
    pub fn forget(&mut self, robot: usize) {
        self.admission.forget(robot);
    }

    /// Lets `robot` (alone) join from now on, from `tick`, or no robot at all with `None`.
    pub fn accept_only(&mut self, robot: Option<usize>, tick: u64) {
        self.admission.accept_only(robot);
        self.join_tick = tick;
    }

    /// The tick an agent accepted now starts at.
    pub fn join_tick(&self) -> u64 {
        self.join_tick
    }

    /// Waits up to `timeout` for a join on the first route (the world's own host).
    pub fn wait_joins(&mut self, timeout: Duration) {
        self.routes[0].wait_joins(timeout);
    }

    /// The joins refused since the last call: (robot, reason).
    pub fn take_refusals(&mut self) -> Vec<(u32, String)> {
        std::mem::take(&mut self.refused)
    }

    /// Takes what every route received: joins are answered; a command outside a tick is
    /// dropped as `wrong_tick`.
    pub fn take_joins(&mut self) -> Result<(), TransportError> {
        for r in 0..self.routes.len() {
            let mut arrivals = std::mem::take(&mut self.arrivals);
            self.routes[r].receive(&mut arrivals, &mut self.drops)?;
            for a in arrivals.drain(..) {
                match a {
                    Arrival::Join { .. } => self.handle_join(r, a)?,
                    Arrival::Command { message, .. } => {
                        if self.drops.admit(&message.header, self.tag, KIND_COMMAND) {
                            self.drops.wrong_tick += 1;
                        }
                    }
                    // Outside a tick no robot is awaited.
                    Arrival::Lost { .. } => {}
                }
            }
            self.arrivals = arrivals;
        }
        Ok(())
    }

    /// Has the route of the robot `action` names carry it out, if that route does such things
    /// itself (agent hosts' relays); `None`: the run's supervisor is to do it.
    pub fn act(
        &mut self,
        action: FaultAction,
        within: Duration,
    ) -> Option<Result<FaultReply, TransportError>> {
        let robot = match action {
            FaultAction::KillAgent { robot }
            | FaultAction::StopAgent { robot }
            | FaultAction::ResumeAgent { robot }
            | FaultAction::RestartAgent { robot, .. } => robot as usize,
            FaultAction::CrashBody { .. } | FaultAction::KillWorld => return None,
        };
        let route = *self.route_of.get(robot)?;
        self.routes[route].act(action, within, &mut self.drops)
    }

    /// Decides on a join that came over route `route` and has the route answer it.
    fn handle_join(&mut self, route: usize, arrival: Arrival) -> Result<(), TransportError> {
        let Arrival::Join {
            message,
            node,
            origin,
            proof,
        } = arrival
        else {
            return Ok(());
        };
        if !self.drops.admit(&message.header, self.tag, KIND_JOIN) {
            tracing::debug!(
                robot = message.header.robot_id,
                "a join of another run or protocol dropped"
            );
            return Ok(());
        }
        let robot = message.header.robot_id;
        // A robot joins over its own route only (a remote one over Zenoh, a local one over
        // iceoryx2); a robot of no route is the first route's to refuse.
        let of = self.route_of.get(robot as usize).copied().unwrap_or(0);
        if of != route {
            tracing::debug!(
                robot,
                route = self.routes[route].name(),
                "a join over another robot's route dropped"
            );
            self.drops.wrong_robot += 1;
            return Ok(());
        }
        let decision = match proof {
            _ if !self.here.get(robot as usize).copied().unwrap_or(true) => {
                Err(format!("robot {robot}'s agent does not run here"))
            }
            Proof::Secret(secret) => self.admission.decide(robot, secret, node, origin),
            Proof::Sealed => {
                self.admission
                    .decide(robot, self.external_secret.unwrap_or(0), node, origin)
            }
            Proof::Unsealed => Err("the run's secret does not match (the join's seal)".to_string()),
        };
        let answer = match &decision {
            Ok(()) => JoinAnswer::Accepted {
                tick: self.join_tick,
                scenario_toml: &self.scenario_toml,
            },
            Err(reason) => JoinAnswer::Refused(reason),
        };
        self.routes[route].answer_join(&message, node, answer)?;
        if let Err(reason) = decision {
            tracing::warn!(robot, route = self.routes[route].name(), %reason, "join refused");
            self.refused.push((robot, reason));
        }
        Ok(())
    }

    /// Takes a command of `tick` from `origin` over route `route` if the agent that sent it
    /// drives the robot it names over that route, and that robot's command is still awaited;
    /// returns the robot when taken.
    #[allow(clippy::too_many_arguments)]
    fn accept_command(
        &mut self,
        route: usize,
        message: &AgentMessage,
        origin: u128,
        tick: u64,
        expected: &[bool],
        commands: &mut [Option<Command>],
        poses: &mut [PeerPose],
    ) -> Option<usize> {
        if !self.drops.admit(&message.header, self.tag, KIND_COMMAND) {
            return None;
        }
        if message.header.tick != tick || message.command.tick != tick {
            self.drops.wrong_tick += 1;
            return None;
        }
        let robot = message.header.robot_id as usize;
        if self.route_of.get(robot) != Some(&route)
            || self
                .admission
                .owner(robot)
                .is_none_or(|a| a.command_publisher != origin)
            || message.command.robot_id as usize != robot
            || message.pose.robot_id as usize != robot
        {
            self.drops.wrong_robot += 1;
            return None;
        }
        if commands[robot].is_some() || !expected[robot] {
            return None;
        }
        commands[robot] = Some(message.command);
        poses[robot] = message.pose;
        if self.pacer.is_some() {
            self.held[robot] = Some((message.command, message.pose));
            self.late_since[robot] = None;
        }
        Some(robot)
    }

    /// The clock was held between ticks: the real-time schedule starts again.
    pub fn resume_clock(&mut self) {
        if let Some(pacer) = self.pacer.as_mut() {
            pacer.restart();
        }
        // A hold is no agent's silence: lateness is counted again from the next tick.
        self.late_since.iter_mut().for_each(|l| *l = None);
    }

    /// The start of `tick`: in a real-time run, waits for its slot (an overrun is counted).
    pub fn begin_tick(&mut self, tick: u64) {
        if let Some(pacer) = self.pacer.as_mut() {
            pacer.begin(tick);
        }
    }

    /// One tick's exchange: every route sends its robots their perception (filled by
    /// `perceive`) with the poses the robots published for the previous tick, then the command
    /// and published pose of every `expected` robot are gathered into `commands` and `poses`.
    /// An agent that misses the deadline is checked: dead, or alive but silent past the hang
    /// bound, it is given up (no longer expected) and listed in `lost`. A dead agent is
    /// forgotten; a hung one is left to the caller, which has it killed and then calls
    /// [`Exchange::confirm_gone`] (or [`Exchange::forget`]).
    #[allow(clippy::too_many_arguments)]
    pub fn exchange(
        &mut self,
        tick: u64,
        expected: &mut [bool],
        mut perceive: impl FnMut(usize, &mut Perception),
        goal_types: u32,
        published: &[PeerPose],
        commands: &mut [Option<Command>],
        poses: &mut [PeerPose],
        lost: &mut Vec<LostAgent>,
    ) -> Result<(), HubError> {
        let mut missing = 0;
        self.awaited.iter_mut().for_each(|a| *a = 0);
        for (robot, &e) in expected.iter().enumerate() {
            if e {
                missing += 1;
                self.awaited[self.route_of[robot]] += 1;
            }
        }
        commands.iter_mut().for_each(|c| *c = None);
        poses.iter_mut().for_each(|p| *p = PeerPose::default());
        for (r, route) in self.routes.iter_mut().enumerate() {
            route.send_tick(
                tick,
                &self.mine[r],
                expected,
                self.awaited[r],
                &mut perceive,
                goal_types,
                published,
            )?;
        }
        let deadline = self.deadline;
        let tick_started = Instant::now();
        let window_end = self.pacer.as_ref().map(|p| p.window_end(tick));
        let mut next_check = deadline;
        let mut poll = Duration::from_micros(50);
        while missing > 0 {
            // Every route drained every round, awaited or not: a full queue would block Zenoh's
            // receiver.
            for r in 0..self.routes.len() {
                let mut arrivals = std::mem::take(&mut self.arrivals);
                self.routes[r].receive(&mut arrivals, &mut self.drops)?;
                for a in arrivals.drain(..) {
                    match a {
                        Arrival::Join { .. } => self.handle_join(r, a)?,
                        Arrival::Command { message, origin } => {
                            if let Some(robot) = self.accept_command(
                                r, &message, origin, tick, expected, commands, poses,
                            ) {
                                missing -= 1;
                                self.awaited[self.route_of[robot]] -= 1;
                            }
                        }
                        Arrival::Lost {
                            robot,
                            origin,
                            lost: found,
                        } => {
                            let k = robot as usize;
                            let owned = self
                                .admission
                                .owner(k)
                                .is_some_and(|a| a.command_publisher == origin);
                            if self.route_of.get(k) == Some(&r)
                                && owned
                                && expected[k]
                                && commands[k].is_none()
                            {
                                // Settled where it was found (a hung one killed there).
                                self.give_up(
                                    k,
                                    tick,
                                    true,
                                    found.stalled,
                                    tick_started,
                                    expected,
                                    lost,
                                );
                                self.admission.forget(k);
                                if let Some(last) = lost.last_mut() {
                                    last.detection_ms = found.detection_ms;
                                }
                                missing -= 1;
                            } else {
                                self.drops.wrong_robot += 1;
                            }
                        }
                    }
                }
                self.arrivals = arrivals;
            }
            if missing == 0 {
                break;
            }
            if window_end.is_some_and(|end| Instant::now() >= end) {
                self.close_window(tick, tick_started, expected, commands, poses, lost);
                break;
            }
            let waited = tick_started.elapsed();
            if waited >= next_check {
                // A missed deadline: is the agent dead (a crash) or silent (a stall)?
                self.refreshed.iter_mut().for_each(|r| *r = false);
                for robot in 0..self.robots {
                    if !expected[robot] || commands[robot].is_some() {
                        continue;
                    }
                    let dead = self.agent_dead(robot);
                    let slack = self.routes[self.route_of[robot]].hang_slack(deadline);
                    let stalled = !dead && waited >= self.hang + slack;
                    if dead || stalled {
                        self.give_up(robot, tick, dead, stalled, tick_started, expected, lost);
                        missing -= 1;
                    }
                }
                next_check = tick_started.elapsed() + deadline;
                continue;
            }
            let to_window = window_end.map_or(Duration::MAX, |end| {
                end.saturating_duration_since(Instant::now())
            });
            let wait = (next_check - waited)
                .min(deadline)
                .min(to_window)
                .min(JOIN_POLL);
            // Wait on the first route still owing answers; when it has nothing to wait on (every
            // one of its agents said it answered, yet a command is missing: dropped as invalid,
            // or someone else answered), poll, backing off, until the deadline's check.
            let waited_on = match self.awaited.iter().position(|&a| a > 0) {
                Some(r) => self.routes[r].wait(tick, wait, &mut self.drops),
                None => false,
            };
            if !waited_on {
                std::thread::sleep(poll.min(to_window));
                poll = (poll * 2).min(Duration::from_millis(2));
            }
        }
        Ok(())
    }

    /// Whether the agent of `robot` is gone: none drives it, or its route saw it dead (unknown
    /// when the route cannot tell: then not dead). Each route looks afresh once per check.
    fn agent_dead(&mut self, robot: usize) -> bool {
        let r = self.route_of[robot];
        let Some(agent) = self.admission.owner(robot) else {
            return true;
        };
        if !self.refreshed[r] {
            self.routes[r].refresh_liveness();
            self.refreshed[r] = true;
        }
        self.routes[r].alive(agent) == Some(false)
    }

    /// Gives up the agent of `robot` at `tick`: dead (forgotten), or alive but silent past the
    /// hang bound (`stalled`: left to the caller to kill). Its robot is no longer expected and
    /// goes into `lost`.
    #[allow(clippy::too_many_arguments)]
    fn give_up(
        &mut self,
        robot: usize,
        tick: u64,
        dead: bool,
        stalled: bool,
        tick_started: Instant,
        expected: &mut [bool],
        lost: &mut Vec<LostAgent>,
    ) {
        tracing::warn!(
            robot,
            tick,
            dead,
            route = self.routes[self.route_of[robot]].name(),
            waited_ms = tick_started.elapsed().as_secs_f64() * 1e3,
            "agent lost"
        );
        if !stalled {
            self.admission.forget(robot);
        }
        self.held[robot] = None;
        self.late_since[robot] = None;
        expected[robot] = false;
        self.awaited[self.route_of[robot]] -= 1;
        // Its answer will not come: the others' last one wakes the world.
        self.routes[self.route_of[robot]].gave_up(robot, tick);
        lost.push(LostAgent {
            robot: robot as u32,
            stalled,
            detection_ms: tick_started.elapsed().as_secs_f64() * 1e3,
        });
    }

    /// The end of a real-time tick's window: each robot still without a command is dead (given
    /// up), late past the hang bound (given up as stalled), or late: it keeps its previous
    /// command and pose, counted.
    fn close_window(
        &mut self,
        tick: u64,
        tick_started: Instant,
        expected: &mut [bool],
        commands: &mut [Option<Command>],
        poses: &mut [PeerPose],
        lost: &mut Vec<LostAgent>,
    ) {
        self.refreshed.iter_mut().for_each(|r| *r = false);
        for robot in 0..self.robots {
            if !expected[robot] || commands[robot].is_some() {
                continue;
            }
            let dead = self.agent_dead(robot);
            let since = *self.late_since[robot].get_or_insert(tick_started);
            let stalled = !dead && since.elapsed() >= self.hang;
            if dead || stalled {
                self.give_up(robot, tick, dead, stalled, tick_started, expected, lost);
                continue;
            }
            if let Some(pacer) = self.pacer.as_mut() {
                pacer.late(robot);
            }
            if let Some((command, pose)) = self.held[robot] {
                commands[robot] = Some(command);
                poses[robot] = pose;
            }
        }
    }

    /// Waits until the agent of `robot` is seen gone by its route (at most `within`); returns
    /// whether it is. The robot's agent is forgotten either way.
    pub fn confirm_gone(&mut self, robot: usize, within: Duration) -> bool {
        let Some(agent) = self.admission.owner(robot) else {
            return true;
        };
        let route = &mut self.routes[self.route_of[robot]];
        let until = Instant::now() + within;
        let gone = loop {
            route.refresh_liveness();
            if route.alive(agent) == Some(false) {
                break true;
            }
            if Instant::now() > until {
                break false;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        self.admission.forget(robot);
        gone
    }

    /// How the clock kept time so far.
    pub fn clock_report(&self) -> ClockReport {
        match &self.pacer {
            Some(pacer) => pacer.report().clone(),
            None => ClockReport {
                mode: ClockMode::Lockstep.name().to_string(),
                tick_ms: self.clock.tick_ms,
                ..ClockReport::default()
            },
        }
    }

    /// Tells every agent, over every route, that the run is over after `ticks` ticks.
    pub fn end(&mut self, ticks: u64, goal_types: u32) -> Result<(), TransportError> {
        let mut result = Ok(());
        for route in &mut self.routes {
            if let Err(e) = route.end(ticks, goal_types) {
                result = Err(e);
            }
        }
        result
    }
}
