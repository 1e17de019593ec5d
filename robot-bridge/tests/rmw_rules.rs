//! The bridge's key expressions and liveliness tokens read back by rmw_zenoh's own rules, written
//! here from rmw_zenoh_cpp's `src/detail/liveliness_utils.cpp` (ros2/rmw_zenoh, rolling; the
//! same layout in the Jazzy and Humble releases of the 33-byte attachment):
//!
//! - `Entity::make(keyexpr)`: split on `/`; at least 9 chunks (up to the node name), none
//!   empty; chunk 0 the admin space `@ros2_lv`; chunk 5 one of `NN`, `MP`, `MS`, `SS`, `SC`;
//!   chunk 1 a domain number; a publisher or subscription has 13 chunks (topic, type, type hash,
//!   QoS); enclave, namespace, node, topic, type and hash are demangled (`%` back to `/`);
//! - `keyexpr_to_qos`: 6 `:`-separated fields, history `kind,depth`, deadline and lifespan
//!   `sec,nsec`, liveliness `kind,sec,nsec`; an empty field is the default, a number otherwise,
//!   the kinds among rmw's enum values;
//! - `TopicInfo`: the data key is `<domain>/<name without leading and trailing '/'>/<type>/<hash>`;
//! - rcl hands rmw_zenoh namespaces that begin with `/` (`rcl_node_init`), so a demangled
//!   namespace does too.
//!
//! Every string also has to be a canonical Zenoh key expression.

use robot_bridge::keys::{self, EndpointKind, HashMatch, NodeIdentity};

struct Token {
    domain: u64,
    entity: String,
    enclave: String,
    namespace: String,
    node: String,
    topic: Option<(String, String, String)>,
}

fn demangle(s: &str) -> String {
    s.replace('%', "/")
}

fn number_or_empty(s: &str) -> bool {
    s.is_empty() || s.bytes().all(|b| b.is_ascii_digit())
}

/// `keyexpr_to_qos`, as rmw_zenoh reads a QoS chunk.
fn qos_ok(q: &str) -> bool {
    let parts: Vec<&str> = q.split(':').collect();
    if parts.len() < 6 {
        return false;
    }
    let fields = |i: usize, n: usize| -> Option<Vec<&str>> {
        let f: Vec<&str> = parts[i].split(',').collect();
        (f.len() >= n).then_some(f)
    };
    let (Some(history), Some(deadline), Some(lifespan), Some(liveliness)) =
        (fields(2, 2), fields(3, 2), fields(4, 2), fields(5, 3))
    else {
        return false;
    };
    // rmw's enum values: reliability, durability and history 0..=3, liveliness 0..=4.
    let kind = |s: &str, max: u8| s.is_empty() || s.parse::<u8>().is_ok_and(|v| v <= max);
    kind(parts[0], 3)
        && kind(parts[1], 3)
        && kind(history[0], 3)
        && kind(liveliness[0], 4)
        && [
            history[1],
            deadline[0],
            deadline[1],
            lifespan[0],
            lifespan[1],
        ]
        .iter()
        .chain(&liveliness[1..3])
        .all(|s| number_or_empty(s))
}

/// `Entity::make(keyexpr)`.
fn parse(key: &str) -> Result<Token, String> {
    let parts: Vec<&str> = key.split('/').collect();
    if parts.len() < 9 {
        return Err(format!("{} chunks, at least 9: {key}", parts.len()));
    }
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!("an empty chunk: {key}"));
    }
    if parts[0] != "@ros2_lv" {
        return Err(format!("admin space: {key}"));
    }
    if !["NN", "MP", "MS", "SS", "SC"].contains(&parts[5]) {
        return Err(format!("entity {}: {key}", parts[5]));
    }
    let domain = parts[1].parse().map_err(|_| format!("domain: {key}"))?;
    let topic = if parts[5] == "NN" {
        None
    } else {
        if parts.len() < 13 {
            return Err(format!("an endpoint has 13 chunks: {key}"));
        }
        if !qos_ok(parts[12]) {
            return Err(format!("QoS {}: {key}", parts[12]));
        }
        Some((demangle(parts[9]), demangle(parts[10]), demangle(parts[11])))
    };
    Ok(Token {
        domain,
        entity: parts[5].to_owned(),
        enclave: demangle(parts[6]),
        namespace: demangle(parts[7]),
        node: demangle(parts[8]),
        topic,
    })
}

/// `TopicInfo`'s data key.
fn data_key(domain: u64, name: &str, ty: &str, hash: &str) -> String {
    let name = name.strip_prefix('/').unwrap_or(name);
    let name = name.strip_suffix('/').unwrap_or(name);
    format!("{domain}/{name}/{ty}/{hash}")
}

fn canonical(key: &str) {
    let k = zenoh::key_expr::KeyExpr::try_from(key.to_owned())
        .unwrap_or_else(|e| panic!("not a key expression: {key}: {e}"));
    assert_eq!(k.as_str(), key, "not canonical");
}

#[test]
fn tokens_and_keys_read_back_by_rmw_zenohs_rules() {
    for (given, ns) in [
        ("robot1", "/robot1"),
        ("/robot1", "/robot1"),
        ("/robot1/", "/robot1"),
        ("/lab/tb3_2", "/lab/tb3_2"),
        ("", "/"),
        ("/", "/"),
    ] {
        let node = NodeIdentity {
            domain_id: 7,
            session_id: "8b20917502ee955ac4476e0266340d5c".into(),
            node_id: 0,
            namespace: keys::normalize_namespace(given).unwrap(),
            name: "cogswarm_bridge".into(),
        };
        let token = keys::node_token(&node);
        canonical(&token);
        let t = parse(&token).unwrap();
        assert_eq!(
            (t.domain, t.entity.as_str(), t.enclave.as_str()),
            (7, "NN", "/")
        );
        assert_eq!(
            (t.namespace.as_str(), t.node.as_str()),
            (ns, "cogswarm_bridge"),
            "{given:?}"
        );
        assert!(t.topic.is_none());
        assert_eq!(
            token.split('/').count(),
            9,
            "a node token ends at the node name"
        );

        let odom = keys::fully_qualified(given, "cogswarm_bridge", "odom").unwrap();
        for (kind, ty, hash, entity) in [
            (EndpointKind::Publisher, keys::TWIST, HashMatch::Exact, "MP"),
            (
                EndpointKind::Publisher,
                keys::TWIST,
                HashMatch::NotSupported,
                "MP",
            ),
            (
                EndpointKind::Subscription,
                keys::ODOMETRY,
                HashMatch::Exact,
                "MS",
            ),
            (
                EndpointKind::Subscription,
                keys::LASER_SCAN,
                HashMatch::NotSupported,
                "MS",
            ),
        ] {
            let token =
                keys::endpoint_token(&node, 3, kind, &odom, &ty, hash, &keys::qos_chunk(true, 10));
            canonical(&token);
            let t = parse(&token).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(t.entity, entity);
            assert_eq!(t.namespace, ns);
            let (topic, dds, type_hash) = t.topic.unwrap();
            assert_eq!(topic, odom);
            assert!(topic.starts_with(ns), "{topic} under {ns}");
            assert_eq!(dds, ty.dds_name);
            match hash {
                HashMatch::NotSupported => assert_eq!(type_hash, "TypeHashNotSupported"),
                _ => assert_eq!(type_hash, ty.type_hash),
            }
            // The data key rmw_zenoh derives from the token's topic info is the bridge's.
            let key = keys::topic_key(7, &topic, &ty, hash);
            canonical(&key);
            assert_eq!(key, data_key(7, &topic, &dds, &type_hash));
        }
    }
    // Best effort and another depth read back too.
    assert!(qos_ok(&keys::qos_chunk(false, 5)));
    assert!(!qos_ok("::,:"), "the reader itself refuses a short QoS");
}
