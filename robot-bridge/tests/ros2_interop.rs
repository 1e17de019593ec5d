//! Opt-in: the bridge against a live ROS 2 installation with rmw_zenoh (none exists on the
//! project's machines, so this is ignored by default and has never run here).
//!
//! To run it on a machine with ROS 2 Jazzy (or later) and `ros-<distro>-rmw-zenoh-cpp`:
//!
//! ```text
//! source /opt/ros/jazzy/setup.bash
//! export RMW_IMPLEMENTATION=rmw_zenoh_cpp
//! ros2 run rmw_zenoh_cpp rmw_zenohd &          # the router, tcp/[::]:7447
//! COGSWARM_ROS2_INTEROP=1 cargo test --release -p robot-bridge --test ros2_interop -- --ignored
//! ```
//!
//! It checks both directions: `ros2 topic pub` sends an Odometry that `RosRobot` must decode, and
//! `ros2 topic echo` must print the Twist `RosRobot` sends.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use robot_bridge::{RosConfig, RosRobot};

#[test]
#[ignore = "needs a ROS 2 installation with rmw_zenoh and its router on tcp/127.0.0.1:7447"]
fn talks_to_a_live_ros2_graph() {
    if std::env::var("COGSWARM_ROS2_INTEROP").as_deref() != Ok("1") {
        eprintln!("COGSWARM_ROS2_INTEROP=1 not set: skipped (see the module doc)");
        return;
    }
    let mut cfg = RosConfig::new("/robot1");
    cfg.connect = vec!["tcp/127.0.0.1:7447".into()];
    let mut robot = RosRobot::open(&cfg).expect("opening the ROS side");

    let mut publisher = Command::new("ros2")
        .args(["topic", "pub", "-r", "10", "/robot1/odom", "nav_msgs/msg/Odometry"])
        .arg("{header: {frame_id: robot1/odom}, child_frame_id: robot1/base_link, pose: {pose: {position: {x: 1.5, y: -0.5}, orientation: {w: 1.0}}}}")
        .stdout(Stdio::null())
        .spawn()
        .expect("running ros2 topic pub");
    let t0 = Instant::now();
    let pose = loop {
        if let Some(p) = robot.latest_pose() {
            break p;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no Odometry from ros2 topic pub"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let _ = publisher.kill();
    let _ = publisher.wait();
    assert_eq!((pose.x, pose.y, pose.yaw), (1.5, -0.5, 0.0));

    let echo = Command::new("ros2")
        .args([
            "topic",
            "echo",
            "--once",
            "/robot1/cmd_vel",
            "geometry_msgs/msg/Twist",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .expect("running ros2 topic echo");
    let sender = std::thread::spawn(move || {
        for _ in 0..100 {
            robot.send_cmd_vel(0.25, -0.5).unwrap();
            std::thread::sleep(Duration::from_millis(100));
        }
    });
    let out = echo.wait_with_output().expect("ros2 topic echo");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("x: 0.25") && text.contains("z: -0.5"),
        "{text}"
    );
    let _ = sender.join();
}
