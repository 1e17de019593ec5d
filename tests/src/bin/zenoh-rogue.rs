//! `zenoh-rogue`: a party inside a run's Zenoh network (it holds a certificate the world trusts)
//! that does not hold the run's secret, for the remote-agents tests. It learns the node of robot
//! K's agent from its liveliness token and the tick from the world's frames on `down/F` (robot
//! F's), as any such party can, then on every frame it sees:
//! - sends the world a command for that tick in robot K's agent's name, once bare and once with
//!   a seal it had to make up (the world must drop both, and count the second as unsealed);
//! - sends robot F's agent a tick frame for the next tick (a made-up seal), and the frame of the
//!   tick before (a genuine frame, replayed): the world's access control must refuse both on
//!   arrival, and the agent would ignore them.
//!
//! It ends when the world's liveliness token goes, or after `--for-s`, and prints what it sent as
//! one JSON line: `{"commands": N, "frames": N, "replays": N}`.
//!
//! usage: zenoh-rogue RUN_ID K F ENDPOINT [--tls-ca CA --tls-cert CERT --tls-key KEY] [--for-s S]

use link::frames::agent_message_bytes;
use link::remote::{RemoteEndpoints, TlsFiles, SEAL_LEN};
use link::run::run_tag;
use proto::wire::{AgentMessage, WireHeader, KIND_COMMAND};
use std::time::{Duration, Instant};
use zenoh::sample::{Locality, SampleKind};
use zenoh::Wait;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: zenoh-rogue RUN_ID K F ENDPOINT [--tls-ca CA --tls-cert CERT \
                 --tls-key KEY] [--for-s S]";
    let [run_id, robot, framed, endpoint, rest @ ..] = &args[..] else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let robot: u32 = robot.parse().expect("a robot id");
    let framed: u32 = framed.parse().expect("a robot id");
    let flag = |name: &str| {
        rest.iter()
            .position(|a| a == name)
            .and_then(|i| rest.get(i + 1))
            .cloned()
    };
    let tls = TlsFiles::from_flags(
        flag("--tls-ca").map(Into::into),
        flag("--tls-cert").map(Into::into),
        flag("--tls-key").map(Into::into),
    )
    .expect("all three TLS flags or none");
    let run_for = Duration::from_secs(flag("--for-s").map_or(60, |s| s.parse().expect("seconds")));
    let endpoints = RemoteEndpoints::new(vec![endpoint.clone()], tls);
    let config = endpoints
        .config(false, Duration::from_secs(20))
        .expect("a Zenoh configuration");
    let session = zenoh::open(config).wait().expect("the world's network");
    let until = Instant::now() + run_for;

    // The agent's node, from its liveliness token.
    let alive = session
        .liveliness()
        .declare_subscriber(format!("cogswarm/{run_id}/alive/{robot}/*"))
        .history(true)
        .wait()
        .expect("a liveliness subscriber");
    let node = loop {
        assert!(
            Instant::now() < until,
            "robot {robot}'s agent never showed itself"
        );
        if let Ok(Some(sample)) = alive.recv_timeout(Duration::from_millis(200)) {
            let key = sample.key_expr().as_str();
            if sample.kind() == SampleKind::Put {
                let id = key.rsplit('/').next().expect("a node id");
                break u128::from_str_radix(id, 16).expect("a hex node id");
            }
        }
    };
    let world = session
        .liveliness()
        .declare_subscriber(format!("cogswarm/{run_id}/world"))
        .history(true)
        .wait()
        .expect("the world's liveliness");
    let down_key = format!("cogswarm/{run_id}/down/{framed}");
    let up_key = format!("cogswarm/{run_id}/up/{robot}");
    // The world's frames only: not the rogue's own puts on that key.
    let down = session
        .declare_subscriber(&down_key)
        .allowed_origin(Locality::Remote)
        .wait()
        .expect("a subscriber on the agent's key");
    let tag = run_tag(run_id);
    let node_id = [(node >> 64) as u64, node as u64];
    let (mut commands, mut frames, mut replays) = (0u64, 0u64, 0u64);
    let mut previous: Option<Vec<u8>> = None;
    let mut bytes = Vec::new();
    while Instant::now() < until {
        if let Ok(Some(sample)) = world.try_recv() {
            if sample.kind() == SampleKind::Delete {
                break;
            }
        }
        let Ok(Some(sample)) = down.recv_timeout(Duration::from_millis(200)) else {
            continue;
        };
        let sealed = sample.payload().to_bytes().into_owned();
        // [u32 length][u8 kind][body][seal]: a tick frame (kind 3) starts its body with the tick.
        if sealed.len() < 5 + 8 + SEAL_LEN || sealed[4] != 3 {
            continue;
        }
        let tick = u64::from_le_bytes(sealed[5..13].try_into().expect("8 bytes"));
        let mut message = AgentMessage {
            header: WireHeader::new(KIND_COMMAND, tag, tick, robot),
            node_id,
            ..AgentMessage::default()
        };
        message.command.robot_id = robot;
        message.command.tick = tick;
        message.command.heading = 3.0;
        message.command.speed = 1.0;
        message.pose.robot_id = robot;
        message.pose.tick = tick;
        message.pose.alive = 1;
        message.pose.imitation_target = -1;
        agent_message_bytes(&mut bytes, &message);
        let bare = bytes.clone();
        bytes.extend_from_slice(&[0x5a; SEAL_LEN]);
        for forged in [bare, bytes.clone()] {
            session.put(&up_key, forged).wait().expect("a put");
            commands += 1;
        }
        // The next tick's frame, with a made-up seal; then the frame before this one, replayed.
        let mut next = sealed.clone();
        next[5..13].copy_from_slice(&(tick + 1).to_le_bytes());
        let cut = next.len() - SEAL_LEN;
        next[cut..].fill(0xa5);
        session.put(&down_key, next).wait().expect("a put");
        frames += 1;
        if let Some(old) = previous.replace(sealed) {
            session.put(&down_key, old).wait().expect("a put");
            replays += 1;
        }
    }
    println!("{{\"commands\": {commands}, \"frames\": {frames}, \"replays\": {replays}}}");
}
