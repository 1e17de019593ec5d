//! `cogswarm agents`: an agent host's relay. It joins the run once for the robots given to this
//! host (`link::hosts::HostLink`, one Zenoh session), starts one ordinary `cogswarm agent`
//! process per robot on this host's own iceoryx2 services and doorbell, and admits and steps
//! them with its own `link::hub::WorldHub`, exactly as the world does on its host: an agent
//! cannot tell whether its world is local. Each tick it takes one frame from the world (its
//! robots' perceptions and the poses their peers published), runs the exchange with its agents
//! (deadlines, a dead or hung agent given up, as the world would), and puts one frame back
//! (their commands and published poses, and the agents it gave up). The world's fault requests
//! for this host's agents (kill, stop, resume, restart from the checkpoint) are carried out here
//! by the same supervision code `cogswarm run` uses for its own agents.
//!
//! Every child is reaped; a signal (Ctrl-C, SIGTERM, SIGHUP) kills and reaps them all.

use crate::children::{executable, RunPlace, Supervision, EXIT_GRACE};
use crate::trial::ProcessError;
use link::exchange::ExchangeOptions;
use link::hosts::{local_run_id, HostJoin, HostLink, HostNext};
use link::hub::{HubBounds, HubError, HubOptions, WorldHub};
use link::remote::RemoteEndpoints;
use link::run::{check_run_id, run_tag};
use link::secret::fresh_secret;
use proto::faults::{FaultAction, LostAgent, WaitBound};
use proto::wire::{AgentMessage, FaultReply};
use proto::{ClockParams, Command, PeerPose, Perception};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Child;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How an agent host's relay is set up.
#[derive(Clone, Debug)]
pub struct RelayOptions {
    pub run_id: String,
    /// This host's name (`--remote 30-59@NAME` on the world's side; its certificate's name).
    pub host: String,
    pub robots: Vec<u32>,
    pub endpoints: RemoteEndpoints,
    /// The secret the run admits remote hosts with (the user's `COGSWARM_RUN_SECRET`).
    pub secret: u64,
    /// Where each agent's log goes (`robot-<K>.log`).
    pub log_dir: PathBuf,
    /// Where the agents write their checkpoints (a restart resumes from them).
    pub checkpoint_dir: Option<PathBuf>,
    /// At most this many restarts per robot on this host (the world's fault plan decides when).
    pub max_restarts: u32,
    /// How long the relay tries to join the world.
    pub connect_timeout: Duration,
    pub stop: Arc<AtomicBool>,
}

/// How one robot's agent ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AgentOutcome {
    pub robot: u32,
    pub restarts: u32,
    /// `None`: it ended normally (the run is over, its body died, or the fault plan killed it).
    pub failure: Option<String>,
    /// The fault plan ended it and it was not restarted: the world had it killed (a `--kill`,
    /// `faults.kill_rate`), or it hung while stopped at the world's request (a `--hang` past
    /// its bound). An end the run planned, not a failure of the host.
    pub killed_by_plan: bool,
    /// Stopped (SIGSTOP) at the world's request and not resumed since.
    pub stopped_by_plan: bool,
}

/// The relay's agent processes, by robot id; killed and reaped when dropped.
struct Agents {
    children: Vec<Option<Child>>,
}

impl Agents {
    fn kill(&mut self, robot: usize) {
        if let Some(child) = self.children[robot].as_mut() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// Waits up to `grace` for every agent to exit, then kills and reaps the rest.
    fn wind_down(&mut self, grace: Duration) {
        crate::children::wind_down(
            &mut self.children.iter_mut().flatten().collect::<Vec<_>>(),
            grace,
        );
    }
}

impl Drop for Agents {
    fn drop(&mut self) {
        self.wind_down(Duration::ZERO);
    }
}

/// Removes the relay's local run (shared memory, root) when dropped, however the relay ends.
struct LocalRun(String);

impl Drop for LocalRun {
    fn drop(&mut self) {
        link::run::remove_run_resources(&self.0);
    }
}

/// Why the relay stopped.
#[derive(Debug, thiserror::Error)]
pub enum RelayError {
    #[error(transparent)]
    Process(#[from] ProcessError),
    #[error("joining the run: {0}")]
    Join(#[from] link::JoinError),
    #[error(transparent)]
    Transport(#[from] link::TransportError),
    #[error("stopped")]
    Stopped,
}

impl From<HubError> for RelayError {
    fn from(e: HubError) -> RelayError {
        match e {
            HubError::Stopped => RelayError::Stopped,
            HubError::Transport(e) => RelayError::Transport(e),
        }
    }
}

/// Serves this host's robots for one run: joins, starts the agents, relays every tick until the
/// end; returns how each agent ended.
pub fn serve(options: &RelayOptions) -> Result<Vec<AgentOutcome>, RelayError> {
    options.endpoints.check()?;
    for dir in std::iter::once(&options.log_dir).chain(options.checkpoint_dir.iter()) {
        std::fs::create_dir_all(dir).map_err(|source| ProcessError::Io {
            path: dir.display().to_string(),
            source,
        })?;
    }
    let (mut world, joined) = HostLink::join(&HostJoin {
        run_id: options.run_id.clone(),
        host: options.host.clone(),
        robots: options.robots.clone(),
        secret: options.secret,
        endpoints: options.endpoints.clone(),
        connect_timeout: options.connect_timeout,
    })?;
    let scenario = joined.scenario;
    let n = scenario.robot_count();
    if let Some(&k) = options.robots.iter().find(|&&k| k as usize >= n) {
        return Err(link::TransportError::Protocol(format!(
            "robot {k}: no such robot in this run (robots are 0..{n})"
        ))
        .into());
    }
    let local_id = local_run_id(&options.run_id, &options.host);
    check_run_id(&local_id)?;
    // The local run's root has an owner file (this process): `cogswarm clean` knows it live.
    // Dropped last: its shared memory and root go once the agents are reaped and the hub closed.
    link::run::claim_run_root(&local_id)?;
    let _cleanup = LocalRun(local_id.clone());
    let local_secret = fresh_secret();
    let plan = &scenario.faults;
    let deadline = Duration::from_millis(plan.deadline_ms);
    let scenario_toml = scenario.to_toml_string();
    let mut hub = WorldHub::create(HubOptions {
        run_id: local_id.clone(),
        exchange: ExchangeOptions {
            robots: n,
            scenario_toml,
            secret: Some(local_secret),
            external_secret: None,
            external: Vec::new(),
            deadline,
            hang: deadline * plan.hang_ticks_to_crash,
            // The world's clock paces the run; the relay answers as soon as it can.
            clock: ClockParams::default(),
            serves: Some(options.robots.clone()),
        },
        connect_timeout: WaitBound::ADMISSION.duration(plan),
        bounds: HubBounds::of(plan),
        supervised: false,
        needs_supervisor: false,
        stop: options.stop.clone(),
        bridged: Vec::new(),
        remote: None,
    })?;
    let here = std::env::current_dir().map_err(|source| ProcessError::Io {
        path: ".".into(),
        source,
    })?;
    let supervision = Supervision {
        view_maps: None,
        remote: &[],
        exe: executable()?,
        logs: &options.log_dir,
        place: RunPlace {
            run_id: &local_id,
            secret: local_secret,
            scratch: &here,
        },
        secret: local_secret,
        maps_dir: None,
        save_maps: None,
        checkpoint_dir: options.checkpoint_dir.clone(),
    };
    let mut agents = Agents {
        children: (0..n).map(|_| None).collect(),
    };
    for &k in &options.robots {
        agents.children[k as usize] = Some(supervision.spawn_agent(k as usize, false)?);
    }
    tracing::info!(host = %options.host, robots = options.robots.len(), run_id = %options.run_id,
        "the host's agents started");
    hub.admit()?;
    let mut reports = JoinReports::default();
    for &k in &options.robots {
        if let Some(agent) = hub.agent_of(k as usize) {
            reports.report(&mut world, k, agent.node)?;
        }
    }
    let mut outcomes: Vec<AgentOutcome> = options
        .robots
        .iter()
        .map(|&robot| AgentOutcome {
            robot,
            restarts: 0,
            failure: None,
            killed_by_plan: false,
            stopped_by_plan: false,
        })
        .collect();
    let tag = run_tag(&options.run_id);
    let goal_types = scenario.goal_types();
    let mut index_of = vec![None; n];
    for (i, &k) in options.robots.iter().enumerate() {
        index_of[k as usize] = Some(i);
    }
    let mut relay = Relay {
        index_of,
        expected: vec![false; n],
        commands: vec![None; n],
        poses: vec![PeerPose::default(); n],
        lost: Vec::new(),
        answers: Vec::new(),
    };
    let mut next_tick = 0;
    loop {
        if options.stop.load(Ordering::SeqCst) {
            return Err(RelayError::Stopped);
        }
        match world.next(Duration::from_millis(200), &options.robots)? {
            HostNext::Idle => reports.again(&mut world)?,
            HostNext::Tick(tick) => {
                // The world ticks once it admitted every agent: no report is awaited.
                reports.unanswered.clear();
                next_tick = tick + 1;
                relay.tick(&mut hub, &mut world, &options.robots, tick, goal_types, tag)?;
                for l in &relay.lost {
                    let outcome = outcome_of(&mut outcomes, l.robot);
                    if l.stalled && outcome.stopped_by_plan {
                        outcome.killed_by_plan = true;
                    } else {
                        outcome.failure = Some(if l.stalled {
                            "hung (killed)".to_string()
                        } else {
                            "died".to_string()
                        });
                    }
                    if l.stalled {
                        agents.kill(l.robot as usize);
                    }
                }
            }
            HostNext::RobotAnswer { robot, answer } => {
                reports.unanswered.remove(&robot);
                if let Err(reason) = answer {
                    tracing::warn!(robot, %reason, "the world refused this host's agent");
                    agents.kill(robot as usize);
                    outcome_of(&mut outcomes, robot).failure =
                        Some(format!("refused by the world: {reason}"));
                }
            }
            HostNext::Act { id, action } => {
                let reply = act(
                    &supervision,
                    &mut agents,
                    &mut hub,
                    &mut outcomes,
                    options.max_restarts,
                    action,
                );
                world.send_done(
                    id,
                    &FaultReply {
                        id,
                        ..reply.clone()
                    },
                )?;
                // A restarted agent: the world now waits for its join, admitted here first.
                if let FaultAction::RestartAgent { robot, .. } = action {
                    if reply.error.is_none() {
                        if hub.wait_join(robot as usize, next_tick)? {
                            if let Some(agent) = hub.agent_of(robot as usize) {
                                reports.report(&mut world, robot, agent.node)?;
                            }
                        } else {
                            outcome_of(&mut outcomes, robot).failure =
                                Some("its restarted agent never joined".into());
                        }
                    }
                }
            }
            HostNext::End(ticks) => {
                hub.stop_agents(ticks, goal_types)?;
                agents.wind_down(EXIT_GRACE);
                tracing::info!(ticks, host = %options.host, "the run is over");
                break;
            }
        }
    }
    Ok(outcomes)
}

/// The outcome of `robot`, one of this host's.
fn outcome_of(outcomes: &mut [AgentOutcome], robot: u32) -> &mut AgentOutcome {
    outcomes
        .iter_mut()
        .find(|o| o.robot == robot)
        .expect("one of this host's robots")
}

/// The buffers of the relay's tick, reused.
struct Relay {
    /// Per robot of the run: its index among this host's robots.
    index_of: Vec<Option<usize>>,
    expected: Vec<bool>,
    commands: Vec<Option<Command>>,
    poses: Vec<PeerPose>,
    lost: Vec<LostAgent>,
    answers: Vec<AgentMessage>,
}

impl Relay {
    /// One tick: the world's frame to this host's agents through the local exchange, their
    /// answers back.
    fn tick(
        &mut self,
        hub: &mut WorldHub,
        world: &mut HostLink,
        robots: &[u32],
        tick: u64,
        goal_types: u32,
        tag: u64,
    ) -> Result<(), RelayError> {
        let frame = world.tick_frame();
        self.expected.iter_mut().for_each(|e| *e = false);
        for (i, &k) in robots.iter().enumerate() {
            if let Some(p) = &frame.perceptions[i] {
                self.expected[k as usize] = p.alive != 0 && hub.agent_of(k as usize).is_some();
            }
        }
        self.lost.clear();
        let perceptions = &frame.perceptions;
        let index_of = &self.index_of;
        hub.exchange(
            tick,
            &mut self.expected,
            |robot, perception: &mut Perception| {
                if let Some(Some(p)) = index_of[robot].map(|i| &perceptions[i]) {
                    *perception = *p;
                }
            },
            goal_types,
            &frame.published,
            &mut self.commands,
            &mut self.poses,
            &mut self.lost,
        )?;
        self.answers.clear();
        for &k in robots {
            if let Some(command) = self.commands[k as usize] {
                self.answers.push(AgentMessage::command(
                    tag,
                    tick,
                    k,
                    command,
                    self.poses[k as usize],
                ));
            }
        }
        world.send_answers(tick, &self.answers, &self.lost)?;
        Ok(())
    }
}

/// The joins of this host's agents, reported to the world (`ROBOT_JOIN`) and not answered yet.
/// A report lost on the way is sent again until the world answers it, or ticks (it ticks only
/// once it admitted every agent): over TLS on a busy 2-core machine, a world once got 8 of a
/// relay's 60 reports and waited out the admission bound for the rest.
#[derive(Default)]
struct JoinReports {
    /// Robot -> its agent's node.
    unanswered: BTreeMap<u32, u128>,
    sent_at: Option<Instant>,
}

impl JoinReports {
    const AGAIN_AFTER: Duration = Duration::from_millis(500);

    fn report(&mut self, world: &mut HostLink, robot: u32, node: u128) -> Result<(), RelayError> {
        world.robot_joined(robot, node)?;
        self.unanswered.insert(robot, node);
        self.sent_at = Some(Instant::now());
        Ok(())
    }

    /// Sends the reports not answered within [`JoinReports::AGAIN_AFTER`] again.
    fn again(&mut self, world: &mut HostLink) -> Result<(), RelayError> {
        if self.unanswered.is_empty()
            || self
                .sent_at
                .is_some_and(|t| t.elapsed() < Self::AGAIN_AFTER)
        {
            return Ok(());
        }
        tracing::debug!(
            robots = self.unanswered.len(),
            "the world has not answered these agents' joins: reported again"
        );
        for (&robot, &node) in &self.unanswered {
            world.robot_joined(robot, node)?;
        }
        self.sent_at = Some(Instant::now());
        Ok(())
    }
}

/// Carries out the world's fault request on an agent of this host.
fn act(
    supervision: &Supervision,
    agents: &mut Agents,
    hub: &mut WorldHub,
    outcomes: &mut [AgentOutcome],
    max_restarts: u32,
    action: FaultAction,
) -> FaultReply {
    let refused = |error: String| FaultReply {
        id: 0,
        error: Some(error),
        checkpoint: None,
        checkpoint_error: None,
    };
    let robot = match action {
        FaultAction::KillAgent { robot }
        | FaultAction::StopAgent { robot }
        | FaultAction::ResumeAgent { robot }
        | FaultAction::RestartAgent { robot, .. } => robot,
        FaultAction::CrashBody { .. } | FaultAction::KillWorld => {
            return refused(format!("{action:?} is not a host's to do"))
        }
    };
    let Some(outcome) = outcomes.iter_mut().find(|o| o.robot == robot) else {
        return refused(format!("robot {robot} does not run on this host"));
    };
    if matches!(action, FaultAction::RestartAgent { .. }) && outcome.restarts >= max_restarts {
        return refused(format!(
            "robot {robot} was restarted {} times on this host (--max-restarts)",
            outcome.restarts
        ));
    }
    tracing::info!(robot, ?action, "the world asks");
    let reply = supervision.act(&mut agents.children, 0, action);
    if reply.error.is_none() {
        match action {
            FaultAction::KillAgent { .. } => {
                hub.confirm_gone(robot as usize, Duration::from_secs(2));
                outcome.killed_by_plan = true;
            }
            FaultAction::RestartAgent { .. } => {
                outcome.restarts += 1;
                outcome.failure = None;
                outcome.killed_by_plan = false;
                outcome.stopped_by_plan = false;
            }
            FaultAction::StopAgent { .. } => outcome.stopped_by_plan = true,
            FaultAction::ResumeAgent { .. } => outcome.stopped_by_plan = false,
            _ => {}
        }
    }
    reply
}

/// Parses a list of robots: ids and inclusive ranges, comma-separated (`30-59`, `0,4,7-9`).
pub fn parse_robot_list(text: &str) -> Result<Vec<u32>, String> {
    let mut robots = Vec::new();
    for part in text.split(',').map(str::trim) {
        let number = |s: &str| {
            s.trim()
                .parse::<u32>()
                .map_err(|e| format!("{s:?} in {text:?} is not a robot id: {e}"))
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (number(a)?, number(b)?);
                if a > b {
                    return Err(format!("{part:?}: a range runs from the smaller id"));
                }
                if b - a >= 10_000 {
                    return Err(format!("{part:?}: more than 10000 robots"));
                }
                robots.extend(a..=b);
            }
            None => robots.push(number(part)?),
        }
    }
    robots.sort_unstable();
    let len = robots.len();
    robots.dedup();
    if robots.len() != len {
        return Err(format!("{text:?} names a robot twice"));
    }
    Ok(robots)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_lists_take_ids_and_ranges() {
        assert_eq!(parse_robot_list("30-33").unwrap(), vec![30, 31, 32, 33]);
        assert_eq!(parse_robot_list("0, 4,7-8").unwrap(), vec![0, 4, 7, 8]);
        assert!(parse_robot_list("5-3").unwrap_err().contains("smaller"));
        assert!(parse_robot_list("1,1").unwrap_err().contains("twice"));
        assert!(parse_robot_list("x")
            .unwrap_err()
            .contains("not a robot id"));
        assert!(parse_robot_list("0-20000").unwrap_err().contains("10000"));
    }
}
