//! `zenoh-rogue`: a party inside a run's Zenoh network (it holds a certificate the world trusts)
//! that does not hold the run's secret, for the agent-host tests. It learns the node of host
//! H's relay from its liveliness token and the tick from the world's frames on H's `down` key,
//! as any such party can (over TLS a host's frames are encrypted with its keys: the tick is then
//! a guess, one more per frame seen), then on every frame it sees (at most one per 10 ms):
//! - sends the world an answers frame for that tick in the relay's name, with a command for
//!   robot K, once bare and once with a seal it had to make up (the world must drop both, and
//!   count the second as unsealed);
//! - sends the relay a tick frame for the next tick (a made-up seal), and the frame of the tick
//!   before (a genuine frame, replayed): the world's access control must refuse both on arrival,
//!   and the relay would ignore them.
//!
//! It ends when the world's liveliness token goes, or after `--for-s`, and prints what it sent as
//! one JSON line: `{"commands": N, "frames": N, "replays": N}`.
//!
//! usage: zenoh-rogue RUN_ID HOST K ENDPOINT [--tls-ca CA --tls-cert CERT --tls-key KEY] [--for-s S]

use link::remote::{RemoteEndpoints, TlsFiles, SEAL_LEN};
use link::run::run_tag;
use proto::wire::AgentMessage;
use std::time::{Duration, Instant};
use zenoh::sample::{Locality, SampleKind};
use zenoh::Wait;

/// The kinds of `link::hosts`' frames this party forges: a tick frame (world to host) and an
/// answers frame (host to world).
const HOST_TICK: u8 = 25;
const HOST_ANSWERS: u8 = 26;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: zenoh-rogue RUN_ID HOST K ENDPOINT [--tls-ca CA --tls-cert CERT \
                 --tls-key KEY] [--for-s S]";
    let [run_id, host, robot, endpoint, rest @ ..] = &args[..] else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let robot: u32 = robot.parse().expect("a robot id");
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

    // The relay's node, from its liveliness token.
    let alive = session
        .liveliness()
        .declare_subscriber(format!("cogswarm/{run_id}/host/{host}/alive/*"))
        .history(true)
        .wait()
        .expect("a liveliness subscriber");
    let node = loop {
        assert!(
            Instant::now() < until,
            "host {host}'s relay never showed itself"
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
    let down_key = format!("cogswarm/{run_id}/host/{host}/down");
    let up_key = format!("cogswarm/{run_id}/host/{host}/up");
    // The world's frames only: not the rogue's own puts on that key.
    let down = session
        .declare_subscriber(&down_key)
        .allowed_origin(Locality::Remote)
        .wait()
        .expect("a subscriber on the host's key");
    let tag = run_tag(run_id);
    let (mut commands, mut frames, mut replays) = (0u64, 0u64, 0u64);
    let mut previous: Option<Vec<u8>> = None;
    let (mut guessed, mut last_acted) = (0u64, None::<Instant>);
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
        guessed += 1;
        if sealed.len() < 5 + 8 + SEAL_LEN
            || last_acted.is_some_and(|t| t.elapsed() < Duration::from_millis(10))
        {
            continue;
        }
        last_acted = Some(Instant::now());
        // [u32 length][u8 kind][body][seal]: a plain tick frame's body starts with the tick.
        let tick = if sealed[4] == HOST_TICK {
            u64::from_le_bytes(sealed[5..13].try_into().expect("8 bytes"))
        } else {
            guessed
        };
        let command = proto::Command {
            robot_id: robot,
            tick,
            heading: 3.0,
            speed: 1.0,
            ..proto::Command::default()
        };
        let pose = proto::PeerPose {
            robot_id: robot,
            tick,
            alive: 1,
            imitation_target: -1,
            ..proto::PeerPose::default()
        };
        let message = AgentMessage::command(tag, tick, robot, command, pose);
        // [len][kind][relay node][tick][1 command][the message][0 lost]
        let mut frame = vec![0, 0, 0, 0, HOST_ANSWERS];
        frame.extend_from_slice(&node.to_le_bytes());
        frame.extend_from_slice(&tick.to_le_bytes());
        frame.extend_from_slice(&1u32.to_le_bytes());
        // SAFETY: `AgentMessage` is `#[repr(C)]` plain data without padding (the contract's
        // frames send it as its bytes).
        frame.extend_from_slice(unsafe {
            std::slice::from_raw_parts(
                (&message as *const AgentMessage).cast::<u8>(),
                std::mem::size_of::<AgentMessage>(),
            )
        });
        frame.extend_from_slice(&0u32.to_le_bytes());
        let len = (frame.len() - 4) as u32;
        frame[..4].copy_from_slice(&len.to_le_bytes());
        let bare = frame.clone();
        frame.extend_from_slice(&[0x5a; SEAL_LEN]);
        for forged in [bare, frame] {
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
