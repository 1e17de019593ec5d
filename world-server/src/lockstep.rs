//! The lockstep: the one tick algorithm of every engine, generic over where the brains are.
//!
//! Each tick `t`:
//! 0. the engine begins the tick ([`Agents::begin_tick`]): a real-time clock waits for the
//!    tick's slot, and external bodies (a bridge's physical robot) take their measured poses;
//! 1. the faults due at the start of `t` are decided ([`FaultState::begin_tick`]) and applied:
//!    agent actions (kill, stop, resume, restart) through the [`Agents`] seam, body crashes on the
//!    world, and every decision recorded;
//! 2. the robots whose body lives and whose agent runs are expected; [`Agents::exchange`] gives
//!    each its perception of `t` with the poses the robots published for `t - 1`, and gathers
//!    their commands and published poses for `t` (an agent it gives up on is *lost*, and the
//!    fault state decides what that means);
//! 3. the world steps on the commands in robot-id order; crash deaths come first among the
//!    tick's deaths;
//!    then the engine hands the external bodies their commands ([`Agents::after_step`]);
//! 4. the [`TickSink`] records the tick, and the [`Observer`] (a live view; none by default)
//!    sees it.
//!
//! Before each tick the observer may hold the clock ([`Observer::hold`]: a viewer's pause or
//! step). A hold is between ticks, so it changes no result; a real-time engine is told
//! ([`Agents::resume_clock`]) so that its schedule starts again after it.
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
    /// The fault plan needs hands on the agents that this engine does not have.
    #[error("{0}")]
    Unsupported(String),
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

pub use proto::faults::LostAgent;

/// Where the brains are: the engine's side of the lockstep. Its fault hands are a capability of
/// their own ([`AgentFaults`]): an engine without them is refused before tick 0 when the fault
/// plan needs them ([`LockstepError::Unsupported`]), never midway through a run.
pub trait Agents {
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
        lost: &mut Vec<LostAgent>,
    ) -> Result<(), Interrupt>;
    /// The run is over after `ticks` ticks: the agents are told.
    fn end(&mut self, ticks: u64, world: &World) -> Result<(), Interrupt>;
    /// The start of `tick`, before its faults and perceptions: a real-time engine waits for the
    /// tick's slot, and brings external bodies' measured poses into `world`. Default: nothing
    /// (the lockstep, every body simulated).
    fn begin_tick(&mut self, _tick: u64, _world: &mut World) -> Result<(), Interrupt> {
        Ok(())
    }
    /// After the step of `tick`: the external bodies' commands go to their bridges. Default:
    /// nothing.
    fn after_step(
        &mut self,
        _tick: u64,
        _world: &World,
        _commands: &[Option<Command>],
    ) -> Result<(), Interrupt> {
        Ok(())
    }
    /// The learned map of `robot` as it stands, for an observer that asks between ticks, or
    /// `None` (the default) when the engine cannot see it (the brains are in other processes).
    fn sketch_map(&mut self, _robot: u32) -> Option<MapSketch> {
        None
    }
    /// The clock was held (an observer's pause) before `tick`: a real-time engine starts its
    /// schedule again from it. Default: nothing.
    fn resume_clock(&mut self, _tick: u64) {}
    /// The engine's hands on its agents for the fault plan, or `None` (the default) for an
    /// engine that has none: a run whose plan needs them (planned kills and hangs, the world
    /// killed, lost agents restarted) is then refused before tick 0.
    fn faults(&mut self) -> Option<&mut dyn AgentFaults> {
        None
    }
}

/// What the fault plan does to agents, as one engine carries it out: the process engine through
/// its supervisor, the in-process engine on the brains it holds.
pub trait AgentFaults {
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

/// A robot's learned map as an observer draws it: its place cells where they were recruited
/// (the world's frame), its transitions, and the cell it is in.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MapSketch {
    /// The tick the map stands at.
    pub tick: u64,
    /// Per place cell: its id, where it was recruited (x, y), and the goal types it is tagged
    /// with (bit k-1 for type k).
    pub cells: Vec<(u32, f64, f64, u32)>,
    /// Per transition: from, to, and its weight relative to the strongest (0..=1).
    pub edges: Vec<(u32, u32, f64)>,
    /// The place cell the robot is in, if any.
    pub current: Option<u32>,
}

/// Who watches the run while it goes (a live view): it sees each tick after it is recorded and
/// may hold the clock between ticks. It only reads: what it does changes no result. Every
/// method has a no-op default, so `()` is the observer of a run nobody watches.
pub trait Observer {
    /// Before `tick`: may wait (a pause) until it lets the tick go; `stop` set while waiting
    /// ends the run as stopped. `world` and `published` are where the clock stands (the poses
    /// published for the previous tick); `maps` gives a robot's map while the clock is held.
    /// Returns whether the clock was held.
    fn hold(
        &mut self,
        _tick: u64,
        _world: &World,
        _published: &[PeerPose],
        _stop: &AtomicBool,
        _maps: &mut dyn FnMut(u32) -> Option<MapSketch>,
    ) -> Result<bool, Interrupt> {
        Ok(false)
    }
    /// After `tick` was stepped and recorded: the world as it now stands, the poses the robots
    /// published for it, the tick's events; `maps` gives a robot's map.
    fn watch(
        &mut self,
        _tick: u64,
        _world: &World,
        _poses: &[PeerPose],
        _events: &TickEvents,
        _maps: &mut dyn FnMut(u32) -> Option<MapSketch>,
    ) {
    }
    /// A fault and what was decided about it (a restart, a kill), as it is recorded.
    fn fault(&mut self, _record: &FaultRecord) {}
}

impl Observer for () {}

/// An observer that may be there: `None` watches nothing.
impl<O: Observer> Observer for Option<O> {
    fn hold(
        &mut self,
        tick: u64,
        world: &World,
        published: &[PeerPose],
        stop: &AtomicBool,
        maps: &mut dyn FnMut(u32) -> Option<MapSketch>,
    ) -> Result<bool, Interrupt> {
        match self {
            Some(o) => o.hold(tick, world, published, stop, maps),
            None => Ok(false),
        }
    }

    fn watch(
        &mut self,
        tick: u64,
        world: &World,
        poses: &[PeerPose],
        events: &TickEvents,
        maps: &mut dyn FnMut(u32) -> Option<MapSketch>,
    ) {
        if let Some(o) = self {
            o.watch(tick, world, poses, events, maps);
        }
    }

    fn fault(&mut self, record: &FaultRecord) {
        if let Some(o) = self {
            o.fault(record);
        }
    }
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
    run_observed(world, faults, steps, stop, agents, sink, &mut ())
}

/// [`run`], watched by `observer`.
pub fn run_observed(
    world: &mut World,
    faults: &mut FaultState,
    steps: u64,
    stop: &AtomicBool,
    agents: &mut impl Agents,
    sink: &mut impl TickSink,
    observer: &mut dyn Observer,
) -> Result<Ended, LockstepError> {
    let mut sink = Watched { sink, observer };
    let sink = &mut sink;
    if faults.needs_supervisor() && agents.faults().is_none() {
        return Err(LockstepError::Unsupported(
            "this engine cannot kill, stop or restart agents, and the fault plan needs it \
             (planned kills or hangs, the world killed, or lost agents restarted)"
                .into(),
        ));
    }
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
        match sink
            .observer
            .hold(tick, world, &clock.published, stop, &mut |r| {
                agents.sketch_map(r)
            }) {
            Ok(true) => agents.resume_clock(tick),
            Ok(false) => {}
            Err(e) => {
                stopped(e)?;
                break;
            }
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
                if let Err(Interrupt::Failed(e)) = hands(agents).and_then(|f| f.kill(ticks, robot))
                {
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
    lost: Vec<LostAgent>,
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
        sink: &mut Watched<'_, impl TickSink>,
    ) -> Result<(), Step> {
        self.crash_deaths.clear();
        agents.begin_tick(tick, world)?;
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
        agents.after_step(tick, world, &self.commands)?;
        if !self.crash_deaths.is_empty() {
            self.crash_deaths.append(&mut events.deaths);
            std::mem::swap(&mut events.deaths, &mut self.crash_deaths);
        }
        sink.record_tick(tick, &self.commands, &self.poses, &events)?;
        sink.observer
            .watch(tick, world, &self.poses, &events, &mut |r| {
                agents.sketch_map(r)
            });
        std::mem::swap(&mut self.published, &mut self.poses);
        Ok(())
    }
}

/// The run's sink with its observer: every fault recorded is also shown to the observer.
struct Watched<'a, S> {
    sink: &'a mut S,
    observer: &'a mut dyn Observer,
}

impl<S: TickSink> TickSink for Watched<'_, S> {
    fn record_tick(
        &mut self,
        tick: u64,
        commands: &[Option<Command>],
        poses: &[PeerPose],
        events: &TickEvents,
    ) -> Result<(), Interrupt> {
        self.sink.record_tick(tick, commands, poses, events)
    }

    fn record_fault(&mut self, record: FaultRecord) -> Result<(), Interrupt> {
        self.observer.fault(&record);
        self.sink.record_fault(record)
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
            hands(agents)?.kill_world(tick)?;
            Err(Step::WorldKilled)
        }
        Err(e) => Err(e.into()),
    }
}

/// The engine's fault hands; `run` refused an engine without them before tick 0 when the plan
/// needs them, so this fails only on a fault state that asked for more than it said it would.
fn hands(agents: &mut impl Agents) -> Result<&mut dyn AgentFaults, Interrupt> {
    agents.faults().ok_or_else(|| {
        Interrupt::Failed("the engine has no hands on its agents for a fault".into())
    })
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
                let detection_ms = hands(agents)?.kill(tick, robot)?;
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
            FaultAction::StopAgent { robot } => hands(agents)?.stop(tick, robot)?,
            FaultAction::ResumeAgent { robot } => hands(agents)?.resume(tick, robot)?,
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
                if !hands(agents)?.restart(tick, robot, restart, &mut due.records[record])? {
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

#[cfg(test)]
mod tests {
    //! The lockstep alone, with scripted agents: no brain, no process, no transport.
    use super::*;
    use proto::events::Fate;
    use proto::faults::{FaultOutcome, FaultPlan, KillAt, RestartPolicy};
    use proto::Scenario;

    /// Agents that always drive straight on, log what the lockstep asks of them, lose the robots
    /// they are told to lose, and refuse restarts when told to.
    #[derive(Default)]
    struct Scripted {
        calls: Vec<String>,
        lose_at: Vec<(u64, u32)>,
        restarts_join: bool,
        stop_at: Option<(u64, std::sync::Arc<AtomicBool>)>,
        /// An engine without fault hands (as the socket peer).
        no_hands: bool,
    }

    impl AgentFaults for Scripted {
        fn kill(&mut self, tick: u64, robot: u32) -> Result<Option<f64>, Interrupt> {
            self.calls.push(format!("kill {robot}@{tick}"));
            Ok(Some(1.5))
        }
        fn stop(&mut self, tick: u64, robot: u32) -> Result<(), Interrupt> {
            self.calls.push(format!("stop {robot}@{tick}"));
            Ok(())
        }
        fn resume(&mut self, tick: u64, robot: u32) -> Result<(), Interrupt> {
            self.calls.push(format!("resume {robot}@{tick}"));
            Ok(())
        }
        fn restart(
            &mut self,
            tick: u64,
            robot: u32,
            restart: u32,
            _record: &mut FaultRecord,
        ) -> Result<bool, Interrupt> {
            self.calls.push(format!("restart {robot}#{restart}@{tick}"));
            Ok(self.restarts_join)
        }
        fn kill_world(&mut self, tick: u64) -> Result<(), Interrupt> {
            self.calls.push(format!("kill world@{tick}"));
            Ok(())
        }
    }

    impl Agents for Scripted {
        fn faults(&mut self) -> Option<&mut dyn AgentFaults> {
            if self.no_hands {
                None
            } else {
                Some(self)
            }
        }
        fn exchange(
            &mut self,
            tick: u64,
            world: &World,
            expected: &mut [bool],
            _published: &[PeerPose],
            commands: &mut [Option<Command>],
            poses: &mut [PeerPose],
            lost: &mut Vec<LostAgent>,
        ) -> Result<(), Interrupt> {
            if let Some((at, stop)) = &self.stop_at {
                if *at == tick {
                    stop.store(true, Ordering::SeqCst);
                    return Err(Interrupt::Stopped);
                }
            }
            for (i, e) in expected.iter_mut().enumerate() {
                commands[i] = None;
                poses[i] = PeerPose::default();
                if !*e {
                    continue;
                }
                if self.lose_at.contains(&(tick, i as u32)) {
                    *e = false;
                    lost.push(LostAgent {
                        robot: i as u32,
                        stalled: false,
                        detection_ms: 2.0,
                    });
                    continue;
                }
                let body = &world.bodies()[i];
                commands[i] = Some(Command {
                    tick,
                    robot_id: i as u32,
                    heading: body.heading,
                    speed: 0.0,
                    ..Command::default()
                });
                poses[i].robot_id = i as u32;
                poses[i].tick = tick;
            }
            Ok(())
        }
        fn end(&mut self, ticks: u64, _world: &World) -> Result<(), Interrupt> {
            self.calls.push(format!("end after {ticks}"));
            Ok(())
        }
    }

    /// Keeps every record.
    #[derive(Default)]
    struct Records {
        ticks: Vec<(u64, usize, TickEvents)>,
        faults: Vec<FaultRecord>,
    }

    impl TickSink for Records {
        fn record_tick(
            &mut self,
            tick: u64,
            commands: &[Option<Command>],
            _poses: &[PeerPose],
            events: &TickEvents,
        ) -> Result<(), Interrupt> {
            let given = commands.iter().filter(|c| c.is_some()).count();
            self.ticks.push((tick, given, events.clone()));
            Ok(())
        }
        fn record_fault(&mut self, record: FaultRecord) -> Result<(), Interrupt> {
            self.faults.push(record);
            Ok(())
        }
    }

    fn scenario(robots: usize, steps: u64, plan: FaultPlan) -> Scenario {
        let mut s = Scenario::paper();
        s.set_robot_count(robots);
        s.steps = steps;
        s.faults = plan;
        s
    }

    fn run_scripted(
        s: &Scenario,
        agents: &mut Scripted,
        stop: &AtomicBool,
    ) -> (Result<Ended, LockstepError>, Records, World) {
        let mut world = World::new(s).unwrap();
        let mut faults = FaultState::new(&s.faults, s.seed, s.trial, s.robot_count(), s.steps, 0);
        let mut records = Records::default();
        let ended = run(&mut world, &mut faults, s.steps, stop, agents, &mut records);
        (ended, records, world)
    }

    #[test]
    fn every_tick_is_exchanged_stepped_and_recorded_in_order() {
        let s = scenario(4, 30, FaultPlan::default());
        let mut agents = Scripted::default();
        let (ended, records, world) = run_scripted(&s, &mut agents, &AtomicBool::new(false));
        assert_eq!(
            ended.unwrap(),
            Ended {
                ticks: 30,
                complete: true
            }
        );
        assert_eq!(records.ticks.len(), 30);
        assert!(records
            .ticks
            .iter()
            .enumerate()
            .all(|(i, (t, given, _))| *t == i as u64 && *given == 4));
        assert_eq!(world.tick(), 30);
        assert_eq!(agents.calls, ["end after 30"]);
    }

    #[test]
    fn an_engine_without_fault_hands_is_refused_before_tick_0_when_the_plan_needs_them() {
        let plan = FaultPlan {
            kill: vec![KillAt { robot: 1, tick: 5 }],
            ..FaultPlan::default()
        };
        let s = scenario(3, 10, plan);
        let mut agents = Scripted {
            no_hands: true,
            ..Scripted::default()
        };
        let (ended, records, _) = run_scripted(&s, &mut agents, &AtomicBool::new(false));
        let err = ended.unwrap_err();
        assert!(matches!(err, LockstepError::Unsupported(_)), "{err}");
        assert!(err.to_string().contains("cannot kill"), "{err}");
        // Nothing ran: no exchange, no record.
        assert!(agents.calls.is_empty(), "{:?}", agents.calls);
        assert!(records.ticks.is_empty());
        // Without faults, the same engine runs.
        let s = scenario(3, 10, FaultPlan::default());
        let (ended, records, _) = run_scripted(&s, &mut agents, &AtomicBool::new(false));
        assert!(ended.unwrap().complete);
        assert_eq!(records.ticks.len(), 10);
    }

    #[test]
    fn a_planned_kill_is_carried_out_and_its_robot_no_longer_expected() {
        let plan = FaultPlan {
            kill: vec![KillAt { robot: 2, tick: 10 }],
            ..FaultPlan::default()
        };
        let s = scenario(4, 20, plan);
        let mut agents = Scripted::default();
        let (ended, records, world) = run_scripted(&s, &mut agents, &AtomicBool::new(false));
        assert!(ended.unwrap().complete);
        assert_eq!(agents.calls[0], "kill 2@10");
        // Its body crashed at the tick of the kill, first among the tick's deaths.
        assert_eq!(world.bodies()[2].fate, Fate::Crashed);
        let (_, given, events) = &records.ticks[10];
        assert_eq!(*given, 3);
        assert_eq!(events.deaths[0].robot, 2);
        assert_eq!(records.ticks[9].1, 4);
        // The kill's record carries the detection time the agents measured.
        let kill = &records.faults[0];
        assert_eq!(kill.robot, Some(2));
        assert_eq!(kill.wall.as_ref().and_then(|w| w.detection_ms), Some(1.5));
    }

    #[test]
    fn a_lost_agent_is_decided_by_the_fault_state_and_a_failed_restart_crashes_its_body() {
        let plan = FaultPlan {
            restart: RestartPolicy::OnFailure,
            backoff_ticks: 5,
            ..FaultPlan::default()
        };
        let s = scenario(3, 30, plan);
        let mut agents = Scripted {
            lose_at: vec![(4, 1)],
            restarts_join: false,
            ..Scripted::default()
        };
        let (ended, records, world) = run_scripted(&s, &mut agents, &AtomicBool::new(false));
        assert!(ended.unwrap().complete);
        // LostAgent at 4: down for the back-off, then a restart that never joins: the body crashes.
        assert_eq!(records.ticks[4].1, 2);
        assert_eq!(agents.calls[0], "restart 1#1@9");
        assert_eq!(world.bodies()[1].fate, Fate::Crashed);
        assert_eq!(world.bodies()[1].died_at, Some(9));
        let lost = &records.faults[0];
        assert_eq!(lost.outcome, FaultOutcome::Down);
        assert_eq!(lost.wall.as_ref().and_then(|w| w.detection_ms), Some(2.0));
        assert!(records
            .faults
            .iter()
            .any(|r| r.outcome == FaultOutcome::RestartFailed));
    }

    #[test]
    fn a_killed_world_fails_the_trial_after_recording_the_tick_s_faults() {
        let plan = FaultPlan {
            kill_world: Some(7),
            ..FaultPlan::default()
        };
        let s = scenario(2, 20, plan);
        let mut agents = Scripted::default();
        let (ended, records, _) = run_scripted(&s, &mut agents, &AtomicBool::new(false));
        assert!(matches!(ended, Err(LockstepError::WorldKilled { tick: 7 })));
        assert_eq!(records.ticks.len(), 7);
        assert_eq!(agents.calls, ["kill world@7"]);
        assert_eq!(records.faults.len(), 1);
    }

    #[test]
    fn a_stop_ends_the_run_incomplete_and_the_agents_are_told() {
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let s = scenario(2, 50, FaultPlan::default());
        let mut agents = Scripted {
            stop_at: Some((12, stop.clone())),
            ..Scripted::default()
        };
        let (ended, records, _) = run_scripted(&s, &mut agents, &stop);
        assert_eq!(
            ended.unwrap(),
            Ended {
                ticks: 12,
                complete: false
            }
        );
        assert_eq!(records.ticks.len(), 12);
        assert_eq!(agents.calls, ["end after 12"]);
    }
}
