//! Behaviour of a whole brain on synthetic perceptions: learning a route, planning back along it,
//! active forgetting, imitation on and off, determinism.

use proto::{GoalSighting, Mode, PeerPose, Perception, RobotSighting, Scenario};
use robot_agent::synthetic::ring_perception;
use robot_agent::{Brain, BrainConfig};
use std::f64::consts::PI;

/// What a robot at (x, y) facing `heading` sees of a 16-landmark ring of radius 7.5 m.
fn perceive(
    tick: u64,
    x: f64,
    y: f64,
    heading: f64,
    essential: [f64; 3],
    satisfied: u32,
) -> Perception {
    ring_perception(tick, [x, y, heading], 16, 7.5, &essential, satisfied)
}

fn config(imitation: bool) -> BrainConfig {
    let mut scenario = Scenario::paper();
    scenario.imitation.enabled = imitation;
    BrainConfig::for_robot(&scenario, 0)
}

#[test]
fn a_route_is_learned_and_planned_back_along() {
    let mut brain = Brain::new(0, config(false), 7, 0);
    let full = [1.0; 3];
    // Walk east from (-3, 0) to (3, 0) and touch goal 1 there.
    let mut tick = 0;
    let mut x = -3.0;
    while x <= 3.0 {
        brain.step(&perceive(tick, x, 0.0, 0.0, full, 0), &[]);
        tick += 1;
        x += 0.05;
    }
    brain.step(&perceive(tick, 3.0, 0.0, 0.0, full, 0b001), &[]);
    tick += 1;
    let cells = brain.place_cells().len();
    assert!(
        cells >= 5,
        "a 6 m walk recruits several place cells, got {cells}"
    );
    assert!(brain.transitions().len() >= cells - 1);
    assert_eq!(brain.discovered_count(), 1);
    let tagged: Vec<_> = brain
        .place_cells()
        .cells()
        .iter()
        .filter(|c| c.tags == 1)
        .collect();
    assert_eq!(tagged.len(), 1, "the place of the goal is tagged");

    // Teleport back to the start with drive 1 active: the brain plans east.
    let needy = [0.3, 1.0, 1.0];
    let out = brain.step(&perceive(tick, -3.0, 0.0, PI, needy, 0), &[]);
    assert_eq!(Mode::from_byte(out.command.mode), Some(Mode::Planning));
    assert!(
        out.command.heading.abs() < 0.2,
        "heads east, got {}",
        out.command.heading
    );
    // Only drive 2 active: no path known, so it does not plan.
    let out = brain.step(&perceive(tick + 1, -3.0, 0.0, PI, [1.0, 0.3, 1.0], 0), &[]);
    assert_ne!(Mode::from_byte(out.command.mode), Some(Mode::Planning));
}

#[test]
fn a_failed_transition_is_actively_forgotten() {
    let mut brain = Brain::new(0, config(false), 7, 0);
    let full = [1.0; 3];
    let mut tick = 0;
    let mut x = -1.0;
    while x <= 1.0 {
        brain.step(&perceive(tick, x, 0.0, 0.0, full, 0), &[]);
        tick += 1;
        x += 0.05;
    }
    brain.step(&perceive(tick, 1.0, 0.0, 0.0, full, 1), &[]);
    tick += 1;
    // Back at the start, planning east, then pushed north into a new place instead.
    let needy = [0.3, 1.0, 1.0];
    let start = brain.step(&perceive(tick, -1.0, 0.0, 0.0, needy, 0), &[]);
    assert_eq!(Mode::from_byte(start.command.mode), Some(Mode::Planning));
    let from = brain.current_place().unwrap();
    let edges_before: Vec<_> = brain
        .transitions()
        .records(tick)
        .into_iter()
        .filter(|r| r.from == from)
        .collect();
    assert!(!edges_before.is_empty());
    brain.step(&perceive(tick + 1, -1.0, 2.0, PI / 2.0, needy, 0), &[]);
    assert_eq!(brain.stats().failed_transitions, 1);
    let after = brain.transitions().records(tick + 1);
    let punished = edges_before.iter().any(|e| {
        after
            .iter()
            .find(|a| a.from == e.from && a.to == e.to)
            .is_none_or(|a| a.weight < 0.5 * e.weight)
    });
    assert!(
        punished,
        "one out-edge of the start lost at least lambda1 of its weight"
    );
}

#[test]
fn a_transition_abandoned_for_a_sensed_goal_is_not_punished() {
    let mut brain = Brain::new(0, config(false), 7, 0);
    let full = [1.0; 3];
    let mut tick = 0;
    let mut x = -1.0;
    while x <= 1.0 {
        brain.step(&perceive(tick, x, 0.0, 0.0, full, 0), &[]);
        tick += 1;
        x += 0.05;
    }
    brain.step(&perceive(tick, 1.0, 0.0, 0.0, full, 1), &[]);
    tick += 1;
    // Back at the start, planning east along the map: a transition is being followed.
    let needy = [0.3, 1.0, 1.0];
    let start = brain.step(&perceive(tick, -1.0, 0.0, 0.0, needy, 0), &[]);
    assert_eq!(Mode::from_byte(start.command.mode), Some(Mode::Planning));
    // Next tick, still on the same place, the goal sensor sees a goal of the needed type to the
    // north: the sensor takes over and the map's transition is abandoned.
    let mut sensed = perceive(tick + 1, -1.0, 0.0, 0.0, needy, 0);
    sensed.goal_count = 1;
    sensed.goals[0] = GoalSighting {
        goal_type: 1,
        _pad: 0,
        azimuth: PI / 2.0,
        distance: 0.8,
    };
    let out = brain.step(&sensed, &[]);
    assert_eq!(Mode::from_byte(out.command.mode), Some(Mode::Planning));
    assert!(
        (out.command.heading - PI / 2.0).abs() < 1e-9,
        "heads for the goal"
    );
    // It reaches another place, north: the abandoned transition did not fail, it was dropped.
    brain.step(&perceive(tick + 2, -1.0, 2.0, PI / 2.0, needy, 0), &[]);
    assert_eq!(
        brain.stats().failed_transitions,
        0,
        "leaving a transition for the goal sensor is not a failed transition"
    );
}

fn peer(id: u32, tick: u64, move_heading: f64) -> PeerPose {
    PeerPose {
        tick,
        robot_id: id,
        alive: 1,
        move_heading,
        ..PeerPose::default()
    }
}

fn with_robot(mut p: Perception, id: u32, azimuth: f64) -> Perception {
    p.robot_count = 1;
    p.robots[0] = RobotSighting {
        id,
        _pad: 0,
        azimuth,
        distance: 1.0,
    };
    p
}

#[test]
fn imitation_starts_and_follows_the_target_and_never_happens_when_off() {
    let mut cfg = config(true);
    cfg.imitation.eta = 1.0; // start at once
    let mut brain = Brain::new(0, cfg, 3, 0);
    let mut peers = vec![PeerPose::default(); 2];
    peers[1] = peer(1, 0, PI / 2.0);
    let p = with_robot(perceive(1, 0.0, 0.0, 0.0, [1.0; 3], 0), 1, 0.0);
    let out = brain.step(&p, &peers);
    assert_eq!(Mode::from_byte(out.command.mode), Some(Mode::Imitating));
    assert_eq!(brain.imitation_target(), Some(1));
    assert!(
        (out.command.heading - PI / 4.0).abs() < 1e-9,
        "sum of towards (0) and along (pi/2)"
    );
    // The target dies: imitation stops.
    peers[1] = PeerPose {
        alive: 0,
        ..peer(1, 1, 0.0)
    };
    let out = brain.step(
        &with_robot(perceive(2, 0.0, 0.0, 0.0, [1.0; 3], 0), 1, 0.0),
        &peers,
    );
    assert_ne!(Mode::from_byte(out.command.mode), Some(Mode::Imitating));

    let mut off = Brain::new(0, config(false), 3, 0);
    for t in 1..500 {
        let peers = vec![PeerPose::default(), peer(1, t - 1, 0.0)];
        let out = off.step(
            &with_robot(perceive(t, 0.0, 0.0, 0.0, [1.0; 3], 0), 1, 0.1),
            &peers,
        );
        assert_ne!(Mode::from_byte(out.command.mode), Some(Mode::Imitating));
    }
}

fn with_goal(mut p: Perception, goal_type: u32, azimuth: f64) -> Perception {
    p.goal_count = 1;
    p.goals[0] = GoalSighting {
        goal_type,
        _pad: 0,
        azimuth,
        distance: 0.8,
    };
    p
}

#[test]
fn an_imitator_leaves_its_target_for_a_goal_of_a_type_never_found_only_with_the_rule() {
    for approach in [true, false] {
        let mut cfg = config(true);
        cfg.imitation.eta = 1.0;
        cfg.brain.approach_unknown_goals = approach;
        let mut brain = Brain::new(0, cfg, 3, 0);
        let mut peers = vec![PeerPose::default(); 2];
        peers[1] = peer(1, 0, 0.0);
        let p = with_robot(perceive(1, 0.0, 0.0, 0.0, [1.0; 3], 0), 1, 0.0);
        let out = brain.step(&p, &peers);
        assert_eq!(Mode::from_byte(out.command.mode), Some(Mode::Imitating));
        // Satisfied (no drive active) and imitating, it senses goal 2, never found, to the south.
        peers[1] = peer(1, 1, 0.0);
        let p = with_goal(
            with_robot(perceive(2, 0.0, 0.0, 0.0, [1.0; 3], 0), 1, 0.0),
            2,
            -PI / 2.0,
        );
        let out = brain.step(&p, &peers);
        if approach {
            assert_eq!(Mode::from_byte(out.command.mode), Some(Mode::Exploring));
            assert!(
                (out.command.heading + PI / 2.0).abs() < 1e-9,
                "walks to the goal"
            );
            assert_eq!(brain.imitation_target(), None, "and stops imitating");
        } else {
            assert_eq!(Mode::from_byte(out.command.mode), Some(Mode::Imitating));
            assert_eq!(brain.imitation_target(), Some(1));
        }
    }
    // A goal type already discovered does not draw it in: imitation goes on.
    let mut cfg = config(true);
    cfg.imitation.eta = 1.0;
    cfg.brain.approach_unknown_goals = true;
    let mut brain = Brain::new(0, cfg, 3, 0);
    brain.step(&perceive(0, 0.0, 0.0, 0.0, [1.0; 3], 0b010), &[]);
    assert_eq!(brain.discovered_count(), 1);
    let mut peers = vec![PeerPose::default(); 2];
    peers[1] = peer(1, 0, 0.0);
    brain.step(
        &with_robot(perceive(1, 0.0, 0.0, 0.0, [1.0; 3], 0), 1, 0.0),
        &peers,
    );
    peers[1] = peer(1, 1, 0.0);
    let p = with_goal(
        with_robot(perceive(2, 0.0, 0.0, 0.0, [1.0; 3], 0), 1, 0.0),
        2,
        -PI / 2.0,
    );
    let out = brain.step(&p, &peers);
    assert_eq!(Mode::from_byte(out.command.mode), Some(Mode::Imitating));
}

#[test]
fn imitation_stops_when_the_target_is_lost() {
    let mut cfg = config(true);
    cfg.imitation.eta = 1.0;
    cfg.imitation.lost_ticks = 5;
    let mut brain = Brain::new(0, cfg, 3, 0);
    let peers_at = |t: u64| vec![PeerPose::default(), peer(1, t, 0.0)];
    brain.step(
        &with_robot(perceive(1, 0.0, 0.0, 0.0, [1.0; 3], 0), 1, 0.0),
        &peers_at(0),
    );
    assert_eq!(brain.imitation_target(), Some(1));
    for t in 2..6 {
        brain.step(&perceive(t, 0.0, 0.0, 0.0, [1.0; 3], 0), &peers_at(t - 1));
        assert_eq!(
            brain.imitation_target(),
            Some(1),
            "still following at tick {t}"
        );
    }
    brain.step(&perceive(6, 0.0, 0.0, 0.0, [1.0; 3], 0), &peers_at(5));
    assert_eq!(brain.imitation_target(), None, "lost after 5 unseen ticks");
}

#[test]
fn the_same_seed_gives_the_same_walk_and_another_seed_another() {
    let walk = |seed: u64| {
        let mut brain = Brain::new(0, config(true), seed, 0);
        (0..200)
            .map(|t| {
                brain
                    .step(&perceive(t, 0.0, 0.0, 0.0, [1.0; 3], 0), &[])
                    .command
                    .heading
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(walk(1), walk(1));
    assert_ne!(walk(1), walk(2));
}

#[test]
fn a_checkpointed_brain_goes_on_exactly_as_the_original() {
    let mut brain = Brain::new(0, config(true), 5, 0);
    for t in 0..100 {
        brain.step(
            &perceive(t, -2.0 + 0.04 * t as f64, 0.5, 0.0, [1.0; 3], 0),
            &[],
        );
    }
    let json = serde_json::to_string(&brain).unwrap();
    let mut copy: Brain = serde_json::from_str(&json).unwrap();
    for t in 100..200 {
        let p = perceive(t, -2.0 + 0.04 * t as f64, 0.5, 0.0, [0.4, 1.0, 1.0], 0);
        assert_eq!(brain.step(&p, &[]), copy.step(&p, &[]));
    }
}

#[test]
fn a_reactive_robot_keeps_no_map_and_never_plans() {
    let mut scenario = Scenario::paper();
    scenario.robot_groups[0].kind = proto::RobotKind::Reactive;
    let mut brain = Brain::new(0, BrainConfig::for_robot(&scenario, 0), 9, 0);
    for t in 0..400 {
        let x = -3.0 + 0.015 * t as f64;
        let needy = [0.2, 0.2, 0.2];
        let touched = if t == 200 { 0b1 } else { 0 };
        let out = brain.step(&perceive(t, x, 0.0, 0.0, needy, touched), &[]);
        assert_ne!(Mode::from_byte(out.command.mode), Some(Mode::Planning));
    }
    assert_eq!(brain.place_cells().len(), 0);
    assert_eq!(brain.transitions().len(), 0);
    assert_eq!(brain.discovered_count(), 1, "it still knows what it found");
}

#[test]
fn an_imitating_robot_of_either_kind_leaves_its_target_for_a_needed_goal_in_sense() {
    // The goal sensor is not the map: a reactive robot, like a cognitive one, steers to a goal
    // it needs as soon as it senses it, even in the middle of an imitation episode.
    for kind in [proto::RobotKind::Cognitive, proto::RobotKind::Reactive] {
        let mut scenario = Scenario::paper();
        scenario.robot_groups[0].kind = kind;
        let mut cfg = BrainConfig::for_robot(&scenario, 0);
        cfg.imitation.eta = 1.0;
        let mut brain = Brain::new(0, cfg, 3, 0);
        let peers = vec![PeerPose::default(), peer(1, 0, PI / 2.0)];
        let needy = [0.3, 1.0, 1.0];
        let out = brain.step(
            &with_robot(perceive(1, 0.0, 0.0, 0.0, needy, 0), 1, 0.0),
            &peers,
        );
        assert_eq!(
            Mode::from_byte(out.command.mode),
            Some(Mode::Imitating),
            "{kind:?}"
        );
        let peers = vec![PeerPose::default(), peer(1, 1, PI / 2.0)];
        let p = with_goal(
            with_robot(perceive(2, 0.0, 0.0, 0.0, needy, 0), 1, 0.0),
            1,
            -2.0,
        );
        let out = brain.step(&p, &peers);
        assert_eq!(
            Mode::from_byte(out.command.mode),
            Some(Mode::Planning),
            "{kind:?}"
        );
        assert_eq!(brain.imitation_target(), None, "{kind:?}: imitation stops");
        assert!(
            (out.command.heading + 2.0).abs() < 1e-9,
            "{kind:?}: towards the goal"
        );
    }
}
