//! `wire-rogue`: a process the orchestrator did not start, sending bad messages into a running
//! world, for the end-to-end tests: a message of another protocol version, of another run, for a
//! tick out of order, and a command for a robot that is not its publisher's; it also answers each
//! tick on the run's doorbell as if it were every agent, waking the world before the commands are
//! there. The world must drop and count every bad message, apply none, and wait for the real
//! commands. It opens the run's services as an agent does (`link::ports::AgentPorts`), without
//! joining. Then it tries to become a second publisher of every service one process owns
//! (`perception`, `control`, `events`: the world's) and a second reader of `events` and
//! `command`: each must be refused (it prints `refused: <port>` for each, and
//! exits non-zero naming any port it got).

use link::doorbell::Doorbell;
use link::ports::AgentPorts;
use link::run;
use proto::wire::{AgentMessage, WireHeader, KIND_COMMAND, KIND_PERCEPTION};
use std::time::{Duration, Instant};

fn main() {
    let mut args = std::env::args().skip(1);
    let (Some(run_id), Some(robot)) = (args.next(), args.next()) else {
        eprintln!("usage: wire-rogue RUN_ID ROBOT_ID");
        std::process::exit(2);
    };
    let robot: u32 = robot.parse().expect("a robot id");
    link::process::set_iceoryx_log_level(false);
    let config = run::run_config(&run_id).expect("a valid run id");
    let node = run::create_node(&config, "rogue").expect("a node");
    let until = Instant::now() + Duration::from_secs(30);
    let ports = AgentPorts::open(&node, &run_id, robot, until).expect("the run's services");
    let doorbell = loop {
        if let Ok(doorbell) = Doorbell::open(&run_id) {
            break doorbell;
        }
        assert!(Instant::now() < until, "the run's doorbell never appeared");
        std::thread::sleep(Duration::from_millis(20));
    };
    let tag = run::run_tag(&run_id);
    let mut sent_rounds = 0;
    let mut taken = Vec::new();
    while sent_rounds < 20 {
        assert!(Instant::now() < until, "the run never ticked");
        let Ok(Some(batch)) = ports.perception_in.receive() else {
            std::thread::sleep(Duration::from_millis(1));
            continue;
        };
        let header = *batch.user_header();
        if header.kind != KIND_PERCEPTION {
            continue;
        }
        let tick = header.tick;
        if sent_rounds == 0 {
            // The world ticks, so the recorder holds its ports: try to take second ones.
            drop(batch);
            // The ports one process owns: iceoryx2 must refuse a second one.
            let never = || None;
            let perception_publisher = ports.perception.publisher_builder().create();
            let command_subscriber = ports.command.subscriber_builder().create();
            for (port, got) in [
                ("perception publisher", perception_publisher.is_ok()),
                ("command subscriber", command_subscriber.is_ok()),
            ] {
                report(port, got, &mut taken);
            }
            for service in [
                link::ports::services::CONTROL,
                link::ports::services::EVENTS,
            ] {
                let bytes = link::ports::open_bytes(&node, &run_id, service, until, never)
                    .expect("the run's byte services");
                let publisher = bytes.publisher_builder().create();
                report(
                    &format!("{service} publisher"),
                    publisher.is_ok(),
                    &mut taken,
                );
                if service == link::ports::services::EVENTS {
                    let subscriber = bytes.subscriber_builder().create();
                    report("events subscriber", subscriber.is_ok(), &mut taken);
                }
            }
        }
        let good = |tick: u64| {
            let mut m = AgentMessage {
                header: WireHeader::new(KIND_COMMAND, tag, tick, robot),
                ..AgentMessage::default()
            };
            m.command.tick = tick;
            m.command.robot_id = robot;
            m.command.speed = 1.0;
            m.command.heading = 1.0;
            m.pose.robot_id = robot;
            m.pose.tick = tick;
            m
        };
        let mut other_protocol = good(tick);
        other_protocol.header.protocol += 100;
        let mut other_run = good(tick);
        other_run.header.run_tag ^= 0xdead_beef;
        let out_of_order = good(tick + 1000);
        let impostor = good(tick);
        // False answers first: every answer of the tick taken before its agents send theirs.
        while doorbell.answer(tick) {}
        for message in [other_protocol, other_run, out_of_order, impostor] {
            let _ = ports.command_out.send_copy(message);
        }
        sent_rounds += 1;
    }

    if !taken.is_empty() {
        eprintln!("wire-rogue got ports it must not: {}", taken.join(", "));
        std::process::exit(1);
    }
}

fn report(port: &str, got: bool, taken: &mut Vec<String>) {
    if got {
        taken.push(port.to_string());
    } else {
        eprintln!("refused: {port}");
    }
}
