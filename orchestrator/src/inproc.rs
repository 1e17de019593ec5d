//! The in-process engine: the world and every brain in one process, brains stepped in parallel
//! (rayon) with results gathered in robot-id order, so nothing depends on the thread count.
//!
//! Faults follow the very state machine the world-server drives (`proto::faults::FaultState`): a
//! killed or stopped robot's brain is not stepped, a crashed body crashes at the same tick, and a
//! restart replaces the brain by the robot's last checkpoint, encoded and decoded exactly as the
//! agents write and read theirs; so both engines give the same result on a faulty run too.

use crate::recorder::Recorder;
use crate::trial::{TrialError, TrialOptions, TrialOutput};
use proto::events::Death;
use proto::faults::{checkpoint_after, AgentStatus, CheckpointRecord, FaultAction, FaultState};
use proto::{Command, PeerPose, Perception, Scenario};
use rayon::prelude::*;
use robot_agent::{checkpoint, Brain, BrainConfig};
use std::sync::atomic::Ordering;
use std::time::Instant;
use world_server::World;

/// Runs one trial of `scenario` in this process.
pub fn run(scenario: &Scenario, options: &TrialOptions) -> Result<TrialOutput, TrialError> {
    run_attempt(scenario, options, 0)
}

/// Runs attempt `attempt` of one trial of `scenario` in this process.
pub fn run_attempt(
    scenario: &Scenario,
    options: &TrialOptions,
    attempt: u32,
) -> Result<TrialOutput, TrialError> {
    let started = Instant::now();
    let mut world = World::new(scenario)?;
    let n = world.robot_count();
    let goal_types = world.goal_types();
    let new_brain = |id: u32| {
        Brain::new(
            id,
            BrainConfig::for_robot(scenario, id),
            scenario.seed,
            scenario.trial,
        )
    };
    let mut brains: Vec<Brain> = (0..n as u32).map(new_brain).collect();
    let mut perceptions: Vec<Perception> = (0..n as u32)
        .map(|id| Perception::empty(id, goal_types))
        .collect();
    let mut published: Vec<PeerPose> = vec![PeerPose::default(); n];
    let mut next_poses: Vec<PeerPose> = vec![PeerPose::default(); n];
    let mut commands: Vec<Option<Command>> = vec![None; n];
    let mut recorder = Recorder::new(scenario, options.trajectory_every);
    let mut faults = FaultState::new(
        &scenario.faults,
        scenario.seed,
        scenario.trial,
        n,
        scenario.steps,
        attempt,
    );
    // Every robot's last checkpoint, as the agents would have written it.
    let checkpoint_every = scenario
        .faults
        .checkpoints()
        .then_some(scenario.faults.checkpoint_every);
    let mut saved: Vec<Option<Vec<u8>>> = vec![None; n];
    let mut crash_deaths: Vec<Death> = Vec::new();

    let mut complete = true;
    for tick in 0..scenario.steps {
        if options.stop.load(Ordering::Relaxed) {
            complete = false;
            break;
        }
        crash_deaths.clear();
        if faults.due(tick) {
            let mut due = faults.begin_tick(tick, |r| world.bodies()[r as usize].is_alive());
            for action in due.actions.clone() {
                match action {
                    // A killed or stopped brain is simply not stepped.
                    FaultAction::KillAgent { .. }
                    | FaultAction::StopAgent { .. }
                    | FaultAction::ResumeAgent { .. } => {}
                    FaultAction::CrashBody { robot } => {
                        if let Some(death) = world.crash(robot) {
                            crash_deaths.push(death);
                        }
                    }
                    FaultAction::RestartAgent { robot, record, .. } => {
                        let r = robot as usize;
                        brains[r] = match saved[r].as_deref().map(|b| checkpoint::decode(b, robot))
                        {
                            Some(Ok((header, brain))) => {
                                due.records[record].checkpoint = Some(CheckpointRecord {
                                    tick: header.tick,
                                    place_cells: header.place_cells,
                                    transition_cells: header.transition_cells,
                                });
                                brain
                            }
                            Some(Err(e)) => {
                                // Cannot happen in memory; handled as the agent would.
                                due.records[record].checkpoint_error = Some(e.to_string());
                                new_brain(robot)
                            }
                            None => new_brain(robot),
                        };
                    }
                    FaultAction::KillWorld => {
                        for record in due.records {
                            recorder.record_fault(record);
                        }
                        return Err(TrialError::WorldKilled { tick, agents: None });
                    }
                }
            }
            for record in due.records {
                recorder.record_fault(record);
            }
        }
        let world_ref = &world;
        let peers = &published;
        let faults_ref = &faults;
        perceptions
            .par_iter_mut()
            .zip(brains.par_iter_mut())
            .zip(next_poses.par_iter_mut().zip(commands.par_iter_mut()))
            .zip(saved.par_iter_mut())
            .with_min_len(8)
            .enumerate()
            .for_each(|(id, (((perception, brain), (pose, command)), saved))| {
                let alive_before = world_ref.bodies()[id].is_alive();
                if !alive_before || !faults_ref.expects(id) {
                    *command = None;
                    *pose = PeerPose::default();
                    return;
                }
                world_ref.perceive(id as u32, perception);
                let out = brain.step(perception, peers);
                *command = Some(out.command);
                *pose = out.pose;
                if let Some(label) =
                    checkpoint_every.and_then(|every| checkpoint_after(tick, every))
                {
                    *saved = Some(checkpoint::encode(brain, label));
                }
            });
        let mut events = world.step(&commands);
        if !crash_deaths.is_empty() {
            crash_deaths.append(&mut events.deaths);
            std::mem::swap(&mut events.deaths, &mut crash_deaths);
        }
        recorder.record_tick(tick, &commands, &next_poses, &events);
        std::mem::swap(&mut published, &mut next_poses);
        if let Some(progress) = &options.progress {
            progress(tick + 1);
        }
    }
    if complete {
        for record in faults.finish() {
            recorder.record_fault(record);
        }
    }
    // Only agents still running at the end write their map (a killed one cannot).
    let maps = options.dump_maps.then(|| {
        brains
            .iter()
            .enumerate()
            .filter(|&(id, _)| faults.status(id) == AgentStatus::Running)
            .map(|(_, brain)| brain.dump())
            .collect()
    });
    let summary = recorder.summary("inproc", started.elapsed().as_secs_f64());
    Ok(TrialOutput {
        summary,
        modes: recorder.modes().to_vec(),
        maps,
        trajectories: recorder.trajectories().to_vec(),
        dropped: None,
        faults: recorder.faults().to_vec(),
        attempt,
    })
}
