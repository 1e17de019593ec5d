//! The process engine end to end: one process per robot over iceoryx2, the same results as the
//! in-process engine, nothing left behind, runs isolated from one another, Ctrl-C, bad wire input.

use std::process::Command;
use std::time::{Duration, Instant};
use tests::{
    binary, children_of_orchestrator, cogswarm_run, comparable, eventually, read_json, run_ok,
    temp_dir,
};

/// `engine` (process or sockets) gives the in-process engine's results, file for file.
fn assert_engine_agrees(engine: &str, robots: &str, steps: &str, seed: &str) {
    assert_engine_agrees_with(engine, robots, steps, seed, &[]);
}

/// `engine` gives the same summary, modes, robots and maps as the in-process engine, with
/// `extra` flags on both.
fn assert_engine_agrees_with(
    engine: &str,
    robots: &str,
    steps: &str,
    seed: &str,
    extra: &[&str],
) -> serde_json::Value {
    let dir = temp_dir();
    let args = [
        &[
            "--robots",
            robots,
            "--steps",
            steps,
            "--seed",
            seed,
            "--dump-maps",
        ][..],
        extra,
    ]
    .concat();
    let process = run_ok(
        &dir.path().join("process"),
        &[&args[..], &["--engine", engine]].concat(),
    );
    let inproc = run_ok(
        &dir.path().join("inproc"),
        &[&args[..], &["--engine", "inproc"]].concat(),
    );
    assert_eq!(process["engine"], engine);
    assert_eq!(process["complete"], true);
    assert_eq!(comparable(process.clone()), comparable(inproc));
    for file in ["modes.csv", "robots.csv", "maps/robot-0.json"] {
        let a = std::fs::read(dir.path().join("process").join(file)).unwrap();
        let b = std::fs::read(dir.path().join("inproc").join(file)).unwrap();
        assert!(a == b, "{file} differs between the engines");
    }
    let transport = read_json(&dir.path().join("process/transport.json"));
    for (key, count) in transport["dropped"].as_object().unwrap() {
        assert_eq!(count, 0, "a clean run drops no message ({key})");
    }
    if engine == "process" {
        assert!(dir.path().join("process/logs/world.log").exists());
        // The world's own CPU time over the ticks: some, and less than the whole run's wall
        // time on this machine's cores.
        let cpu = &transport["world_cpu"];
        let seconds =
            cpu["user_seconds"].as_f64().unwrap() + cpu["system_seconds"].as_f64().unwrap();
        let wall = process["timing"]["wall_seconds"].as_f64().unwrap();
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
        assert!(
            seconds > 0.0 && seconds <= wall * cores,
            "world_cpu {cpu} in {wall} s"
        );
        assert!(cpu["us_per_robot_tick"].as_f64().unwrap() > 0.0, "{cpu}");
    }
    assert!(dir.path().join("process/logs/robot-0.log").exists());
    process
}

#[test]
fn both_engines_agree_at_20_robots_and_2000_ticks() {
    assert_engine_agrees("process", "20", "2000", "3");
}

#[test]
fn both_engines_agree_at_60_robots_and_1000_ticks() {
    assert_engine_agrees("process", "60", "1000", "8");
}

/// The socket peer (world in cogswarm, one robot-agent per robot over Unix sockets, only the
/// peers' poses each needs) gives the same results as the other engines, imitation included.
#[test]
fn the_socket_peer_agrees_with_the_other_engines() {
    assert_engine_agrees("sockets", "20", "2000", "3");
    assert_engine_agrees("sockets", "60", "1000", "8");
}

#[test]
fn the_socket_peer_refuses_faults_before_anything_starts() {
    let dir = temp_dir();
    for extra in [&["--kill", "1@10"][..], &["--restart", "on-failure"][..]] {
        let out = dir.path().join("refused");
        let output = cogswarm_run(
            &out,
            &[
                &["--robots", "3", "--steps", "20", "--engine", "sockets"],
                extra,
            ]
            .concat(),
        )
        .output()
        .unwrap();
        assert!(!output.status.success());
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains("the socket peer"), "{stderr}");
        assert!(!out.join("summary.json").exists());
    }
}

/// Runs `cogswarm bench` with `args` and `--json`; returns what it printed and what it wrote,
/// after checking that it succeeded.
fn bench_ok(args: &[&str]) -> (String, serde_json::Value) {
    let dir = temp_dir();
    let json = dir.path().join("bench.json");
    let mut all = vec!["bench"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--json", json.to_str().unwrap()]);
    let output = tests::cogswarm(&all);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    (stdout, read_json(&json))
}

/// `cogswarm bench --peer` measures both and sets them side by side (the figures themselves are
/// the machine's: only their presence is checked).
#[test]
fn bench_peer_sets_iceoryx2_beside_the_sockets() {
    let (stdout, bench) = bench_ok(&[
        "--peer", "--robots", "3,5", "--steps", "2000", "--rounds", "2",
    ]);
    assert!(stdout.contains("iceoryx2 : sockets"), "{stdout}");
    let rows = bench["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 8);
    let engines: Vec<&str> = rows.iter().map(|r| r["engine"].as_str().unwrap()).collect();
    assert_eq!(engines[..4], ["process", "sockets", "process", "sockets"]);
    for row in rows {
        // Memory is sampled while the run ticks: a run too short for the sampler has none.
        let rss = &row["agent_rss_mean_kib"];
        assert!(rss.is_null() || rss.as_u64().unwrap() > 0, "{row}");
    }
    let peer = bench["peer"].as_array().unwrap();
    assert_eq!(peer.len(), 2);
    for row in peer {
        assert_eq!(row["rounds"], 2);
        assert!(row["ratio"].as_f64().unwrap() > 0.0, "{row}");
        assert!(
            row["sockets_startup_seconds"].as_f64().unwrap() > 0.0,
            "{row}"
        );
    }
}

/// `cogswarm bench --floor` starts as many follower processes as robots on a real doorbell and
/// times their ticks; beside the process engine it gives the engine's share of the floor (the
/// figures are the machine's: only their presence and consistency are checked). `--set` changes
/// the scenario measured: here robots without a map, in a larger arena.
#[test]
fn bench_floor_times_bare_processes_beside_the_process_engine() {
    let (stdout, bench) = bench_ok(&[
        "--floor",
        "--engines",
        "process",
        "--set",
        "robots[0].kind=reactive",
        "--set",
        "arena.width=12.5",
        "--robots",
        "4",
        "--steps",
        "300",
        "--rounds",
        "2",
    ]);
    assert!(stdout.contains("process : floor"), "{stdout}");
    let rows = bench["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for row in rows {
        assert_eq!(
            row["arena"][0], 12.5,
            "--set did not reach the trial: {row}"
        );
    }
    let floor = bench["floor"].as_array().unwrap();
    assert_eq!(floor.len(), 2);
    for (round, row) in floor.iter().enumerate() {
        assert_eq!(row["robots"], 4);
        assert_eq!(row["steps"], 300);
        assert_eq!(row["round"], round);
        assert!(row["ticks_per_second"].as_f64().unwrap() > 0.0, "{row}");
    }
    // Each floor row is set beside the process engine's median at its size.
    let floor_lines: Vec<&str> = stdout.lines().filter(|l| l.starts_with("| 4 |")).collect();
    assert_eq!(floor_lines.len(), 2, "{stdout}");
    for line in floor_lines {
        let ratio = line
            .trim_end_matches('|')
            .rsplit('|')
            .next()
            .unwrap()
            .trim();
        assert!(ratio.parse::<f64>().is_ok_and(|r| r > 0.0), "{line}");
    }

    // The floor alone measures no engine, and leaves no follower behind.
    let child = std::process::Command::new(tests::binary("cogswarm"))
        .args(["bench", "--floor", "--robots", "2", "--steps", "50"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let bench = child.id();
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success());
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains("floor ticks/s") && !stdout.contains("| engine |"),
        "{stdout}"
    );
    assert_eq!(tests::children_of_orchestrator(bench), vec![]);
}

#[test]
fn both_engines_agree_when_imitators_prefer_planning_robots() {
    // A threshold of 0.9 lets robots plan from about tick 220, so the preference, which reads
    // the modes the peers published (in shared memory on the process engine), has planners to
    // choose; the run must differ from the same run without the preference.
    let early = ["--set", "brain.motivation_threshold=0.9"];
    let preferring = assert_engine_agrees_with(
        "process",
        "20",
        "2000",
        "3",
        &[&early[..], &["--set", "imitation.prefer=planning"]].concat(),
    );
    let plain = assert_engine_agrees_with("process", "20", "2000", "3", &early);
    assert_ne!(
        comparable(preferring),
        comparable(plain),
        "imitation.prefer changed nothing"
    );
}

#[test]
fn one_process_per_robot_and_nothing_left_behind() {
    let dir = temp_dir();
    let run_id = format!("t-count-{}", std::process::id());
    let mut child = cogswarm_run(
        &dir.path().join("run"),
        &["--robots", "12", "--steps", "4000", "--run-id", &run_id],
    )
    .spawn()
    .unwrap();
    let pid = child.id();
    let mut most_agents = 0;
    let mut worlds = 0;
    while child.try_wait().unwrap().is_none() {
        let procs = children_of_orchestrator(pid);
        most_agents = most_agents.max(procs.iter().filter(|(_, c)| c == "robot-agent").count());
        worlds = worlds.max(procs.iter().filter(|(_, c)| c == "world-server").count());
        std::thread::sleep(Duration::from_millis(30));
    }
    assert!(child.wait().unwrap().success());
    assert_eq!(most_agents, 12, "one robot-agent process per robot");
    assert_eq!(worlds, 1, "one world-server process");
    assert!(
        children_of_orchestrator(pid).is_empty(),
        "no child outlives the run"
    );
    assert!(
        link::run::run_leftovers(&run_id).is_empty(),
        "the run's shared memory is gone"
    );
}

#[test]
fn two_runs_at_once_do_not_interfere() {
    let dir = temp_dir();
    let a_dir = dir.path().join("a");
    let b_dir = dir.path().join("b");
    let args = |seed: &'static str| vec!["--robots", "15", "--steps", "1500", "--seed", seed];
    let a = cogswarm_run(&a_dir, &args("21")).spawn().unwrap();
    let b = cogswarm_run(&b_dir, &args("22")).spawn().unwrap();
    for (name, child) in [("a", a), ("b", b)] {
        let output = child.wait_with_output().unwrap();
        assert!(
            output.status.success(),
            "run {name}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
    for (seed, out) in [("21", &a_dir), ("22", &b_dir)] {
        let alone = run_ok(
            &dir.path().join(format!("alone-{seed}")),
            &[
                &args(if seed == "21" { "21" } else { "22" })[..],
                &["--engine", "inproc"],
            ]
            .concat(),
        );
        assert_eq!(
            comparable(read_json(&out.join("summary.json"))),
            comparable(alone),
            "seed {seed}"
        );
    }
}

#[test]
fn ctrl_c_stops_every_child_and_keeps_what_was_gathered() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let mut child = cogswarm_run(&out, &["--robots", "20", "--steps", "200000"])
        .spawn()
        .unwrap();
    let pid = child.id();
    assert!(
        eventually(Duration::from_secs(20), || children_of_orchestrator(pid)
            .len()
            == 21),
        "the swarm starts"
    );
    std::thread::sleep(Duration::from_millis(800));
    // SAFETY: signalling our own child.
    unsafe { libc::kill(pid as i32, libc::SIGINT) };
    let sent = Instant::now();
    assert!(
        eventually(Duration::from_secs(2), || children_of_orchestrator(pid)
            .is_empty()),
        "every child stops within 2 s of Ctrl-C"
    );
    let status = child.wait().unwrap();
    assert!(sent.elapsed() < Duration::from_secs(5));
    assert!(!status.success(), "an interrupted run exits non-zero");
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["complete"], false);
    let ticks = std::fs::read_to_string(out.join("modes.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    assert!(
        ticks > 0 && ticks < 200_000,
        "what was gathered is kept: {ticks} ticks"
    );
}

#[test]
fn bad_wire_input_is_dropped_counted_and_never_applied() {
    let dir = temp_dir();
    let run_id = format!("t-rogue-{}", std::process::id());
    let out = dir.path().join("process");
    let args = ["--robots", "10", "--steps", "3000", "--seed", "4"];
    let run = cogswarm_run(&out, &[&args[..], &["--run-id", &run_id]].concat())
        .spawn()
        .unwrap();
    let rogue = Command::new(binary("wire-rogue"))
        .args([&run_id, "0"])
        .output()
        .unwrap();
    let rogue_err = String::from_utf8_lossy(&rogue.stderr);
    assert!(rogue.status.success(), "{rogue_err}");
    for port in [
        "perception publisher",
        "command subscriber",
        "control publisher",
        "events publisher",
        "events subscriber",
    ] {
        assert!(
            rogue_err.contains(&format!("refused: {port}")),
            "a second {port} is refused: {rogue_err}"
        );
    }
    let output = run.wait_with_output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let dropped = read_json(&out.join("transport.json"))["dropped"].clone();
    for key in ["wrong_protocol", "wrong_run", "wrong_tick", "wrong_robot"] {
        assert!(
            dropped[key].as_u64().unwrap() >= 1,
            "{key} counted: {dropped}"
        );
    }
    let clean = run_ok(
        &dir.path().join("inproc"),
        &[&args[..], &["--engine", "inproc"]].concat(),
    );
    assert_eq!(
        comparable(read_json(&out.join("summary.json"))),
        comparable(clean),
        "nothing bad was applied"
    );
}

#[test]
fn a_second_claim_of_a_robot_a_wrong_secret_and_a_second_world_are_refused() {
    let dir = temp_dir();
    let run_id = format!("t-claim-{}", std::process::id());
    let mut run = cogswarm_run(
        &dir.path().join("run"),
        &["--robots", "5", "--steps", "30000", "--run-id", &run_id],
    )
    .env("COGSWARM_RUN_SECRET", "777")
    .spawn()
    .unwrap();
    let pid = run.id();
    assert!(eventually(
        Duration::from_secs(20),
        || children_of_orchestrator(pid).len() == 6
    ));
    let claim_robot = |robot: &str, secret: &str| {
        Command::new(binary("robot-agent"))
            .args([
                "--run-id",
                &run_id,
                "--id",
                robot,
                "--connect-timeout-s",
                "10",
            ])
            .env("COGSWARM_RUN_SECRET", secret)
            .output()
            .unwrap()
    };
    let claim = |secret: &str| claim_robot("3", secret);
    // A robot the run does not have, past its last command shard: refused by the world, not
    // left to time out on a shard that does not exist.
    let stranger = claim_robot("40", "777");
    assert_eq!(
        stranger.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&stranger.stderr)
    );
    assert!(
        String::from_utf8_lossy(&stranger.stderr).contains("no robot 40 in this run"),
        "{}",
        String::from_utf8_lossy(&stranger.stderr)
    );
    let twin = claim("777");
    assert_eq!(
        twin.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&twin.stderr)
    );
    assert!(String::from_utf8_lossy(&twin.stderr).contains("already driven by another agent"));
    let outsider = claim("12345");
    assert_eq!(outsider.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&outsider.stderr).contains("secret does not match"));
    // A second world of the same run id fails, and leaves the running world's doorbell alone:
    // an agent still reaches the world and is refused by it (it would fail to open the doorbell
    // otherwise).
    let scenario = dir.path().join("second.toml");
    std::fs::write(&scenario, proto::Scenario::paper().to_toml_string()).unwrap();
    let second = Command::new(binary("world-server"))
        .args([
            "--scenario",
            scenario.to_str().unwrap(),
            "--run-id",
            &run_id,
        ])
        .args(["--no-recorder", "--connect-timeout-s", "5"])
        .output()
        .unwrap();
    assert!(!second.status.success());
    assert!(
        String::from_utf8_lossy(&second.stderr).contains("create the perception service"),
        "{}",
        String::from_utf8_lossy(&second.stderr)
    );
    assert!(link::doorbell::Doorbell::path(&run_id).exists());
    let twin_again = claim("777");
    assert_eq!(
        twin_again.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&twin_again.stderr)
    );
    // SAFETY: signalling our own child.
    unsafe { libc::kill(pid as i32, libc::SIGINT) };
    let _ = run.wait();
    assert!(eventually(Duration::from_secs(3), || {
        children_of_orchestrator(pid).is_empty()
    }));
}

/// One binary carries every role: a `cogswarm` copied alone into an empty folder (no
/// `world-server`, no `robot-agent` beside it) runs the process engine, its world and agents
/// being itself, named as their roles.
#[test]
fn a_cogswarm_copied_alone_runs_the_process_engine() {
    let dir = temp_dir();
    let alone = dir.path().join("bin");
    std::fs::create_dir(&alone).unwrap();
    let exe = alone.join("cogswarm");
    std::fs::copy(binary("cogswarm"), &exe).unwrap();
    let out = dir.path().join("run");
    let mut run = Command::new(&exe);
    run.args(["run", "--robots", "4", "--steps", "200", "--quiet", "--out"])
        .arg(&out)
        .current_dir(dir.path())
        .env("COGSWARM_LOG", "warn")
        .env_remove("COGSWARM_EXE");
    // A process that another test thread forked while the copy was open for writing holds that
    // descriptor until it execs: until then the kernel refuses to run the copy ("Text file
    // busy"). That is this test's race, not cogswarm's, and it passes within milliseconds.
    let until = Instant::now() + Duration::from_secs(10);
    let output = loop {
        match run.output() {
            Err(e)
                if e.kind() == std::io::ErrorKind::ExecutableFileBusy && Instant::now() < until =>
            {
                std::thread::sleep(Duration::from_millis(20));
            }
            result => break result.unwrap(),
        }
    };
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["engine"], "process");
    assert_eq!(summary["complete"], true);
    assert_eq!(summary["robots"], 4);
    assert_eq!(std::fs::read_dir(&alone).unwrap().count(), 1);
    let logs: Vec<String> = std::fs::read_dir(out.join("logs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(logs.contains(&"world.log".to_string()), "{logs:?}");
    assert!(logs.contains(&"robot-3.log".to_string()), "{logs:?}");
}

#[test]
fn sigterm_and_sighup_stop_a_run_like_ctrl_c() {
    let dir = temp_dir();
    for (name, signal) in [("term", libc::SIGTERM), ("hup", libc::SIGHUP)] {
        let out = dir.path().join(name);
        let mut child = cogswarm_run(&out, &["--robots", "4", "--steps", "10000000"])
            .spawn()
            .unwrap();
        let pid = child.id();
        assert!(
            eventually(Duration::from_secs(20), || children_of_orchestrator(pid)
                .len()
                == 5),
            "{name}: the swarm starts"
        );
        // Some ticks first: the run is under way.
        assert!(
            eventually(Duration::from_secs(20), || {
                std::fs::read_to_string(out.join("logs/world.log")).is_ok()
            }),
            "{name}: the world logs"
        );
        // SAFETY: signalling our own child.
        unsafe { libc::kill(pid as i32, signal) };
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(1), "{name}: an interrupted run exits 1");
        assert!(
            children_of_orchestrator(pid).is_empty(),
            "{name}: nothing lingers"
        );
        let summary = read_json(&out.join("summary.json"));
        assert_eq!(summary["complete"], false, "{name}");
        let failure = read_json(&out.join("failure.json"));
        assert!(
            failure["reason"].as_str().unwrap().contains("interrupted"),
            "{name}: {failure}"
        );
        assert!(failure["interrupted_at"].is_u64(), "{name}: {failure}");
        assert_eq!(
            tests::temporary_files(&out),
            Vec::<std::path::PathBuf>::new(),
            "{name}"
        );
    }
}

/// Section VI's scenario: a reactive robot and two leaders that start with the shipped maps. Both
/// engines agree field for field and write the same maps with `--save-maps`; the summary keeps
/// each robot's kind; a leader whose map is missing or corrupt is refused before anything runs,
/// naming the file.
#[test]
fn leaders_start_with_their_maps_alike_on_both_engines_and_a_bad_map_is_refused() {
    let dir = temp_dir();
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/leaders.toml");
    let mut summaries = Vec::new();
    for engine in ["process", "inproc"] {
        let maps = dir.path().join(format!("maps-{engine}"));
        summaries.push(run_ok(
            &dir.path().join(engine),
            &[
                scenario,
                "--steps",
                "1500",
                "--engine",
                engine,
                "--save-maps",
                maps.to_str().unwrap(),
            ],
        ));
    }
    let kinds: Vec<&str> = summaries[0]["robots_detail"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["kind"].as_str().unwrap())
        .collect();
    assert_eq!(kinds, ["reactive", "leader", "leader"]);
    // The leaders know the arena from the start: each holds at least its shipped map's cells.
    for r in &summaries[0]["robots_detail"].as_array().unwrap()[1..] {
        assert!(r["place_cells"].as_u64().unwrap() >= 60, "{r}");
    }
    let [process, inproc] = <[serde_json::Value; 2]>::try_from(summaries).unwrap();
    assert_eq!(comparable(process), comparable(inproc));
    for id in 0..3 {
        let name = format!("robot-{id}.map");
        let a = std::fs::read(dir.path().join("maps-process").join(&name)).unwrap();
        let b = std::fs::read(dir.path().join("maps-inproc").join(&name)).unwrap();
        assert!(a == b, "{name} differs between the engines");
    }

    // The same scenario beside a corrupt first map, then without its second map.
    let copy = dir.path().join("copy");
    std::fs::create_dir_all(copy.join("maps")).unwrap();
    std::fs::copy(scenario, copy.join("leaders.toml")).unwrap();
    let shipped = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/maps/leader-1.map"
    );
    let mut bytes = std::fs::read(shipped).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x5a;
    std::fs::write(copy.join("maps/leader-1.map"), &bytes).unwrap();
    let second = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/maps/leader-2.map"
    );
    std::fs::copy(second, copy.join("maps/leader-2.map")).unwrap();
    for (engine, expected) in [("inproc", "leader-1.map"), ("process", "leader-1.map")] {
        let out = tests::cogswarm(&[
            "run",
            copy.join("leaders.toml").to_str().unwrap(),
            "--engine",
            engine,
            "--out",
            dir.path().join(format!("bad-{engine}")).to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success());
        assert!(
            stderr.contains(expected) && stderr.contains("checksum"),
            "{stderr}"
        );
        assert!(!dir.path().join(format!("bad-{engine}")).exists());
    }
    std::fs::copy(shipped, copy.join("maps/leader-1.map")).unwrap();
    std::fs::remove_file(copy.join("maps/leader-2.map")).unwrap();
    let out = tests::cogswarm(&["run", copy.join("leaders.toml").to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("robots[2].map") && stderr.contains("leader-2.map"),
        "{stderr}"
    );
}

/// The run id is not in any child's argv (which every local user can read in
/// `/proc/PID/cmdline`, and would then know the names of the run's files): the children get it
/// in their environment, and their paths relative to the scratch directory, their working
/// directory.
#[test]
fn the_run_id_is_in_no_childs_argv() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let run_id = format!("t-argv-{}", std::process::id());
    let mut child = cogswarm_run(
        &out,
        &[
            "--robots",
            "3",
            "--steps",
            "10000000",
            "--run-id",
            &run_id,
            "--dump-maps",
            "--restart",
            "on-failure",
        ],
    )
    .spawn()
    .unwrap();
    let pid = child.id();
    // Four children, each named as its role: a child just spawned is still "cogswarm" until
    // it names itself.
    assert!(
        eventually(Duration::from_secs(20), || {
            let children = children_of_orchestrator(pid);
            children.len() == 4
                && children
                    .iter()
                    .filter(|(_, comm)| comm == "robot-agent")
                    .count()
                    == 3
        }),
        "the swarm starts"
    );
    let children = children_of_orchestrator(pid);
    let mut agents = 0;
    for (child_pid, comm) in &children {
        let cmdline = std::fs::read(format!("/proc/{child_pid}/cmdline")).unwrap();
        let args = String::from_utf8_lossy(&cmdline).replace('\0', " ");
        assert!(
            !args.contains(&run_id),
            "{comm}'s argv names the run: {args}"
        );
        let key = link::run::run_key(&run_id);
        assert!(
            !args.contains(&key),
            "{comm}'s argv names the run's key: {args}"
        );
        let environ = std::fs::read(format!("/proc/{child_pid}/environ")).unwrap();
        let wanted = format!("COGSWARM_RUN_ID={run_id}");
        assert!(
            environ.split(|&b| b == 0).any(|v| v == wanted.as_bytes()),
            "{comm} has the run id in its environment"
        );
        if comm == "robot-agent" {
            agents += 1;
            assert!(args.contains("--checkpoint-dir checkpoints"), "{args}");
        }
    }
    assert_eq!(agents, 3, "{children:?}");
    // SAFETY: signalling our own child.
    unsafe { libc::kill(pid as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(1), "an interrupted run exits 1");
    // It ran: the world and the agents found their run from the environment.
    let summary = read_json(&out.join("summary.json"));
    assert!(summary["steps"].as_u64().is_some(), "{summary}");
}
