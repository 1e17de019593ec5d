//! The recorder: what a trial measures, fed tick by tick by either engine from the same data
//! (the commands' modes, the world's events, the robots' published poses), so that both engines
//! write the same summary.

use crate::trial::{EngineKind, Progress, TrialOutput};
use cogswarm_analysis::run_dir::{
    mean_and_median, FaultCounts, ModeCounts, RobotDetail, Summary, Timing, TrajectoryPoint,
    SUMMARY_SCHEMA,
};
use proto::faults::{FaultKind, FaultOutcome, FaultRecord};
use proto::{Command, Mode, PeerPose, RobotKind, Scenario};
use world_server::lockstep::{Interrupt, TickSink};
use world_server::{Fate, TickEvents};

/// Per-robot and per-tick measurements of one trial.
#[derive(Clone, Debug)]
pub struct Recorder {
    scenario: String,
    seed: u64,
    trial: u64,
    steps: u64,
    imitation: bool,
    goal_types: u32,
    kinds: Vec<RobotKind>,
    fates: Vec<(Fate, Option<u64>)>,
    discovered_at: Vec<Vec<Option<u64>>>,
    imitation_ticks: Vec<u64>,
    /// By robot: robot-ticks others spent imitating it.
    imitated_ticks: Vec<u64>,
    /// Moves the world refused (a wall or a body in the way), per robot.
    collisions: Vec<u64>,
    /// Ticks obstacle avoidance turned the heading away, per robot.
    avoidance_turns: Vec<u64>,
    place_cells: Vec<u32>,
    transition_cells: Vec<u32>,
    modes: Vec<ModeCounts>,
    starved: u32,
    crashed: u32,
    ticks_done: u64,
    /// Keep every live robot's pose every this many ticks (0: none).
    trajectory_every: u64,
    trajectories: Vec<TrajectoryPoint>,
    faults: Vec<FaultRecord>,
    restarts: Vec<u32>,
    /// Restart records waiting for the robot's first pose back: (record index, robot, tick).
    awaiting_pose: Vec<(usize, usize, u64)>,
    /// When the first and the latest tick were recorded (the summary's steady pace).
    first_tick_at: Option<std::time::Instant>,
    last_tick_at: Option<std::time::Instant>,
    /// Ticks recorded in this process (a world resumed from a checkpoint skips some).
    ticks_recorded: u64,
}

impl Recorder {
    /// A recorder for `scenario`; with `trajectory_every > 0` it also keeps every live robot's
    /// published pose every that many ticks.
    pub fn new(scenario: &Scenario, trajectory_every: u64) -> Recorder {
        let n = scenario.robot_count();
        let k = scenario.goal_types() as usize;
        Recorder {
            scenario: scenario.name.clone(),
            seed: scenario.seed,
            trial: scenario.trial,
            steps: scenario.steps,
            imitation: scenario.imitation.enabled,
            goal_types: scenario.goal_types(),
            kinds: scenario.robot_kinds(),
            fates: vec![(Fate::Alive, None); n],
            discovered_at: vec![vec![None; k]; n],
            imitation_ticks: vec![0; n],
            imitated_ticks: vec![0; n],
            collisions: vec![0; n],
            avoidance_turns: vec![0; n],
            place_cells: vec![0; n],
            transition_cells: vec![0; n],
            // Reserved for at most 2^16 ticks: it grows as the run goes.
            modes: Vec::with_capacity(scenario.steps.min(1 << 16) as usize),
            starved: 0,
            crashed: 0,
            ticks_done: 0,
            trajectory_every,
            trajectories: Vec::new(),
            faults: Vec::new(),
            restarts: vec![0; n],
            awaiting_pose: Vec::new(),
            first_tick_at: None,
            last_tick_at: None,
            ticks_recorded: 0,
        }
    }

    /// Records a fault, before the tick it happened at is recorded.
    pub fn record_fault(&mut self, record: FaultRecord) {
        if record.kind == FaultKind::Restart && record.outcome == FaultOutcome::Restarted {
            if let Some(robot) = record.robot.map(|r| r as usize) {
                if robot < self.restarts.len() {
                    self.restarts[robot] += 1;
                    self.awaiting_pose
                        .push((self.faults.len(), robot, record.tick));
                }
            }
        }
        self.faults.push(record);
    }

    /// Every fault recorded, in order.
    pub fn faults(&self) -> &[FaultRecord] {
        &self.faults
    }

    /// Records tick `tick`: the commands the live robots sent (indexed by id), the poses they
    /// published, and the events the world emitted while applying them.
    pub fn record_tick(
        &mut self,
        tick: u64,
        commands: &[Option<Command>],
        poses: &[PeerPose],
        events: &TickEvents,
    ) {
        let now = std::time::Instant::now();
        self.first_tick_at.get_or_insert(now);
        self.last_tick_at = Some(now);
        self.ticks_recorded += 1;
        let mut counts = ModeCounts {
            tick,
            ..ModeCounts::default()
        };
        for (id, command) in commands.iter().enumerate() {
            let Some(command) = command else { continue };
            if self.fates[id].0 != Fate::Alive {
                continue;
            }
            self.avoidance_turns[id] += u64::from(command.avoiding != 0);
            match Mode::from_byte(command.mode) {
                Some(Mode::Exploring) | None => counts.exploring += 1,
                Some(Mode::Planning) => counts.planning += 1,
                Some(Mode::Imitating) => {
                    counts.imitating += 1;
                    self.imitation_ticks[id] += 1;
                }
            }
        }
        let keep_trajectory =
            self.trajectory_every > 0 && tick.is_multiple_of(self.trajectory_every);
        for pose in poses {
            let id = pose.robot_id as usize;
            if pose.tick == tick && pose.alive != 0 && id < self.place_cells.len() {
                self.place_cells[id] = pose.place_cells;
                self.transition_cells[id] = pose.transition_cells;
                if Mode::from_byte(pose.mode) == Some(Mode::Imitating) {
                    if let Some(n) = usize::try_from(pose.imitation_target)
                        .ok()
                        .and_then(|target| self.imitated_ticks.get_mut(target))
                    {
                        *n += 1;
                    }
                }
                if keep_trajectory {
                    self.trajectories.push(TrajectoryPoint {
                        tick,
                        id: pose.robot_id,
                        x: pose.x,
                        y: pose.y,
                        heading: pose.heading,
                        mode: pose.mode,
                        discovered: pose.discovered,
                    });
                }
            }
        }
        if !self.awaiting_pose.is_empty() {
            let faults = &mut self.faults;
            self.awaiting_pose.retain(|&(record, robot, at)| {
                if at != tick {
                    return at > tick;
                }
                if let Some(pose) = poses.get(robot).filter(|p| p.tick == tick && p.alive != 0) {
                    faults[record].place_cells_after = Some(pose.place_cells);
                }
                false
            });
        }
        for d in &events.discoveries {
            let slot = &mut self.discovered_at[d.robot as usize][d.goal_type as usize - 1];
            slot.get_or_insert(d.tick);
        }
        for &robot in &events.collisions {
            if let Some(c) = self.collisions.get_mut(robot as usize) {
                *c += 1;
            }
        }
        for death in &events.deaths {
            self.record_death(death.robot, death.fate, death.tick);
        }
        counts.starved = self.starved;
        counts.crashed = self.crashed;
        self.modes.push(counts);
        self.ticks_done = tick + 1;
    }

    fn record_death(&mut self, robot: u32, fate: Fate, tick: u64) {
        let slot = &mut self.fates[robot as usize];
        if slot.0 == Fate::Alive {
            *slot = (fate, Some(tick));
            match fate {
                Fate::Starved => self.starved += 1,
                Fate::Crashed => self.crashed += 1,
                Fate::Alive => {}
            }
        }
    }

    fn fault_counts(&self) -> FaultCounts {
        let mut c = FaultCounts::default();
        for f in &self.faults {
            let hit = f.outcome != FaultOutcome::Skipped;
            match f.kind {
                FaultKind::Kill if hit => c.kills += 1,
                FaultKind::Hang => {
                    if hit {
                        c.hangs += 1;
                    }
                    if f.detected_at.is_some() {
                        c.hangs_detected += 1;
                    }
                }
                FaultKind::Stall => {
                    c.hangs_detected += 1;
                    c.unplanned_losses += 1;
                }
                FaultKind::Crash => {
                    c.crashes_detected += 1;
                    c.unplanned_losses += 1;
                }
                FaultKind::Restart if f.outcome == FaultOutcome::Restarted => c.restarts += 1,
                _ => {}
            }
        }
        c
    }

    /// Ticks recorded so far.
    pub fn ticks_done(&self) -> u64 {
        self.ticks_done
    }

    pub fn modes(&self) -> &[ModeCounts] {
        &self.modes
    }

    /// The poses kept so far (empty unless trajectories were asked for).
    pub fn trajectories(&self) -> &[TrajectoryPoint] {
        &self.trajectories
    }

    /// Everything a trial produced, gathered here: the summary (timed from `started`), the modes,
    /// the trajectories and the faults, with the engine's own `maps` and `dropped` counts.
    pub fn into_output(
        self,
        engine: EngineKind,
        started: std::time::Instant,
        maps: Option<Vec<robot_agent::CognitiveMapDump>>,
        dropped: Option<proto::wire::DropCounts>,
        attempt: u32,
    ) -> TrialOutput {
        TrialOutput {
            summary: self.summary(engine.name(), started.elapsed().as_secs_f64()),
            modes: self.modes().to_vec(),
            maps,
            trajectories: self.trajectories().to_vec(),
            dropped,
            clock: None,
            bodies: Vec::new(),
            world_cpu: None,
            faults: self.faults().to_vec(),
            attempt,
        }
    }

    /// The wall-clock figures of a trial that took `wall_seconds`, ending now.
    fn timing(&self, wall_seconds: f64) -> Timing {
        let per_second = |ticks: f64, seconds: f64| {
            if seconds > 0.0 {
                ticks / seconds
            } else {
                0.0
            }
        };
        let (startup_seconds, steady_ticks_per_second) =
            match (self.first_tick_at, self.last_tick_at) {
                (Some(first), Some(last)) => (
                    (wall_seconds - first.elapsed().as_secs_f64()).max(0.0),
                    per_second(
                        self.ticks_recorded.saturating_sub(1) as f64,
                        (last - first).as_secs_f64(),
                    ),
                ),
                _ => (wall_seconds, 0.0),
            };
        Timing {
            wall_seconds,
            ticks_per_second: per_second(self.ticks_done as f64, wall_seconds),
            startup_seconds,
            steady_ticks_per_second,
        }
    }

    /// The summary of what was recorded; `complete` says whether the trial reached its end.
    pub fn summary(&self, engine: &str, wall_seconds: f64) -> Summary {
        let k = self.goal_types as usize;
        let robots_detail: Vec<RobotDetail> = (0..self.kinds.len())
            .map(|id| {
                let discovered = &self.discovered_at[id];
                let all_goals_at = if k > 0 && discovered.iter().all(Option::is_some) {
                    discovered.iter().flatten().max().copied()
                } else {
                    None
                };
                let (fate, died_at) = self.fates[id];
                RobotDetail {
                    id: id as u32,
                    kind: self.kinds[id].name().to_string(),
                    fate: match fate {
                        Fate::Alive => "survived",
                        Fate::Starved => "starved",
                        Fate::Crashed => "crashed",
                    }
                    .to_string(),
                    died_at,
                    discovered_at: discovered.clone(),
                    all_goals_at,
                    place_cells: self.place_cells[id],
                    transition_cells: self.transition_cells[id],
                    imitation_ticks: self.imitation_ticks[id],
                    imitated_ticks: self.imitated_ticks[id],
                    collisions: self.collisions[id],
                    avoidance_turns: self.avoidance_turns[id],
                    restarts: self.restarts[id],
                }
            })
            .collect();
        let robots = robots_detail.len();
        let survivors = robots_detail
            .iter()
            .filter(|r| r.fate == "survived")
            .count();
        let all_goals: Vec<u64> = robots_detail
            .iter()
            .filter_map(|r| r.all_goals_at)
            .collect();
        let (mean_all_goals_at, median_all_goals_at) = mean_and_median(&all_goals);
        Summary {
            schema: SUMMARY_SCHEMA.to_string(),
            scenario: self.scenario.clone(),
            engine: engine.to_string(),
            seed: self.seed,
            trial: self.trial,
            robots,
            steps: self.steps,
            imitation: self.imitation,
            goal_types: self.goal_types,
            complete: self.ticks_done >= self.steps,
            survivors,
            starved: self.starved as usize,
            crashed: self.crashed as usize,
            survival_rate: if robots == 0 {
                0.0
            } else {
                survivors as f64 / robots as f64
            },
            all_goals_discovered: all_goals.len(),
            mean_all_goals_at,
            median_all_goals_at,
            robots_detail,
            faults: self.fault_counts(),
            timing: self.timing(wall_seconds),
        }
    }
}

/// The recorder of a trial in this process, with its progress callback.
pub(crate) struct Recording<'a> {
    pub(crate) recorder: Recorder,
    pub(crate) progress: Option<&'a Progress>,
}

impl TickSink for Recording<'_> {
    fn record_tick(
        &mut self,
        tick: u64,
        commands: &[Option<Command>],
        poses: &[PeerPose],
        events: &TickEvents,
    ) -> Result<(), Interrupt> {
        self.recorder.record_tick(tick, commands, poses, events);
        if let Some(progress) = self.progress {
            progress(tick + 1);
        }
        Ok(())
    }

    fn record_fault(&mut self, record: FaultRecord) -> Result<(), Interrupt> {
        self.recorder.record_fault(record);
        Ok(())
    }
}
