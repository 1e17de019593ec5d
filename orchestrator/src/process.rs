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
use proto::wire::{BodyReport, ClockReport, DropCounts, FaultReply, WorldCpu, WorldEvent};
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

/// The files and folders of one attempt, in its scratch directory (the logs may lie elsewhere).
struct RunFiles {
    /// The children's logs: `--log-dir`, else the scratch directory's `logs/`; a retry keeps
    /// the first attempt's and writes its own to `attempt-<k>/` beside them.
    logs: PathBuf,
    /// The world's log, in `logs`.
    world_log: PathBuf,
    /// The scenario, as the world reads it.
    scenario: PathBuf,
    /// Where the agents write their maps at the end (`--dump-maps`).
    maps: PathBuf,
    /// Where the agents checkpoint, when the scenario makes checkpoints.
    checkpoints: Option<PathBuf>,
    /// Where a watched run's agents write checkpoints for the view's maps.
    view_maps: Option<PathBuf>,
}

impl RunFiles {
    /// Creates the logs' folder, writes the scenario and creates the checkpoints' folders.
    fn prepare(
        scenario: &Scenario,
        options: &TrialOptions,
        scratch: &Path,
        attempt: u32,
    ) -> Result<RunFiles, ProcessError> {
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
        create_dir(&logs)?;
        let scenario_path = scratch.join("scenario.toml");
        std::fs::write(&scenario_path, scenario.to_toml_string()).map_err(|source| {
            ProcessError::Io {
                path: scenario_path.display().to_string(),
                source,
            }
        })?;
        let checkpoints = scenario
            .faults
            .checkpoints()
            .then(|| scratch.join("checkpoints"));
        // A watched run's agents write checkpoints for the view's maps; where the scenario makes
        // none, they go to a folder of their own that no restart reads.
        let view_maps = match (&options.view, &checkpoints) {
            (None, _) => None,
            (Some(_), Some(dir)) => Some(dir.clone()),
            (Some(_), None) => Some(scratch.join("view-maps")),
        };
        for dir in checkpoints.iter().chain(&view_maps) {
            create_dir(dir)?;
        }
        Ok(RunFiles {
            world_log: logs.join("world.log"),
            logs,
            scenario: scenario_path,
            maps: scratch.join("maps"),
            checkpoints,
            view_maps,
        })
    }
}

/// Creates `dir` and its parents.
fn create_dir(dir: &Path) -> Result<(), ProcessError> {
    std::fs::create_dir_all(dir).map_err(|source| ProcessError::Io {
        path: dir.display().to_string(),
        source,
    })
}

/// Starts the world process: on the run's scenario, leaving the external and remote robots to
/// agents started by others, serving the live view if the run is watched.
fn spawn_world(
    exe: &Path,
    place: &RunPlace,
    files: &RunFiles,
    options: &TrialOptions,
    user_secret: Option<u64>,
    attempt: u32,
) -> Result<Child, ProcessError> {
    let mut world_args = vec![
        "--scenario".into(),
        place.arg(&files.scenario),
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
    if let (Some(plan), Some(dir)) = (&options.view, &files.view_maps) {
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
    spawn_role(
        exe,
        place,
        "world",
        &world_args,
        log_file(&files.world_log, false)?,
        &world_env,
        "the world".into(),
    )
}

/// Connects this process to the world as its recorder and supervisor. It connects before the
/// world starts its clock: the world waits for it. A world that dies meanwhile fails the
/// attempt, after its agents were given time to exit.
fn connect_supervisor(
    run_id: &str,
    secret: u64,
    swarm: &mut Swarm,
    world_log: &Path,
) -> Result<SupervisorLink, TrialError> {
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
    connected.map_err(|e| {
        match world_exit {
            Some(status) => ProcessError::WorldDied {
                status,
                log: world_log.display().to_string(),
                tick: 0,
                agents: Box::new(swarm.watch_agents_exit(EXIT_GRACE)),
                gathered: None,
            },
            None => ProcessError::from(e),
        }
        .into()
    })
}

/// Starts one agent process per robot, in robot-id order, but for the robots left to others
/// (external agents, remote hosts' relays).
fn spawn_agents(
    swarm: &mut Swarm,
    supervision: &Supervision,
    options: &TrialOptions,
    robots: usize,
) -> Result<(), ProcessError> {
    let run_id = supervision.place.run_id;
    for id in 0..robots {
        if supervision.remote.contains(&(id as u32)) {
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
    Ok(())
}

/// The progress watchdog of a run: `--watchdog`, else [`default_watchdog`], but never shorter
/// than tick 0 of a bridged run may wait for first poses (`bridge.first_pose_timeout_ms`).
fn progress_watchdog(scenario: &Scenario, options: &TrialOptions) -> Duration {
    let first_pose = match scenario.bridge.robots.is_empty() {
        true => Duration::ZERO,
        false => Duration::from_millis(scenario.bridge.first_pose_timeout_ms) + WATCHDOG_SLACK,
    };
    options
        .watchdog
        .unwrap_or_else(|| default_watchdog(&scenario.faults).max(first_pose))
}

/// Starts the run's processes (the world, then the recorder's link, then the agents) and
/// watches the attempt to its end.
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
    let files = RunFiles::prepare(scenario, options, scratch, attempt)?;
    let exe = executable()?;
    let place = RunPlace {
        run_id,
        secret,
        scratch,
    };
    let world = spawn_world(&exe, &place, &files, options, user_secret, attempt)?;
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
        logs: &files.logs,
        place,
        secret,
        maps_dir: options.dump_maps.then(|| files.maps.clone()),
        save_maps: options.save_maps.clone(),
        checkpoint_dir: files.checkpoints.clone(),
        view_maps: files.view_maps.clone(),
    };
    let link = connect_supervisor(run_id, secret, &mut swarm, &files.world_log)?;
    // The agents start once the world's services exist: they join at once, in robot-id order of
    // their start, rather than racing each other (and any process started by hand) in retries.
    spawn_agents(&mut swarm, &supervision, options, n)?;
    RunningTrial {
        options,
        run_id,
        files: &files,
        robots: n,
        started,
        attempt,
        link,
        swarm,
        supervision,
        requests: RequestCheck::new(
            &scenario.faults,
            scenario.seed,
            scenario.trial,
            n,
            scenario.steps,
            attempt,
        ),
        recorder: Recorder::new(scenario, options.trajectory_every),
        dropped: DropCounts::default(),
        watchdog: progress_watchdog(scenario, options),
        last_event: Instant::now(),
        last_reap: Instant::now(),
        ticking: false,
        stop_deadline: None,
    }
    .run()
}

/// An attempt whose processes run: its children and their supervision, the link to the world,
/// what the world reported so far, and the event loop's clocks.
struct RunningTrial<'a> {
    options: &'a TrialOptions,
    run_id: &'a str,
    files: &'a RunFiles,
    robots: usize,
    started: Instant,
    attempt: u32,
    /// Before `swarm`: on an early return the link goes before the children are killed.
    link: SupervisorLink,
    swarm: Swarm,
    supervision: Supervision<'a>,
    /// The fault plan, to check the world's requests against.
    requests: RequestCheck,
    recorder: Recorder,
    dropped: DropCounts,
    /// How long the world may send nothing before it is taken for stalled.
    watchdog: Duration,
    last_event: Instant,
    /// When exited agents were last reaped.
    last_reap: Instant,
    /// Whether tick 0 came (every agent joined).
    ticking: bool,
    /// Once a stop (Ctrl-C, a signal) was passed on to the world: until when it may take to exit.
    stop_deadline: Option<Instant>,
}

/// How the event loop ends.
enum End {
    /// The world finished the run.
    Finished(WorldFinish),
    /// The run was stopped: the world exited, or did not in time.
    Stopped,
    /// The fault plan kills the world at `tick`.
    KillWorld { tick: u64 },
    /// The world sent nothing within the progress watchdog.
    Stalled,
    /// The world exited on its own, with this status.
    WorldDied { status: String },
}

/// What the world said of a run it finished: how its clock kept time, what its bridges sent,
/// and what its ticks cost it.
struct WorldFinish {
    clock: ClockReport,
    bodies: Vec<BodyReport>,
    cpu: WorldCpu,
}

/// What one read of the world's events came to.
enum Heard {
    Nothing,
    Events,
    End(End),
}

impl RunningTrial<'_> {
    /// Watches the world's events to the end of the attempt and ends it.
    fn run(mut self) -> Result<TrialOutput, TrialError> {
        match self.watch()? {
            End::Finished(finish) => self.wind_down(Some(finish)),
            End::Stopped => self.wind_down(None),
            End::KillWorld { tick } => Err(self.kill_world(tick)),
            End::Stalled => Err(self.stalled()),
            End::WorldDied { status } => Err(self.world_died(status)),
        }
    }

    /// The event loop: passes a stop on, reads the world's events, and watches the world's
    /// silence, the agents' deaths before tick 0 and the world's exit.
    fn watch(&mut self) -> Result<End, TrialError> {
        loop {
            self.pass_on_stop();
            let heard = match self.read_events()? {
                Heard::End(end) => return Ok(end),
                Heard::Events => true,
                Heard::Nothing => false,
            };
            if heard {
                self.last_event = Instant::now();
            } else if !self.stop_sent() && self.last_event.elapsed() > self.watchdog {
                return Ok(End::Stalled);
            }
            self.reap_agents()?;
            if !heard {
                if let Some(end) = self.when_quiet() {
                    return Ok(end);
                }
            }
        }
    }

    fn stop_sent(&self) -> bool {
        self.stop_deadline.is_some()
    }

    /// Once the run is asked to stop: asks the world to (SIGTERM), giving it `EXIT_GRACE`.
    fn pass_on_stop(&mut self) {
        if self.options.stop.load(Ordering::Relaxed) && !self.stop_sent() {
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(self.swarm.world.id() as i32, libc::SIGTERM);
            }
            self.stop_deadline = Some(Instant::now() + EXIT_GRACE);
        }
    }

    /// Reads and acts on every event the world published so far, up to one that ends the loop.
    fn read_events(&mut self) -> Result<Heard, TrialError> {
        let mut heard = Heard::Nothing;
        while let Some(event) = self
            .link
            .receive(&mut self.dropped)
            .map_err(ProcessError::from)?
        {
            heard = Heard::Events;
            if let Some(end) = self.on_event(event)? {
                return Ok(Heard::End(end));
            }
        }
        Ok(heard)
    }

    /// Acts on one event of the world; `Some` when it ends the loop.
    fn on_event(&mut self, event: WorldEvent) -> Result<Option<End>, TrialError> {
        match event {
            WorldEvent::Started { robots } => {
                self.ticking = true;
                tracing::info!(robots, run_id = self.run_id, "every agent joined, tick 0");
            }
            WorldEvent::Refused { robot, reason } => {
                tracing::warn!(robot, %reason, "the world refused an agent");
            }
            WorldEvent::Held { tick } => {
                tracing::debug!(tick, "a viewer holds the clock");
            }
            WorldEvent::Tick(record) => {
                self.recorder.record_tick(
                    record.tick,
                    &record.commands,
                    &record.poses,
                    &record.events,
                );
                if let Some(progress) = &self.options.progress {
                    progress(record.tick + 1);
                }
            }
            WorldEvent::Fault(record) => {
                tracing::info!(?record, "fault");
                self.recorder.record_fault(record);
            }
            WorldEvent::FaultRequest {
                tick,
                action: FaultAction::KillWorld,
                ..
            } => {
                // Refused, it is not carried out: the world waits for its death, not an answer.
                if !self.refuse_off_plan(tick, FaultAction::KillWorld, false) {
                    return Ok(Some(End::KillWorld { tick }));
                }
            }
            WorldEvent::FaultRequest { id, tick, action } => {
                self.on_fault_request(id, tick, action)?;
            }
            WorldEvent::Finished {
                dropped,
                clock,
                bodies,
                cpu,
                ..
            } => {
                let finish = WorldFinish { clock, bodies, cpu };
                return Ok(Some(self.on_finished(&dropped, finish)));
            }
            WorldEvent::Failed { reason } => {
                return Err(ProcessError::WorldFailed(reason).into());
            }
        }
        Ok(None)
    }

    /// Checks one of the world's fault requests against the plan; a request the plan could not
    /// have produced is counted (`dropped.off_plan_requests`) and logged, and `true` says:
    /// refuse it.
    fn refuse_off_plan(&mut self, tick: u64, action: FaultAction, running: bool) -> bool {
        match self.requests.check(tick, action, running) {
            Ok(()) => false,
            Err(reason) => {
                tracing::error!(tick, ?action, %reason, "a fault request off the plan refused");
                self.dropped.off_plan_requests += 1;
                true
            }
        }
    }

    /// Carries out the world's fault request `id` on an agent (kill, stop, resume, restart),
    /// unless the plan could not have produced it, and answers it.
    fn on_fault_request(
        &mut self,
        id: u64,
        tick: u64,
        action: FaultAction,
    ) -> Result<(), TrialError> {
        // A restarted robot's old agent may still be on its way out.
        let grace = match action {
            FaultAction::RestartAgent { .. } => EXIT_GRACE / 2,
            _ => Duration::ZERO,
        };
        let robot = action_robot(action);
        // A remote agent runs on another host, out of our sight: the world found it
        // silent (a stall kill) only while it ran, and restarts it only once lost.
        let running = if self.supervision.remote.contains(&(robot as u32)) {
            !matches!(action, FaultAction::RestartAgent { .. })
        } else {
            self.swarm.agent_running(robot, grace)
        };
        let mut reply = if self.refuse_off_plan(tick, action, running) {
            FaultReply {
                id,
                error: Some(format!(
                    "refused: {action:?} at tick {tick} is not in the fault plan"
                )),
                checkpoint: None,
                checkpoint_error: None,
            }
        } else {
            self.supervision.act(&mut self.swarm.agents, tick, action)
        };
        reply.id = id;
        if let Some(e) = &reply.error {
            tracing::warn!(?action, tick, %e, "a fault request failed");
        }
        self.link.answer(reply).map_err(ProcessError::from)?;
        Ok(())
    }

    /// The world finished the run: counts what it dropped, warns of a real-time clock that
    /// did not keep every tick.
    fn on_finished(&mut self, dropped: &DropCounts, finish: WorldFinish) -> End {
        self.dropped.add(dropped);
        let clock = &finish.clock;
        if clock.overruns > 0 || clock.late_commands > 0 {
            tracing::warn!(
                overruns = clock.overruns,
                max_overrun_ms = clock.max_overrun_ms,
                late_commands = clock.late_commands,
                "the real-time clock did not keep every tick"
            );
        }
        End::Finished(finish)
    }

    /// Every `REAP_EVERY`, reaps the agents that exited; before tick 0, an agent that died fails
    /// the attempt at once.
    fn reap_agents(&mut self) -> Result<(), TrialError> {
        if self.last_reap.elapsed() < REAP_EVERY {
            return Ok(());
        }
        self.swarm.reap_exited();
        self.last_reap = Instant::now();
        if self.ticking || self.stop_sent() {
            return Ok(());
        }
        // An agent that dies before tick 0 would stall admission until its timeout (and
        // count as joined): fail at once, naming it.
        let Some((robot, status)) = self.swarm.first_exited_agent() else {
            return Ok(());
        };
        tracing::error!(robot, %status, "an agent died during admission");
        self.swarm.wind_down(Duration::ZERO);
        Err(ProcessError::AgentDiedAtAdmission {
            robot,
            status,
            log: self.supervision.agent_log(robot).display().to_string(),
        }
        .into())
    }

    /// After a round without events: whether the world exited (once what it published before
    /// is read) or did not stop in time, which ends the loop; else a short wait.
    fn when_quiet(&mut self) -> Option<End> {
        if let Ok(Some(status)) = self.swarm.world.try_wait() {
            // Drain what it published before exiting, then give up.
            if self.link.has_events() {
                return None;
            }
            if self.stop_sent() {
                return Some(End::Stopped);
            }
            return Some(End::WorldDied {
                status: status.to_string(),
            });
        }
        if self.stop_deadline.is_some_and(|d| Instant::now() > d) {
            tracing::warn!("the world did not stop in time; killing the swarm");
            return Some(End::Stopped);
        }
        std::thread::sleep(Duration::from_millis(2));
        None
    }

    /// Kills the world, as the fault plan says, and watches its agents exit.
    fn kill_world(mut self, tick: u64) -> TrialError {
        tracing::warn!(tick, "killing the world, as the fault plan says");
        let _ = self.swarm.world.kill();
        let _ = self.swarm.world.wait();
        let agents = self.swarm.watch_agents_exit(EXIT_GRACE);
        tracing::warn!(tick, %agents, "the world is dead");
        TrialError::WorldKilled {
            tick,
            agents: Some(Box::new(agents)),
            gathered: self.gathered(),
        }
    }

    /// Kills a world that sent nothing within the watchdog, and watches its agents exit.
    fn stalled(mut self) -> TrialError {
        tracing::error!(
            after_s = self.watchdog.as_secs_f64(),
            tick = self.recorder.ticks_done(),
            "the world sent nothing within the progress watchdog: killing it"
        );
        let _ = self.swarm.world.kill();
        let _ = self.swarm.world.wait();
        let agents = self.swarm.watch_agents_exit(EXIT_GRACE);
        ProcessError::Stalled {
            after: self.watchdog,
            log: self.files.world_log.display().to_string(),
            tick: self.recorder.ticks_done(),
            agents: Box::new(agents),
            gathered: self.gathered(),
        }
        .into()
    }

    /// The world exited on its own: watches its agents exit.
    fn world_died(mut self, status: String) -> TrialError {
        let agents = self.swarm.watch_agents_exit(EXIT_GRACE);
        ProcessError::WorldDied {
            status,
            log: self.files.world_log.display().to_string(),
            tick: self.recorder.ticks_done(),
            agents: Box::new(agents),
            gathered: self.gathered(),
        }
        .into()
    }

    /// What an attempt that ends early gathered up to then (no maps: the agents did not write
    /// theirs).
    fn gathered(self) -> Option<Box<TrialOutput>> {
        Some(Box::new(self.recorder.into_output(
            EngineKind::Process,
            self.started,
            None,
            Some(self.dropped),
            self.attempt,
        )))
    }

    /// The end of an attempt the world finished, or that was stopped: lets every process exit,
    /// reads the maps and makes the output.
    fn wind_down(self, finish: Option<WorldFinish>) -> Result<TrialOutput, TrialError> {
        let RunningTrial {
            options,
            files,
            robots,
            started,
            attempt,
            mut link,
            mut swarm,
            recorder,
            dropped,
            ..
        } = self;
        // Let go of the events first: the world waits for that to exit.
        link.close_events();
        swarm.wind_down(EXIT_GRACE);
        drop(link);
        let maps = if options.dump_maps {
            Some(read_maps(&files.maps, robots)?)
        } else {
            None
        };
        let mut output =
            recorder.into_output(EngineKind::Process, started, maps, Some(dropped), attempt);
        if let Some(finish) = finish {
            output.clock = Some(finish.clock);
            output.bodies = finish.bodies;
            output.world_cpu = Some(finish.cpu);
        }
        Ok(output)
    }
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
