//! The socket peer: the same lockstep (`world_server::lockstep::run`) with the world in this
//! process and one agent process per robot (`cogswarm agent --socket PATH`, the real brain and
//! the one agent loop of `robot_agent::agent`), over Unix domain sockets (`link::socket`): what a
//! user would write instead of shared memory, kept so that `cogswarm bench` measures iceoryx2
//! against it. Its results equal the other engines' field for field.
//!
//! It has no supervisor, and so no fault hands (`lockstep::AgentFaults`): a scenario with faults
//! (or lost agents restarted) is refused before anything starts, here and by the lockstep itself. Unlike the process engine's separate world process and event
//! stream to the recorder, the world records in this process: the peer is not charged for that.

use crate::children::{
    executable, log_file, new_run_id, private_dir, read_maps, scratch_base, spawn_role, RunPlace,
    EXIT_GRACE,
};
use crate::recorder::{Recorder, Recording};
use crate::trial::{EngineKind, TrialError, TrialOptions, TrialOutput};
use link::exchange::{Exchange, ExchangeOptions};
use link::hub::HubError;
use link::run::run_tag;
use link::secret::fresh_secret;
use link::socket::SocketRoute;
use link::TransportError;
use proto::faults::{FaultState, RestartPolicy};
use proto::{Command, PeerPose, Scenario};
use std::path::Path;
use std::process::Child;
use std::time::{Duration, Instant};
use world_server::lockstep::{self, Agents, Interrupt, LockstepError, LostAgent};
use world_server::World;

/// The socket peer's agent processes, by robot id; killed and reaped when dropped.
struct SocketAgents {
    exchange: Exchange,
    children: Vec<Child>,
    goal_types: u32,
}

fn hub_interrupt(e: HubError) -> Interrupt {
    match e {
        HubError::Stopped => Interrupt::Stopped,
        HubError::Transport(e) => e.into(),
    }
}

impl Agents for SocketAgents {
    // No fault hands (`Agents::faults` is `None`): a plan that needs them is refused before
    // tick 0.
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
        let first = lost.len();
        self.exchange
            .exchange(
                tick,
                expected,
                |i, perception| world.perceive(i as u32, perception),
                self.goal_types,
                published,
                commands,
                poses,
                lost,
            )
            .map_err(hub_interrupt)?;
        for l in &lost[first..] {
            if l.stalled {
                // Hung: this process owns it.
                let _ = self.children[l.robot as usize].kill();
                self.exchange.forget(l.robot as usize);
            }
        }
        Ok(())
    }

    fn end(&mut self, ticks: u64, _world: &World) -> Result<(), Interrupt> {
        self.exchange.end(ticks, self.goal_types)?;
        Ok(())
    }
}

impl SocketAgents {
    /// Waits up to `grace` for every agent to exit (they write their maps), then kills the rest.
    fn wind_down(&mut self, grace: Duration) {
        crate::children::wind_down(&mut self.children.iter_mut().collect::<Vec<_>>(), grace);
    }
}

impl Drop for SocketAgents {
    fn drop(&mut self) {
        self.wind_down(Duration::ZERO);
    }
}

/// Removes the run's scratch directory (and the socket in it) however the attempt ends.
struct ScratchCleanup(std::path::PathBuf);

impl Drop for ScratchCleanup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Why the socket peer cannot run `scenario` (faults need a supervisor it does not have).
pub fn refusal(scenario: &Scenario, options: &TrialOptions) -> Option<String> {
    if scenario.faults.injects_faults() {
        return Some(
            "the socket peer runs no faults: the scenario injects faults (`[faults]`); run it on \
             the process or inproc engine"
                .into(),
        );
    }
    if scenario.faults.restart == RestartPolicy::OnFailure {
        return Some(
            "the socket peer restarts no agent: `faults.restart = \"on-failure\"` needs the \
             process or inproc engine"
                .into(),
        );
    }
    if !options.external_agents.is_empty() {
        return Some("the socket peer takes no external agent (`--external`)".into());
    }
    if scenario.clock.mode == proto::ClockMode::Realtime || !scenario.bridge.robots.is_empty() {
        return Some(
            "the socket peer runs the lockstep only: the real-time clock and bridged bodies \
             (`[clock]`, `[bridge]`) need the process engine"
                .into(),
        );
    }
    None
}

/// Admission: one stream per robot, each with a join showing the secret; fails when an agent
/// exits meanwhile or the admission bound passes.
fn admit(
    agents: &mut SocketAgents,
    logs: &Path,
    stop: &std::sync::atomic::AtomicBool,
    plan: &proto::faults::FaultPlan,
) -> Result<(), TrialError> {
    let n = agents.children.len();
    let bound = proto::faults::WaitBound::ADMISSION.duration(plan);
    let started = Instant::now();
    let failed = |e: TransportError| TrialError::from(crate::trial::ProcessError::from(e));
    while agents.exchange.joined() < n {
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            return Err(TrialError::Interrupted { tick: 0 });
        }
        agents.exchange.take_joins().map_err(failed)?;
        for (robot, child) in agents.children.iter_mut().enumerate() {
            if let Ok(Some(status)) = child.try_wait() {
                return Err(failed(TransportError::Protocol(format!(
                    "robot {robot}'s agent exited ({status}) during admission; see {}",
                    logs.join(format!("robot-{robot}.log")).display()
                ))));
            }
        }
        if started.elapsed() > bound {
            return Err(failed(TransportError::Protocol(format!(
                "after {} s only {} of {n} agents joined over the unix socket",
                bound.as_secs(),
                agents.exchange.joined()
            ))));
        }
        agents.exchange.wait_joins(Duration::from_millis(1));
    }
    agents.exchange.accept_only(None, 0);
    tracing::info!(
        robots = n,
        seconds = started.elapsed().as_secs_f64(),
        "every agent joined over the unix socket"
    );
    Ok(())
}

/// The socket peer: the world in this process, one agent process per robot over Unix sockets.
pub struct SocketPeer;

impl crate::trial::Engine for SocketPeer {
    fn kind(&self) -> EngineKind {
        EngineKind::Sockets
    }

    fn refusal(&self, scenario: &Scenario, options: &TrialOptions) -> Option<String> {
        refusal(scenario, options)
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

/// Runs attempt `attempt` of one trial on the socket peer.
fn run_attempt(
    scenario: &Scenario,
    options: &TrialOptions,
    attempt: u32,
) -> Result<TrialOutput, TrialError> {
    let started = Instant::now();
    let run_id = options.run_id.clone().unwrap_or_else(new_run_id);
    link::run::check_run_id(&run_id).map_err(crate::trial::ProcessError::from)?;
    let scratch = scratch_base()?.join(&run_id);
    private_dir(&scratch, &run_id)?;
    let _cleanup = ScratchCleanup(scratch.clone());
    let logs = options
        .log_dir
        .clone()
        .unwrap_or_else(|| scratch.join("logs"));
    let maps_dir = scratch.join("maps");
    for dir in [&logs, &maps_dir] {
        std::fs::create_dir_all(dir).map_err(|source| crate::trial::ProcessError::Io {
            path: dir.display().to_string(),
            source,
        })?;
    }

    let mut world = World::new(scenario)?;
    let n = world.robot_count();
    let mut faults = FaultState::new(
        &scenario.faults,
        scenario.seed,
        scenario.trial,
        n,
        scenario.steps,
        attempt,
    );
    let secret = fresh_secret();
    let deadline = Duration::from_millis(scenario.faults.deadline_ms);
    let socket = scratch.join("world.sock");
    let route = SocketRoute::bind(&socket, n).map_err(crate::trial::ProcessError::from)?;
    let exchange = Exchange::new(
        run_tag(&run_id),
        ExchangeOptions {
            robots: n,
            scenario_toml: scenario.to_toml_string(),
            secret: Some(secret),
            external_secret: None,
            external: Vec::new(),
            deadline,
            hang: deadline * scenario.faults.hang_ticks_to_crash,
            clock: scenario.clock.clone(),
            serves: None,
        },
        Box::new(route),
        Vec::new(),
    )
    .map_err(crate::trial::ProcessError::from)?;
    let mut agents = SocketAgents {
        exchange,
        children: Vec::with_capacity(n),
        goal_types: world.goal_types(),
    };
    let exe = executable()?;
    let place = RunPlace {
        run_id: &run_id,
        secret,
        scratch: &scratch,
    };
    for id in 0..n {
        let mut args = vec![
            "--id".to_string(),
            id.to_string(),
            "--socket".to_string(),
            place.arg(&socket),
        ];
        if options.dump_maps {
            args.push("--maps-dir".into());
            args.push(place.arg(&maps_dir));
        }
        let log = log_file(&logs.join(format!("robot-{id}.log")), false)?;
        let child = spawn_role(
            &exe,
            &place,
            "agent",
            &args,
            log,
            &[],
            format!("robot {id}'s agent"),
        )?;
        agents.children.push(child);
    }
    admit(&mut agents, &logs, &options.stop, &scenario.faults)?;

    let mut recording = Recording {
        recorder: Recorder::new(scenario, options.trajectory_every),
        progress: options.progress.as_ref(),
    };
    let mut watching = crate::live::watching(options.view.as_ref(), scenario, EngineKind::Sockets)?;
    let ended = lockstep::run_observed(
        &mut world,
        &mut faults,
        scenario.steps,
        &options.stop,
        &mut agents,
        &mut recording,
        &mut watching,
    );
    agents.wind_down(EXIT_GRACE);
    let dropped = agents.exchange.drops().clone();
    match ended {
        Ok(_) => {}
        Err(e @ (LockstepError::Unsupported(_) | LockstepError::WorldKilled { .. })) => {
            return Err(TrialError::Unsupported(format!("the socket peer: {e}")))
        }
        Err(LockstepError::Failed(e)) => return Err(TrialError::Engine(e.to_string())),
    }
    let maps = if options.dump_maps {
        Some(read_maps(Path::new(&maps_dir), n)?)
    } else {
        None
    };
    Ok(recording
        .recorder
        .into_output(EngineKind::Sockets, started, maps, Some(dropped), attempt))
}
