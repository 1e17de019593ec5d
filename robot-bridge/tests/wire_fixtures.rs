//! The bridge's bytes against reference bytes derived by hand from the published rules
//! (fixtures/README.md), and the decoder against hostile input.

use proptest::prelude::*;
use robot_bridge::keys::{self, Attachment, EndpointKind, HashMatch, NodeIdentity};
use robot_bridge::msgs::*;

fn fixture_hex(name: &str) -> Vec<u8> {
    let path = format!("{}/tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let text = text.trim();
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).unwrap())
        .collect()
}

fn fixture_key(name: &str) -> String {
    let path = format!("{}/tests/fixtures/keys.txt", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap();
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| {
            let (k, v) = l.split_once(" = ")?;
            (k == name).then(|| v.to_owned())
        })
        .unwrap_or_else(|| panic!("no key {name} in keys.txt"))
}

fn reference_odometry() -> Odometry {
    let mut pose_cov = [0.0; 36];
    pose_cov[0] = 0.01;
    pose_cov[7] = 0.01;
    pose_cov[35] = 0.01;
    Odometry {
        header: Header {
            stamp: Time {
                sec: 1_700_000_000,
                nanosec: 250_000_000,
            },
            frame_id: "robot1/odom".into(),
        },
        child_frame_id: "robot1/base_link".into(),
        pose: PoseWithCovariance {
            pose: Pose {
                position: Vector3 {
                    x: 1.5,
                    y: -2.0,
                    z: 0.0,
                },
                orientation: Quaternion::from_yaw(0.5),
            },
            covariance: pose_cov,
        },
        twist: TwistWithCovariance {
            twist: Twist {
                linear: Vector3 {
                    x: 0.2,
                    y: 0.0,
                    z: 0.0,
                },
                angular: Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: 0.1,
                },
            },
            covariance: [0.0; 36],
        },
    }
}

#[test]
fn twist_bytes_equal_the_reference() {
    let twist = Twist {
        linear: Vector3 {
            x: 0.5,
            y: 0.0,
            z: 0.0,
        },
        angular: Vector3 {
            x: 0.0,
            y: 0.0,
            z: -0.25,
        },
    };
    let reference = fixture_hex("twist.cdr.hex");
    assert_eq!(&reference[..4], &CDR_LE_HEADER);
    assert_eq!(twist.to_cdr(), reference);
    assert_eq!(Twist::from_cdr(&reference).unwrap(), twist);
}

#[test]
fn odometry_bytes_equal_the_reference() {
    let reference = fixture_hex("odometry.cdr.hex");
    let odom = reference_odometry();
    assert_eq!(odom.to_cdr(), reference);
    let back = Odometry::from_cdr(&reference).unwrap();
    assert_eq!(back.header, odom.header);
    assert_eq!(back.child_frame_id, odom.child_frame_id);
    let yaw = yaw_from_quaternion(&back.pose.pose.orientation).unwrap();
    assert!((yaw - 0.5).abs() < 1e-12);
}

#[test]
fn attachment_bytes_equal_the_reference() {
    let reference = fixture_hex("attachment.hex");
    let mut gid = [0u8; 16];
    for (i, g) in gid.iter_mut().enumerate() {
        *g = i as u8 + 1;
    }
    let a = Attachment {
        sequence_number: 42,
        source_timestamp_ns: 1_700_000_000_250_000_000,
        source_gid: gid,
    };
    assert_eq!(a.to_bytes().to_vec(), reference);
    assert_eq!(Attachment::from_bytes(&reference).unwrap(), a);
}

#[test]
fn key_expressions_equal_the_reference() {
    let fq = |t| keys::fully_qualified("/robot1", "cogswarm_bridge", t).unwrap();
    assert_eq!(
        keys::topic_key(0, &fq("cmd_vel"), &keys::TWIST, HashMatch::Exact),
        fixture_key("cmd_vel")
    );
    assert_eq!(
        keys::topic_key(0, &fq("odom"), &keys::ODOMETRY, HashMatch::Exact),
        fixture_key("odom")
    );
    assert_eq!(
        keys::topic_key(
            7,
            &fq("/tracker/robot1/pose"),
            &keys::POSE_STAMPED,
            HashMatch::Exact
        ),
        fixture_key("tracker_domain_7")
    );
    assert_eq!(
        keys::topic_key(0, &fq("scan"), &keys::LASER_SCAN, HashMatch::Exact),
        fixture_key("scan")
    );
    // The wildcard a subscription uses still names the type.
    assert_eq!(
        keys::topic_key(0, &fq("odom"), &keys::ODOMETRY, HashMatch::Any),
        "0/robot1/odom/nav_msgs::msg::dds_::Odometry_/*"
    );
    let node = NodeIdentity {
        domain_id: 0,
        session_id: "8b20917502ee955ac4476e0266340d5c".into(),
        node_id: 0,
        namespace: "/robot1".into(),
        name: "cogswarm_bridge".into(),
    };
    let qos = keys::qos_chunk(true, 10);
    assert_eq!(keys::node_token(&node), fixture_key("node_token"));
    assert_eq!(
        keys::endpoint_token(
            &node,
            1,
            EndpointKind::Publisher,
            &fq("cmd_vel"),
            &keys::TWIST,
            HashMatch::Exact,
            &qos
        ),
        fixture_key("publisher_token")
    );
    assert_eq!(
        keys::endpoint_token(
            &node,
            2,
            EndpointKind::Subscription,
            &fq("odom"),
            &keys::ODOMETRY,
            HashMatch::Exact,
            &qos
        ),
        fixture_key("subscription_token")
    );
}

#[test]
fn every_corruption_of_the_reference_odometry_decodes_or_errs_without_panic() {
    let reference = fixture_hex("odometry.cdr.hex");
    // Flip every byte in turn, and cut at every length: a result either way, never a panic,
    // and any message that comes out is finite where it must be.
    for i in 0..reference.len() {
        let mut b = reference.clone();
        b[i] ^= 0xff;
        if let Ok(o) = Odometry::from_cdr(&b) {
            assert!(o.pose.pose.position.x.is_finite() && o.pose.pose.position.y.is_finite());
            assert!(yaw_from_quaternion(&o.pose.pose.orientation).is_ok());
        }
        let _ = Odometry::from_cdr(&reference[..i]);
    }
}

proptest! {
    #[test]
    fn random_bytes_never_panic_the_decoders(bytes in proptest::collection::vec(any::<u8>(), 0..900)) {
        let _ = Twist::from_cdr(&bytes);
        let _ = Odometry::from_cdr(&bytes);
        let _ = PoseStamped::from_cdr(&bytes);
        let _ = LaserScan::from_cdr(&bytes);
        let _ = Attachment::from_bytes(&bytes);
    }

    #[test]
    fn random_bytes_behind_a_valid_header_never_panic(tail in proptest::collection::vec(any::<u8>(), 0..900)) {
        let mut bytes = CDR_LE_HEADER.to_vec();
        bytes.extend(tail);
        if let Ok(o) = Odometry::from_cdr(&bytes) {
            prop_assert!(o.pose.pose.position.x.is_finite());
        }
        let _ = LaserScan::from_cdr(&bytes);
        let _ = PoseStamped::from_cdr(&bytes);
    }
}
