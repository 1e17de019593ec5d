//! `cogswarm agents`: the agents of a range of robots on a host other than the world's. It
//! starts one `cogswarm agent --connect ...` process per robot, joined to the run over Zenoh
//! (`link::remote`), and supervises them with the run's restart rule: an agent that crashes
//! (a signal, an error exit) is started again from its checkpoint, up to a bound, and asks to
//! join again for a while (the world takes it back once it has seen the crash and waits for
//! it). An agent that ended (the run is over, or its body died), was refused, or found the
//! world gone is done.
//! Every child is reaped; a signal (Ctrl-C, SIGTERM, SIGHUP) kills and reaps them all.

use crate::process::{executable, log_file, spawn_role, ProcessError, RunPlace};
use link::remote::RemoteEndpoints;
use std::path::PathBuf;
use std::process::Child;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use robot_agent::agent::{EXIT_REFUSED, EXIT_WORLD_GONE};

/// How to start and supervise the remote agents of one host.
#[derive(Clone, Debug)]
pub struct RemoteAgentsOptions {
    pub run_id: String,
    pub robots: Vec<u32>,
    pub endpoints: RemoteEndpoints,
    /// The secret the run admits them with (the user's `COGSWARM_RUN_SECRET`).
    pub secret: u64,
    /// Where each agent's log goes (`robot-<K>.log`).
    pub log_dir: PathBuf,
    /// Where the agents write their checkpoints (a restart resumes from them).
    pub checkpoint_dir: Option<PathBuf>,
    /// Restart a crashed agent (the run's `faults.restart = "on-failure"`), at most this many
    /// times per robot (0: never).
    pub max_restarts: u32,
    /// How long a restarted agent asks to join again while the world does not yet take it.
    pub rejoin_for: Duration,
    /// How long each agent tries to join at its start.
    pub connect_timeout: Duration,
    pub stop: Arc<AtomicBool>,
}

/// How one robot's agent ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AgentOutcome {
    pub robot: u32,
    pub restarts: u32,
    /// `None`: it ended normally (the run is over, or its body died).
    pub failure: Option<String>,
}

struct Supervised {
    robot: u32,
    child: Option<Child>,
    restarts: u32,
    failure: Option<String>,
}

impl RemoteAgentsOptions {
    fn agent_args(&self, robot: u32, restarted: bool) -> Vec<String> {
        // The run id goes in the environment (`spawn_role`), as for every child of cogswarm.
        let mut args = vec![
            "--id".to_string(),
            robot.to_string(),
            "--connect-timeout-s".to_string(),
            self.connect_timeout.as_secs().max(1).to_string(),
        ];
        args.extend(zenoh_flags("--connect", &self.endpoints));
        if let Some(dir) = &self.checkpoint_dir {
            args.extend(["--checkpoint-dir".to_string(), dir.display().to_string()]);
            if restarted {
                args.push("--resume".to_string());
            }
        }
        if restarted {
            args.extend([
                "--rejoin-for-ms".to_string(),
                self.rejoin_for.as_millis().to_string(),
            ]);
        }
        args
    }
}

/// The command-line flags that hand `endpoints` to a child (`cogswarm world` with `--listen`,
/// `cogswarm agent` with `--connect`): each endpoint, the TLS files and the lease.
pub(crate) fn zenoh_flags(endpoint_flag: &str, endpoints: &RemoteEndpoints) -> Vec<String> {
    let mut args = Vec::new();
    for e in &endpoints.endpoints {
        args.extend([endpoint_flag.to_string(), e.clone()]);
    }
    if let Some(tls) = &endpoints.tls {
        for (flag, path) in [
            ("--tls-ca", &tls.ca),
            ("--tls-cert", &tls.certificate),
            ("--tls-key", &tls.key),
        ] {
            args.extend([flag.to_string(), path.display().to_string()]);
        }
    }
    args.extend(["--lease-ms".to_string(), endpoints.lease_ms.to_string()]);
    args
}

/// Starts the agents of `options.robots` and supervises them until every one is done; returns
/// how each ended.
pub fn supervise(options: &RemoteAgentsOptions) -> Result<Vec<AgentOutcome>, ProcessError> {
    options.endpoints.check().map_err(ProcessError::from)?;
    std::fs::create_dir_all(&options.log_dir).map_err(|source| ProcessError::Io {
        path: options.log_dir.display().to_string(),
        source,
    })?;
    if let Some(dir) = &options.checkpoint_dir {
        std::fs::create_dir_all(dir).map_err(|source| ProcessError::Io {
            path: dir.display().to_string(),
            source,
        })?;
    }
    let exe = executable()?;
    let here = std::env::current_dir().map_err(|source| ProcessError::Io {
        path: ".".into(),
        source,
    })?;
    let place = RunPlace {
        run_id: &options.run_id,
        secret: options.secret,
        scratch: &here,
    };
    let spawn = |robot: u32, restarted: bool| -> Result<Child, ProcessError> {
        let log = log_file(
            &options.log_dir.join(format!("robot-{robot}.log")),
            restarted,
        )?;
        spawn_role(
            &exe,
            &place,
            "agent",
            &options.agent_args(robot, restarted),
            log,
            &[],
            format!("the remote agent of robot {robot}"),
        )
    };
    let mut agents = Vec::with_capacity(options.robots.len());
    for &robot in &options.robots {
        let child = spawn(robot, false)?;
        agents.push(Supervised {
            robot,
            child: Some(child),
            restarts: 0,
            failure: None,
        });
    }
    tracing::info!(
        run_id = %options.run_id,
        robots = options.robots.len(),
        endpoints = ?options.endpoints.endpoints,
        "remote agents started"
    );
    let started = Instant::now();
    loop {
        if options.stop.load(Ordering::SeqCst) {
            for a in &mut agents {
                if let Some(mut child) = a.child.take() {
                    let _ = child.kill();
                    let _ = child.wait();
                    a.failure = Some("stopped by a signal".into());
                }
            }
            break;
        }
        let mut running = 0;
        for a in &mut agents {
            let Some(child) = a.child.as_mut() else {
                continue;
            };
            let status = match child.try_wait() {
                Ok(None) => {
                    running += 1;
                    continue;
                }
                Ok(Some(status)) => status,
                Err(e) => {
                    a.failure = Some(format!("cannot wait for it: {e}"));
                    a.child = None;
                    continue;
                }
            };
            a.child = None;
            match status.code() {
                Some(0) => {
                    tracing::info!(robot = a.robot, "the agent ended");
                }
                Some(code) if code == i32::from(EXIT_WORLD_GONE) => {
                    tracing::warn!(robot = a.robot, "the agent found the world gone");
                    a.failure = Some("the world is gone (see its log)".into());
                }
                Some(code) if code == i32::from(EXIT_REFUSED) => {
                    tracing::warn!(robot = a.robot, "the world refused the agent");
                    a.failure = Some("refused by the world (see its log)".into());
                }
                _ if a.restarts < options.max_restarts => {
                    a.restarts += 1;
                    tracing::warn!(
                        robot = a.robot,
                        %status,
                        restart = a.restarts,
                        "the agent crashed: restarting it"
                    );
                    match spawn(a.robot, true) {
                        Ok(child) => {
                            a.child = Some(child);
                            running += 1;
                        }
                        Err(e) => a.failure = Some(format!("cannot restart it: {e}")),
                    }
                }
                _ => {
                    tracing::warn!(robot = a.robot, %status, "the agent crashed");
                    a.failure = Some(format!("crashed ({status})"));
                }
            }
        }
        if running == 0 {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    tracing::info!(
        seconds = started.elapsed().as_secs_f64(),
        "every remote agent is done"
    );
    Ok(agents
        .into_iter()
        .map(|a| AgentOutcome {
            robot: a.robot,
            restarts: a.restarts,
            failure: a.failure,
        })
        .collect())
}

/// Parses a list of robots: ids and inclusive ranges, comma-separated (`30-59`, `0,4,7-9`).
pub fn parse_robot_list(text: &str) -> Result<Vec<u32>, String> {
    let mut robots = Vec::new();
    for part in text.split(',').map(str::trim) {
        let number = |s: &str| {
            s.trim()
                .parse::<u32>()
                .map_err(|e| format!("{s:?} in {text:?} is not a robot id: {e}"))
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (number(a)?, number(b)?);
                if a > b {
                    return Err(format!("{part:?}: a range runs from the smaller id"));
                }
                if b - a >= 10_000 {
                    return Err(format!("{part:?}: more than 10000 robots"));
                }
                robots.extend(a..=b);
            }
            None => robots.push(number(part)?),
        }
    }
    robots.sort_unstable();
    let len = robots.len();
    robots.dedup();
    if robots.len() != len {
        return Err(format!("{text:?} names a robot twice"));
    }
    Ok(robots)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_lists_take_ids_and_ranges() {
        assert_eq!(parse_robot_list("30-33").unwrap(), vec![30, 31, 32, 33]);
        assert_eq!(parse_robot_list("0, 4,7-8").unwrap(), vec![0, 4, 7, 8]);
        assert!(parse_robot_list("5-3").unwrap_err().contains("smaller"));
        assert!(parse_robot_list("1,1").unwrap_err().contains("twice"));
        assert!(parse_robot_list("x")
            .unwrap_err()
            .contains("not a robot id"));
        assert!(parse_robot_list("0-20000").unwrap_err().contains("10000"));
    }
}
