//! The in-process engine: the world and every brain in one process, brains stepped in parallel
//! (rayon) with results gathered in robot-id order, so nothing depends on the thread count.

use crate::recorder::Recorder;
use crate::trial::{TrialError, TrialOptions, TrialOutput};
use proto::{Command, PeerPose, Perception, Scenario};
use rayon::prelude::*;
use robot_agent::{Brain, BrainConfig};
use std::sync::atomic::Ordering;
use std::time::Instant;
use world_server::World;

/// Runs one trial of `scenario` in this process.
pub fn run(scenario: &Scenario, options: &TrialOptions) -> Result<TrialOutput, TrialError> {
    let started = Instant::now();
    let mut world = World::new(scenario)?;
    let n = world.robot_count();
    let goal_types = world.goal_types();
    let mut brains: Vec<Brain> = (0..n as u32)
        .map(|id| {
            Brain::new(
                id,
                BrainConfig::for_robot(scenario, id),
                scenario.seed,
                scenario.trial,
            )
        })
        .collect();
    let mut perceptions: Vec<Perception> = (0..n as u32)
        .map(|id| Perception::empty(id, goal_types))
        .collect();
    let mut published: Vec<PeerPose> = vec![PeerPose::default(); n];
    let mut next_poses: Vec<PeerPose> = vec![PeerPose::default(); n];
    let mut commands: Vec<Option<Command>> = vec![None; n];
    let mut recorder = Recorder::new(scenario, options.trajectory_every);

    for tick in 0..scenario.steps {
        if options.stop.load(Ordering::Relaxed) {
            break;
        }
        let world_ref = &world;
        let peers = &published;
        perceptions
            .par_iter_mut()
            .zip(brains.par_iter_mut())
            .zip(next_poses.par_iter_mut().zip(commands.par_iter_mut()))
            .with_min_len(8)
            .enumerate()
            .for_each(|(id, ((perception, brain), (pose, command)))| {
                let alive_before = world_ref.bodies()[id].is_alive();
                if !alive_before {
                    *command = None;
                    *pose = PeerPose::default();
                    return;
                }
                world_ref.perceive(id as u32, perception);
                let out = brain.step(perception, peers);
                *command = Some(out.command);
                *pose = out.pose;
            });
        let events = world.step(&commands);
        recorder.record_tick(tick, &commands, &next_poses, &events);
        std::mem::swap(&mut published, &mut next_poses);
        if let Some(progress) = &options.progress {
            progress(tick + 1);
        }
    }
    let maps = options
        .dump_maps
        .then(|| brains.iter().map(Brain::dump).collect());
    let summary = recorder.summary("inproc", started.elapsed().as_secs_f64());
    Ok(TrialOutput {
        summary,
        modes: recorder.modes().to_vec(),
        maps,
        trajectories: recorder.trajectories().to_vec(),
        dropped: None,
    })
}
