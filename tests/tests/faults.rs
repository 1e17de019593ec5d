//! Fault injection and recovery, end to end on real processes: scheduled and random kills,
//! restarts from checkpoints, hangs (injected and spontaneous), a killed world, a killed
//! `cogswarm`, stale shared memory, corrupt checkpoints, bad fault flags. Each test is bounded in
//! time; the faulty runs are compared with the in-process engine, which applies the same fault
//! semantics and must give the same results.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tests::{
    binary, children_of_orchestrator, cogswarm_run, comparable, eventually, fault_records,
    read_json, run_ok, temp_dir,
};

fn lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(str::to_string)
        .collect()
}

/// The rows of a CSV whose first column (the tick) is below `tick`.
fn rows_before(path: &Path, tick: u64) -> Vec<String> {
    lines(path)
        .into_iter()
        .skip(1)
        .filter(|l| l.split(',').next().unwrap().parse::<u64>().unwrap() < tick)
        .collect()
}

/// Asserts that both engines wrote the same results into `a` and `b`.
fn assert_engines_agree(a: &Path, b: &Path) {
    assert_eq!(
        comparable(read_json(&a.join("summary.json"))),
        comparable(read_json(&b.join("summary.json"))),
        "the engines agree on the summary"
    );
    assert_eq!(
        fault_records(a),
        fault_records(b),
        "the engines agree on the faults"
    );
    assert!(
        lines(&a.join("modes.csv")) == lines(&b.join("modes.csv")),
        "the engines agree on modes.csv"
    );
}

/// No log of the run mentions a panic.
fn assert_no_panic(dir: &Path) {
    for entry in std::fs::read_dir(dir.join("logs")).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            !text.contains("panicked"),
            "{}: a process panicked:\n{text}",
            path.display()
        );
    }
}

/// Waits for a child with a bound; kills it and fails if it outlives the bound.
fn wait_bounded(child: &mut std::process::Child, bound: Duration) -> std::process::ExitStatus {
    let until = Instant::now() + bound;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() > until {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the process did not finish within {bound:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A `cogswarm` child killed (with its swarm, by the parent-death signal) if the test fails.
struct Guard(std::process::Child);

impl Drop for Guard {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

impl std::ops::Deref for Guard {
    type Target = std::process::Child;
    fn deref(&self) -> &std::process::Child {
        &self.0
    }
}

impl std::ops::DerefMut for Guard {
    fn deref_mut(&mut self) -> &mut std::process::Child {
        &mut self.0
    }
}

/// The pid of the live agent of `robot` among the orchestrator's children.
fn agent_pid(orchestrator: u32, robot: u32) -> Option<u32> {
    children_of_orchestrator(orchestrator)
        .into_iter()
        .filter(|(_, comm)| comm == "robot-agent")
        .map(|(pid, _)| pid)
        .find(|&pid| tests::runs_with_id(pid, robot))
}

#[test]
fn a_killed_agent_crashes_at_its_tick_and_the_others_go_on_as_without_it() {
    let dir = temp_dir();
    let d = dir.path();
    let base = [
        "--robots",
        "12",
        "--steps",
        "1200",
        "--seed",
        "5",
        "--trajectory-every",
        "1",
    ];
    let kill = ["--kill", "3@400"];
    let clean = run_ok(
        &d.join("clean"),
        &[&base[..], &["--engine", "inproc"]].concat(),
    );
    let faulty = run_ok(
        &d.join("process"),
        &[&base[..], &kill, &["--engine", "process"]].concat(),
    );
    run_ok(
        &d.join("inproc"),
        &[&base[..], &kill, &["--engine", "inproc"]].concat(),
    );

    assert_eq!(faulty["complete"], true);
    let robot = &faulty["robots_detail"][3];
    assert_eq!(robot["fate"], "crashed");
    assert_eq!(robot["died_at"], 400);
    assert_eq!(faulty["crashed"], 1);
    assert_eq!(faulty["faults"]["kills"], 1);
    let records = fault_records(&d.join("process"));
    assert_eq!(records.len(), 1);
    assert_eq!(records[0]["kind"], "kill");
    assert_eq!(records[0]["tick"], 400);
    assert_eq!(records[0]["outcome"], "crashed");
    let wall = &read_json(&d.join("process/faults.json"))["faults"][0]["wall"];
    assert!(wall["detection_ms"].as_f64().unwrap() < 2000.0, "{wall}");
    assert_engines_agree(&d.join("process"), &d.join("inproc"));

    // Up to the kill, the faulty run is the clean run.
    for file in ["modes.csv", "trajectories.csv"] {
        assert!(
            rows_before(&d.join("process").join(file), 400)
                == rows_before(&d.join("clean").join(file), 400),
            "{file} is the clean run's up to the kill"
        );
    }
    // After it, a robot's outcome changes only once the crash reached it: robots whose path never
    // left the clean run's have the clean run's fate and discoveries.
    let path_of = |run: &str, id: u32| -> Vec<String> {
        lines(&d.join(run).join("trajectories.csv"))
            .into_iter()
            .skip(1)
            .filter(|l| l.split(',').nth(1) == Some(id.to_string().as_str()))
            .collect()
    };
    let mut untouched = 0;
    for id in (0..12u32).filter(|&id| id != 3) {
        let (a, b) = (path_of("process", id), path_of("clean", id));
        let first_difference = a.iter().zip(&b).position(|(x, y)| x != y);
        if let Some(row) = first_difference {
            let tick: u64 = a[row].split(',').next().unwrap().parse().unwrap();
            assert!(
                tick >= 400,
                "robot {id} left the clean run before the kill, at {tick}"
            );
        } else if a.len() == b.len() {
            untouched += 1;
            let (f, c) = (
                &faulty["robots_detail"][id as usize],
                &clean["robots_detail"][id as usize],
            );
            for key in ["fate", "died_at", "discovered_at", "all_goals_at"] {
                assert_eq!(f[key], c[key], "robot {id}: {key}");
            }
        }
    }
    eprintln!("{untouched} of 11 robots never felt the crash");
}

#[test]
fn random_kills_with_restarts_recover_from_checkpoints_and_leave_nothing() {
    let dir = temp_dir();
    let d = dir.path();
    let run_id = format!("t-fault-rand-{}", std::process::id());
    let args = [
        "--robots",
        "20",
        "--steps",
        "3000",
        "--seed",
        "6",
        "--kill-rate",
        "0.1",
        "--restart",
        "on-failure",
        "--checkpoint-every",
        "200",
    ];
    let started = Instant::now();
    let child = cogswarm_run(
        &d.join("process"),
        &[&args[..], &["--run-id", &run_id]].concat(),
    )
    .spawn()
    .unwrap();
    let mut child = Guard(child);
    let pid = child.id();
    // The run is closed to other users: its root is 0700, its shared memory not writable by them.
    assert!(eventually(
        Duration::from_secs(20),
        || children_of_orchestrator(pid).len() == 21
    ));
    use std::os::unix::fs::PermissionsExt;
    let root = link::run::run_root(&run_id).unwrap();
    let mode = std::fs::metadata(&root).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o700, "{}", root.display());
    let writable_by_others = || {
        link::run::run_leftovers(&run_id)
            .into_iter()
            .filter(|file| {
                std::fs::metadata(file).is_ok_and(|m| m.permissions().mode() & 0o022 != 0)
            })
            .collect::<Vec<_>>()
    };
    assert!(
        eventually(Duration::from_secs(5), || writable_by_others().is_empty()),
        "writable by others: {:?}",
        writable_by_others()
    );
    let status = wait_bounded(&mut child, Duration::from_secs(120));
    assert!(status.success(), "{}", {
        let mut s = String::new();
        std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut s).unwrap();
        s
    });
    eprintln!(
        "random kills with restarts: {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert!(
        children_of_orchestrator(pid).is_empty(),
        "no process is left"
    );
    assert!(
        link::run::run_leftovers(&run_id).is_empty(),
        "no shared memory is left"
    );

    let summary = read_json(&d.join("process/summary.json"));
    assert_eq!(summary["complete"], true);
    assert_eq!(summary["faults"]["kills"], 2, "10 % of 20 robots");
    let records = fault_records(&d.join("process"));
    let restarts: Vec<&Value> = records.iter().filter(|r| r["kind"] == "restart").collect();
    assert_eq!(restarts.len(), 2, "{records:?}");
    for r in &restarts {
        assert_eq!(r["outcome"], "restarted");
        let id = r["robot"].as_u64().unwrap() as usize;
        let robot = &summary["robots_detail"][id];
        assert_eq!(robot["restarts"], 1);
        let kept = r["checkpoint"]["place_cells"]
            .as_u64()
            .expect("a checkpoint");
        assert!(kept > 1, "the checkpoint holds a map: {r}");
        assert!(r["place_cells_after"].as_u64().unwrap() >= kept, "{r}");
        assert!(robot["place_cells"].as_u64().unwrap() >= kept, "{robot}");
    }
    assert_no_panic(&d.join("process"));
    run_ok(
        &d.join("inproc"),
        &[&args[..], &["--engine", "inproc"]].concat(),
    );
    assert_engines_agree(&d.join("process"), &d.join("inproc"));
}

#[test]
fn an_injected_hang_is_detected_killed_and_recovered_and_a_short_one_goes_on() {
    let dir = temp_dir();
    let d = dir.path();
    let args = [
        "--robots",
        "10",
        "--steps",
        "1500",
        "--seed",
        "7",
        "--hang",
        "2@300:50",
        "--hang",
        "4@200:2",
        "--restart",
        "on-failure",
        "--backoff-ticks",
        "20",
    ];
    run_ok(
        &d.join("process"),
        &[&args[..], &["--engine", "process"]].concat(),
    );
    run_ok(
        &d.join("inproc"),
        &[&args[..], &["--engine", "inproc"]].concat(),
    );
    let records = fault_records(&d.join("process"));
    let of = |robot: u64, kind: &str| {
        records
            .iter()
            .find(|r| r["robot"] == robot && r["kind"] == kind)
            .unwrap_or_else(|| panic!("no {kind} of robot {robot} in {records:?}"))
    };
    // Robot 4 missed 2 deadlines (fewer than hang_ticks_to_crash = 3): it went on.
    assert_eq!(of(4, "hang")["outcome"], "resumed");
    // Robot 2 missed 3: declared hung at 303, killed, restarted after 20 ticks.
    let hang = of(2, "hang");
    assert_eq!(hang["detected_at"], 303);
    assert_eq!(hang["outcome"], "down");
    assert_eq!(hang["restart_at"], 323);
    let restart = of(2, "restart");
    assert_eq!(restart["tick"], 323);
    assert_eq!(restart["outcome"], "restarted");
    let summary = read_json(&d.join("process/summary.json"));
    assert_eq!(summary["robots_detail"][2]["restarts"], 1);
    // robots.csv says the same in its `restarts` column.
    let csv = std::fs::read_to_string(d.join("process/robots.csv")).unwrap();
    let column = csv
        .lines()
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == "restarts")
        .expect("robots.csv has a restarts column");
    let restarts: Vec<&str> = csv
        .lines()
        .map(|l| l.split(',').nth(column).unwrap())
        .collect();
    assert_eq!(restarts[0], "restarts");
    assert_eq!(restarts[3], "1", "{csv}");
    assert_eq!(
        restarts.iter().filter(|&&r| r == "0").count(),
        csv.lines().count() - 2
    );
    assert_eq!(summary["faults"]["hangs"], 2);
    assert_eq!(summary["faults"]["hangs_detected"], 1);
    assert_eq!(
        read_json(&d.join("process/transport.json"))["dropped"]["wrong_tick"],
        0
    );
    assert_engines_agree(&d.join("process"), &d.join("inproc"));
    assert_no_panic(&d.join("process"));
}

#[test]
fn an_agent_that_stops_on_its_own_is_declared_hung_killed_and_replaced() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let run_id = format!("t-fault-stall-{}", std::process::id());
    let child = cogswarm_run(
        &out,
        &[
            "--run-id",
            &run_id,
            "--robots",
            "6",
            "--steps",
            "400000",
            "--deadline-ms",
            "150",
            "--restart",
            "on-failure",
        ],
    )
    .spawn()
    .unwrap();
    let mut child = Guard(child);
    let pid = child.id();
    // The clock runs once robot 2 wrote its first checkpoint (tick 500).
    let first_checkpoint = link::run::scratch_base()
        .unwrap()
        .join(&run_id)
        .join("checkpoints/robot-2.ckpt");
    assert!(eventually(Duration::from_secs(30), || first_checkpoint.exists()));
    let hung = agent_pid(pid, 2).unwrap();
    let stopped = Instant::now();
    // SAFETY: stopping a process of this test's run.
    unsafe { libc::kill(hung as i32, libc::SIGSTOP) };
    assert!(
        eventually(Duration::from_secs(10), || agent_pid(pid, 2)
            .is_some_and(|p| p != hung)),
        "a new agent replaces the hung one"
    );
    let replaced = stopped.elapsed();
    // Let the new agent join and the run go on a little.
    std::thread::sleep(Duration::from_millis(800));
    eprintln!(
        "spontaneous hang: replaced after {:.0} ms",
        replaced.as_secs_f64() * 1e3
    );
    assert!(
        !Path::new(&format!("/proc/{hung}/cmdline")).exists() || {
            let stat = std::fs::read_to_string(format!("/proc/{hung}/stat")).unwrap_or_default();
            stat.rsplit(')')
                .next()
                .is_some_and(|r| r.trim_start().starts_with('Z'))
        },
        "the hung agent was killed"
    );
    // SAFETY: signalling our own child.
    unsafe { libc::kill(pid as i32, libc::SIGINT) };
    let _ = wait_bounded(&mut child, Duration::from_secs(10));
    assert!(eventually(Duration::from_secs(3), || {
        children_of_orchestrator(pid).is_empty()
    }));
    let faults = read_json(&out.join("faults.json"))["faults"].clone();
    let stall = faults
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["kind"] == "stall")
        .unwrap_or_else(|| panic!("no stall in {faults}"));
    assert_eq!(stall["robot"], 2);
    assert_eq!(stall["outcome"], "down");
    assert_eq!(
        read_json(&out.join("summary.json"))["faults"]["unplanned_losses"],
        1
    );
    let ms = stall["wall"]["detection_ms"].as_f64().unwrap();
    eprintln!("spontaneous hang: detected after {ms:.0} ms (3 deadlines of 150 ms)");
    assert!((450.0..5000.0).contains(&ms), "{ms} ms");
    assert!(faults
        .as_array()
        .unwrap()
        .iter()
        .any(|r| r["kind"] == "restart" && r["robot"] == 2 && r["outcome"] == "restarted"));
}

/// An agent killed from outside the plan is a loss the summary counts apart from the plan's:
/// `faults.unplanned_losses` (and `crashes_detected`) is 1, the planned kill is not in it.
#[test]
fn an_agent_killed_outside_the_plan_is_counted_as_an_unplanned_loss() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let run_id = format!("t-fault-outside-{}", std::process::id());
    let child = cogswarm_run(
        &out,
        &[
            "--run-id",
            &run_id,
            "--robots",
            "4",
            "--steps",
            "400000",
            "--deadline-ms",
            "150",
            "--restart",
            "on-failure",
            "--kill",
            "3@1",
        ],
    )
    .spawn()
    .unwrap();
    let mut child = Guard(child);
    let pid = child.id();
    // The clock runs once robot 1 wrote its first checkpoint (tick 500).
    let first_checkpoint = link::run::scratch_base()
        .unwrap()
        .join(&run_id)
        .join("checkpoints/robot-1.ckpt");
    assert!(eventually(Duration::from_secs(30), || first_checkpoint.exists()));
    let victim = agent_pid(pid, 1).unwrap();
    // SAFETY: killing a process of this test's run.
    assert_eq!(unsafe { libc::kill(victim as i32, libc::SIGKILL) }, 0);
    assert!(
        eventually(Duration::from_secs(20), || agent_pid(pid, 1)
            .is_some_and(|p| p != victim)),
        "a new agent replaces the killed one"
    );
    // SAFETY: signalling our own child.
    unsafe { libc::kill(pid as i32, libc::SIGINT) };
    let _ = wait_bounded(&mut child, Duration::from_secs(10));
    let summary = read_json(&out.join("summary.json"));
    let faults = &summary["faults"];
    assert_eq!(faults["unplanned_losses"], 1, "{faults}");
    assert_eq!(faults["crashes_detected"], 1, "{faults}");
    assert_eq!(faults["kills"], 1, "the planned kill: {faults}");
    let records = read_json(&out.join("faults.json"))["faults"].clone();
    assert!(
        records
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r["kind"] == "crash" && r["robot"] == 1),
        "{records}"
    );
}

#[test]
fn a_killed_world_fails_the_trial_with_the_reason_and_every_agent_exits_within_2_s() {
    let dir = temp_dir();
    let d = dir.path();
    let run_id = format!("t-fault-world-{}", std::process::id());
    let args = [
        "--robots",
        "12",
        "--steps",
        "3000",
        "--seed",
        "2",
        "--kill-world",
        "300",
    ];
    let child = cogswarm_run(
        &d.join("process"),
        &[&args[..], &["--run-id", &run_id]].concat(),
    )
    .spawn()
    .unwrap();
    let mut child = Guard(child);
    let pid = child.id();
    let status = wait_bounded(&mut child, Duration::from_secs(60));
    assert!(!status.success(), "a trial whose world was killed fails");
    assert!(children_of_orchestrator(pid).is_empty(), "nothing lingers");
    assert!(link::run::run_leftovers(&run_id).is_empty());
    // What was gathered until the world died is kept, marked incomplete.
    let gathered = read_json(&d.join("process/summary.json"));
    assert_eq!(gathered["complete"], false, "{gathered}");
    assert_eq!(
        tests::temporary_files(&d.join("process")),
        Vec::<std::path::PathBuf>::new()
    );
    let failure = read_json(&d.join("process/failure.json"));
    assert_eq!(failure["world_killed_at"], 300, "{failure}");
    assert_eq!(failure["world_failure"], true);
    assert!(failure["reason"]
        .as_str()
        .unwrap()
        .contains("killed at tick 300"));
    let agents = &failure["agents"];
    assert_eq!(agents["running"], 12, "{agents}");
    assert_eq!(agents["exited_on_their_own"], 12, "{agents}");
    assert_eq!(agents["killed"], 0, "{agents}");
    let slowest = agents["slowest_exit_ms"].as_f64().unwrap();
    eprintln!("killed world: the last agent exited after {slowest:.0} ms");
    assert!(slowest < 2000.0);
    // The in-process engine fails the same way.
    let output = cogswarm_run(
        &d.join("inproc"),
        &[&args[..], &["--engine", "inproc"]].concat(),
    )
    .output()
    .unwrap();
    assert!(!output.status.success());
    assert_eq!(
        read_json(&d.join("inproc/failure.json"))["world_killed_at"],
        300
    );
    // ... and keeps the same bits of what was gathered.
    assert_eq!(
        comparable(read_json(&d.join("inproc/summary.json"))),
        comparable(gathered)
    );
}

#[test]
fn a_killed_cogswarm_leaves_nothing_running_and_the_next_run_cleans_its_leftovers() {
    let dir = temp_dir();
    let run_id = format!("t-fault-sigkill-{}", std::process::id());
    let child = cogswarm_run(
        &dir.path().join("killed"),
        &["--robots", "12", "--steps", "10000000", "--run-id", &run_id],
    )
    .spawn()
    .unwrap();
    let mut child = Guard(child);
    let pid = child.id();
    let started = eventually(Duration::from_secs(20), || {
        children_of_orchestrator(pid).len() == 13
    });
    if !started {
        let status = child.try_wait().unwrap();
        let mut stderr = String::new();
        if status.is_some() {
            std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut stderr).unwrap();
        }
        let world = std::fs::read_to_string(dir.path().join("killed/logs/world.log"));
        panic!(
            "the swarm did not start: {:?}, cogswarm {status:?}: {stderr}\nworld: {world:?}",
            children_of_orchestrator(pid)
        );
    }
    std::thread::sleep(Duration::from_millis(500));
    // SAFETY: killing our own child.
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    let killed = Instant::now();
    let _ = child.wait();
    assert!(
        eventually(Duration::from_secs(2), || children_of_orchestrator(pid)
            .is_empty()),
        "no world or agent outlives cogswarm by 2 s: {:?}",
        children_of_orchestrator(pid)
    );
    eprintln!(
        "killed cogswarm: its children were gone after {:.0} ms",
        killed.elapsed().as_secs_f64() * 1e3
    );
    // What it left (unless another cogswarm run on this machine already cleaned it up).
    eprintln!(
        "killed cogswarm: {} files left behind",
        link::run::run_leftovers(&run_id).len()
    );
    // The next run removes them, and is not blocked by them.
    run_ok(
        &dir.path().join("next"),
        &["--robots", "3", "--steps", "50"],
    );
    assert!(
        link::run::run_leftovers(&run_id).is_empty(),
        "{:?}",
        link::run::run_leftovers(&run_id)
    );
    assert!(!link::run::scratch_base().unwrap().join(&run_id).exists());
}

const ONE_ROBOT: &str = r#"
name = "one"
steps = 600
[arena]
width = 6.0
height = 6.0
landmark_ring = { count = 8, radius = 5.0 }
[[goal]]
type = 1
x = 1.0
y = 1.0
[[robots]]
count = 1
"#;

/// Runs a hand-started world and robot 0's agent (`--resume` from `checkpoints`) of the one-robot
/// scenario, both with `secret` (none when `None`); returns the agent's stderr once both ended
/// successfully.
fn resume_one_robot(dir: &Path, checkpoints: &Path, run_id: &str, secret: Option<u64>) -> String {
    let scenario = dir.join("one.toml");
    std::fs::write(&scenario, ONE_ROBOT).unwrap();
    let with_secret = |command: &mut Command| {
        if let Some(secret) = secret {
            command.env(link::secret::SECRET_ENV, secret.to_string());
        } else {
            command.env_remove(link::secret::SECRET_ENV);
        }
        command.env("COGSWARM_LOG", "warn");
    };
    let mut world = Command::new(binary("world-server"));
    world
        .args(["--no-recorder", "--run-id", run_id, "--scenario"])
        .arg(&scenario)
        .stderr(Stdio::null());
    with_secret(&mut world);
    let mut world = world.spawn().unwrap();
    let mut agent = Command::new(binary("robot-agent"));
    agent
        .args([
            "--run-id",
            run_id,
            "--id",
            "0",
            "--resume",
            "--checkpoint-dir",
        ])
        .arg(checkpoints)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    with_secret(&mut agent);
    let agent = agent.spawn().unwrap().wait_with_output().unwrap();
    let world_status = wait_bounded(&mut world, Duration::from_secs(30));
    link::run::remove_run_resources(run_id);
    let stderr = String::from_utf8_lossy(&agent.stderr).into_owned();
    assert!(agent.status.success(), "the agent goes on: {stderr}");
    assert!(world_status.success());
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

#[test]
fn a_corrupt_checkpoint_is_refused_and_the_agent_starts_with_an_empty_map() {
    let dir = temp_dir();
    let checkpoints: PathBuf = dir.path().join("checkpoints");
    std::fs::create_dir_all(&checkpoints).unwrap();
    // A checkpoint cut short after its magic bytes.
    let file = checkpoints.join("robot-0.ckpt");
    std::fs::write(&file, b"CSWMCKPT\x02\x00\x00\x00garbage").unwrap();
    let run_id = format!("t-fault-ckpt-{}", std::process::id());
    let stderr = resume_one_robot(dir.path(), &checkpoints, &run_id, Some(41));
    assert!(stderr.contains("refused the checkpoint"), "{stderr}");
    assert!(
        stderr.contains("truncated"),
        "the reason is given: {stderr}"
    );
    assert!(stderr.contains("empty map"), "{stderr}");
    // It went on, and checkpointed again at tick 500: a whole checkpoint replaced the bad one.
    let bytes = std::fs::read(&file).unwrap();
    assert!(bytes.starts_with(b"CSWMCKPT") && bytes.len() > 100);

    // That whole, sound checkpoint, keyed by secret 41, planted into a run of another secret:
    // refused for its keyed checksum, and the agent starts afresh.
    let run_id = format!("t-fault-ckpt2-{}", std::process::id());
    let stderr = resume_one_robot(dir.path(), &checkpoints, &run_id, Some(42));
    assert!(
        stderr.contains("refused the checkpoint") && stderr.contains("keyed checksum"),
        "{stderr}"
    );
    assert!(stderr.contains("empty map"), "{stderr}");
    // With the secret it was made with, it loads.
    let kept = dir.path().join("kept");
    std::fs::create_dir_all(&kept).unwrap();
    let run_id = format!("t-fault-ckpt3-{}", std::process::id());
    std::fs::copy(&file, kept.join("robot-0.ckpt")).unwrap();
    let stderr = resume_one_robot(dir.path(), &kept, &run_id, Some(42));
    assert!(!stderr.contains("refused the checkpoint"), "{stderr}");
}

#[test]
fn bad_fault_flags_and_keys_are_refused_naming_them() {
    let dir = temp_dir();
    let d = dir.path();
    let refused = |args: &[&str], expect: &str| {
        let output = cogswarm_run(&d.join("never"), &[args, &["--engine", "inproc"]].concat())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{args:?} was accepted");
        assert!(stderr.contains(expect), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    };
    refused(&["--robots", "5", "--kill", "9@10"], "faults.kill[0].robot");
    refused(
        &["--steps", "100", "--kill", "1@100"],
        "faults.kill[0].tick",
    );
    refused(&["--kill", "3-50"], "--kill");
    refused(&["--hang", "3@50"], "ROBOT@TICK:TICKS");
    refused(&["--kill-rate", "1.5"], "faults.kill_rate");
    refused(&["--restart", "always"], "--restart");
    refused(
        &["--steps", "100", "--kill-world", "100"],
        "faults.kill_world",
    );
    let file = d.join("unknown.toml");
    std::fs::write(&file, format!("{ONE_ROBOT}\n[faults]\nkill_rat = 0.1\n")).unwrap();
    refused(&[file.to_str().unwrap()], "kill_rat");
    let file = d.join("zero.toml");
    std::fs::write(
        &file,
        format!("{ONE_ROBOT}\n[faults]\ncheckpoint_every = 0\n"),
    )
    .unwrap();
    refused(&[file.to_str().unwrap()], "faults.checkpoint_every");
}

#[test]
fn a_sweep_retries_a_trial_whose_world_was_killed_and_goes_on() {
    let dir = temp_dir();
    let d = dir.path();
    std::fs::write(
        d.join("one.toml"),
        ONE_ROBOT.replace("count = 1", "count = 4"),
    )
    .unwrap();
    std::fs::write(
        d.join("retry.toml"),
        "name = \"retry\"\nbase = \"one.toml\"\ntrials = 2\nsteps = 300\ndetail_trials = []\n\
         [set]\n\"faults.kill_world\" = 100\n",
    )
    .unwrap();
    let out = d.join("sweep");
    let output = Command::new(binary("cogswarm"))
        .arg("sweep")
        .arg(d.join("retry.toml"))
        .args(["--engine", "process", "--jobs", "1", "--quiet", "--out"])
        .arg(&out)
        .env("COGSWARM_LOG", "warn")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(stderr.contains("retrying it from scratch once"), "{stderr}");
    for k in 0..2 {
        let trial = out.join(format!("trials/base/trial-{k}"));
        assert_eq!(read_json(&trial.join("summary.json"))["complete"], true);
        assert_eq!(
            read_json(&trial.join("faults.json"))["attempt"],
            1,
            "trial {k} is the retry"
        );
        // Both attempts' logs are kept: the first's world was killed at tick 100.
        let logs = out.join(format!("logs/base/trial-{k}"));
        for attempt in [logs.clone(), logs.join("attempt-1")] {
            for file in ["world.log", "robot-0.log", "robot-3.log"] {
                assert!(
                    attempt.join(file).exists(),
                    "{}: kept",
                    attempt.join(file).display()
                );
            }
        }
    }
}

#[test]
fn forged_supervisor_answers_are_dropped_and_counted() {
    use iceoryx2::prelude::*;
    use link::ports::services;
    use link::run as transport;
    use proto::wire::{codec, FaultReply, SupervisorEnvelope, PROTOCOL_VERSION};
    let dir = temp_dir();
    let out = dir.path().join("run");
    let run_id = format!("t-fault-forge-{}", std::process::id());
    let child = cogswarm_run(
        &out,
        &[
            "--robots", "4", "--steps", "40000", "--kill", "1@30000", "--run-id", &run_id,
        ],
    )
    .spawn()
    .unwrap();
    let mut child = Guard(child);
    // An outsider who knows the run id, not the secret, answers the world's fault requests.
    link::process::set_iceoryx_log_level(false);
    let config = transport::run_config(&run_id).unwrap();
    let name = transport::service_name(&run_id, services::SUPERVISOR).unwrap();
    let until = Instant::now() + Duration::from_secs(20);
    let node = loop {
        if let Ok(node) = transport::create_node(&config, "forger") {
            break node;
        }
        assert!(Instant::now() < until);
        std::thread::sleep(Duration::from_millis(20));
    };
    let service = loop {
        if let Ok(s) = node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .open()
        {
            // Once the world listens: what is sent before is lost.
            if s.dynamic_config().number_of_subscribers() > 0 {
                break s;
            }
        }
        assert!(
            Instant::now() < until,
            "the supervisor service never appeared"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(1024)
        .create()
        .unwrap();
    // Forged answers to the world's next requests, until the run ends.
    let until = Instant::now() + Duration::from_secs(60);
    let mut id = 0;
    while child.try_wait().unwrap().is_none() && Instant::now() < until {
        id = id % 8 + 1;
        let bytes = codec::encode(&SupervisorEnvelope {
            protocol: PROTOCOL_VERSION,
            run_tag: transport::run_tag(&run_id),
            secret: 12345,
            reply: FaultReply {
                id,
                error: None,
                checkpoint: None,
                checkpoint_error: None,
            },
        });
        if let Ok(sample) = publisher.loan_slice_uninit(bytes.len()) {
            let _ = sample.write_from_slice(&bytes).send();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = wait_bounded(&mut child, Duration::from_secs(60));
    drop(publisher);
    drop(service);
    drop(node);
    assert!(status.success());
    let dropped = read_json(&out.join("transport.json"))["dropped"].clone();
    assert!(dropped["wrong_robot"].as_u64().unwrap() >= 1, "{dropped}");
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["robots_detail"][1]["died_at"], 30000);
}

#[test]
fn a_stopped_world_is_ended_by_the_progress_watchdog() {
    let dir = temp_dir();
    let d = dir.path();
    let run_id = format!("t-watchdog-{}", std::process::id());
    let out = d.join("run");
    let child = cogswarm_run(
        &out,
        &[
            "--robots",
            "4",
            "--steps",
            "10000000",
            "--watchdog",
            "2",
            "--run-id",
            &run_id,
        ],
    )
    .spawn()
    .unwrap();
    let mut child = Guard(child);
    let pid = child.id();
    // Once every agent runs, the world is stopped (as a debugger or a bug would stop it).
    assert!(
        eventually(Duration::from_secs(30), || children_of_orchestrator(pid)
            .len()
            == 5),
        "the run started"
    );
    let world = children_of_orchestrator(pid)
        .into_iter()
        .find(|(_, name)| name == "world-server")
        .expect("a world")
        .0;
    // SAFETY: kill(2) on a process of this test's run.
    assert_eq!(unsafe { libc::kill(world as i32, libc::SIGSTOP) }, 0);
    let status = wait_bounded(&mut child, Duration::from_secs(60));
    assert_eq!(status.code(), Some(1), "the run fails");
    assert!(children_of_orchestrator(pid).is_empty(), "nothing lingers");
    assert!(link::run::run_leftovers(&run_id).is_empty());
    let failure = read_json(&out.join("failure.json"));
    assert_eq!(failure["watchdog_s"], 2.0, "{failure}");
    // What was gathered before the world stopped is kept, marked incomplete.
    assert_eq!(read_json(&out.join("summary.json"))["complete"], false);
    assert_eq!(
        tests::temporary_files(&out),
        Vec::<std::path::PathBuf>::new()
    );
    let reason = failure["reason"].as_str().unwrap();
    assert!(
        reason.contains("progress watchdog") && reason.contains("sent nothing for 2 s"),
        "{reason}"
    );
}

#[test]
fn the_watchdog_flag_is_bounded() {
    for bad in ["0", "604801", "soon"] {
        let output = tests::cogswarm(&["run", "--watchdog", bad, "--quiet"]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{bad}: {stderr}");
        assert!(stderr.contains("--watchdog"), "{bad}: {stderr}");
    }
}

#[test]
fn an_agent_that_dies_during_admission_fails_the_run_at_once_naming_it() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let run_id = format!("t-admission-{}", std::process::id());
    // Robot 2 is left to an agent started by hand, which never comes: the world waits in
    // admission (60 s) while robot 0's agent is killed.
    let child = cogswarm_run(
        &out,
        &[
            "--robots",
            "3",
            "--steps",
            "100",
            "--external",
            "2",
            "--run-id",
            &run_id,
        ],
    )
    .env(tests_secret().0, tests_secret().1)
    .spawn()
    .unwrap();
    let mut child = Guard(child);
    let pid = child.id();
    assert!(
        eventually(Duration::from_secs(30), || agent_pid(pid, 0).is_some()
            && agent_pid(pid, 1).is_some()),
        "the agents started"
    );
    let victim = agent_pid(pid, 0).unwrap();
    let killed = Instant::now();
    // SAFETY: kill(2) on a process of this test's run.
    assert_eq!(unsafe { libc::kill(victim as i32, libc::SIGKILL) }, 0);
    let status = wait_bounded(&mut child, Duration::from_secs(50));
    let waited = killed.elapsed();
    assert_eq!(status.code(), Some(1));
    assert!(
        waited < Duration::from_secs(30),
        "seen at once, not after the admission's 60 s: {waited:?}"
    );
    assert!(children_of_orchestrator(pid).is_empty(), "nothing lingers");
    assert!(link::run::run_leftovers(&run_id).is_empty());
    let failure = read_json(&out.join("failure.json"));
    let reason = failure["reason"].as_str().unwrap();
    assert!(
        reason.contains("robot 0's agent exited") && reason.contains("during admission"),
        "{reason}"
    );
}

/// The user's run secret, for runs with `--external` robots.
fn tests_secret() -> (&'static str, &'static str) {
    ("COGSWARM_RUN_SECRET", "12345")
}
