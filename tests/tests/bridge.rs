//! A real robot in the swarm, end to end: `cogswarm run --bridged 3 --clock realtime` with three
//! simulated robots, and robot 3's body carried by `robot-bridge` (the link's `BodyLink` and
//! its own rmw_zenoh CDR over Zenoh) for `mock-robot` (a differential-drive stand-in for a ROS 2
//! robot, speaking through `hiroz`), on 127.0.0.1 with multicast scouting off. Midway the mock is
//! killed, then restarted: the bridge stops the robot, the world holds it, and it moves again
//! without restarting the run. The mock starts last: tick 0 waits for its first pose, so robot 3
//! is never anywhere the robot was not (not at its simulated spawn, no jump to its real place).

use std::process::{Command, Stdio};
use std::time::Duration;
use tests::{binary, read_json, temp_dir, wait_exit, Reaped};

const SECRET: &str = "31337";
const TICK_MS: u64 = 40;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn mock(port: u16, x: &str, y: &str) -> Reaped {
    Reaped(
        Command::new(binary("mock-robot"))
            .args(["--namespace", "/robot3", "--connect"])
            .arg(format!("tcp/127.0.0.1:{port}"))
            .args(["--x", x, "--y", y, "--yaw", "0"])
            // The world's top speed (0.05 m per 40 ms tick, 0.35 rad per tick) must be reachable.
            .args(["--max-linear", "2.0", "--max-angular", "10.0"])
            .args([
                "--noise-linear",
                "0.01",
                "--noise-angular",
                "0.02",
                "--seed",
                "7",
            ])
            .args(["--latency-ms", "5"])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("mock-robot starts"),
    )
}

/// The swarm's settings beside the bridge's (the spawn depends on them alone).
const SWARM: [&str; 6] = [
    "--set",
    "imitation.eta=0.5",
    "--set",
    "perception.robot_sight_range=8.0",
    "--set",
    "perception.occlusion=false",
];

/// Robot `id`'s points `(tick, x, y)` in a run's trajectories.csv.
fn points_of(out: &std::path::Path, id: &str) -> Vec<(u64, f64, f64)> {
    let csv = std::fs::read_to_string(out.join("trajectories.csv")).unwrap();
    csv.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[1] == id).then(|| {
                (
                    f[0].parse().unwrap(),
                    f[2].parse().unwrap(),
                    f[3].parse().unwrap(),
                )
            })
        })
        .collect()
}

/// Where the world would have placed robot 3 had it been simulated: its point at tick 0 of the
/// same swarm run in process for one tick (one move, at most 0.05 m, from the spawn).
fn simulated_spawn(dir: &std::path::Path) -> (f64, f64) {
    let out = dir.join("spawn");
    let status = Command::new(binary("cogswarm"))
        .args(["run", "--engine", "inproc", "--quiet", "--out"])
        .arg(&out)
        .args(["--robots", "4", "--steps", "1", "--trajectory-every", "1"])
        .args(SWARM)
        .env("COGSWARM_LOG", "warn")
        .stdout(Stdio::null())
        .status()
        .expect("cogswarm starts");
    assert!(status.success());
    let (_, x, y) = points_of(&out, "3")[0];
    (x, y)
}

#[test]
fn a_mock_robot_through_the_bridge_moves_learns_is_imitated_and_survives_a_link_fault() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let stats = dir.path().join("bridge.json");
    let run_id = format!("bridge-{}", std::process::id());
    let port = free_port();
    let steps = 400;
    let mut run = Reaped(
        Command::new(binary("cogswarm"))
            .args(["run", "--run-id", &run_id, "--out"])
            .arg(&out)
            .args([
                "--robots",
                "4",
                "--steps",
                &steps.to_string(),
                "--bridged",
                "3",
            ])
            .args(["--clock", "realtime", "--tick-ms", &TICK_MS.to_string()])
            .args(["--trajectory-every", "1"])
            // Imitation often, and robots in sight across the arena.
            .args(SWARM)
            .env("COGSWARM_RUN_SECRET", SECRET)
            .env("COGSWARM_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("cogswarm starts"),
    );
    let mut bridge = Reaped(
        Command::new(binary("robot-bridge"))
            .args(["--run-id", &run_id, "--robot", "3", "--listen"])
            .arg(format!("tcp/127.0.0.1:{port}"))
            .arg("--stats")
            .arg(&stats)
            .env("COGSWARM_RUN_SECRET", SECRET)
            .env("COGSWARM_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("robot-bridge starts"),
    );
    let mut robot = mock(port, "0.5", "-3.0");

    // Let it drive for a third of the run, then cut the robot off for a second, then restart it
    // where a tracker would find it (odometry restarts at the pose it is given).
    let third = Duration::from_millis(TICK_MS * steps / 3);
    std::thread::sleep(third + Duration::from_secs(2));
    let _ = robot.0.kill();
    let _ = robot.0.wait();
    std::thread::sleep(Duration::from_millis(1000));
    let _robot = mock(port, "0.5", "-3.0");

    let status = wait_exit(&mut run.0, Duration::from_secs(90));
    assert!(status.success(), "cogswarm failed: {status}");
    let bridge_status = wait_exit(&mut bridge.0, Duration::from_secs(20));
    assert!(
        bridge_status.success(),
        "the bridge failed: {bridge_status}"
    );

    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["complete"], true, "{summary}");
    let k = &summary["robots_detail"][3];
    assert!(
        k["place_cells"].as_u64().unwrap() > 0,
        "robot 3 learns: {k}"
    );
    let imitated = k["imitated_ticks"].as_u64().unwrap();
    assert!(imitated > 0, "a simulated robot imitates robot 3: {k}");

    let transport = read_json(&out.join("transport.json"));
    let body = &transport["bodies"][0];
    assert_eq!(body["robot"], 3);
    assert!(body["poses_accepted"].as_u64().unwrap() > 100, "{body}");
    assert!(
        body["holds"].as_u64().unwrap() >= 1,
        "the world held robot 3: {body}"
    );
    assert!(
        body["held_ticks"].as_u64().unwrap() < steps / 2,
        "robot 3 moved again after the restart: {body}"
    );

    let bridge = read_json(&stats);
    assert_eq!(bridge["ended_by_the_world"], true, "{bridge}");
    assert!(bridge["link_stops"].as_u64().unwrap() >= 1, "{bridge}");
    let latency = bridge["max_stop_latency_ms"].as_f64().unwrap();
    assert!(
        latency <= (3 * TICK_MS) as f64,
        "the bridge stops the robot within two ticks (and a poll): {latency} ms"
    );
    assert!(bridge["twists_sent"].as_u64().unwrap() > 100, "{bridge}");

    // Robot 3's trajectory is in the outputs, and it moved in each half (before the fault and
    // after the restart).
    let points = points_of(&out, "3");
    assert!(points.len() as u64 > steps / 2, "{} points", points.len());

    // No phantom: from tick 0 robot 3 stands where the mock is (0.5, -3), far from the spawn
    // the world would have given it, and it never jumps there (the first 50 ticks come before
    // the mock is killed, whatever the start-up took).
    let spawn = simulated_spawn(dir.path());
    let from = |p: (f64, f64), q: (f64, f64)| (p.0 - q.0).hypot(p.1 - q.1);
    assert!(
        from(spawn, (0.5, -3.0)) > 2.0,
        "the test needs a spawn away from the mock: {spawn:?}"
    );
    let (t0, x0, y0) = points[0];
    assert_eq!(t0, 0, "robot 3 is in the trajectory from tick 0");
    assert!(
        from((x0, y0), (0.5, -3.0)) < 0.3,
        "robot 3 starts where the robot is, not at its spawn {spawn:?}: ({x0}, {y0})"
    );
    for w in points.windows(2).take_while(|w| w[1].0 < 50) {
        let step = from((w[0].1, w[0].2), (w[1].1, w[1].2));
        assert!(step < 0.35, "robot 3 jumped {step} m at tick {}", w[1].0);
        assert!(
            from((w[1].1, w[1].2), spawn) > 1.0,
            "robot 3 at its spawn: {w:?}"
        );
    }
    let path = |from: u64, to: u64| -> f64 {
        let part: Vec<_> = points
            .iter()
            .filter(|(t, _, _)| (from..to).contains(t))
            .collect();
        part.windows(2)
            .map(|w| (w[1].1 - w[0].1).hypot(w[1].2 - w[0].2))
            .sum()
    };
    let before = path(0, steps / 3);
    let after = path(steps * 2 / 3, steps);
    assert!(before > 0.5, "robot 3 drove {before} m before the fault");
    assert!(after > 0.5, "robot 3 drove {after} m after the restart");
}
