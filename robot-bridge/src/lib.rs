//! `robot-bridge` owns the ROS 2 side of a real robot in the swarm: speaking rmw_zenoh (ROS 2's
//! Zenoh middleware) from pure Rust, with no ROS installation.
//!
//! - [`msgs`]: the messages (`Twist`, `Odometry`, `PoseStamped`, `LaserScan`, ...) and their CDR
//!   encoding and total, checked decoding (also the scene and log messages `cogswarm export
//!   --mcap` writes: the project's one CDR codec);
//! - [`ros2msg`]: their ROS 2 Jazzy `.msg` definitions, complete as rosbag2 stores them;
//! - [`keys`]: rmw_zenoh's key expressions, liveliness tokens and sample attachment;
//! - [`units`]: the one conversion between the world's command (heading, speed fraction, per
//!   tick) and ROS's velocities (m/s, rad/s);
//! - [`filter`]: what is accepted from the wire, and the counted, logged rejections;
//! - [`ros_side`]: [`RosRobot`], one robot's topics over a Zenoh session.
//!
//! The bridge writes the wire format itself (over the `zenoh` crate) and is checked against
//! fixtures from rmw_zenoh's specification (tests/fixtures/README.md) and against `mock-robot`,
//! which speaks through `hiroz`, the Rust ROS 2 client a user would use. The world side (joining
//! a run as robot K's body) is not here.

pub mod filter;
pub mod keys;
pub mod msgs;
pub mod ros2msg;
pub mod ros_side;
pub mod units;

pub use filter::{plausible, RejectReason, RejectionCounts, Rejections, Scan, StampedPose};
pub use ros_side::{BridgeError, PoseSource, RosConfig, RosRobot, ZenohMode};
