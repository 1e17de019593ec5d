//! The agent link against its world-side twin, in one test process (a thread each, real
//! iceoryx2 services and doorbell, no spawned process): the join with its secret check, one
//! tick's exchange read in place, and the end of the run.

use link::exchange::ExchangeOptions;
use link::hub::{HubOptions, WorldHub};
use link::{AgentLink, JoinError, JoinOptions, Next};
use proto::{Command, PeerPose, Scenario};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

fn join_options(run_id: &str, robot: u32, secret: u64) -> JoinOptions {
    let mut options = JoinOptions::new(run_id, robot);
    options.secret = Some(secret);
    options.connect_timeout = Duration::from_secs(20);
    options
}

#[test]
fn an_agent_joins_with_the_secret_steps_one_tick_and_sees_the_end() {
    link::process::set_iceoryx_log_level(false);
    let run_id = format!("t-link-join-{}", std::process::id());
    let scenario = Scenario::paper();
    let goal_types = scenario.goal_types();
    let world = {
        let run_id = run_id.clone();
        let scenario_toml = scenario.to_toml_string();
        std::thread::spawn(move || {
            let mut hub = WorldHub::create(HubOptions {
                run_id,
                exchange: ExchangeOptions {
                    robots: 1,
                    scenario_toml,
                    secret: Some(42),
                    external_secret: None,
                    external: Vec::new(),
                    deadline: Duration::from_secs(5),
                    hang: Duration::from_secs(15),
                    clock: proto::ClockParams::default(),
                    serves: None,
                },
                connect_timeout: Duration::from_secs(20),
                bounds: link::hub::HubBounds::default(),
                supervised: false,
                needs_supervisor: false,
                stop: Arc::new(AtomicBool::new(false)),
                bridged: Vec::new(),
                remote: None,
            })
            .expect("the world's services");
            hub.admit().expect("the agent joins");
            let (mut expected, mut commands, mut poses, mut lost) = (
                vec![true],
                vec![None],
                vec![PeerPose::default()],
                Vec::new(),
            );
            let published = [PeerPose {
                robot_id: 0,
                x: 1.25,
                ..PeerPose::default()
            }];
            hub.exchange(
                0,
                &mut expected,
                |_, perception| {
                    perception.alive = 1;
                    perception.compass = 0.5;
                },
                goal_types,
                &published,
                &mut commands,
                &mut poses,
                &mut lost,
            )
            .expect("one tick");
            hub.stop_agents(1, goal_types).expect("the end");
            hub.finish(1, true, Vec::new()).expect("finished");
            (commands, poses, lost, hub.drops().total())
        })
    };

    // The wrong secret is refused, with the reason.
    match AgentLink::join(join_options(&run_id, 0, 41)) {
        Err(JoinError::Refused { robot: 0, reason }) => {
            assert!(reason.contains("secret"), "{reason}")
        }
        Err(e) => panic!("refused for another reason: {e}"),
        Ok(_) => panic!("a wrong secret joined"),
    }
    let (mut agent, joined) =
        AgentLink::join(join_options(&run_id, 0, 42)).expect("the right secret joins");
    assert_eq!(joined.first_tick, 0);
    assert_eq!(joined.scenario, scenario);
    let (tick, compass, peer_x) = loop {
        match agent.next_tick().expect("a batch") {
            Next::Tick(view) => {
                let peer = proto::PeerBoard::published(view.peers(), 0).unwrap();
                break (view.tick(), view.perception().compass, peer.x);
            }
            Next::Skip => continue,
            Next::End | Next::BodyDead { .. } => panic!("no tick"),
        }
    };
    assert_eq!((tick, compass, peer_x), (0, 0.5, 1.25));
    let command = Command {
        tick: 0,
        robot_id: 0,
        speed: 0.75,
        ..Command::default()
    };
    let pose = PeerPose {
        robot_id: 0,
        tick: 0,
        ..PeerPose::default()
    };
    agent.send(0, command, pose).expect("the command goes out");
    assert!(matches!(agent.next_tick().expect("the stop"), Next::End));
    let (commands, poses, lost, drops) = world.join().expect("the world thread");
    assert_eq!(commands, vec![Some(command)]);
    assert_eq!(poses, vec![pose]);
    assert!(lost.is_empty());
    assert_eq!(drops, 0);
    drop(agent);
    link::run::remove_run_resources(&run_id);
    assert!(link::run::run_leftovers(&run_id).is_empty());
}
