//! rmw_zenoh's naming on Zenoh, written against its design document (docs/design.md of
//! ros2/rmw_zenoh): the key expression of a topic, the liveliness tokens that announce a node and
//! its publishers and subscriptions to the ROS graph, and the attachment of every sample.
//!
//! - topic: `<domain_id>/<fully qualified name without its leading '/'>/<dds type>/<type hash>`,
//!   e.g. `0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...`;
//! - node token: `@ros2_lv/<domain>/<session id>/<node id>/<node id>/NN/<enclave>/<ns>/<node>`;
//! - endpoint token: `@ros2_lv/<domain>/<session id>/<node id>/<entity id>/MP|MS/<enclave>/<ns>/
//!   <node>/<mangled topic>/<dds type>/<type hash>/<qos>`, a mangled name having each `/`
//!   replaced by `%` and an empty one written `%`;
//! - attachment: sequence number (i64 LE), source timestamp (ns since the Unix epoch, i64 LE),
//!   the GID's length as one byte (16), the 16 GID bytes: 33 bytes.

use thiserror::Error;

/// A ROS 2 message type as rmw_zenoh names it on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MessageType {
    /// `pkg/msg/Name`.
    pub ros_name: &'static str,
    /// `pkg::msg::dds_::Name_`.
    pub dds_name: &'static str,
    /// REP-2016 type hash of ROS 2 Jazzy (`RIHS01_` + 64 hex digits).
    pub type_hash: &'static str,
}

// The hashes are those ROS 2 Jazzy's rosidl generates; see tests/fixtures/README.md for where each
// was read and cross-checked.
pub const TWIST: MessageType = MessageType {
    ros_name: "geometry_msgs/msg/Twist",
    dds_name: "geometry_msgs::msg::dds_::Twist_",
    type_hash: "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
};
pub const ODOMETRY: MessageType = MessageType {
    ros_name: "nav_msgs/msg/Odometry",
    dds_name: "nav_msgs::msg::dds_::Odometry_",
    type_hash: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
};
pub const POSE_STAMPED: MessageType = MessageType {
    ros_name: "geometry_msgs/msg/PoseStamped",
    dds_name: "geometry_msgs::msg::dds_::PoseStamped_",
    type_hash: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
};
pub const LASER_SCAN: MessageType = MessageType {
    ros_name: "sensor_msgs/msg/LaserScan",
    dds_name: "sensor_msgs::msg::dds_::LaserScan_",
    type_hash: "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828",
};

/// The liveliness tokens' admin space (a hermetic Zenoh chunk: `*` and `**` never match it).
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// How a subscription matches the type-hash chunk of a topic key.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum HashMatch {
    /// Only the Jazzy hash of the type (a publisher of another distro is not heard).
    Exact,
    /// Any hash (`*`): Humble (`TypeHashNotSupported`), Jazzy and later alike. The type name
    /// still has to match.
    #[default]
    Any,
}

#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum NameError {
    #[error("ROS name {name:?} is invalid: {why}")]
    Invalid { name: String, why: &'static str },
}

/// Checks a ROS name (namespace, node or topic; ROS 2 name rules without `~` or substitutions):
/// tokens of `[A-Za-z0-9_]` not starting with a digit, separated by single `/`, no trailing `/`.
pub fn validate_name(name: &str) -> Result<(), NameError> {
    let bad = |why| {
        Err(NameError::Invalid {
            name: name.to_owned(),
            why,
        })
    };
    let body = name.strip_prefix('/').unwrap_or(name);
    if body.is_empty() {
        return if name.is_empty() {
            bad("empty")
        } else {
            Ok(()) // "/": the root namespace.
        };
    }
    for token in body.split('/') {
        if token.is_empty() {
            return bad("empty token (a '//' or a trailing '/')");
        }
        if token.starts_with(|c: char| c.is_ascii_digit()) {
            return bad("a token starts with a digit");
        }
        if !token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return bad("only letters, digits, '_' and '/' are allowed");
        }
    }
    Ok(())
}

/// The fully qualified name of `topic` in `namespace`: an absolute topic is kept, a relative one
/// goes under the namespace (`/` + namespace tokens + `/` + topic).
pub fn fully_qualified(namespace: &str, topic: &str) -> Result<String, NameError> {
    validate_name(topic)?;
    if topic.starts_with('/') {
        return Ok(topic.to_owned());
    }
    if !namespace.is_empty() {
        validate_name(namespace)?;
    }
    let ns = namespace.trim_matches('/');
    Ok(if ns.is_empty() {
        format!("/{topic}")
    } else {
        format!("/{ns}/{topic}")
    })
}

/// `/` replaced by `%`; an empty name (or the root namespace) is `%`.
pub fn mangle(name: &str) -> String {
    if name.is_empty() || name == "/" {
        "%".to_owned()
    } else {
        name.replace('/', "%")
    }
}

/// The key expression of a topic (`fq_name` fully qualified, see [`fully_qualified`]).
pub fn topic_key(domain_id: u32, fq_name: &str, ty: &MessageType, hash: HashMatch) -> String {
    let hash = match hash {
        HashMatch::Exact => ty.type_hash,
        HashMatch::Any => "*",
    };
    format!(
        "{domain_id}/{}/{}/{hash}",
        fq_name.trim_start_matches('/'),
        ty.dds_name
    )
}

/// The identity of a node in the ROS graph.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeIdentity {
    pub domain_id: u32,
    /// The Zenoh session id, as its `Display` writes it (hex).
    pub session_id: String,
    pub node_id: u32,
    /// The node's namespace (`/robot1`, or `` / `/` for none).
    pub namespace: String,
    pub name: String,
}

/// A publisher (`MP`) or a subscription (`MS`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EndpointKind {
    Publisher,
    Subscription,
}

/// The QoS chunk of a token, rmw_zenoh's compact form: `<reliability>:<durability>:<history>,
/// <depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>`, every field at
/// rmw_zenoh's default (reliable, volatile, keep last, depth 42, infinite durations, automatic
/// liveliness) left empty. `reliable` false is best effort (2).
pub fn qos_chunk(reliable: bool, depth: u32) -> String {
    let rel = if reliable { "" } else { "2" };
    let depth = if depth == 42 || depth == 0 {
        String::new()
    } else {
        depth.to_string()
    };
    format!("{rel}::,{depth}:,:,:,,")
}

/// The liveliness token of a node.
pub fn node_token(node: &NodeIdentity) -> String {
    format!(
        "{ADMIN_SPACE}/{}/{}/{}/{}/NN/%/{}/{}",
        node.domain_id,
        node.session_id,
        node.node_id,
        node.node_id,
        mangle(&node.namespace),
        node.name
    )
}

/// The liveliness token of a publisher or a subscription of `node` on `fq_topic`.
pub fn endpoint_token(
    node: &NodeIdentity,
    entity_id: u32,
    kind: EndpointKind,
    fq_topic: &str,
    ty: &MessageType,
    qos: &str,
) -> String {
    let kind = match kind {
        EndpointKind::Publisher => "MP",
        EndpointKind::Subscription => "MS",
    };
    format!(
        "{ADMIN_SPACE}/{}/{}/{}/{entity_id}/{kind}/%/{}/{}/{}/{}/{}/{qos}",
        node.domain_id,
        node.session_id,
        node.node_id,
        mangle(&node.namespace),
        node.name,
        mangle(fq_topic),
        ty.dds_name,
        ty.type_hash
    )
}

/// Length of an attachment.
pub const ATTACHMENT_LEN: usize = 33;

/// The metadata rmw_zenoh attaches to every published sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Attachment {
    pub sequence_number: i64,
    /// Nanoseconds since the Unix epoch, at the source.
    pub source_timestamp_ns: i64,
    pub source_gid: [u8; 16],
}

#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum AttachmentError {
    #[error("attachment of {len} bytes, {ATTACHMENT_LEN} expected")]
    Length { len: usize },
    #[error("attachment GID length byte is {found}, 16 expected")]
    GidLength { found: u8 },
}

impl Attachment {
    pub fn to_bytes(&self) -> [u8; ATTACHMENT_LEN] {
        let mut b = [0u8; ATTACHMENT_LEN];
        b[0..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        b[8..16].copy_from_slice(&self.source_timestamp_ns.to_le_bytes());
        b[16] = 16;
        b[17..33].copy_from_slice(&self.source_gid);
        b
    }

    pub fn from_bytes(b: &[u8]) -> Result<Attachment, AttachmentError> {
        if b.len() != ATTACHMENT_LEN {
            return Err(AttachmentError::Length { len: b.len() });
        }
        if b[16] != 16 {
            return Err(AttachmentError::GidLength { found: b[16] });
        }
        let mut seq = [0u8; 8];
        seq.copy_from_slice(&b[0..8]);
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&b[8..16]);
        let mut gid = [0u8; 16];
        gid.copy_from_slice(&b[17..33]);
        Ok(Attachment {
            sequence_number: i64::from_le_bytes(seq),
            source_timestamp_ns: i64::from_le_bytes(ts),
            source_gid: gid,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_resolve_under_the_namespace() {
        assert_eq!(fully_qualified("/robot3", "odom").unwrap(), "/robot3/odom");
        assert_eq!(fully_qualified("robot3", "odom").unwrap(), "/robot3/odom");
        assert_eq!(fully_qualified("", "odom").unwrap(), "/odom");
        assert_eq!(
            fully_qualified("/r", "/tracker/r/pose").unwrap(),
            "/tracker/r/pose"
        );
        for bad in ["", "a//b", "a/", "3d", "a-b", "a b", "*", "**"] {
            assert!(fully_qualified("/r", bad).is_err(), "{bad:?}");
        }
        assert!(fully_qualified("/r/", "odom").is_err());
    }

    #[test]
    fn the_design_documents_examples_come_out() {
        let string = MessageType {
            ros_name: "std_msgs/msg/String",
            dds_name: "std_msgs::msg::dds_::String_",
            type_hash: "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
        };
        assert_eq!(
            topic_key(0, "/robot1/chatter", &string, HashMatch::Exact),
            "0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        let node = NodeIdentity {
            domain_id: 2,
            session_id: "8b20917502ee955ac4476e0266340d5c".into(),
            node_id: 0,
            namespace: String::new(),
            name: "talker".into(),
        };
        assert_eq!(
            node_token(&node),
            "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/0/NN/%/%/talker"
        );
        assert_eq!(
            endpoint_token(&node, 10, EndpointKind::Publisher, "/chatter", &string, &qos_chunk(true, 7)),
            "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
        );
    }

    #[test]
    fn attachments_round_trip_and_bad_ones_are_named() {
        let a = Attachment {
            sequence_number: -3,
            source_timestamp_ns: 1_700_000_000_123_456_789,
            source_gid: [7; 16],
        };
        assert_eq!(Attachment::from_bytes(&a.to_bytes()).unwrap(), a);
        assert_eq!(
            Attachment::from_bytes(&[0; 5]),
            Err(AttachmentError::Length { len: 5 })
        );
        let mut b = a.to_bytes();
        b[16] = 12;
        assert_eq!(
            Attachment::from_bytes(&b),
            Err(AttachmentError::GidLength { found: 12 })
        );
    }
}
