//! External bodies and the real-time clock, through the real `cogswarm` and the real link: the
//! test process carries robot 2's body with `link::body::BodyLink` (what `robot-bridge` uses),
//! reporting poses as a tracked robot would, then stale, then bad ones.

use link::body::{BodyJoinOptions, BodyLink, BodyNext};
use proto::wire::BodyPose;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tests::{binary, children_of_orchestrator, read_json, temp_dir};

const SECRET: &str = "424242";

fn start_run(run_id: &str, out: &std::path::Path, extra: &[&str]) -> std::process::Child {
    Command::new(binary("cogswarm"))
        .args(["run", "--run-id", run_id, "--out"])
        .arg(out)
        .args(extra)
        .env("COGSWARM_RUN_SECRET", SECRET)
        .env("COGSWARM_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("cogswarm starts")
}

fn wait_exit(child: &mut std::process::Child, within: Duration) -> std::process::ExitStatus {
    let until = Instant::now() + within;
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return status;
        }
        if Instant::now() > until {
            let _ = child.kill();
            let _ = child.wait();
            panic!("cogswarm did not end within {within:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_bridged_body_follows_its_reported_poses_is_held_when_they_stop_and_refuses_bad_ones() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let run_id = format!("extbody-{}", std::process::id());
    let mut run = start_run(
        &run_id,
        &out,
        &[
            "--robots",
            "6",
            "--steps",
            "90",
            "--bridged",
            "2",
            "--clock",
            "realtime",
            "--tick-ms",
            "40",
            "--trajectory-every",
            "1",
        ],
    );
    let mut options = BodyJoinOptions::new(&run_id, 2);
    options.secret = Some(SECRET.parse().unwrap());
    options.connect_timeout = Duration::from_secs(30);
    let (mut link, joined) = BodyLink::join(options).expect("the bridge joins");
    assert_eq!(joined.scenario.clock.tick_ms, 40);
    assert_eq!(joined.scenario.bridge.robots, vec![2]);

    // A robot driving along y = -4.6 at 0.2 m/s, reported every 20 ms (stamps on its clock).
    let started = Instant::now();
    let stamp = |t: Duration| t.as_nanos() as u64 + 1_000_000_000;
    let x_at = |t: Duration| -2.0 + 0.2 * t.as_secs_f64();
    let mut moving = 0;
    let mut holding_while_silent = 0;
    let mut last_report = Instant::now() - Duration::from_secs(1);
    let mut phase_bad_sent = false;
    loop {
        let t = started.elapsed();
        // 0-1.2 s: fresh poses; 1.2-2.0 s: silent (the body is held); at 2.0 s: bad poses;
        // then fresh again to the end.
        let silent = (1200..2000).contains(&t.as_millis());
        if t.as_millis() >= 2000 && !phase_bad_sent {
            for pose in [
                BodyPose {
                    stamp_ns: stamp(t),
                    x: f64::NAN,
                    y: 0.0,
                    heading: 0.0,
                },
                BodyPose {
                    stamp_ns: stamp(t),
                    x: 40.0,
                    y: -4.6,
                    heading: 0.0,
                },
                // A teleport: 4 m in a few ms.
                BodyPose {
                    stamp_ns: stamp(t),
                    x: x_at(t) + 4.0,
                    y: -4.6,
                    heading: 0.0,
                },
                // Older than the last accepted pose.
                BodyPose {
                    stamp_ns: stamp(Duration::from_millis(100)),
                    x: -2.0,
                    y: -4.6,
                    heading: 0.0,
                },
            ] {
                link.report_pose(pose).unwrap();
                std::thread::sleep(Duration::from_millis(5));
            }
            phase_bad_sent = true;
        }
        if !silent && last_report.elapsed() >= Duration::from_millis(20) {
            link.report_pose(BodyPose {
                stamp_ns: stamp(t),
                x: x_at(t),
                y: -4.6,
                heading: 0.0,
            })
            .unwrap();
            // A laser scan in the world's ray layout: a wall 0.15 m ahead.
            let mut rays = vec![0.4; joined.scenario.perception.n_proximity];
            rays[0] = 0.15;
            link.report_scan(stamp(t), &rays).unwrap();
            last_report = Instant::now();
        }
        match link.next_command(Duration::from_millis(5)).unwrap() {
            BodyNext::Command(c) => {
                assert_eq!(c.header.robot_id, 2);
                if c.hold == 0 {
                    moving += 1;
                } else if silent && t.as_millis() > 1600 {
                    holding_while_silent += 1;
                }
            }
            BodyNext::Idle => {}
            BodyNext::End => break,
        }
        assert!(t < Duration::from_secs(60), "the run never ended");
    }
    let status = wait_exit(&mut run, Duration::from_secs(30));
    assert!(status.success(), "cogswarm failed: {status}");
    assert!(
        moving > 20,
        "commands carried out while poses were fresh: {moving}"
    );
    assert!(
        holding_while_silent >= 5,
        "holds while no pose came: {holding_while_silent}"
    );

    let transport = read_json(&out.join("transport.json"));
    let body = &transport["bodies"][0];
    assert_eq!(body["robot"], 2);
    assert!(body["poses_accepted"].as_u64().unwrap() > 40, "{body}");
    let refused = &body["poses_refused"];
    assert_eq!(refused["non_finite"], 1, "{body}");
    assert_eq!(refused["outside_arena"], 1, "{body}");
    assert!(
        refused["implausible_speed"].as_u64().unwrap() >= 1,
        "{body}"
    );
    assert!(refused["out_of_order"].as_u64().unwrap() >= 1, "{body}");
    assert!(body["holds"].as_u64().unwrap() >= 1, "{body}");
    assert!(body["held_ticks"].as_u64().unwrap() >= 10, "{body}");
    assert!(body["scans_accepted"].as_u64().unwrap() > 40, "{body}");
    assert_eq!(body["scans_refused"], 0, "{body}");
    assert_eq!(transport["clock"]["mode"], "realtime");
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["complete"], true);

    // The trajectory of robot 2 is the reported one: on y = -4.6, x increasing from -2.
    let csv = std::fs::read_to_string(out.join("trajectories.csv")).unwrap();
    let points: Vec<(f64, f64)> = csv
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[1] == "2").then(|| (f[2].parse().unwrap(), f[3].parse().unwrap()))
        })
        .collect();
    assert!(points.len() > 60, "{} points of robot 2", points.len());
    let on_line: Vec<_> = points
        .iter()
        .filter(|(_, y)| (y + 4.6).abs() < 1e-3)
        .collect();
    assert!(on_line.len() > 60, "{points:?}");
    let first = on_line.first().unwrap().0;
    let last = on_line.last().unwrap().0;
    assert!(first < -1.7 && last > first + 0.3, "{first} -> {last}");
}

#[test]
fn a_late_agent_keeps_its_previous_command_and_the_late_ticks_are_counted() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let run_id = format!("realtime-{}", std::process::id());
    let mut run = start_run(
        &run_id,
        &out,
        &[
            "--robots",
            "4",
            "--steps",
            "60",
            "--clock",
            "realtime",
            "--tick-ms",
            "50",
        ],
    );
    // Once the run ticks, freeze one agent for 300 ms (6 ticks, under the hang bound).
    let me = run.id();
    let until = Instant::now() + Duration::from_secs(30);
    let agent = loop {
        let agents: Vec<_> = children_of_orchestrator(me)
            .into_iter()
            .filter(|(_, name)| name == "robot-agent")
            .collect();
        if agents.len() == 4 {
            break agents[1].0;
        }
        assert!(Instant::now() < until, "the agents never started");
        std::thread::sleep(Duration::from_millis(20));
    };
    std::thread::sleep(Duration::from_millis(1000));
    unsafe { libc::kill(agent as i32, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_millis(300));
    unsafe { libc::kill(agent as i32, libc::SIGCONT) };
    let started = Instant::now();
    let status = wait_exit(&mut run, Duration::from_secs(30));
    assert!(status.success(), "cogswarm failed: {status}");
    let _ = started;
    let transport = read_json(&out.join("transport.json"));
    let clock = &transport["clock"];
    assert_eq!(clock["mode"], "realtime");
    assert_eq!(clock["tick_ms"], 50);
    // The frozen agent missed about 6 ticks. On a loaded machine another agent may miss one or
    // two windows too: the frozen one must stand out, not be alone.
    let late = clock["late_commands"].as_u64().unwrap();
    let by_robot = clock["late_by_robot"].as_object().unwrap();
    let mut counts: Vec<u64> = by_robot.values().map(|v| v.as_u64().unwrap()).collect();
    counts.sort_unstable();
    let frozen = counts.last().copied().unwrap_or(0);
    assert!(
        (3..=12).contains(&frozen),
        "the frozen agent's late commands: {clock}"
    );
    assert!(
        counts.iter().rev().skip(1).all(|&c| c < frozen),
        "the frozen agent was the latest: {clock}"
    );
    assert_eq!(late, counts.iter().sum::<u64>(), "{clock}");
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["complete"], true);
    assert_eq!(summary["crashed"], 0, "a late agent is not lost: {summary}");
    // 60 ticks of 50 ms: tick 59 starts 59 periods after tick 0, so the run took at least
    // 2.95 s (it was `>= 3.0`, which counted on start-up taking 50 ms: a fresh-clone run of the
    // suite once started faster and failed).
    let wall = summary["timing"]["wall_seconds"].as_f64().unwrap();
    assert!(wall >= 2.95, "60 ticks of 50 ms in {wall} s");
}

/// Tick 0 waits for a first accepted pose of the bridged body: a first pose outside the arena is
/// refused like any other (counted), and when no good one comes within
/// `bridge.first_pose_timeout_ms` the run fails naming the robot and what became of its poses,
/// never having placed it anywhere.
#[test]
fn a_bridged_body_without_an_accepted_first_pose_is_never_placed_and_the_run_says_which() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let run_id = format!("firstpose-{}", std::process::id());
    let mut run = Command::new(binary("cogswarm"))
        .args(["run", "--run-id", &run_id, "--out"])
        .arg(&out)
        .args(["--robots", "3", "--steps", "50", "--bridged", "1"])
        .args([
            "--clock",
            "realtime",
            "--tick-ms",
            "40",
            "--trajectory-every",
            "1",
        ])
        .args(["--set", "bridge.first_pose_timeout_ms=1500"])
        .env("COGSWARM_RUN_SECRET", SECRET)
        .env("COGSWARM_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cogswarm starts");
    let mut options = BodyJoinOptions::new(&run_id, 1);
    options.secret = Some(SECRET.parse().unwrap());
    options.connect_timeout = Duration::from_secs(30);
    let (mut link, _) = BodyLink::join(options).expect("the bridge joins");
    link.report_pose(BodyPose {
        stamp_ns: 1_000_000_000,
        x: 40.0,
        y: 0.0,
        heading: 0.0,
    })
    .unwrap();
    let mut commands = 0;
    let until = Instant::now() + Duration::from_secs(20);
    while run.try_wait().unwrap().is_none() {
        match link.next_command(Duration::from_millis(5)) {
            Ok(BodyNext::Command(_)) => commands += 1,
            Ok(BodyNext::End) | Err(_) => break,
            Ok(BodyNext::Idle) => {}
        }
        assert!(Instant::now() < until, "the run never ended");
    }
    let status = wait_exit(&mut run, Duration::from_secs(30));
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut run.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(!status.success(), "the run must fail: {stderr}");
    assert_eq!(commands, 0, "no tick ran, so no command came");
    for part in [
        "first_pose_timeout_ms",
        "robot 1",
        "0 poses accepted",
        "outside the arena 1",
    ] {
        assert!(stderr.contains(part), "the error names {part:?}: {stderr}");
    }
    let trajectories = std::fs::read_to_string(out.join("trajectories.csv")).unwrap_or_default();
    assert!(
        trajectories.lines().nth(1).is_none(),
        "no robot was ever placed: {trajectories}"
    );
}
