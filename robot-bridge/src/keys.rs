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

/// The type-hash chunk of ROS 2 Humble, which has no type hashes: rmw_zenoh's Humble releases
/// write this in every key and token in place of a `RIHS01_` hash.
pub const TYPE_HASH_NOT_SUPPORTED: &str = "TypeHashNotSupported";

/// The type-hash chunk of a topic key.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum HashMatch {
    /// The `RIHS01_` hash of the type (Jazzy, Kilted, Rolling).
    Exact,
    /// Humble's [`TYPE_HASH_NOT_SUPPORTED`].
    NotSupported,
    /// Any hash (`*`, subscriptions only): Humble, Jazzy and later alike. The type name still
    /// has to match.
    #[default]
    Any,
}

impl HashMatch {
    /// The chunk this writes for `ty`.
    pub fn chunk(self, ty: &MessageType) -> &'static str {
        match self {
            HashMatch::Exact => ty.type_hash,
            HashMatch::NotSupported => TYPE_HASH_NOT_SUPPORTED,
            HashMatch::Any => "*",
        }
    }
}

/// The ROS 2 distribution whose keys the bridge speaks to the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum RosDistro {
    /// From the graph: the type hash the robot's own `cmd_vel` subscription declares in its
    /// liveliness token; the Jazzy-and-later hash while none is seen.
    #[default]
    Auto,
    /// Humble: `TypeHashNotSupported` in keys and tokens.
    Humble,
    /// Jazzy, Kilted, Rolling: the `RIHS01_` type hashes.
    Hashed,
}

impl RosDistro {
    /// Parses `--ros-distro`: `auto`, `humble`, or one of the hashed distributions (`jazzy`,
    /// `kilted`, `rolling`).
    pub fn parse(s: &str) -> Result<RosDistro, String> {
        match s {
            "auto" => Ok(RosDistro::Auto),
            "humble" => Ok(RosDistro::Humble),
            "jazzy" | "kilted" | "rolling" => Ok(RosDistro::Hashed),
            other => Err(format!(
                "unknown ROS 2 distribution {other:?}: one of auto, humble, jazzy, kilted, rolling"
            )),
        }
    }

    /// The hash chunk published with when nothing is known of the robot's subscription.
    pub fn default_hash(self) -> HashMatch {
        match self {
            RosDistro::Humble => HashMatch::NotSupported,
            RosDistro::Auto | RosDistro::Hashed => HashMatch::Exact,
        }
    }
}

/// A ROS name that ROS 2 refuses, with the rule it breaks.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum NameError {
    #[error("ROS {what} {name:?} is refused: {rule}")]
    Invalid {
        /// `namespace`, `node name` or `topic name`.
        what: &'static str,
        name: String,
        rule: &'static str,
    },
}

/// The longest fully qualified topic name (`RMW_TOPIC_MAX_NAME_LENGTH` of rmw's
/// `validate_full_topic_name.h`: 255 less 8 reserved for prefixes).
pub const MAX_TOPIC_NAME_LEN: usize = 247;
/// The longest namespace (`RMW_NAMESPACE_MAX_LENGTH` of rmw's `validate_namespace.h`).
pub const MAX_NAMESPACE_LEN: usize = MAX_TOPIC_NAME_LEN - 2;
/// The longest node name (`RMW_NODE_NAME_MAX_NAME_LENGTH` of rmw's `validate_node_name.h`).
pub const MAX_NODE_NAME_LEN: usize = 255;

/// ROS 2's rules for a fully qualified name (rmw's `rmw/src/validate_full_topic_name.c`, which
/// `rmw_validate_namespace` also applies): not empty, absolute, no trailing `/`, only
/// `[A-Za-z0-9_/]`, no `//`, no token starting with a digit, at most `max` bytes.
fn full_name_rule(name: &str, max: usize) -> Option<&'static str> {
    let b = name.as_bytes();
    if b.is_empty() {
        return Some("it must not be empty");
    }
    if b[0] != b'/' {
        return Some("it must be absolute, beginning with '/'");
    }
    if b[b.len() - 1] == b'/' {
        return Some("it must not end with '/'");
    }
    if !b
        .iter()
        .all(|c| c.is_ascii_alphanumeric() || *c == b'_' || *c == b'/')
    {
        return Some("only letters, digits, '_' and '/' are allowed");
    }
    for w in b.windows(2) {
        if w[0] == b'/' && w[1] == b'/' {
            return Some("it must not contain a repeated '/'");
        }
        if w[0] == b'/' && w[1].is_ascii_digit() {
            return Some("a token must not start with a digit");
        }
    }
    if b.len() > max {
        return Some("it is too long");
    }
    None
}

fn refuse(what: &'static str, name: &str, rule: &'static str) -> NameError {
    NameError::Invalid {
        what,
        name: name.to_owned(),
        rule,
    }
}

/// A namespace as rcl hands it to rmw_zenoh (rcl's `rcl_node_init`): empty is the root `/`, one
/// without its leading `/` gets one; the bridge also drops trailing slashes (`/robot1/` is
/// `/robot1`, which rcl would refuse). Then ROS 2's namespace rules (rmw's
/// `validate_namespace.c`) apply.
pub fn normalize_namespace(namespace: &str) -> Result<String, NameError> {
    let body = namespace.trim_end_matches('/');
    let ns = match body.strip_prefix('/') {
        _ if body.is_empty() => return Ok("/".to_owned()),
        Some(_) => body.to_owned(),
        None => format!("/{body}"),
    };
    match full_name_rule(&ns, MAX_NAMESPACE_LEN) {
        None => Ok(ns),
        Some(rule) => Err(refuse("namespace", namespace, rule)),
    }
}

/// ROS 2's node name rules (rmw's `validate_node_name.c`): not empty, only `[A-Za-z0-9_]`, not
/// starting with a digit, at most 255 bytes.
pub fn validate_node_name(name: &str) -> Result<(), NameError> {
    let rule = if name.is_empty() {
        Some("it must not be empty")
    } else if !name.bytes().all(|c| c.is_ascii_alphanumeric() || c == b'_') {
        Some("only letters, digits and '_' are allowed")
    } else if name.as_bytes()[0].is_ascii_digit() {
        Some("it must not start with a digit")
    } else if name.len() > MAX_NODE_NAME_LEN {
        Some("it is too long")
    } else {
        None
    };
    match rule {
        None => Ok(()),
        Some(rule) => Err(refuse("node name", name, rule)),
    }
}

/// The fully qualified name of `topic` for node `node` in `namespace`, expanded as rcl's
/// `rcl_expand_topic_name` does: `~` is the node's fully qualified name (`~/x` is under it),
/// `{node}`, `{ns}` and `{namespace}` are substituted, an absolute name is kept, a relative one
/// goes under the namespace. The result must pass ROS 2's rules (rmw's
/// `validate_full_topic_name.c`).
pub fn fully_qualified(namespace: &str, node: &str, topic: &str) -> Result<String, NameError> {
    let ns = normalize_namespace(namespace)?;
    validate_node_name(node)?;
    let under = |base: &str, rest: &str| {
        if base == "/" {
            format!("/{rest}")
        } else {
            format!("{base}/{rest}")
        }
    };
    let node_fq = under(&ns, node);
    let mut name = topic.to_owned();
    if name.contains(['{', '}']) {
        name = name
            .replace("{node}", node)
            .replace("{namespace}", ns.trim_start_matches('/'))
            .replace("{ns}", ns.trim_start_matches('/'));
        if name.contains(['{', '}']) {
            return Err(refuse(
                "topic name",
                topic,
                "the only substitutions are {node}, {ns} and {namespace}",
            ));
        }
    }
    let expanded = if name == "~" {
        node_fq
    } else if let Some(rest) = name.strip_prefix("~/") {
        under(&node_fq, rest)
    } else if name.contains('~') {
        return Err(refuse(
            "topic name",
            topic,
            "'~' may only stand at its start, alone or followed by '/'",
        ));
    } else if name.starts_with('/') {
        name
    } else if name.is_empty() {
        return Err(refuse("topic name", topic, "it must not be empty"));
    } else {
        under(&ns, &name)
    };
    match full_name_rule(&expanded, MAX_TOPIC_NAME_LEN) {
        None => Ok(expanded),
        Some(rule) => Err(refuse("topic name", topic, rule)),
    }
}

/// `/` replaced by `%` (rmw_zenoh's `mangle_name`, liveliness_utils.cpp): the root namespace
/// `/` is `%`, `/robot1` is `%robot1`; an empty name is written `%` too.
pub fn mangle(name: &str) -> String {
    if name.is_empty() || name == "/" {
        "%".to_owned()
    } else {
        name.replace('/', "%")
    }
}

/// The key expression of a topic (`fq_name` fully qualified, see [`fully_qualified`]).
pub fn topic_key(domain_id: u32, fq_name: &str, ty: &MessageType, hash: HashMatch) -> String {
    let hash = hash.chunk(ty);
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
    /// The node's namespace, normalised ([`normalize_namespace`]: `/robot1`, or `/` for none).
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

/// The liveliness token of a publisher or a subscription of `node` on `fq_topic`, declaring
/// the type-hash chunk `hash` (`Exact` or `NotSupported`).
pub fn endpoint_token(
    node: &NodeIdentity,
    entity_id: u32,
    kind: EndpointKind,
    fq_topic: &str,
    ty: &MessageType,
    hash: HashMatch,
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
        hash.chunk(ty)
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
        fn fq(ns: &str, t: &str) -> Result<String, NameError> {
            fully_qualified(ns, "bridge", t)
        }
        for ns in ["/robot3", "robot3", "/robot3/", "robot3//"] {
            assert_eq!(fq(ns, "odom").unwrap(), "/robot3/odom", "{ns:?}");
        }
        assert_eq!(fq("", "odom").unwrap(), "/odom");
        assert_eq!(fq("/", "odom").unwrap(), "/odom");
        assert_eq!(fq("/a/b", "c/d").unwrap(), "/a/b/c/d");
        assert_eq!(fq("/r", "/tracker/r/pose").unwrap(), "/tracker/r/pose");
        assert_eq!(fq("/r", "~").unwrap(), "/r/bridge");
        assert_eq!(fq("/r", "~/cmd").unwrap(), "/r/bridge/cmd");
        assert_eq!(fq("", "~/cmd").unwrap(), "/bridge/cmd");
        assert_eq!(fq("/r", "{node}/x").unwrap(), "/r/bridge/x");
        assert_eq!(fq("/r", "/{ns}/x").unwrap(), "/r/x");
        for (bad, rule) in [
            ("", "empty"),
            ("a//b", "repeated"),
            ("a/", "end with"),
            ("3d", "digit"),
            ("a/3d", "digit"),
            ("a-b", "only letters"),
            ("a b", "only letters"),
            ("*", "only letters"),
            ("**", "only letters"),
            ("a~", "'~'"),
            ("~x", "'~'"),
            ("{robot}", "substitutions"),
        ] {
            let e = fq("/r", bad).unwrap_err().to_string();
            assert!(e.contains(rule) && e.contains("topic name"), "{bad:?}: {e}");
        }
        for (bad, rule) in [
            ("a//b", "repeated"),
            ("/3d", "digit"),
            ("/a-b", "only letters"),
        ] {
            let e = normalize_namespace(bad).unwrap_err().to_string();
            assert!(e.contains(rule) && e.contains("namespace"), "{bad:?}: {e}");
        }
        assert!(fq("/r", &format!("/{}", "a".repeat(MAX_TOPIC_NAME_LEN - 1))).is_ok());
        assert!(fq("/r", &format!("/{}", "a".repeat(MAX_TOPIC_NAME_LEN))).is_err());
        for bad in ["", "a/b", "3d", "a-b"] {
            assert!(validate_node_name(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn a_namespace_token_has_its_leading_slash_with_or_without_the_flags() {
        for ns in ["robot1", "/robot1", "/robot1/"] {
            let node = NodeIdentity {
                domain_id: 0,
                session_id: "ab".into(),
                node_id: 0,
                namespace: normalize_namespace(ns).unwrap(),
                name: "bridge".into(),
            };
            assert_eq!(
                node_token(&node),
                "@ros2_lv/0/ab/0/0/NN/%/%robot1/bridge",
                "{ns:?}"
            );
        }
        let root = NodeIdentity {
            domain_id: 0,
            session_id: "ab".into(),
            node_id: 0,
            namespace: normalize_namespace("").unwrap(),
            name: "bridge".into(),
        };
        assert_eq!(node_token(&root), "@ros2_lv/0/ab/0/0/NN/%/%/bridge");
    }

    #[test]
    fn humble_keys_carry_type_hash_not_supported() {
        assert_eq!(
            topic_key(0, "/robot1/cmd_vel", &TWIST, HashMatch::NotSupported),
            "0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/TypeHashNotSupported"
        );
        assert_eq!(RosDistro::parse("humble"), Ok(RosDistro::Humble));
        assert_eq!(RosDistro::parse("rolling"), Ok(RosDistro::Hashed));
        assert!(RosDistro::parse("iron").unwrap_err().contains("humble"));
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
            namespace: "/".into(),
            name: "talker".into(),
        };
        assert_eq!(
            node_token(&node),
            "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/0/NN/%/%/talker"
        );
        assert_eq!(
            endpoint_token(&node, 10, EndpointKind::Publisher, "/chatter", &string, HashMatch::Exact, &qos_chunk(true, 7)),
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
