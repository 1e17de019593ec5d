//! The bridge's ROS side (`robot_bridge::RosRobot`, its own CDR over `zenoh`) against a real
//! `mock-robot` process (speaking through `hiroz`), on 127.0.0.1 with multicast scouting off and
//! a free port per test.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use robot_bridge::{RosConfig, RosRobot, StampedPose};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A mock-robot process, killed on drop.
struct Mock(Child);

impl Mock {
    fn spawn(port: u16, extra: &[&str]) -> Mock {
        Mock::spawn_on("--listen", port, extra)
    }

    /// `--listen` or `--connect` on `port`.
    fn spawn_on(side: &str, port: u16, extra: &[&str]) -> Mock {
        let child = Command::new(env!("CARGO_BIN_EXE_mock-robot"))
            .args([
                "--namespace",
                "/robot1",
                side,
                &format!("tcp/127.0.0.1:{port}"),
            ])
            .args(["--x", "1", "--y", "1", "--yaw", "0"])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawning mock-robot");
        Mock(child)
    }

    fn kill(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for Mock {
    fn drop(&mut self) {
        self.kill();
    }
}

fn bridge(port: u16) -> RosRobot {
    let mut cfg = RosConfig::new("/robot1");
    cfg.connect = vec![format!("tcp/127.0.0.1:{port}")];
    RosRobot::open(&cfg).expect("opening the ROS side")
}

fn wait_pose(robot: &mut RosRobot, timeout: Duration, newer_than: Option<Instant>) -> StampedPose {
    let t0 = Instant::now();
    loop {
        if let Some(p) = robot.latest_pose() {
            if newer_than.is_none_or(|t| p.received > t) {
                return p;
            }
        }
        assert!(t0.elapsed() < timeout, "no pose within {timeout:?}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Sends `(v, w)` at 20 Hz for `secs`, returns the pose at the end.
fn drive(robot: &mut RosRobot, v: f64, w: f64, secs: f64) -> StampedPose {
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs {
        robot.send_cmd_vel(v, w).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(100));
    robot.latest_pose().unwrap()
}

fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

#[test]
fn commands_move_the_mock_and_its_odometry_comes_back() {
    let port = free_port();
    let _mock = Mock::spawn(port, &[]);
    let mut robot = bridge(port);
    let p0 = wait_pose(&mut robot, Duration::from_secs(20), None);
    assert!((p0.x - 1.0).abs() < 1e-9 && (p0.y - 1.0).abs() < 1e-9 && p0.yaw.abs() < 1e-9);

    // Forward at 0.3 m/s along +x for 1 s.
    let p1 = drive(&mut robot, 0.3, 0.0, 1.0);
    assert!(p1.x - p0.x > 0.15 && p1.x - p0.x < 0.5, "{p0:?} -> {p1:?}");
    assert!((p1.y - p0.y).abs() < 0.02, "{p0:?} -> {p1:?}");
    // Turning on the spot counter-clockwise at 1 rad/s for 1 s.
    let p2 = drive(&mut robot, 0.0, 1.0, 1.0);
    assert!(
        p2.yaw - p1.yaw > 0.5 && p2.yaw - p1.yaw < 1.6,
        "{p1:?} -> {p2:?}"
    );
    assert!((p2.x - p1.x).abs() < 0.05);
    // Then forward again: along the new heading (+y component now).
    let p3 = drive(&mut robot, 0.3, 0.0, 1.0);
    assert!(p3.y - p2.y > 0.08, "{p2:?} -> {p3:?}");
    // The safety stop: no command for 500 ms and the base halts.
    std::thread::sleep(Duration::from_millis(900));
    let a = robot.latest_pose().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let b = robot.latest_pose().unwrap();
    assert!(b.stamp_ns > a.stamp_ns && (b.x - a.x).abs() < 1e-9 && (b.y - a.y).abs() < 1e-9);
    assert_eq!(
        robot.rejections().snapshot().total(),
        0,
        "{:?}",
        robot.rejections().snapshot()
    );
}

#[test]
fn latency_drops_and_reordering_reach_the_bridge_as_configured() {
    // Latency: a pose arrives about 200 ms after its stamp.
    let port = free_port();
    let mock = Mock::spawn(port, &["--latency-ms", "200"]);
    let mut robot = bridge(port);
    let mut since = Some(wait_pose(&mut robot, Duration::from_secs(20), None).received);
    let mut ages = Vec::new();
    for _ in 0..10 {
        let p = wait_pose(&mut robot, Duration::from_secs(5), since);
        ages.push((wall_ns() - p.stamp_ns) as f64 * 1e-6);
        since = Some(p.received);
    }
    ages.sort_by(f64::total_cmp);
    let median = ages[ages.len() / 2];
    assert!((190.0..600.0).contains(&median), "ages {ages:?} ms");
    drop(mock);
    drop(robot);

    // Drops: about half of the 50 poses a second are lost.
    let port = free_port();
    let _mock = Mock::spawn(port, &["--drop-prob", "0.5", "--seed", "3"]);
    let mut robot = bridge(port);
    let first = wait_pose(&mut robot, Duration::from_secs(20), None);
    let n0 = robot.poses_accepted();
    std::thread::sleep(Duration::from_secs(2));
    let last = robot.latest_pose().unwrap();
    let sent = (last.stamp_ns - first.stamp_ns) as f64 * 1e-9 * 50.0;
    let got = (robot.poses_accepted() - n0) as f64;
    assert!(
        got > 0.2 * sent && got < 0.8 * sent,
        "{got} of about {sent}"
    );
    drop(robot);

    // Reordering: late poses are refused as stale, the stamps taken only go forward.
    let port = free_port();
    let _mock2 = Mock::spawn(port, &["--reorder-prob", "0.3", "--seed", "4"]);
    let mut robot = bridge(port);
    let mut prev = wait_pose(&mut robot, Duration::from_secs(20), None);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(2) {
        let p = robot.latest_pose().unwrap();
        assert!(p.stamp_ns >= prev.stamp_ns);
        prev = p;
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        robot.rejections().snapshot().stale > 0,
        "{:?}",
        robot.rejections().snapshot()
    );
}

#[test]
fn a_killed_mock_goes_stale_and_a_restarted_one_resumes_without_reopening() {
    // The bridge listens and the robot connects, as both would to a lab's router.
    // A free port can be taken by another test's connection before we bind it: try another.
    let mut cfg = RosConfig::new("/robot1");
    let mut attempt = 0;
    let (port, mut robot) = loop {
        let port = free_port();
        cfg.listen = vec![format!("tcp/127.0.0.1:{port}")];
        match RosRobot::open(&cfg) {
            Ok(robot) => break (port, robot),
            Err(e) if attempt < 5 => {
                attempt += 1;
                eprintln!("port {port} was taken meanwhile ({e}): another one");
            }
            Err(e) => panic!("no port could be bound: {e}"),
        }
    };
    let mut mock = Mock::spawn_on("--connect", port, &[]);
    wait_pose(&mut robot, Duration::from_secs(20), None);
    mock.kill();
    std::thread::sleep(Duration::from_millis(300));
    let frozen = robot.latest_pose().unwrap();
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(
        robot.latest_pose().unwrap().received,
        frozen.received,
        "stale after kill"
    );

    let _mock = Mock::spawn_on("--connect", port, &[]);
    let p = wait_pose(&mut robot, Duration::from_secs(30), Some(frozen.received));
    assert!(p.stamp_ns > frozen.stamp_ns, "{p:?}");
    // Commands reach the new process too.
    let q = drive(&mut robot, 0.3, 0.0, 1.0);
    assert!(q.x - p.x > 0.1, "{p:?} -> {q:?}");
}

#[test]
fn a_silent_mock_goes_stale_then_resumes() {
    let port = free_port();
    let _mock = Mock::spawn(
        port,
        &["--silent-after-ms", "2500", "--silent-for-ms", "1500"],
    );
    let mut robot = bridge(port);
    let first = wait_pose(&mut robot, Duration::from_secs(20), None);
    // Wait for the silence (poses stop advancing), then for them to come back.
    let t0 = Instant::now();
    let mut frozen_for = Duration::ZERO;
    let mut last = first;
    while t0.elapsed() < Duration::from_secs(15) {
        std::thread::sleep(Duration::from_millis(50));
        let p = robot.latest_pose().unwrap();
        if p.received == last.received {
            frozen_for += Duration::from_millis(50);
        } else if frozen_for >= Duration::from_millis(1000) {
            return; // went silent for over a second, and came back
        } else {
            frozen_for = Duration::ZERO;
        }
        last = p;
    }
    panic!("no silence followed by poses: frozen {frozen_for:?}");
}

#[test]
fn scans_and_tracker_poses_arrive() {
    let port = free_port();
    let _mock = Mock::spawn(
        port,
        &[
            "--scan",
            "--arena-width",
            "3",
            "--arena-height",
            "2",
            "--tracker-topic",
            "/tracker/robot1/pose",
        ],
    );
    let mut cfg = RosConfig::new("/robot1");
    cfg.connect = vec![format!("tcp/127.0.0.1:{port}")];
    cfg.pose_source = robot_bridge::PoseSource::Tracker {
        topic: "/tracker/robot1/pose".into(),
    };
    cfg.pose_frame_id = Some("world".into());
    cfg.scan_topic = Some("scan".into());
    cfg.scan_frame_id = Some("robot1/base_scan".into());
    let mut robot = RosRobot::open(&cfg).unwrap();
    let p = wait_pose(&mut robot, Duration::from_secs(20), None);
    assert!((p.x - 1.0).abs() < 1e-9);
    let t0 = Instant::now();
    let scan = loop {
        if let Some(s) = robot.latest_scan() {
            break s;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no scan");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(scan.ranges.len(), 36);
    // From (1, 1) heading +x in a 3 x 2 arena: 2 m ahead (ray at angle 0 is index 18), 1 m behind.
    assert!((scan.ranges[18] - 2.0).abs() < 1e-3, "{:?}", scan.ranges);
    assert!((scan.ranges[0] - 1.0).abs() < 1e-3, "{:?}", scan.ranges);
}
