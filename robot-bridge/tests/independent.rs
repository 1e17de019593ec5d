//! The bridge's bytes and names held against code nobody in this project wrote, from PyPI in a
//! test venv (`pyenv/`):
//!
//! - the CDR of every message type the bridge speaks (Twist, Odometry, PoseStamped, LaserScan)
//!   against `rosbags`, an independent ROS 2 CDR implementation: the same bytes for the same
//!   message both ways, and each side reads the other's;
//! - a stand-in robot (`pyenv/ros_peer.py`) on the Python Zenoh bindings of another 1.x version
//!   (1.7.2 against the bridge's 1.10.2), with rosbags' CDR and rmw_zenoh's naming written from
//!   rmw_zenoh_cpp's `liveliness_utils.cpp`: Humble-style (`TypeHashNotSupported`) and
//!   Jazzy-style (`RIHS01_` hashes). The bridge hears its odometry and its `cmd_vel`
//!   subscription in the graph, and the robot receives the bridge's commands on its own exact
//!   key, on 127.0.0.1 with multicast scouting off.

mod pyenv;

use std::io::Write;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use robot_bridge::keys::{HashMatch, RosDistro, TYPE_HASH_NOT_SUPPORTED};
use robot_bridge::msgs::{
    CdrMessage, Header, LaserScan, Odometry, Pose, PoseStamped, PoseWithCovariance, Quaternion,
    Time, Twist, TwistWithCovariance, Vector3,
};
use robot_bridge::{RosConfig, RosRobot};
use serde_json::{json, Value};

fn v3(v: &Vector3) -> Value {
    json!({"x": v.x, "y": v.y, "z": v.z})
}

fn header(h: &Header) -> Value {
    json!({"stamp": {"sec": h.stamp.sec, "nanosec": h.stamp.nanosec}, "frame_id": h.frame_id})
}

fn pose(p: &Pose) -> Value {
    let q = &p.orientation;
    json!({"position": v3(&p.position), "orientation": {"x": q.x, "y": q.y, "z": q.z, "w": q.w}})
}

fn twist(t: &Twist) -> Value {
    json!({"linear": v3(&t.linear), "angular": v3(&t.angular)})
}

/// A message type's name, the bridge's CDR of a message, its fields as JSON, and whether the
/// bridge reads given bytes as that very message.
type Case = (&'static str, Vec<u8>, Value, Box<dyn Fn(&[u8]) -> bool>);

/// Values with short exact binary forms (dyadic), so that JSON carries them unchanged.
fn cases() -> Vec<Case> {
    let tw = Twist {
        linear: Vector3 {
            x: 0.5,
            y: -0.125,
            z: 0.0,
        },
        angular: Vector3 {
            x: 0.0,
            y: 0.0,
            z: -0.25,
        },
    };
    let q = Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.6,
        w: 0.8,
    };
    let p = Pose {
        position: Vector3 {
            x: 1.5,
            y: -3.25,
            z: 0.0,
        },
        orientation: q,
    };
    // Frame ids of lengths that leave each alignment case behind them.
    let h = |frame: &str| Header {
        stamp: Time {
            sec: 1_700_000_123,
            nanosec: 250_000_000,
        },
        frame_id: frame.to_owned(),
    };
    let cov = |k: f64| std::array::from_fn(|i| i as f64 * k);
    let odom = Odometry {
        header: h("robot1/odom"),
        child_frame_id: "robot1/base_link".into(),
        pose: PoseWithCovariance {
            pose: p,
            covariance: cov(0.125),
        },
        twist: TwistWithCovariance {
            twist: tw,
            covariance: cov(-0.5),
        },
    };
    let stamped = PoseStamped {
        header: h("world"),
        pose: p,
    };
    let scan = LaserScan {
        header: h("robot1/base_scan"),
        angle_min: -3.0,
        angle_max: 3.0,
        angle_increment: 0.5,
        time_increment: 0.0,
        scan_time: 0.125,
        range_min: 0.125,
        range_max: 3.5,
        ranges: (0..13).map(|i| 0.25 * i as f32).collect(),
        intensities: (0..13).map(|i| i as f32).collect(),
    };
    let odom_json = json!({
        "header": header(&odom.header),
        "child_frame_id": odom.child_frame_id,
        "pose": {"pose": pose(&p), "covariance": odom.pose.covariance.to_vec()},
        "twist": {"twist": twist(&tw), "covariance": odom.twist.covariance.to_vec()},
    });
    let scan_json = json!({
        "header": header(&scan.header),
        "angle_min": scan.angle_min, "angle_max": scan.angle_max,
        "angle_increment": scan.angle_increment, "time_increment": scan.time_increment,
        "scan_time": scan.scan_time, "range_min": scan.range_min, "range_max": scan.range_max,
        "ranges": scan.ranges, "intensities": scan.intensities,
    });
    let (o, s, st) = (odom.clone(), scan.clone(), stamped.clone());
    vec![
        (
            "geometry_msgs/msg/Twist",
            tw.to_cdr(),
            twist(&tw),
            Box::new(move |b| Twist::from_cdr(b).as_ref() == Ok(&tw)),
        ),
        (
            "nav_msgs/msg/Odometry",
            odom.to_cdr(),
            odom_json,
            Box::new(move |b| Odometry::from_cdr(b).as_ref() == Ok(&o)),
        ),
        (
            "geometry_msgs/msg/PoseStamped",
            stamped.to_cdr(),
            json!({"header": header(&stamped.header), "pose": pose(&p)}),
            Box::new(move |b| PoseStamped::from_cdr(b).as_ref() == Ok(&st)),
        ),
        (
            "sensor_msgs/msg/LaserScan",
            scan.to_cdr(),
            scan_json,
            Box::new(move |b| LaserScan::from_cdr(b).as_ref() == Ok(&s)),
        ),
    ]
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn every_message_type_is_the_same_cdr_as_rosbags_both_ways() {
    let cases = cases();
    let input: Vec<Value> = cases
        .iter()
        .map(|(ty, bytes, fields, _)| json!({"type": ty, "fields": fields, "hex": hex(bytes)}))
        .collect();
    let mut child = Command::new(pyenv::python())
        .arg(pyenv::dir().join("cdr.py"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cdr.py starts");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(Value::Array(input).to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "cdr.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let answers: Vec<Value> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(answers.len(), cases.len());
    for ((ty, ours, fields, reads), answer) in cases.iter().zip(&answers) {
        let theirs = unhex(answer["hex"].as_str().unwrap());
        assert_eq!(
            hex(&theirs),
            hex(ours),
            "{ty}: rosbags' bytes differ from ours"
        );
        assert!(reads(&theirs), "{ty}: the bridge reads rosbags' bytes back");
        assert_eq!(
            &answer["read"], fields,
            "{ty}: rosbags reads our bytes back"
        );
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The bridge's ROS side (`distro`) listening on a free port with the stand-in robot
/// (`peer_args`) connected to it, driven until the robot has 10 commands; returns the robot's
/// report, the bridge, and the `cmd_vel` subscriptions and hashes it saw while the robot was up
/// (the robot withdraws its tokens as it ends).
fn drive(distro: RosDistro, namespace: &str, peer_args: &[&str]) -> (Value, RosRobot, Seen) {
    let port = free_port();
    let mut cfg = RosConfig::new(namespace);
    cfg.listen = vec![format!("tcp/127.0.0.1:{port}")];
    cfg.ros_distro = distro;
    let mut ros = RosRobot::open(&cfg).expect("the ROS side opens");
    let mut peer = Command::new(pyenv::python())
        .arg(pyenv::dir().join("ros_peer.py"))
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .args([
            "--namespace",
            "/robot3",
            "--x",
            "0.5",
            "--y",
            "-3.0",
            "--yaw",
            "0.25",
        ])
        .args(["--commands", "10", "--seconds", "20"])
        .args(peer_args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("ros_peer.py starts");
    let until = Instant::now() + Duration::from_secs(30);
    let mut seen = (Vec::new(), Vec::new());
    while peer.try_wait().unwrap().is_none() && Instant::now() < until {
        // Commands once the bridge has heard the robot (and, found from the graph, its
        // subscription).
        let heard = ros.latest_pose().is_some();
        let found = distro != RosDistro::Auto || !ros.cmd_subscribers().is_empty();
        if heard && found {
            ros.send_cmd_vel(0.5, -0.25).unwrap();
            if seen.0.is_empty() {
                seen = (ros.cmd_subscribers(), ros.cmd_hashes());
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = peer.kill();
    let out = peer.wait_with_output().unwrap();
    assert!(out.status.success(), "ros_peer.py: {}", out.status);
    let report: Value = serde_json::from_slice(&out.stdout).expect("the robot's report");
    (report, ros, seen)
}

type Seen = (Vec<robot_bridge::ros_side::GraphEndpoint>, Vec<HashMatch>);

/// What every stand-in robot must show: another Zenoh 1.x than the bridge's, ten commands with
/// the bridge's values, each with a 33-byte attachment in sequence, on the key `hash`.
fn check_commands(report: &Value, hash: &str) {
    let zenoh = report["zenoh"].as_str().unwrap();
    assert!(
        zenoh.starts_with("1.") && zenoh != "1.10.2",
        "the peer's Zenoh is another 1.x: {zenoh}"
    );
    let commands = report["commands"].as_array().unwrap();
    assert!(commands.len() >= 10, "the robot got the commands: {report}");
    let mut last = 0;
    for c in commands {
        assert!(c["key"].as_str().unwrap().ends_with(hash), "{c}");
        assert_eq!(
            (c["linear_x"].as_f64(), c["angular_z"].as_f64()),
            (Some(0.5), Some(-0.25))
        );
        assert_eq!(c["others"], json!([0.0, 0.0, 0.0, 0.0]));
        assert_eq!(
            (c["attachment_len"].as_u64(), c["gid_len"].as_u64()),
            (Some(33), Some(16))
        );
        let seq = c["sequence"].as_i64().unwrap();
        assert!(seq > last, "sequence numbers increase: {commands:?}");
        last = seq;
    }
}

fn check_pose(ros: &mut RosRobot) {
    let pose = ros.latest_pose().expect("the bridge heard the odometry");
    assert!(
        (pose.x - 0.5).abs() < 1e-12 && (pose.y + 3.0).abs() < 1e-12,
        "{pose:?}"
    );
    assert!((pose.yaw - 0.25).abs() < 1e-12, "{pose:?}");
    assert_eq!(ros.rejections().snapshot().total(), 0);
}

#[test]
fn a_humble_robot_on_another_zenoh_is_found_in_the_graph_heard_and_commanded() {
    // The namespace without its slash: the bridge's tokens and keys are those of /robot3.
    let (report, mut ros, (subscribers, hashes)) =
        drive(RosDistro::Auto, "robot3", &["--distro", "humble"]);
    check_commands(&report, TYPE_HASH_NOT_SUPPORTED);
    check_pose(&mut ros);
    assert!(
        subscribers
            .iter()
            .any(|e| e.node == "/robot3/stand_in" && e.type_hash == TYPE_HASH_NOT_SUPPORTED),
        "{subscribers:?}"
    );
    assert_eq!(hashes, vec![HashMatch::NotSupported]);
    // Gone with the robot's tokens: back to the default, with a warning.
    assert!(ros.cmd_subscribers().is_empty());
}

#[test]
fn with_ros_distro_humble_a_robot_that_declares_no_tokens_gets_the_commands() {
    let (report, mut ros, (subscribers, _)) = drive(
        RosDistro::Humble,
        "/robot3/",
        &["--distro", "humble", "--no-tokens"],
    );
    check_commands(&report, TYPE_HASH_NOT_SUPPORTED);
    check_pose(&mut ros);
    assert!(subscribers.is_empty(), "{subscribers:?}");
}

#[test]
fn a_jazzy_robot_on_another_zenoh_is_commanded_on_the_hashed_key() {
    let (report, mut ros, (subscribers, hashes)) =
        drive(RosDistro::Auto, "/robot3", &["--distro", "jazzy"]);
    check_commands(&report, robot_bridge::keys::TWIST.type_hash);
    check_pose(&mut ros);
    assert_eq!(subscribers.len(), 1, "{subscribers:?}");
    assert_eq!(hashes, vec![HashMatch::Exact]);
}
