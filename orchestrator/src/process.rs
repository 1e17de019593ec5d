//! The process engine: one world process and one agent process per robot, lockstep over
//! iceoryx2, both started from this very executable (`cogswarm world`, `cogswarm agent`), so a
//! `cogswarm` built, installed or copied alone runs it; this side spawns them, records what the world reports, supervises them
//! for the world's fault plan (kills, stops, resumes and restarts agents when the world asks, at
//! the tick it asks), stops and reaps them, and removes what the run left in shared memory.
//!
//! At start it removes what earlier runs left when their `cogswarm` died (see
//! [`transport::clean_stale_runs`]). A run's iceoryx2 root and scratch directory live in the
//! user's private directory of runs ([`transport::user_dir`], 0700, checked); the run's shared
//! memory is owner-only (0600) and carries the uid in its name.

use crate::children::{
    action_robot, log_file, private_dir, read_maps, scratch_base, spawn_role, wind_down, RunPlace,
    Supervision, EXIT_GRACE,
};
pub use crate::children::{executable, new_run_id, EXE_ENV};
use crate::plan_check::RequestCheck;
use crate::recorder::Recorder;
pub use crate::trial::ProcessError;
use crate::trial::{AgentExits, EngineKind, TrialError, TrialOptions, TrialOutput};
use link::run as transport;
use link::secret::{fresh_secret, secret_from_env, EXTERNAL_SECRET_ENV, SECRET_ENV};
use link::SupervisorLink;
use proto::faults::FaultAction;
use proto::wire::{DropCounts, FaultReply, WorldEvent};
use proto::Scenario;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// How long the recorder waits for the world to make its services.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(30);
/// How often exited agents are reaped during a run (an unreaped agent still looks alive).
const REAP_EVERY: Duration = Duration::from_millis(50);

/// Slack of the default progress watchdog over the longest silence of a sound run (a loaded
/// machine's scheduling).
const WATCHDOG_SLACK: Duration = Duration::from_secs(30);

/// The default progress watchdog of a run of `plan`: longer than the longest wait the world
/// may make between two events ([`proto::faults::FaultPlan::longest_silence`]: admission, a
/// supervisor's answer and a restarted agent's join, `hang_ticks_to_crash + 1` command
/// deadlines, the wait to be killed) by 30 s, so that it only fires on a world that stopped.
pub fn default_watchdog(plan: &proto::faults::FaultPlan) -> Duration {
    plan.longest_silence() + WATCHDOG_SLACK
}

/// The processes of one run, killed and reaped when dropped.
struct Swarm {
    world: Child,
    /// By robot id; `None` for an external agent (not started by cogswarm).
    agents: Vec<Option<Child>>,
}

impl Swarm {
    fn all(&mut self) -> impl Iterator<Item = &mut Child> {
        std::iter::once(&mut self.world).chain(self.agents.iter_mut().flatten())
    }

    /// Waits up to `grace` for every child to exit, then kills and reaps the rest.
    fn wind_down(&mut self, grace: Duration) {
        wind_down(&mut self.all().collect::<Vec<_>>(), grace);
    }

    /// The first agent (by robot id) that has exited, with its status.
    fn first_exited_agent(&mut self) -> Option<(usize, String)> {
        self.agents.iter_mut().enumerate().find_map(|(i, c)| {
            let status = c.as_mut()?.try_wait().ok()??;
            Some((i, status.to_string()))
        })
    }

    /// Whether the agent of `robot` (one cogswarm started) runs; with `grace`, an agent still
    /// running is given that long to exit first.
    fn agent_running(&mut self, robot: usize, grace: Duration) -> bool {
        let Some(child) = self.agents.get_mut(robot).and_then(Option::as_mut) else {
            return false;
        };
        let until = Instant::now() + grace;
        loop {
            if !matches!(child.try_wait(), Ok(None)) {
                return false;
            }
            if Instant::now() >= until {
                return true;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Reaps the agents that exited (so that iceoryx2 sees their nodes dead).
    fn reap_exited(&mut self) {
        for child in self.agents.iter_mut().flatten() {
            let _ = child.try_wait();
        }
    }

    /// After the world's death: gives the agents `grace` to notice and exit, then kills the rest.
    fn watch_agents_exit(&mut self, grace: Duration) -> AgentExits {
        let started = Instant::now();
        let mut running: Vec<usize> = (0..self.agents.len())
            .filter(|&i| {
                self.agents[i]
                    .as_mut()
                    .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
            })
            .collect();
        let mut exits = AgentExits {
            running: running.len(),
            ..AgentExits::default()
        };
        while !running.is_empty() && started.elapsed() < grace {
            running.retain(|&i| {
                let child = self.agents[i].as_mut().expect("a running agent");
                if matches!(child.try_wait(), Ok(None)) {
                    return true;
                }
                exits.exited_on_their_own += 1;
                exits.slowest_exit_ms = Some(started.elapsed().as_secs_f64() * 1e3);
                false
            });
            std::thread::sleep(Duration::from_millis(5));
        }
        for &i in &running {
            tracing::warn!(
                robot = i,
                "the agent did not exit after the world's death: killed"
            );
            if let Some(child) = self.agents[i].as_mut() {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        exits.killed = running.len();
        exits
    }
}

impl Drop for Swarm {
    fn drop(&mut self) {
        self.wind_down(Duration::ZERO);
    }
}

/// Removes what crashed runs left: their iceoryx2 resources and scratch directories.
fn clean_stale() {
    let cleaned = transport::clean_stale_runs();
    let Ok(base) = scratch_base() else { return };
    if let Ok(entries) = std::fs::read_dir(base) {
        for entry in entries.flatten() {
            let id = entry.file_name().to_string_lossy().into_owned();
            let dead = match transport::owner_alive(&entry.path()) {
                Some(alive) => !alive,
                None => transport::run_id_pid(&id)
                    .is_some_and(|pid| !Path::new(&format!("/proc/{pid}")).exists()),
            };
            if dead || cleaned.contains(&id) {
                tracing::info!(run_id = %id, "removing the scratch directory of a crashed run");
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
    }
}

/// The process engine: a world process and one agent process per robot, over iceoryx2.
pub struct ProcessEngine;

impl crate::trial::Engine for ProcessEngine {
    fn kind(&self) -> EngineKind {
        EngineKind::Process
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

/// Runs attempt `attempt` of one trial with a world process and one agent process per robot.
fn run_attempt(
    scenario: &Scenario,
    options: &TrialOptions,
    attempt: u32,
) -> Result<TrialOutput, TrialError> {
    let started = Instant::now();
    // A leader's missing or corrupt map is an error here, before any process starts.
    robot_agent::maps::check_scenario(scenario)?;
    clean_stale();
    let run_id = match &options.run_id {
        Some(id) => {
            transport::check_run_id(id).map_err(ProcessError::from)?;
            // A retry cannot reuse the first attempt's resources.
            if attempt > 0 {
                format!("{id}-a{attempt}")
            } else {
                id.clone()
            }
        }
        None => new_run_id(),
    };
    // The agents cogswarm starts get a fresh secret of their own; the user's secret (if any)
    // admits agents started by hand, for the robots left to them only.
    let secret = fresh_secret();
    let user_secret = secret_from_env(SECRET_ENV).map_err(ProcessError::from)?;
    transport::claim_run_root(&run_id).map_err(ProcessError::from)?;
    let scratch = scratch_base()?.join(&run_id);
    // From here on the run's resources go whatever ends the attempt, a panic included (the
    // swarm's own guard, `Swarm`'s drop, has reaped the children by then).
    let _cleanup = RunCleanup {
        run_id: run_id.clone(),
        scratch: scratch.clone(),
    };
    private_dir(&scratch, &run_id)
        .map_err(TrialError::from)
        .and_then(|()| {
            run_in(
                scenario,
                options,
                &run_id,
                (secret, user_secret),
                &scratch,
                started,
                attempt,
            )
        })
}

/// Removes a run's shared memory, root and scratch directory when dropped: at the end of an
/// attempt, however it ends (an error or a panic unwinding through it).
struct RunCleanup {
    run_id: String,
    scratch: PathBuf,
}

impl Drop for RunCleanup {
    fn drop(&mut self) {
        transport::remove_run_resources(&self.run_id);
        let _ = std::fs::remove_dir_all(&self.scratch);
    }
}

/// The world's command-line flags for the remote agents of a run.
fn remote_world_args(remote: &link::hub::RemoteHubOptions) -> Vec<String> {
    let mut args = Vec::new();
    for (i, k) in remote.robots.iter().enumerate() {
        let value = match remote.hosts.get(i).cloned().flatten() {
            Some(host) => format!("{k}@{host}"),
            None => k.to_string(),
        };
        args.extend(["--remote".to_string(), value]);
    }
    args.extend(remote.endpoints.child_flags("--listen"));
    args
}

/// Checks one of the world's fault requests against the plan; a request the plan could not have
/// produced is counted (`dropped.off_plan_requests`) and logged, and `true` says: refuse it.
fn refuse_off_plan(
    requests: &mut RequestCheck,
    dropped: &mut DropCounts,
    tick: u64,
    action: FaultAction,
    running: bool,
) -> bool {
    match requests.check(tick, action, running) {
        Ok(()) => false,
        Err(reason) => {
            tracing::error!(tick, ?action, %reason, "a fault request off the plan refused");
            dropped.off_plan_requests += 1;
            true
        }
    }
}

fn run_in(
    scenario: &Scenario,
    options: &TrialOptions,
    run_id: &str,
    (secret, user_secret): (u64, Option<u64>),
    scratch: &Path,
    started: Instant,
    attempt: u32,
) -> Result<TrialOutput, TrialError> {
    let n = scenario.robot_count();
    let logs = options
        .log_dir
        .clone()
        .unwrap_or_else(|| scratch.join("logs"));
    // A retry keeps the first attempt's logs: its own go to `attempt-<k>/` beside them.
    let logs = if attempt > 0 {
        logs.join(format!("attempt-{attempt}"))
    } else {
        logs
    };
    std::fs::create_dir_all(&logs).map_err(|source| ProcessError::Io {
        path: logs.display().to_string(),
        source,
    })?;
    let scenario_path = scratch.join("scenario.toml");
    std::fs::write(&scenario_path, scenario.to_toml_string()).map_err(|source| {
        ProcessError::Io {
            path: scenario_path.display().to_string(),
            source,
        }
    })?;
    let maps_dir = scratch.join("maps");
    let checkpoint_dir = scenario
        .faults
        .checkpoints()
        .then(|| scratch.join("checkpoints"));
    // A watched run's agents write checkpoints for the view's maps; where the scenario makes
    // none, they go to a folder of their own that no restart reads.
    let view_maps = match (&options.view, &checkpoint_dir) {
        (None, _) => None,
        (Some(_), Some(dir)) => Some(dir.clone()),
        (Some(_), None) => Some(scratch.join("view-maps")),
    };
    for dir in checkpoint_dir.iter().chain(&view_maps) {
        std::fs::create_dir_all(dir).map_err(|source| ProcessError::Io {
            path: dir.display().to_string(),
            source,
        })?;
    }

    let exe = executable()?;
    let world_log = logs.join("world.log");
    let place = RunPlace {
        run_id,
        secret,
        scratch,
    };
    let mut world_args = vec![
        "--scenario".into(),
        place.arg(&scenario_path),
        "--attempt".into(),
        attempt.to_string(),
    ];
    for k in &options.external_agents {
        world_args.push("--external".into());
        world_args.push(k.to_string());
    }
    if let Some(remote) = &options.remote {
        world_args.extend(remote_world_args(remote));
    }
    let mut world_env: Vec<(&str, String)> = user_secret
        .map(|s| (EXTERNAL_SECRET_ENV, s.to_string()))
        .into_iter()
        .collect();
    if let (Some(plan), Some(dir)) = (&options.view, &view_maps) {
        world_args.extend([
            "--view-addr".into(),
            plan.addr.to_string(),
            "--view-rate".into(),
            plan.rate.to_string(),
            "--view-maps".into(),
            place.arg(dir),
        ]);
        if let Some(fox) = plan.foxglove {
            world_args.extend(["--foxglove-addr".into(), fox.to_string()]);
        }
        world_env.push((crate::live::VIEW_TOKEN_ENV, plan.token.clone()));
    }
    let world = spawn_role(
        &exe,
        &place,
        "world",
        &world_args,
        log_file(&world_log, false)?,
        &world_env,
        "the world".into(),
    )?;
    let mut swarm = Swarm {
        world,
        agents: Vec::with_capacity(n),
    };
    let remote_robots: Vec<u32> = options
        .remote
        .as_ref()
        .map(|r| r.robots.clone())
        .unwrap_or_default();
    let supervision = Supervision {
        remote: &remote_robots,
        exe,
        logs: &logs,
        place,
        secret,
        maps_dir: options.dump_maps.then(|| maps_dir.clone()),
        save_maps: options.save_maps.clone(),
        checkpoint_dir: checkpoint_dir.clone(),
        view_maps: view_maps.clone(),
    };
    // The recorder connects before the world starts its clock: the world waits for it.
    let mut world_exit: Option<String> = None;
    let connected = SupervisorLink::connect(
        run_id,
        secret,
        Instant::now() + CONNECT_TIMEOUT,
        || match swarm.world.try_wait() {
            Ok(Some(status)) => {
                world_exit = Some(status.to_string());
                Some(transport::TransportError::Protocol("the world died".into()))
            }
            _ => None,
        },
    );
    let mut link = match connected {
        Ok(link) => link,
        Err(e) => {
            return Err(match world_exit {
                Some(status) => ProcessError::WorldDied {
                    status,
                    log: world_log.display().to_string(),
                    tick: 0,
                    agents: Box::new(swarm.watch_agents_exit(EXIT_GRACE)),
                    gathered: None,
                },
                None => ProcessError::from(e),
            }
            .into())
        }
    };
    // The agents start once the world's services exist: they join at once, in robot-id order of
    // their start, rather than racing each other (and any process started by hand) in retries.
    for id in 0..n {
        if remote_robots.contains(&(id as u32)) {
            tracing::info!(
                robot = id,
                run_id,
                "waiting for a remote agent to join through its host's relay"
            );
            swarm.agents.push(None);
            continue;
        }
        if options.external_agents.contains(&(id as u32)) {
            tracing::info!(robot = id, run_id, "waiting for an external agent to join");
            swarm.agents.push(None);
            continue;
        }
        let child = supervision.spawn_agent(id, false)?;
        swarm.agents.push(Some(child));
    }

    let mut requests = RequestCheck::new(
        &scenario.faults,
        scenario.seed,
        scenario.trial,
        n,
        scenario.steps,
        attempt,
    );
    let mut recorder = Recorder::new(scenario, options.trajectory_every);
    let mut dropped = DropCounts::default();
    let mut clock = None;
    let mut bodies = Vec::new();
    let mut stop_sent = false;
    let mut stop_deadline = None;
    let mut finished = false;
    let mut last_reap = Instant::now();
    // Tick 0 of a bridged run may wait for first poses (`bridge.first_pose_timeout_ms`).
    let first_pose = match scenario.bridge.robots.is_empty() {
        true => Duration::ZERO,
        false => Duration::from_millis(scenario.bridge.first_pose_timeout_ms) + WATCHDOG_SLACK,
    };
    let watchdog = options
        .watchdog
        .unwrap_or_else(|| default_watchdog(&scenario.faults).max(first_pose));
    let mut last_event = Instant::now();
    let mut ticking = false;
    while !finished {
        if options.stop.load(Ordering::Relaxed) && !stop_sent {
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(swarm.world.id() as i32, libc::SIGTERM);
            }
            stop_sent = true;
            stop_deadline = Some(Instant::now() + EXIT_GRACE);
        }
        let mut got_any = false;
        while let Some(event) = link.receive(&mut dropped).map_err(ProcessError::from)? {
            got_any = true;
            match event {
                WorldEvent::Started { robots } => {
                    ticking = true;
                    tracing::info!(robots, run_id, "every agent joined, tick 0");
                }
                WorldEvent::Refused { robot, reason } => {
                    tracing::warn!(robot, %reason, "the world refused an agent");
                }
                WorldEvent::Held { tick } => {
                    tracing::debug!(tick, "a viewer holds the clock");
                }
                WorldEvent::Tick(record) => {
                    recorder.record_tick(
                        record.tick,
                        &record.commands,
                        &record.poses,
                        &record.events,
                    );
                    if let Some(progress) = &options.progress {
                        progress(record.tick + 1);
                    }
                }
                WorldEvent::Fault(record) => {
                    tracing::info!(?record, "fault");
                    recorder.record_fault(record);
                }
                WorldEvent::FaultRequest {
                    tick,
                    action: FaultAction::KillWorld,
                    ..
                } if refuse_off_plan(
                    &mut requests,
                    &mut dropped,
                    tick,
                    FaultAction::KillWorld,
                    false,
                ) => {}
                WorldEvent::FaultRequest {
                    tick,
                    action: FaultAction::KillWorld,
                    ..
                } => {
                    tracing::warn!(tick, "killing the world, as the fault plan says");
                    let _ = swarm.world.kill();
                    let _ = swarm.world.wait();
                    let agents = swarm.watch_agents_exit(EXIT_GRACE);
                    tracing::warn!(tick, %agents, "the world is dead");
                    return Err(TrialError::WorldKilled {
                        tick,
                        agents: Some(Box::new(agents)),
                        gathered: gathered(recorder, started, dropped, attempt),
                    });
                }
                WorldEvent::FaultRequest { id, tick, action } => {
                    // A restarted robot's old agent may still be on its way out.
                    let grace = match action {
                        FaultAction::RestartAgent { .. } => EXIT_GRACE / 2,
                        _ => Duration::ZERO,
                    };
                    let robot = action_robot(action);
                    // A remote agent runs on another host, out of our sight: the world found it
                    // silent (a stall kill) only while it ran, and restarts it only once lost.
                    let running = if remote_robots.contains(&(robot as u32)) {
                        !matches!(action, FaultAction::RestartAgent { .. })
                    } else {
                        swarm.agent_running(robot, grace)
                    };
                    let mut reply =
                        if refuse_off_plan(&mut requests, &mut dropped, tick, action, running) {
                            FaultReply {
                                id,
                                error: Some(format!(
                                    "refused: {action:?} at tick {tick} is not in the fault plan"
                                )),
                                checkpoint: None,
                                checkpoint_error: None,
                            }
                        } else {
                            supervision.act(&mut swarm.agents, tick, action)
                        };
                    reply.id = id;
                    if let Some(e) = &reply.error {
                        tracing::warn!(?action, tick, %e, "a fault request failed");
                    }
                    link.answer(reply).map_err(ProcessError::from)?;
                }
                WorldEvent::Finished {
                    dropped: d,
                    clock: c,
                    bodies: b,
                    ..
                } => {
                    dropped.add(&d);
                    if c.overruns > 0 || c.late_commands > 0 {
                        tracing::warn!(
                            overruns = c.overruns,
                            max_overrun_ms = c.max_overrun_ms,
                            late_commands = c.late_commands,
                            "the real-time clock did not keep every tick"
                        );
                    }
                    clock = Some(c);
                    bodies = b;
                    finished = true;
                    break;
                }
                WorldEvent::Failed { reason } => {
                    return Err(ProcessError::WorldFailed(reason).into());
                }
            }
        }
        if finished {
            break;
        }
        if got_any {
            last_event = Instant::now();
        } else if !stop_sent && last_event.elapsed() > watchdog {
            tracing::error!(
                after_s = watchdog.as_secs_f64(),
                tick = recorder.ticks_done(),
                "the world sent nothing within the progress watchdog: killing it"
            );
            let _ = swarm.world.kill();
            let _ = swarm.world.wait();
            let agents = swarm.watch_agents_exit(EXIT_GRACE);
            return Err(ProcessError::Stalled {
                after: watchdog,
                log: world_log.display().to_string(),
                tick: recorder.ticks_done(),
                agents: Box::new(agents),
                gathered: gathered(recorder, started, dropped, attempt),
            }
            .into());
        }
        if last_reap.elapsed() >= REAP_EVERY {
            swarm.reap_exited();
            last_reap = Instant::now();
            if !ticking && !stop_sent {
                // An agent that dies before tick 0 would stall admission until its timeout (and
                // count as joined): fail at once, naming it.
                if let Some((robot, status)) = swarm.first_exited_agent() {
                    tracing::error!(robot, %status, "an agent died during admission");
                    swarm.wind_down(Duration::ZERO);
                    return Err(ProcessError::AgentDiedAtAdmission {
                        robot,
                        status,
                        log: supervision.agent_log(robot).display().to_string(),
                    }
                    .into());
                }
            }
        }
        if !got_any {
            if let Ok(Some(status)) = swarm.world.try_wait() {
                // Drain what it published before exiting, then give up.
                if link.has_events() {
                    continue;
                }
                if stop_sent {
                    break;
                }
                let agents = swarm.watch_agents_exit(EXIT_GRACE);
                return Err(ProcessError::WorldDied {
                    status: status.to_string(),
                    log: world_log.display().to_string(),
                    tick: recorder.ticks_done(),
                    agents: Box::new(agents),
                    gathered: gathered(recorder, started, dropped, attempt),
                }
                .into());
            }
            if stop_deadline.is_some_and(|d| Instant::now() > d) {
                tracing::warn!("the world did not stop in time; killing the swarm");
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    // Let go of the events first: the world waits for that to exit.
    link.close_events();
    swarm.wind_down(EXIT_GRACE);
    drop(link);

    let maps = if options.dump_maps {
        Some(read_maps(&maps_dir, n)?)
    } else {
        None
    };
    let mut output =
        recorder.into_output(EngineKind::Process, started, maps, Some(dropped), attempt);
    output.clock = clock;
    output.bodies = bodies;
    Ok(output)
}

/// What a run that ends early gathered up to then (no maps: the agents did not write theirs).
fn gathered(
    recorder: Recorder,
    started: Instant,
    dropped: DropCounts,
    attempt: u32,
) -> Option<Box<TrialOutput>> {
    Some(Box::new(recorder.into_output(
        EngineKind::Process,
        started,
        None,
        Some(dropped),
        attempt,
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A panic in the middle of a run still removes its shared memory, root and scratch
    /// directory (real files, in the real places).
    #[test]
    fn a_panic_during_a_run_still_removes_its_resources() {
        let run_id = format!("t-guard-{}", std::process::id());
        transport::claim_run_root(&run_id).unwrap();
        let scratch = scratch_base().unwrap().join(&run_id);
        private_dir(&scratch, &run_id).unwrap();
        std::fs::write(scratch.join("scenario.toml"), "x").unwrap();
        let shm =
            Path::new("/dev/shm").join(format!("{}panic-test", transport::shm_prefix(&run_id)));
        std::fs::write(&shm, "x").unwrap();
        assert!(!transport::run_leftovers(&run_id).is_empty());
        let unwound = std::panic::catch_unwind(|| {
            let _cleanup = RunCleanup {
                run_id: run_id.clone(),
                scratch: scratch.clone(),
            };
            panic!("a bug in the middle of a run");
        });
        assert!(unwound.is_err());
        assert_eq!(transport::run_leftovers(&run_id), Vec::<PathBuf>::new());
        assert!(!shm.exists());
        assert!(!scratch.exists());
    }
}
