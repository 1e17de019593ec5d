//! The lockstep: the one tick algorithm of every engine, generic over where the brains are.
//!
//! Each tick `t`:
//! 1. the faults due at the start of `t` are decided ([`FaultState::begin_tick`]) and applied:
//!    agent actions (kill, stop, resume, restart) through the [`Agents`] seam, body crashes on the
//!    world, and every decision recorded;
//! 2. the robots whose body lives and whose agent runs are expected; [`Agents::exchange`] gives
//!    each its perception of `t` with the poses the robots published for `t - 1`, and gathers
//!    their commands and published poses for `t` (an agent it gives up on is *lost*, and the
//!    fault state decides what that means);
//! 3. the world steps on the commands in robot-id order; crash deaths come first among the
//!    tick's deaths;
//! 4. the [`TickSink`] records the tick.
//!
//! The in-process engine (brains in threads of one process) and the world-server (brains in
//! agent processes over iceoryx2) are two implementations of [`Agents`]: the same decisions at
//! the same ticks, so the two engines agree by construction.

use crate::World;
use proto::events::{Death, TickEvents};
use proto::faults::{FaultAction, FaultKind, FaultRecord, FaultState, FaultWallClock, TickFaults};
use proto::{Command, PeerPose};
use std::sync::atomic::{AtomicBool, Ordering};

/// Why an engine's part stopped the lockstep.
#[derive(Debug)]
pub enum Interrupt {
    /// The run was stopped (a signal, Ctrl-C) while waiting: the lockstep ends incomplete.
    Stopped,
    /// Something failed: the lockstep ends with this error.
    Failed(Box<dyn std::error::Error + Send + Sync>),
}

impl<E: std::error::Error + Send + Sync + 'static> From<E> for Interrupt {
    fn from(e: E) -> Interrupt {
        Interrupt::Failed(Box::new(e))
    }
}

/// How a lockstep run failed.
#[derive(Debug, thiserror::Error)]
pub enum LockstepError {
    /// The fault plan killed the world (`faults.kill_world`) at the start of `tick`.
    #[error("the world was killed at tick {tick} by the fault plan (`faults.kill_world`)")]
    WorldKilled { tick: u64 },
    #[error("{0}")]
    Failed(Box<dyn std::error::Error + Send + Sync>),
}

/// How a lockstep run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Ended {
    /// Ticks done.
    pub ticks: u64,
    /// Every tick of the scenario was done (not stopped early).
    pub complete: bool,
}

/// A robot whose agent was given up during a tick's exchange.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lost {
    pub robot: u32,
    /// Alive but silent past the hang bound (then already killed); otherwise its agent died.
    pub stalled: bool,
    /// When, after the tick's perceptions went out, it was given up (ms of wall-clock time).
    pub detection_ms: f64,
}

/// Where the brains are: the engine's side of the lockstep.
pub trait Agents {
    /// Kills the agent of `robot` at the start of `tick`; returns how long it took from the fault
    /// to the agent being seen gone (ms), where that is measured.
    fn kill(&mut self, tick: u64, robot: u32) -> Result<Option<f64>, Interrupt>;
    /// Stops (hangs) the agent of `robot`.
    fn stop(&mut self, tick: u64, robot: u32) -> Result<(), Interrupt>;
    /// Resumes the stopped agent of `robot`.
    fn resume(&mut self, tick: u64, robot: u32) -> Result<(), Interrupt>;
    /// Restarts the agent of `robot` from its last checkpoint (what it found goes into
    /// `record`); returns whether the new agent took the body over.
    fn restart(
        &mut self,
        tick: u64,
        robot: u32,
        restart: u32,
        record: &mut FaultRecord,
    ) -> Result<bool, Interrupt>;
    /// The fault plan kills the world at `tick`; returns once the engine is ready to end the
    /// trial as failed (a world process waits here to be killed).
    fn kill_world(&mut self, tick: u64) -> Result<(), Interrupt>;
    /// One tick's exchange: every `expected` robot gets its perception of `tick` (from `world`)
    /// and the poses the robots published for the previous tick (`published`); its command and
    /// published pose for `tick` go into `commands` and `poses` (left `None` and default for the
    /// others). An agent given up on is set unexpected and listed in `lost`.
    #[allow(clippy::too_many_arguments)]
    fn exchange(
        &mut self,
        tick: u64,
        world: &World,
        expected: &mut [bool],
        published: &[PeerPose],
        commands: &mut [Option<Command>],
        poses: &mut [PeerPose],
        lost: &mut Vec<Lost>,
    ) -> Result<(), Interrupt>;
    /// The run is over after `ticks` ticks: the agents are told.
    fn end(&mut self, ticks: u64, world: &World) -> Result<(), Interrupt>;
}

/// Where the records go.
pub trait TickSink {
    /// The tick's commands, published poses and events.
    fn record_tick(
        &mut self,
        tick: u64,
        commands: &[Option<Command>],
        poses: &[PeerPose],
        events: &TickEvents,
    ) -> Result<(), Interrupt>;
    /// A fault and what was decided about it.
    fn record_fault(&mut self, record: FaultRecord) -> Result<(), Interrupt>;
}

/// Runs the lockstep over `world` for `steps` ticks (fewer if `stop` is set), driving `faults`.
pub fn run(
    world: &mut World,
    faults: &mut FaultState,
    steps: u64,
    stop: &AtomicBool,
    agents: &mut impl Agents,
    sink: &mut impl TickSink,
) -> Result<Ended, LockstepError> {
    let mut clock = Clock::new(world.robot_count());
    let stopped = |e: Interrupt| match e {
        Interrupt::Stopped => Ok(()),
        Interrupt::Failed(e) => Err(LockstepError::Failed(e)),
    };
    let mut ticks = 0;
    for tick in 0..steps {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        match clock.tick(tick, world, faults, agents, sink) {
            Ok(()) => ticks = tick + 1,
            Err(Step::Interrupted(e)) => {
                stopped(e)?;
                break;
            }
            Err(Step::WorldKilled) => return Err(LockstepError::WorldKilled { tick }),
        }
    }
    let complete = ticks >= steps;
    agents.end(ticks, world).or_else(stopped)?;
    if complete {
        // Agents still stopped at the end cannot see it: they are killed.
        for record in faults.finish() {
            if let Some(robot) = record.robot {
                if let Err(Interrupt::Failed(e)) = agents.kill(ticks, robot) {
                    tracing::warn!(robot, "cannot have the stopped agent killed: {e}");
                }
            }
            sink.record_fault(record).or_else(stopped)?;
        }
    }
    Ok(Ended { ticks, complete })
}

enum Step {
    Interrupted(Interrupt),
    WorldKilled,
}

impl From<Interrupt> for Step {
    fn from(e: Interrupt) -> Step {
        Step::Interrupted(e)
    }
}

/// The buffers of the clock, reused every tick.
struct Clock {
    commands: Vec<Option<Command>>,
    poses: Vec<PeerPose>,
    /// The poses the robots published for the previous tick, relayed in the next exchange.
    published: Vec<PeerPose>,
    expected: Vec<bool>,
    crash_deaths: Vec<Death>,
    lost: Vec<Lost>,
}

impl Clock {
    fn new(n: usize) -> Clock {
        Clock {
            commands: vec![None; n],
            poses: vec![PeerPose::default(); n],
            published: vec![PeerPose::default(); n],
            expected: vec![false; n],
            crash_deaths: Vec::new(),
            lost: Vec::new(),
        }
    }

    fn tick(
        &mut self,
        tick: u64,
        world: &mut World,
        faults: &mut FaultState,
        agents: &mut impl Agents,
        sink: &mut impl TickSink,
    ) -> Result<(), Step> {
        self.crash_deaths.clear();
        if faults.due(tick) {
            let due = faults.begin_tick(tick, |r| world.bodies()[r as usize].is_alive());
            apply(
                tick,
                due,
                world,
                faults,
                agents,
                sink,
                &mut self.crash_deaths,
            )?;
        }
        for (i, e) in self.expected.iter_mut().enumerate() {
            *e = world.bodies()[i].is_alive() && faults.expects(i);
        }
        self.lost.clear();
        agents.exchange(
            tick,
            world,
            &mut self.expected,
            &self.published,
            &mut self.commands,
            &mut self.poses,
            &mut self.lost,
        )?;
        for lost in std::mem::take(&mut self.lost) {
            let mut due = faults.lost(lost.robot, tick, lost.stalled);
            for record in &mut due.records {
                record.wall = Some(FaultWallClock {
                    detection_ms: Some(lost.detection_ms),
                    rejoin_ms: None,
                });
            }
            apply(
                tick,
                due,
                world,
                faults,
                agents,
                sink,
                &mut self.crash_deaths,
            )?;
        }
        let mut events = world.step(&self.commands);
        if !self.crash_deaths.is_empty() {
            self.crash_deaths.append(&mut events.deaths);
            std::mem::swap(&mut events.deaths, &mut self.crash_deaths);
        }
        sink.record_tick(tick, &self.commands, &self.poses, &events)?;
        std::mem::swap(&mut self.published, &mut self.poses);
        Ok(())
    }
}

/// Applies the fault actions decided for `tick`, in order (crash deaths go to `deaths`), then
/// records every decision, also when an action was interrupted.
fn apply(
    tick: u64,
    mut due: TickFaults,
    world: &mut World,
    faults: &mut FaultState,
    agents: &mut impl Agents,
    sink: &mut impl TickSink,
    deaths: &mut Vec<Death>,
) -> Result<(), Step> {
    let done = apply_actions(tick, &mut due, world, faults, agents, deaths);
    for record in due.records {
        sink.record_fault(record)?;
    }
    match done {
        Ok(false) => Ok(()),
        Ok(true) => {
            agents.kill_world(tick)?;
            Err(Step::WorldKilled)
        }
        Err(e) => Err(e.into()),
    }
}

/// Returns whether the world is to be killed.
fn apply_actions(
    tick: u64,
    due: &mut TickFaults,
    world: &mut World,
    faults: &mut FaultState,
    agents: &mut impl Agents,
    deaths: &mut Vec<Death>,
) -> Result<bool, Interrupt> {
    for action in due.actions.clone() {
        match action {
            FaultAction::KillAgent { robot } => {
                let detection_ms = agents.kill(tick, robot)?;
                if let Some(record) = due.records.iter_mut().rev().find(|r| {
                    r.robot == Some(robot)
                        && matches!(r.kind, FaultKind::Kill | FaultKind::Hang)
                        && r.wall.is_none()
                }) {
                    if detection_ms.is_some() {
                        record.wall = Some(FaultWallClock {
                            detection_ms,
                            rejoin_ms: None,
                        });
                    }
                }
            }
            FaultAction::StopAgent { robot } => agents.stop(tick, robot)?,
            FaultAction::ResumeAgent { robot } => agents.resume(tick, robot)?,
            FaultAction::CrashBody { robot } => {
                if let Some(death) = world.crash(robot) {
                    deaths.push(death);
                }
            }
            FaultAction::RestartAgent {
                robot,
                restart,
                record,
            } => {
                if !agents.restart(tick, robot, restart, &mut due.records[record])? {
                    let crash = faults.restart_failed(robot, &mut due.records[record]);
                    if let FaultAction::CrashBody { robot } = crash {
                        if let Some(death) = world.crash(robot) {
                            deaths.push(death);
                        }
                    }
                }
            }
            // Every decision of the tick is recorded before the world goes.
            FaultAction::KillWorld => return Ok(true),
        }
    }
    Ok(false)
}
