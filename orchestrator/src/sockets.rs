//! The socket peer: the same lockstep (`world_server::lockstep::run`) with the world in this
//! process and one agent process per robot (`cogswarm agent --socket PATH`, the real brain and
//! the one agent loop of `robot_agent::agent`), over Unix domain sockets (`link::socket`): what a
//! user would write instead of shared memory, kept so that `cogswarm bench` measures iceoryx2
//! against it. Its results equal the other engines' field for field.
//!
//! It has no supervisor: a scenario with faults (or lost agents restarted) is refused before
//! anything starts, and the lockstep's kill, stop, resume and restart end the run with "not
//! supported by the socket peer". Unlike the process engine's separate world process and event
//! stream to the recorder, the world records in this process: the peer is not charged for that.

use crate::inproc::Recording;
use crate::process::{
    executable, log_file, new_run_id, private_dir, read_maps, scratch_base, spawn_role, RunPlace,
    EXIT_GRACE,
};
use crate::recorder::Recorder;
use crate::trial::{EngineKind, TrialError, TrialOptions, TrialOutput};
use link::hub::HubError;
use link::secret::fresh_secret;
use link::socket::{SocketHub, SocketHubOptions};
use link::TransportError;
use proto::faults::{FaultRecord, FaultState, RestartPolicy};
use proto::{Command, PeerPose, Scenario};
use std::path::Path;
use std::process::Child;
use std::time::{Duration, Instant};
use world_server::lockstep::{self, Agents, Interrupt, LockstepError, LostAgent};
use world_server::World;

/// The socket peer's agent processes, by robot id; killed and reaped when dropped.
struct SocketAgents {
    hub: SocketHub,
    children: Vec<Child>,
    goal_types: u32,
}

fn unsupported(what: &str) -> Interrupt {
    Interrupt::Failed(format!("{what} is not supported by the socket peer").into())
}

fn hub_interrupt(e: HubError) -> Interrupt {
    match e {
        HubError::Stopped => Interrupt::Stopped,
        HubError::Transport(e) => e.into(),
    }
}

impl Agents for SocketAgents {
    fn kill(&mut self, _tick: u64, _robot: u32) -> Result<Option<f64>, Interrupt> {
        Err(unsupported("killing an agent"))
    }

    fn stop(&mut self, _tick: u64, _robot: u32) -> Result<(), Interrupt> {
        Err(unsupported("stopping an agent"))
    }

    fn resume(&mut self, _tick: u64, _robot: u32) -> Result<(), Interrupt> {
        Err(unsupported("resuming an agent"))
    }

    fn restart(
        &mut self,
        _tick: u64,
        _robot: u32,
        _restart: u32,
        _record: &mut FaultRecord,
    ) -> Result<bool, Interrupt> {
        Err(unsupported("restarting an agent"))
    }

    fn kill_world(&mut self, _tick: u64) -> Result<(), Interrupt> {
        Err(unsupported("killing the world"))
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
        let first = lost.len();
        self.hub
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
            }
        }
        Ok(())
    }

    fn end(&mut self, ticks: u64, _world: &World) -> Result<(), Interrupt> {
        self.hub.end(ticks);
        Ok(())
    }
}

impl SocketAgents {
    /// Waits up to `grace` for every agent to exit (they write their maps), then kills the rest.
    fn wind_down(&mut self, grace: Duration) {
        let until = Instant::now() + grace;
        while Instant::now() < until
            && self
                .children
                .iter_mut()
                .any(|c| matches!(c.try_wait(), Ok(None)))
        {
            std::thread::sleep(Duration::from_millis(5));
        }
        for child in &mut self.children {
            if matches!(child.try_wait(), Ok(None)) {
                let _ = child.kill();
            }
            let _ = child.wait();
        }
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

/// Runs attempt `attempt` of one trial on the socket peer.
pub fn run_attempt(
    scenario: &Scenario,
    options: &TrialOptions,
    attempt: u32,
) -> Result<TrialOutput, TrialError> {
    if let Some(reason) = refusal(scenario, options) {
        return Err(TrialError::Unsupported(reason));
    }
    let started = Instant::now();
    let run_id = options.run_id.clone().unwrap_or_else(new_run_id);
    link::run::check_run_id(&run_id).map_err(crate::process::ProcessError::from)?;
    let scratch = scratch_base()?.join(&run_id);
    private_dir(&scratch, &run_id)?;
    let _cleanup = ScratchCleanup(scratch.clone());
    let logs = options
        .log_dir
        .clone()
        .unwrap_or_else(|| scratch.join("logs"));
    let maps_dir = scratch.join("maps");
    for dir in [&logs, &maps_dir] {
        std::fs::create_dir_all(dir).map_err(|source| crate::process::ProcessError::Io {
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
    let hub = SocketHub::bind(SocketHubOptions {
        path: scratch.join("world.sock"),
        run_id: run_id.clone(),
        robots: n,
        scenario_toml: scenario.to_toml_string(),
        secret: Some(secret),
        deadline,
        hang: deadline * scenario.faults.hang_ticks_to_crash,
        connect_timeout: proto::faults::WaitBound::ADMISSION.duration(&scenario.faults),
        stop: options.stop.clone(),
    })
    .map_err(crate::process::ProcessError::from)?;
    let mut agents = SocketAgents {
        hub,
        children: Vec::with_capacity(n),
        goal_types: world.goal_types(),
    };
    let exe = executable()?;
    let socket = scratch.join("world.sock");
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
    let children = &mut agents.children;
    let admitted = agents.hub.admit(|| {
        for (robot, child) in children.iter_mut().enumerate() {
            if let Ok(Some(status)) = child.try_wait() {
                return Err(TransportError::Protocol(format!(
                    "robot {robot}'s agent exited ({status}) during admission; see {}",
                    logs.join(format!("robot-{robot}.log")).display()
                )));
            }
        }
        Ok(())
    });
    match admitted {
        Ok(()) => {}
        Err(HubError::Stopped) => return Err(TrialError::Interrupted { tick: 0 }),
        Err(HubError::Transport(e)) => return Err(crate::process::ProcessError::from(e).into()),
    }

    let mut recording = Recording {
        recorder: Recorder::new(scenario, options.trajectory_every),
        progress: options.progress.as_ref(),
    };
    let ended = lockstep::run(
        &mut world,
        &mut faults,
        scenario.steps,
        &options.stop,
        &mut agents,
        &mut recording,
    );
    agents.wind_down(EXIT_GRACE);
    let dropped = agents.hub.drops().clone();
    match ended {
        Ok(_) => {}
        Err(LockstepError::WorldKilled { .. }) => {
            return Err(TrialError::Unsupported(
                "the socket peer cannot kill its world".into(),
            ))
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
