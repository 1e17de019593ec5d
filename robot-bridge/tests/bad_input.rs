//! Bad input on the pose topic, from a raw Zenoh publisher on 127.0.0.1 (multicast scouting
//! off): malformed CDR, NaN and infinite poses, oversized payloads, another robot's odometry,
//! reordered stamps and a flood. `RosRobot` stays up, counts each by reason, and `latest_pose`
//! only ever returns the valid poses sent.

use std::time::{Duration, Instant};

use robot_bridge::keys::{self, HashMatch};
use robot_bridge::msgs::*;
use robot_bridge::ros_side::zenoh_config;
use robot_bridge::{RejectReason, RosConfig, RosRobot, ZenohMode};
use zenoh::Wait;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn odom(sec: i32, child: &str, x: f64, yaw: f64) -> Odometry {
    Odometry {
        header: Header {
            stamp: Time { sec, nanosec: 0 },
            frame_id: "robot1/odom".into(),
        },
        child_frame_id: child.into(),
        pose: PoseWithCovariance {
            pose: Pose {
                position: Vector3 { x, y: 1.0, z: 0.0 },
                orientation: Quaternion::from_yaw(yaw),
            },
            covariance: [0.0; 36],
        },
        twist: TwistWithCovariance {
            twist: Twist::default(),
            covariance: [0.0; 36],
        },
    }
}

fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn bad_input_is_counted_and_never_returned() {
    let port = free_port();
    let mut cfg = RosConfig::new("/robot1");
    cfg.listen = vec![format!("tcp/127.0.0.1:{port}")];
    cfg.max_rate_hz = 100.0;
    let mut robot = RosRobot::open(&cfg).unwrap();

    let attacker = zenoh::open(
        zenoh_config(
            ZenohMode::Peer,
            &[format!("tcp/127.0.0.1:{port}")],
            &[],
            false,
        )
        .unwrap(),
    )
    .wait()
    .unwrap();
    let key = keys::topic_key(0, "/robot1/odom", &keys::ODOMETRY, HashMatch::Exact);
    let put = |bytes: Vec<u8>| attacker.put(key.clone(), bytes).wait().unwrap();

    // A valid pose, repeated (stamp 10) until the route is up; repeats count as stale.
    wait_until("the first pose", Duration::from_secs(20), || {
        put(odom(10, "robot1/base_link", 2.0, 0.3).to_cdr());
        std::thread::sleep(Duration::from_millis(50));
        robot.latest_pose().is_some()
    });
    let good = robot.latest_pose().unwrap();
    assert_eq!((good.x, good.y, good.stamp_ns), (2.0, 1.0, 10_000_000_000));
    let before = robot.rejections().snapshot();

    let mut truncated = odom(11, "robot1/base_link", 3.0, 0.0).to_cdr();
    truncated.truncate(100);
    put(truncated);
    put(vec![0xde, 0xad, 0xbe, 0xef, 1, 2, 3]);
    put(odom(12, "robot1/base_link", f64::NAN, 0.0).to_cdr());
    put(odom(13, "robot1/base_link", 1.0, f64::INFINITY).to_cdr());
    let mut oversized = odom(14, "robot1/base_link", 1.0, 0.0).to_cdr();
    oversized.resize(100 * 1024, 0);
    put(oversized);
    put(odom(15, "robot2/base_link", 9.0, 0.0).to_cdr()); // another robot's odometry
    put(odom(9, "robot1/base_link", 4.0, 0.0).to_cdr()); // older than the newest taken

    wait_until("every rejection", Duration::from_secs(10), || {
        let s = robot.rejections().snapshot();
        s.malformed >= before.malformed + 2
            && s.non_finite >= before.non_finite + 2
            && s.oversized > before.oversized
            && s.wrong_frame > before.wrong_frame
            && s.stale > before.stale
    });
    // Nothing of it got through.
    assert_eq!(robot.latest_pose().unwrap().stamp_ns, good.stamp_ns);

    // A flood: 2000 valid poses as fast as they go, at most 100/s taken. Counted by the
    // bridge's own tally of poses taken: what Zenoh itself drops of a flood never arrives.
    let taken_before = robot.poses_accepted();
    let t0 = Instant::now();
    for i in 0..2000 {
        put(odom(100 + i, "robot1/base_link", 0.5, 0.1).to_cdr());
    }
    let flood_secs = t0.elapsed().as_secs_f64();
    wait_until("the flood to be counted", Duration::from_secs(10), || {
        robot.rejections().count(RejectReason::Flood) > 0
    });
    std::thread::sleep(Duration::from_millis(300));
    let s = robot.rejections().snapshot();
    let accepted_in_flood = robot.poses_accepted() - taken_before;
    assert!(
        accepted_in_flood + (s.flood - before.flood) <= 2000,
        "{accepted_in_flood} taken and {} refused of 2000",
        s.flood - before.flood
    );
    assert!(
        (accepted_in_flood as f64) <= 100.0 * (flood_secs + 1.5) + 100.0,
        "{accepted_in_flood} taken in {flood_secs} s"
    );
    let last = robot.latest_pose().unwrap();
    assert!(last.x == 0.5 && last.yaw.is_finite() && last.stamp_ns > good.stamp_ns);

    // Still up: a valid pose after all that is taken.
    wait_until("a pose after the flood", Duration::from_secs(10), || {
        put(odom(5000, "robot1/base_link", 1.25, -0.5).to_cdr());
        std::thread::sleep(Duration::from_millis(50));
        // Time { sec: 5000 }: 5000 s.
        robot.latest_pose().unwrap().stamp_ns == 5_000_000_000_000
    });
    let p = robot.latest_pose().unwrap();
    assert!((p.yaw + 0.5).abs() < 1e-12 && p.x == 1.25);
    assert!(robot.send_cmd_vel(0.1, 0.0).is_ok());
    assert!(robot.send_cmd_vel(f64::NAN, 0.0).is_err());
}

/// A name ROS 2 would refuse stops `robot-bridge` before anything opens, exit status 1, the
/// message naming the name and the rule; so does an unknown `--ros-distro` (exit status 2).
#[test]
fn names_ros_2_refuses_and_an_unknown_distribution_are_refused_naming_the_rule() {
    for (flag, value, rule) in [
        ("--namespace", "robot//1", "repeated '/'"),
        ("--namespace", "/3d", "digit"),
        ("--odom-topic", "odom/", "end with '/'"),
        ("--cmd-vel-topic", "cmd-vel", "only letters"),
        ("--cmd-vel-topic", "a~b", "'~'"),
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_robot-bridge"))
            .args(["--run-id", "nobody", "--robot", "1", flag, value])
            .env("COGSWARM_LOG", "off")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{flag} {value}: {stderr}");
        assert!(
            stderr.contains(&format!("{value:?}")) && stderr.contains(rule),
            "{flag} {value}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_robot-bridge"))
        .args(["--run-id", "nobody", "--robot", "1", "--ros-distro", "iron"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("iron") && stderr.contains("humble"),
        "{stderr}"
    );
}
