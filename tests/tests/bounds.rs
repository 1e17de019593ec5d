//! The world's bounded waits end, naming their bound: a world whose supervisor never answers a
//! fault request fails after `faults.supervisor_timeout_ms`, and a restarted agent that never
//! joins is given up after `faults.rejoin_timeout_ms` (its body crashes, the run goes on). A
//! real world process and real agents, started by hand; this test is their recorder and
//! supervisor (`link::SupervisorLink`), and answers as it pleases.

use link::SupervisorLink;
use proto::faults::{FaultAction, FaultOutcome};
use proto::wire::{DropCounts, FaultReply, WorldEvent};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tests::{binary, temp_dir};

const SECRET: u64 = 4242;

/// Starts `cogswarm world` on `scenario` for `run_id`, its stderr piped.
fn start_world(scenario: &Path, run_id: &str) -> Child {
    Command::new(binary("cogswarm"))
        .args(["world", "--scenario"])
        .arg(scenario)
        .args(["--run-id", run_id])
        .env("COGSWARM_RUN_SECRET", SECRET.to_string())
        .env("COGSWARM_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the world starts")
}

fn start_agent(run_id: &str, robot: u32) -> Child {
    Command::new(binary("cogswarm"))
        .args(["agent", "--run-id", run_id, "--id", &robot.to_string()])
        .env("COGSWARM_RUN_SECRET", SECRET.to_string())
        .env("COGSWARM_LOG", "off")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("an agent starts")
}

/// The next event of the run, waiting at most `within`.
fn next_event(link: &SupervisorLink, within: Duration) -> Option<WorldEvent> {
    let until = Instant::now() + within;
    let mut dropped = DropCounts::default();
    loop {
        if let Some(event) = link.receive(&mut dropped).expect("events") {
            return Some(event);
        }
        if Instant::now() > until {
            return None;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn reply(id: u64) -> FaultReply {
    FaultReply {
        id,
        error: None,
        checkpoint: None,
        checkpoint_error: None,
    }
}

/// Ends the processes of a run and removes what it left.
fn clean_up(run_id: &str, children: &mut [Child]) {
    for child in children {
        let _ = child.kill();
        let _ = child.wait();
    }
    link::run::remove_run_resources(run_id);
}

#[test]
fn a_supervisor_that_never_answers_fails_the_world_naming_the_bound() {
    let dir = temp_dir();
    let scenario = dir.path().join("bounds.toml");
    std::fs::write(
        &scenario,
        "name = \"bounds\"\nsteps = 200\n[[robots]]\ncount = 2\n[faults]\n\
         supervisor_timeout_ms = 400\n[[faults.kill]]\nrobot = 1\ntick = 20\n",
    )
    .unwrap();
    let run_id = format!("t-bound-sup-{}", std::process::id());
    let world = start_world(&scenario, &run_id);
    let link = SupervisorLink::connect(
        &run_id,
        SECRET,
        Instant::now() + Duration::from_secs(30),
        || None,
    )
    .expect("the recorder connects");
    let mut agents = vec![start_agent(&run_id, 0), start_agent(&run_id, 1)];

    // Wait for the kill request of tick 20 and never answer it.
    let mut asked = None;
    while asked.is_none() {
        match next_event(&link, Duration::from_secs(60)) {
            Some(WorldEvent::FaultRequest { tick, action, .. }) => {
                assert_eq!((tick, action), (20, FaultAction::KillAgent { robot: 1 }));
                asked = Some(Instant::now());
            }
            Some(WorldEvent::Failed { reason }) => panic!("the world failed early: {reason}"),
            Some(_) => {}
            None => panic!("no fault request within 60 s"),
        }
    }
    let reason = loop {
        match next_event(&link, Duration::from_secs(20)) {
            Some(WorldEvent::Failed { reason }) => break reason,
            Some(_) => {}
            None => panic!("the world did not give up on its supervisor within 20 s"),
        }
    };
    // The world's clock started before the request reached this test.
    let waited = asked.unwrap().elapsed();
    assert!(waited >= Duration::from_millis(300), "{waited:?}");
    assert!(
        reason.contains("the supervisor did not answer")
            && reason.contains("`faults.supervisor_timeout_ms` = 400"),
        "{reason}"
    );
    drop(link);
    let output = world.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("`faults.supervisor_timeout_ms` = 400"),
        "{stderr}"
    );
    clean_up(&run_id, &mut agents);
}

#[test]
fn a_restarted_agent_that_never_joins_is_given_up_after_the_rejoin_bound() {
    let dir = temp_dir();
    let scenario = dir.path().join("bounds.toml");
    std::fs::write(
        &scenario,
        "name = \"bounds\"\nsteps = 120\n[[robots]]\ncount = 2\n[faults]\n\
         restart = \"on-failure\"\nbackoff_ticks = 5\nrejoin_timeout_ms = 300\n\
         [[faults.kill]]\nrobot = 1\ntick = 20\n",
    )
    .unwrap();
    let run_id = format!("t-bound-rejoin-{}", std::process::id());
    let world = start_world(&scenario, &run_id);
    let mut link = SupervisorLink::connect(
        &run_id,
        SECRET,
        Instant::now() + Duration::from_secs(30),
        || None,
    )
    .expect("the recorder connects");
    let mut agents = vec![start_agent(&run_id, 0), start_agent(&run_id, 1)];

    let mut restart_asked = None;
    let mut restart_record = None;
    let mut finished = None;
    while finished.is_none() {
        match next_event(&link, Duration::from_secs(60)) {
            Some(WorldEvent::FaultRequest { id, tick, action }) => match action {
                FaultAction::KillAgent { robot: 1 } => {
                    assert_eq!(tick, 20);
                    let _ = agents[1].kill();
                    let _ = agents[1].wait();
                    link.answer(reply(id)).unwrap();
                }
                // Said done, but no agent is started: none will join.
                FaultAction::RestartAgent { robot: 1, .. } => {
                    assert_eq!(tick, 25);
                    restart_asked = Some(Instant::now());
                    link.answer(reply(id)).unwrap();
                }
                other => panic!("an unexpected request {other:?} at tick {tick}"),
            },
            Some(WorldEvent::Fault(record)) if record.outcome == FaultOutcome::RestartFailed => {
                restart_record = Some((record, restart_asked.map(|t| t.elapsed())));
            }
            Some(WorldEvent::Finished {
                ticks, complete, ..
            }) => finished = Some((ticks, complete)),
            Some(WorldEvent::Failed { reason }) => panic!("the world failed: {reason}"),
            Some(_) => {}
            None => panic!("the run did not finish within 60 s"),
        }
    }
    assert_eq!(finished, Some((120, true)));
    let (record, waited) = restart_record.expect("the restart failed");
    assert_eq!((record.robot, record.tick), (Some(1), 25));
    assert!(waited.unwrap() >= Duration::from_millis(300), "{waited:?}");
    link.close_events();
    let output = world.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(
        stderr.contains("did not join within 300 ms")
            && stderr.contains("`faults.rejoin_timeout_ms` = 300"),
        "{stderr}"
    );
    clean_up(&run_id, &mut agents);
}

#[test]
fn a_recorder_that_never_reads_fails_the_world_after_the_back_pressure_bound() {
    let dir = temp_dir();
    let scenario = dir.path().join("bounds.toml");
    std::fs::write(
        &scenario,
        "name = \"bounds\"\nsteps = 1000000\n[[robots]]\ncount = 2\n[faults]\n\
         recorder_timeout_ms = 300\n",
    )
    .unwrap();
    let run_id = format!("t-bound-rec-{}", std::process::id());
    let world = start_world(&scenario, &run_id);
    // Connected, and reading nothing past the first tick: the world's `events` fill up.
    let link = SupervisorLink::connect(
        &run_id,
        SECRET,
        Instant::now() + Duration::from_secs(30),
        || None,
    )
    .expect("the recorder connects");
    let mut agents = vec![start_agent(&run_id, 0), start_agent(&run_id, 1)];
    loop {
        match next_event(&link, Duration::from_secs(60)) {
            Some(WorldEvent::Tick(_)) => break,
            Some(_) => {}
            None => panic!("no tick within 60 s"),
        }
    }
    let started = Instant::now();
    let output = world.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("the recorder took no event for 300 ms")
            && stderr.contains("`faults.recorder_timeout_ms` = 300"),
        "{stderr}"
    );
    assert!(started.elapsed() < Duration::from_secs(30));
    drop(link);
    clean_up(&run_id, &mut agents);
}

#[test]
fn bounds_out_of_range_are_refused_naming_the_key_or_flag() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let run = tests::cogswarm(&[
        "run",
        "--engine",
        "inproc",
        "--steps",
        "10",
        "--set",
        "faults.rejoin_timeout_ms=5",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("faults.rejoin_timeout_ms")
            && stderr.contains("100..=3600000")
            && stderr.contains("got 5"),
        "{stderr}"
    );
    let scenario = dir.path().join("bounds.toml");
    std::fs::write(&scenario, "name = \"bounds\"\n").unwrap();
    let world = Command::new(binary("cogswarm"))
        .args(["world", "--scenario"])
        .arg(&scenario)
        .args(["--run-id", "t-bound-flag", "--connect-timeout-s", "0"])
        .env("COGSWARM_LOG", "off")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&world.stderr);
    assert_eq!(world.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("--connect-timeout-s: must lie in 1..=3600 (s), got 0"),
        "{stderr}"
    );
    link::run::remove_run_resources("t-bound-flag");
}
