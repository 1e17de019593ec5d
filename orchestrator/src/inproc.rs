//! The in-process engine: the world and every brain in one process, run by the one lockstep
//! (`world_server::lockstep`) with the brains as its agents. Each tick every robot perceives and
//! steps its brain in parallel, on the tick loop's thread and its helpers (`crate::team`, as many
//! threads in all as the current rayon pool has: `RAYON_NUM_THREADS`, or a sweep's share of the
//! cores); each robot's results go to its own slot, so nothing depends on the thread count.
//!
//! Faults follow the lockstep's decisions like the world process's: a killed or stopped robot's
//! brain is simply not stepped, and a restart replaces the brain by the robot's last checkpoint,
//! encoded and decoded exactly as the agents write and read theirs; so both engines give the same
//! result on a faulty run too.

use crate::recorder::{Recorder, Recording};
use crate::team::Team;
use crate::trial::{EngineKind, TrialError, TrialOptions, TrialOutput};
use proto::faults::{checkpoint_after, AgentStatus, CheckpointRecord, FaultRecord, FaultState};
use proto::{Command, PeerPose, Perception, Scenario};
use robot_agent::{checkpoint, maps, Brain};
use std::time::Instant;
use world_server::lockstep::{
    self, AgentFaults, Agents, Interrupt, LockstepError, LostAgent, MapSketch,
};
use world_server::World;

/// One robot's brain and what it reads and writes in a tick.
struct Robot {
    brain: Brain,
    perception: Perception,
    /// The robot's last checkpoint, as its agent would have written it.
    saved: Option<Vec<u8>>,
    /// This tick's command and published pose; `None` when the robot was not stepped.
    stepped: Option<(Command, PeerPose)>,
}

/// The brains of a trial, in this process.
struct Brains {
    robots: Vec<Robot>,
    team: Team,
    /// Every robot's brain at birth (a leader's with its map): what a restart without a
    /// checkpoint starts from.
    newborn: Vec<Brain>,
    /// The key of this trial's checkpoints (a fresh secret's, as a process run has).
    key: checkpoint::CheckpointKey,
    checkpoint_every: Option<u64>,
}

impl Brains {
    fn fresh(&self, robot: u32) -> Brain {
        self.newborn[robot as usize].clone()
    }
}

impl AgentFaults for Brains {
    // A killed or stopped brain is simply not stepped (the lockstep expects no command from it).
    fn kill(&mut self, _tick: u64, _robot: u32) -> Result<Option<f64>, Interrupt> {
        Ok(None)
    }

    fn stop(&mut self, _tick: u64, _robot: u32) -> Result<(), Interrupt> {
        Ok(())
    }

    fn resume(&mut self, _tick: u64, _robot: u32) -> Result<(), Interrupt> {
        Ok(())
    }

    fn restart(
        &mut self,
        _tick: u64,
        robot: u32,
        _restart: u32,
        record: &mut FaultRecord,
    ) -> Result<bool, Interrupt> {
        let r = robot as usize;
        self.robots[r].brain = match self.robots[r]
            .saved
            .as_deref()
            .map(|b| checkpoint::decode(b, robot, &self.key))
        {
            Some(Ok((header, brain))) => {
                record.checkpoint = Some(CheckpointRecord {
                    tick: header.tick,
                    place_cells: header.place_cells,
                    transition_cells: header.transition_cells,
                });
                brain
            }
            Some(Err(e)) => {
                // Cannot happen in memory; handled as the agent would.
                record.checkpoint_error = Some(e.to_string());
                self.fresh(robot)
            }
            None => self.fresh(robot),
        };
        Ok(true)
    }

    fn kill_world(&mut self, _tick: u64) -> Result<(), Interrupt> {
        Ok(())
    }
}

impl Agents for Brains {
    fn faults(&mut self) -> Option<&mut dyn AgentFaults> {
        Some(self)
    }

    fn exchange(
        &mut self,
        tick: u64,
        world: &World,
        expected: &mut [bool],
        published: &[PeerPose],
        commands: &mut [Option<Command>],
        poses: &mut [PeerPose],
        _lost: &mut Vec<LostAgent>,
    ) -> Result<(), Interrupt> {
        let checkpoint_label = self
            .checkpoint_every
            .and_then(|every| checkpoint_after(tick, every));
        let expected = &*expected;
        let key = &self.key;
        self.team.for_each_mut(&mut self.robots, |id, robot| {
            if !expected[id] {
                robot.stepped = None;
                return;
            }
            world.perceive(id as u32, &mut robot.perception);
            let out = robot.brain.step(&robot.perception, published);
            robot.stepped = Some((out.command, out.pose));
            if let Some(label) = checkpoint_label {
                robot.saved = Some(checkpoint::encode(&robot.brain, label, key));
            }
        });
        for ((robot, command), pose) in self.robots.iter().zip(commands).zip(poses) {
            *command = robot.stepped.map(|(command, _)| command);
            *pose = robot
                .stepped
                .map_or_else(PeerPose::default, |(_, pose)| pose);
        }
        Ok(())
    }

    fn end(&mut self, _ticks: u64, _world: &World) -> Result<(), Interrupt> {
        Ok(())
    }

    fn sketch_map(&mut self, robot: u32) -> Option<MapSketch> {
        let brain = &self.robots.get(robot as usize)?.brain;
        Some(crate::live::sketch(&brain.dump(), brain.current_place()))
    }
}

/// The in-process engine: the world and every brain in this process.
pub struct InprocEngine;

impl crate::trial::Engine for InprocEngine {
    fn kind(&self) -> EngineKind {
        EngineKind::Inproc
    }

    fn refusal(&self, scenario: &Scenario, _options: &TrialOptions) -> Option<String> {
        if scenario.clock.mode == proto::ClockMode::Realtime {
            return Some(
                "the real-time clock (`clock.mode = \"realtime\"`) needs the process engine \
                 (--engine process)"
                    .into(),
            );
        }
        if !scenario.bridge.robots.is_empty() {
            return Some(
                "bridged robots (`bridge.robots`) need the process engine (--engine process)"
                    .into(),
            );
        }
        None
    }

    fn run_attempt(
        &self,
        scenario: &Scenario,
        options: &TrialOptions,
        attempt: u32,
    ) -> Result<TrialOutput, TrialError> {
        run_attempt(scenario, options, attempt)
    }
}

/// Runs attempt `attempt` of one trial of `scenario` in this process, on this thread and the
/// team's helpers.
fn run_attempt(
    scenario: &Scenario,
    options: &TrialOptions,
    attempt: u32,
) -> Result<TrialOutput, TrialError> {
    let started = Instant::now();
    let mut world = World::new(scenario)?;
    let n = world.robot_count();
    let goal_types = world.goal_types();
    let mut faults = FaultState::new(
        &scenario.faults,
        scenario.seed,
        scenario.trial,
        n,
        scenario.steps,
        attempt,
    );
    let newborn = (0..n as u32)
        .map(|id| maps::brain_for_robot(scenario, id))
        .collect::<Result<Vec<Brain>, _>>()?;
    let team = Team::new(rayon::current_num_threads())
        .map_err(|e| TrialError::Engine(format!("cannot start the tick's helper threads: {e}")))?;
    let mut brains = Brains {
        robots: newborn
            .iter()
            .enumerate()
            .map(|(id, brain)| Robot {
                brain: brain.clone(),
                perception: Perception::empty(id as u32, goal_types),
                saved: None,
                stepped: None,
            })
            .collect(),
        team,
        newborn,
        checkpoint_every: scenario
            .faults
            .checkpoints()
            .then_some(scenario.faults.checkpoint_every),
        key: checkpoint::CheckpointKey::from_secret(link::secret::fresh_secret()),
    };
    let mut recording = Recording {
        recorder: Recorder::new(scenario, options.trajectory_every),
        progress: options.progress.as_ref(),
    };
    let mut watching = crate::live::watching(options.view.as_ref(), scenario, EngineKind::Inproc)?;
    match lockstep::run_observed(
        &mut world,
        &mut faults,
        scenario.steps,
        &options.stop,
        &mut brains,
        &mut recording,
        &mut watching,
    ) {
        Ok(_) => {}
        Err(LockstepError::WorldKilled { tick }) => {
            return Err(TrialError::WorldKilled {
                tick,
                agents: None,
                gathered: Some(Box::new(recording.recorder.into_output(
                    EngineKind::Inproc,
                    started,
                    None,
                    None,
                    attempt,
                ))),
            })
        }
        Err(LockstepError::Unsupported(why)) => return Err(TrialError::Unsupported(why)),
        Err(LockstepError::Failed(e)) => return Err(TrialError::Engine(e.to_string())),
    }
    let recorder = recording.recorder;
    // Only agents still running at the end write their map (a killed one cannot); a dead
    // robot's brain has not stepped since its death, as its agent stopped then.
    let running = || {
        brains
            .robots
            .iter()
            .enumerate()
            .filter(|&(id, _)| faults.status(id) == AgentStatus::Running)
            .map(|(_, robot)| &robot.brain)
    };
    if let Some(dir) = &options.save_maps {
        for brain in running() {
            maps::write(dir, brain)?;
        }
    }
    let maps = options
        .dump_maps
        .then(|| running().map(|brain| brain.dump()).collect());
    Ok(recorder.into_output(EngineKind::Inproc, started, maps, None, attempt))
}
