//! The world as a process of a run (feature `hub`): [`serve`] builds the world from the scenario,
//! opens the run's services through `link::WorldHub`, admits the agents, and runs the
//! [`lockstep`](crate::lockstep) with the agents behind iceoryx2 ([`HubAgents`]) and the records
//! streamed to the recorder ([`EventSink`]). The `world-server` binary and `cogswarm world` are
//! thin commands over [`serve`].

use crate::external::ExternalBodies;
use crate::lockstep::{self, AgentFaults, Agents, Interrupt, LockstepError, Observer, TickSink};
use crate::World;
use link::body_hub::BodyReading;
use link::exchange::ExchangeOptions;
use link::hub::{EventsOut, HubBounds, HubError, HubOptions, RemoteHubOptions, WorldHub};
use link::remote::{RemoteEndpoints, TlsFiles};
use link::secret::{secret_from_env, EXTERNAL_SECRET_ENV, SECRET_ENV};
use link::TransportError;
use proto::events::TickEvents;
use proto::faults::LostAgent;
use proto::faults::{FaultAction, FaultRecord, FaultState, FaultWallClock, RestartPolicy};
use proto::wire::{TickRecord, WorldEvent};
use proto::{Command, PeerPose, Scenario};
use std::path::PathBuf;
use std::rc::Rc;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The command line of a world process (`world-server`, `cogswarm world`): one definition for
/// both binaries.
#[derive(Clone, Debug, clap::Args)]
pub struct WorldArgs {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Run id: names the run's services and shared memory (a-z, 0-9, '-'; default:
    /// `COGSWARM_RUN_ID`, which the orchestrator sets).
    #[arg(long, env = link::process::RUN_ID_ENV, hide_env_values = true)]
    pub run_id: String,
    /// How long to wait for a robot's command before checking that its agent lives (ms;
    /// default: the scenario's `faults.deadline_ms`).
    #[arg(long)]
    pub deadline_ms: Option<u64>,
    /// A live agent that sends no command for this long is declared hung (ms; default:
    /// `faults.hang_ticks_to_crash` deadlines).
    #[arg(long)]
    pub hang_ms: Option<u64>,
    /// How long to wait for every agent and the recorder to connect (s, 1..=3600; default: the
    /// scenario's `faults.admission_timeout_ms`).
    #[arg(long)]
    pub connect_timeout_s: Option<u64>,
    /// Start without waiting for a recorder (nobody gathers the results, nobody supervises: a
    /// scenario that injects faults is refused, and lost agents are never restarted).
    #[arg(long)]
    pub no_recorder: bool,
    /// Which attempt of the trial this is (a retry leaves out `faults.kill_world`).
    #[arg(long, default_value_t = 0)]
    pub attempt: u32,
    /// A robot whose agent is started by hand (repeatable): it joins with the secret in
    /// `COGSWARM_EXTERNAL_SECRET`, which admits no other robot.
    #[arg(long, value_name = "K")]
    pub external: Vec<u32>,
    /// A robot whose agent runs on another host and joins through that host's relay over Zenoh
    /// (repeatable), with the secret in `COGSWARM_EXTERNAL_SECRET`; `K@HOST`: only the host
    /// named HOST (its certificate's name) may serve it.
    #[arg(long, value_name = "K[@HOST]", requires = "listen", value_parser = remote_robot)]
    pub remote: Vec<(u32, Option<String>)>,
    /// A Zenoh endpoint to serve remote agents on (repeatable): `tcp/127.0.0.1:PORT` on
    /// loopback, `tls/ADDRESS:PORT` with the certificates otherwise.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// The Zenoh and TLS flags, one definition for every command that opens a Zenoh session
/// (`cogswarm world`, `cogswarm run --remote`, `cogswarm agents`); the endpoints themselves are
/// each command's own flag (`--listen`, `--connect`).
#[derive(Clone, Debug, clap::Args)]
pub struct ZenohArgs {
    /// TLS: the CA certificate (PEM) that signed the world's and every agent host's certificate.
    #[arg(long, value_name = "FILE")]
    pub tls_ca: Option<PathBuf>,
    /// TLS: this side's certificate (PEM).
    #[arg(long, value_name = "FILE")]
    pub tls_cert: Option<PathBuf>,
    /// TLS: this side's private key (PEM).
    #[arg(long, value_name = "FILE")]
    pub tls_key: Option<PathBuf>,
    /// The Zenoh lease (ms): a host that drops off the network is seen gone within it.
    #[arg(long, value_name = "MS", default_value_t = link::remote::DEFAULT_LEASE_MS)]
    pub lease_ms: u64,
}

impl ZenohArgs {
    /// The endpoints given after `flag` with these flags' TLS files (made absolute: a world
    /// runs in its scratch directory) and lease, checked.
    pub fn endpoints(
        &self,
        endpoints: &[String],
        flag: &str,
    ) -> Result<RemoteEndpoints, TransportError> {
        let absolute = |p: &Option<PathBuf>| -> Result<Option<PathBuf>, TransportError> {
            p.as_ref()
                .map(|p| {
                    std::path::absolute(p)
                        .map_err(|e| TransportError::Protocol(format!("{}: {e}", p.display())))
                })
                .transpose()
        };
        let tls = TlsFiles::from_flags(
            absolute(&self.tls_ca)?,
            absolute(&self.tls_cert)?,
            absolute(&self.tls_key)?,
        )?;
        let mut e = RemoteEndpoints::new(endpoints.to_vec(), tls);
        e.lease_ms = self.lease_ms;
        e.check().map_err(|err| {
            TransportError::Protocol(format!("{flag} {}: {err}", endpoints.join(" ")))
        })?;
        Ok(e)
    }
}

/// A `--remote` value: a robot, and the host it must run on after an `@`.
fn remote_robot(text: &str) -> Result<(u32, Option<String>), String> {
    let (robot, host) = match text.split_once('@') {
        Some((r, h)) => {
            link::hosts::check_host_name(h)?;
            (r, Some(h.to_string()))
        }
        None => (text, None),
    };
    let robot = robot
        .parse::<u32>()
        .map_err(|e| format!("{robot:?} is not a robot id: {e}"))?;
    Ok((robot, host))
}

impl WorldArgs {
    pub fn options(&self) -> Result<ServeOptions, TransportError> {
        let remote = if self.remote.is_empty() {
            None
        } else {
            let endpoints = self.zenoh.endpoints(&self.listen, "--listen")?;
            Some(RemoteHubOptions {
                robots: self.remote.iter().map(|(k, _)| *k).collect(),
                hosts: self.remote.iter().map(|(_, h)| h.clone()).collect(),
                endpoints,
            })
        };
        Ok(ServeOptions {
            scenario: self.scenario.clone(),
            run_id: self.run_id.clone(),
            deadline_ms: self.deadline_ms,
            hang_ms: self.hang_ms,
            connect_timeout: self.connect_timeout_s.map(Duration::from_secs),
            no_recorder: self.no_recorder,
            attempt: self.attempt,
            external: self.external.clone(),
            remote,
        })
    }
}

/// Runs a world process: logging, signals (SIGINT, SIGTERM and SIGHUP stop the run in order),
/// [`serve`]. The exit code: 0 when the run ended, 1 on an error (printed).
pub fn main_with(args: &WorldArgs) -> std::process::ExitCode {
    main_observed(args, || Ok(None))
}

/// [`main_with`], the run watched by the observer `observe` makes (an error there is the
/// process's, as a bad flag's).
pub fn main_observed(
    args: &WorldArgs,
    observe: impl FnOnce() -> Result<Option<MakeObserver>, String>,
) -> std::process::ExitCode {
    link::process::start_process("world-server", "info");
    let stop = Arc::new(AtomicBool::new(false));
    let handler = {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, std::sync::atomic::Ordering::SeqCst))
    };
    if let Err(e) = handler {
        eprintln!("world: error: cannot install the signal handler: {e}");
        return std::process::ExitCode::FAILURE;
    }
    let options = match args.options() {
        Ok(options) => options,
        Err(e) => {
            eprintln!("world-server: error: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    let observe = match observe() {
        Ok(observe) => observe,
        Err(e) => {
            eprintln!("world-server: error: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match serve_observed(&options, stop, observe) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e}");
            eprintln!("world-server: error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// How to serve one world.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Run id: names the run's services and shared memory.
    pub run_id: String,
    /// How long to wait for a robot's command before checking that its agent lives (default:
    /// the scenario's `faults.deadline_ms`).
    pub deadline_ms: Option<u64>,
    /// A live agent that sends no command for this long is declared hung (default:
    /// `faults.hang_ticks_to_crash` deadlines).
    pub hang_ms: Option<u64>,
    /// How long to wait for every agent and the recorder to connect (default: the scenario's
    /// `faults.admission_timeout_ms`).
    pub connect_timeout: Option<Duration>,
    /// Start without waiting for a recorder (nobody gathers the results, nobody supervises).
    pub no_recorder: bool,
    /// Which attempt of the trial this is (a retry leaves out `faults.kill_world`).
    pub attempt: u32,
    /// Robots whose agent is started by hand: they join with the secret in
    /// `COGSWARM_EXTERNAL_SECRET`, which admits no other robot.
    pub external: Vec<u32>,
    /// Robots whose agents run on other hosts and join over Zenoh, with the same secret.
    pub remote: Option<RemoteHubOptions>,
}

/// Why a world could not be served.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Scenario(#[from] proto::ScenarioError),
    #[error("cannot build the world: {0}")]
    World(#[from] crate::WorldError),
    #[error("{0}")]
    Refused(String),
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Lockstep(#[from] LockstepError),
}

fn hub_interrupt(e: HubError) -> Interrupt {
    match e {
        HubError::Stopped => Interrupt::Stopped,
        HubError::Transport(e) => e.into(),
    }
}

/// The agents of a run, behind iceoryx2: the world's side of the lockstep's seam.
pub struct HubAgents {
    hub: WorldHub,
    goal_types: u32,
    /// When each stopped (hung) agent was stopped: a later kill's fault began then.
    stopped_at: Vec<Option<Instant>>,
    /// The bodies whose poses come through bridges, and the poses received in a tick.
    external: ExternalBodies,
    body_readings: Vec<BodyReading>,
    /// The origin of the world's clock for external poses.
    epoch: Instant,
}

impl HubAgents {
    /// The world's clock for external readings (ns since the world started ticking).
    fn now_ns(&self) -> u64 {
        self.epoch.elapsed().as_nanos() as u64
    }

    /// Takes what the bridges reported since the last call: each pose and scan checked, accepted
    /// or refused (counted by reason).
    fn take_readings(&mut self, tick: u64) -> Result<(), TransportError> {
        self.hub.receive_bodies(&mut self.body_readings)?;
        let now = self.now_ns();
        for reading in self.body_readings.drain(..) {
            let (robot, verdict) = match reading {
                BodyReading::Pose { robot, pose } => (robot, self.external.offer(robot, pose, now)),
                BodyReading::Scan { robot, rays, count } => (
                    robot,
                    self.external
                        .offer_scan(robot, &rays[..count.min(rays.len())], now),
                ),
            };
            if let Err(refusal) = verdict {
                tracing::debug!(robot, tick, %refusal, "reading refused");
            }
        }
        Ok(())
    }

    /// Before tick 0: waits, at most `bound`, until the world has accepted a first pose of every
    /// bridged body (checked like any other: finite, inside the arena), so that no bridged
    /// robot is ever seen, avoided or perceived at its simulated spawn. Expired, the error names
    /// each robot without a pose and what became of its bridge's poses.
    fn await_first_poses(&mut self, bound: Duration, stop: &AtomicBool) -> Result<(), ServeError> {
        if self.external.is_empty() {
            return Ok(());
        }
        let started = Instant::now();
        tracing::info!(
            robots = ?self.external.without_a_pose(),
            "tick 0 waits for a first pose of every bridged robot"
        );
        loop {
            self.take_readings(0)?;
            let missing = self.external.without_a_pose();
            if missing.is_empty() {
                tracing::info!(
                    waited_ms = started.elapsed().as_secs_f64() * 1e3,
                    "every bridged robot has its first pose"
                );
                return Ok(());
            }
            if stop.load(std::sync::atomic::Ordering::SeqCst) {
                return Err(ServeError::Refused(
                    "stopped before every bridged robot reported a first pose".into(),
                ));
            }
            if started.elapsed() > bound {
                let each: Vec<String> =
                    missing.iter().map(|&r| self.external.describe(r)).collect();
                return Err(ServeError::Refused(format!(
                    "no accepted first pose within {} ms (`bridge.first_pose_timeout_ms`) of \
                     bridged robot{} {missing:?}: {}",
                    bound.as_millis(),
                    if missing.len() == 1 { "" } else { "s" },
                    each.join("; ")
                )));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn ask(
        &mut self,
        tick: u64,
        action: FaultAction,
    ) -> Result<proto::wire::FaultReply, Interrupt> {
        self.hub.ask(tick, action).map_err(hub_interrupt)
    }
}

impl AgentFaults for HubAgents {
    fn kill(&mut self, tick: u64, robot: u32) -> Result<Option<f64>, Interrupt> {
        let started = self.stopped_at[robot as usize]
            .take()
            .unwrap_or_else(Instant::now);
        if let Some(e) = self.ask(tick, FaultAction::KillAgent { robot })?.error {
            tracing::warn!(robot, %e, "the supervisor could not kill the agent");
        }
        let deadline = self.hub.options().exchange.deadline;
        if !self.hub.confirm_gone(robot as usize, deadline) {
            tracing::warn!(robot, "the killed agent's node still looks alive");
        }
        let ms = started.elapsed().as_secs_f64() * 1e3;
        tracing::info!(robot, tick, detection_ms = ms, "agent killed and seen gone");
        Ok(Some(ms))
    }

    fn stop(&mut self, tick: u64, robot: u32) -> Result<(), Interrupt> {
        self.stopped_at[robot as usize] = Some(Instant::now());
        if let Some(e) = self.ask(tick, FaultAction::StopAgent { robot })?.error {
            tracing::warn!(robot, %e, "the supervisor could not stop the agent");
        }
        Ok(())
    }

    fn resume(&mut self, tick: u64, robot: u32) -> Result<(), Interrupt> {
        self.stopped_at[robot as usize] = None;
        if let Some(e) = self.ask(tick, FaultAction::ResumeAgent { robot })?.error {
            tracing::warn!(robot, %e, "the supervisor could not resume the agent");
        }
        Ok(())
    }

    fn restart(
        &mut self,
        tick: u64,
        robot: u32,
        restart: u32,
        record: &mut FaultRecord,
    ) -> Result<bool, Interrupt> {
        let started = Instant::now();
        let reply = self.ask(
            tick,
            FaultAction::RestartAgent {
                robot,
                restart,
                record: 0,
            },
        )?;
        record.checkpoint = reply.checkpoint.clone();
        record.checkpoint_error = reply.checkpoint_error.clone();
        let joined = match reply.error {
            Some(e) => {
                tracing::warn!(robot, %e, "the supervisor could not restart the agent");
                false
            }
            None => self
                .hub
                .wait_join(robot as usize, tick)
                .map_err(hub_interrupt)?,
        };
        if joined {
            let ms = started.elapsed().as_secs_f64() * 1e3;
            tracing::info!(robot, tick, rejoin_ms = ms, "restarted agent joined");
            record.wall = Some(FaultWallClock {
                detection_ms: None,
                rejoin_ms: Some(ms),
            });
        } else {
            tracing::warn!(
                robot,
                tick,
                "the restarted agent never joined: its body crashes"
            );
        }
        Ok(joined)
    }

    fn kill_world(&mut self, tick: u64) -> Result<(), Interrupt> {
        Err(self.hub.await_own_death(tick).into())
    }
}

impl Agents for HubAgents {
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
        lost: &mut Vec<LostAgent>,
    ) -> Result<(), Interrupt> {
        let now = self.now_ns();
        let external = &self.external;
        self.hub
            .exchange(
                tick,
                expected,
                |i, perception| {
                    world.perceive(i as u32, perception);
                    if let Some(rays) = external.fresh_scan(i as u32, now) {
                        let n = rays.len().min(perception.rays.len());
                        perception.rays[..n].copy_from_slice(&rays[..n]);
                    }
                },
                self.goal_types,
                published,
                commands,
                poses,
                lost,
            )
            .map_err(hub_interrupt)?;
        Ok(())
    }

    fn end(&mut self, ticks: u64, _world: &World) -> Result<(), Interrupt> {
        self.hub.stop_agents(ticks, self.goal_types)?;
        Ok(())
    }

    fn resume_clock(&mut self, _tick: u64) {
        self.hub.resume_clock();
    }

    fn begin_tick(&mut self, tick: u64, world: &mut World) -> Result<(), Interrupt> {
        self.hub.begin_tick(tick);
        if self.external.is_empty() {
            return Ok(());
        }
        self.take_readings(tick)?;
        let now = self.now_ns();
        self.external.apply(world, now);
        Ok(())
    }

    fn after_step(
        &mut self,
        tick: u64,
        world: &World,
        commands: &[Option<Command>],
    ) -> Result<(), Interrupt> {
        for command in self.external.commands(tick, world, commands) {
            self.hub.send_body_command(command)?;
        }
        Ok(())
    }
}

/// The records of a run, streamed to its recorder on `events`.
pub struct EventSink(Rc<EventsOut>);

impl TickSink for EventSink {
    fn record_tick(
        &mut self,
        tick: u64,
        commands: &[Option<Command>],
        poses: &[PeerPose],
        events: &TickEvents,
    ) -> Result<(), Interrupt> {
        self.0.publish(WorldEvent::Tick(TickRecord {
            tick,
            commands: commands.to_vec(),
            poses: poses.to_vec(),
            events: events.clone(),
        }))?;
        Ok(())
    }

    fn record_fault(&mut self, record: FaultRecord) -> Result<(), Interrupt> {
        self.0.publish(WorldEvent::Fault(record))?;
        Ok(())
    }
}

/// Makes the observer of a run (a live view) once the scenario is read; it is given a heartbeat
/// to call while it holds the clock, which tells the supervisor that the world lives.
pub type MakeObserver =
    Box<dyn FnOnce(&Scenario, Box<dyn FnMut(u64)>) -> Result<Box<dyn Observer>, ServeError>>;

/// Serves one world for one run: admission, the lockstep, the end. Returns once the run is over
/// (or `stop` was set: a signal).
pub fn serve(options: &ServeOptions, stop: Arc<AtomicBool>) -> Result<(), ServeError> {
    serve_observed(options, stop, None)
}

/// [`serve`], watched by the observer `observe` makes.
pub fn serve_observed(
    options: &ServeOptions,
    stop: Arc<AtomicBool>,
    observe: Option<MakeObserver>,
) -> Result<(), ServeError> {
    let scenario = Scenario::from_file(&options.scenario)?;
    let mut world = World::new(&scenario)?;
    let n = world.robot_count();
    let secret = secret_from_env(SECRET_ENV)?;
    let external_secret = secret_from_env(EXTERNAL_SECRET_ENV)?;
    let supervised = !options.no_recorder;
    let mut plan = scenario.faults.clone();
    if !supervised {
        if plan.injects_faults() {
            return Err(ServeError::Refused(format!(
                "{}: the scenario injects faults (`[faults]`): that needs cogswarm, which kills \
                 and restarts the agents; run it with `cogswarm run`",
                options.scenario.display()
            )));
        }
        if plan.restart == RestartPolicy::OnFailure {
            tracing::warn!("without a supervisor, lost agents cannot be restarted");
            plan.restart = RestartPolicy::Never;
        }
    }
    let mut faults = FaultState::new(
        &plan,
        scenario.seed,
        scenario.trial,
        n,
        scenario.steps,
        options.attempt,
    );
    let deadline = Duration::from_millis(options.deadline_ms.unwrap_or(plan.deadline_ms));
    let hang = options
        .hang_ms
        .map_or(deadline * plan.hang_ticks_to_crash, Duration::from_millis);
    let remote_robots = options.remote.as_ref().map_or(&[][..], |r| &r.robots[..]);
    for &k in remote_robots {
        if k as usize >= n {
            return Err(ServeError::Refused(format!(
                "remote robot {k}: no such robot (robots are 0..{n})"
            )));
        }
        if options.external.contains(&k) || scenario.bridge.robots.contains(&k) {
            return Err(ServeError::Refused(format!(
                "robot {k} cannot be remote and also external or bridged"
            )));
        }
    }
    let mut sorted = remote_robots.to_vec();
    sorted.sort_unstable();
    if let Some(pair) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(ServeError::Refused(format!(
            "--remote names robot {} twice",
            pair[0]
        )));
    }
    // Remote agents are always admitted by a secret, even in a world started by hand.
    if !remote_robots.is_empty() && external_secret.is_none() {
        return Err(ServeError::Refused(format!(
            "remote robots need the secret they join with in {EXTERNAL_SECRET_ENV} (cogswarm \
             passes the COGSWARM_RUN_SECRET it was given)"
        )));
    }
    let mut admitted_by_hand = options.external.clone();
    admitted_by_hand.extend_from_slice(remote_robots);
    let connect_timeout = match options.connect_timeout {
        Some(t) if !(1..=3600).contains(&t.as_secs()) => {
            return Err(ServeError::Refused(format!(
                "--connect-timeout-s: must lie in 1..=3600 (s), got {}",
                t.as_secs()
            )))
        }
        Some(t) => t,
        None => proto::faults::WaitBound::ADMISSION.duration(&plan),
    };
    let mut hub = WorldHub::create(HubOptions {
        run_id: options.run_id.clone(),
        exchange: ExchangeOptions {
            robots: n,
            scenario_toml: scenario.to_toml_string(),
            secret,
            external_secret,
            external: admitted_by_hand,
            deadline,
            hang,
            clock: scenario.clock.clone(),
            serves: None,
        },
        connect_timeout,
        bounds: HubBounds::of(&plan),
        supervised,
        needs_supervisor: faults.needs_supervisor(),
        stop: stop.clone(),
        bridged: scenario.bridge.robots.clone(),
        remote: options.remote.clone(),
    })?;
    match hub.admit() {
        Ok(()) => {}
        Err(HubError::Stopped) => {
            return Err(ServeError::Refused(
                "stopped before every agent joined".into(),
            ))
        }
        Err(HubError::Transport(e)) => return Err(e.into()),
    }
    let events = hub.events();
    let mut sink = EventSink(events.clone());
    let mut agents = HubAgents {
        goal_types: world.goal_types(),
        stopped_at: vec![None; n],
        external: ExternalBodies::new(&scenario),
        body_readings: Vec::new(),
        epoch: Instant::now(),
        hub,
    };
    let first_pose = Duration::from_millis(scenario.bridge.first_pose_timeout_ms);
    if let Err(e) = agents.await_first_poses(first_pose, &stop) {
        let _ = events.publish(WorldEvent::Failed {
            reason: e.to_string(),
        });
        return Err(e);
    }
    let mut observer: Box<dyn Observer> = match observe {
        Some(make) => {
            let held = events.clone();
            match make(
                &scenario,
                Box::new(move |tick| {
                    let _ = held.publish(WorldEvent::Held { tick });
                }),
            ) {
                Ok(observer) => observer,
                Err(e) => {
                    let _ = events.publish(WorldEvent::Failed {
                        reason: e.to_string(),
                    });
                    return Err(e);
                }
            }
        }
        None => Box::new(()),
    };
    let ended = match lockstep::run_observed(
        &mut world,
        &mut faults,
        scenario.steps,
        &stop,
        &mut agents,
        &mut sink,
        observer.as_mut(),
    ) {
        Ok(ended) => ended,
        Err(e) => {
            let _ = events.publish(WorldEvent::Failed {
                reason: e.to_string(),
            });
            return Err(e.into());
        }
    };
    let bodies = agents.external.reports();
    for body in &bodies {
        let refused = body.poses_refused.total();
        if refused > 0 || body.holds > 0 {
            tracing::warn!(
                robot = body.robot,
                refused,
                holds = body.holds,
                held_ticks = body.held_ticks,
                "external body: poses refused or held"
            );
        }
    }
    agents.hub.finish(ended.ticks, ended.complete, bodies)?;
    Ok(())
}
