//! Behaviour of the whole world: metabolism, kinematics, collisions, perception, determinism.

use crate::geometry::{segments_cross, wrap_angle};
use crate::{Fate, World, WorldError};
use proptest::prelude::*;
use proto::{
    Arena, Command, DeadBodies, Goal, Perception, RobotGroup, Scenario, MAX_VISIBLE_ROBOTS,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, PI};

/// The paper scenario with `n` robots.
fn paper(n: usize) -> Scenario {
    let mut s = Scenario::paper();
    s.set_robot_count(n);
    s
}

/// A 10 x 10 box with no inner walls, four distal landmarks, goal type 1 at (2, 0) and type 2 at
/// (-3, -3), `n` robots.
fn open_box(n: usize) -> Scenario {
    let mut s = Scenario::paper();
    s.arena = Arena {
        width: 10.0,
        height: 10.0,
        walls: vec![],
        landmarks: vec![[7.0, 0.0], [0.0, 7.0], [-7.0, 0.0], [0.0, -7.0]],
        landmark_ring: None,
    };
    s.goals = vec![
        Goal {
            goal_type: 1,
            x: 2.0,
            y: 0.0,
            radius: 0.5,
        },
        Goal {
            goal_type: 2,
            x: -3.0,
            y: -3.0,
            radius: 0.5,
        },
    ];
    s.robot_groups = vec![RobotGroup {
        count: n,
        kind: Default::default(),
        map: None,
    }];
    s
}

fn go(heading: f64, speed: f64) -> Option<Command> {
    Some(Command {
        heading,
        speed,
        ..Default::default()
    })
}

fn perceive(world: &World, id: u32) -> Perception {
    let mut p = Perception::empty(id, world.goal_types());
    world.perceive(id, &mut p);
    p
}

/// Puts body `id` at a pose directly (tests arrange worlds that random placement never would).
fn put(w: &mut World, id: u32, x: f64, y: f64, heading: f64) {
    let b = &mut w.bodies[id as usize];
    b.x = x;
    b.y = y;
    b.heading = wrap_angle(heading);
    w.rebuild_grid();
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Random commands for every robot: sometimes none, headings anywhere, speeds a little outside
/// [0, 1].
fn random_commands(rng: &mut ChaCha8Rng, n: usize) -> Vec<Option<Command>> {
    (0..n)
        .map(|_| {
            if rng.random::<f64>() < 0.1 {
                None
            } else {
                go(rng.random_range(-4.0..4.0), rng.random_range(-0.2..1.3))
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Metabolism.

#[test]
fn decay_matches_exp_over_many_ticks() {
    let mut s = open_box(1);
    s.body.alpha = 0.001;
    s.body.death_threshold = 1e-6;
    let mut w = World::new(&s).unwrap();
    put(&mut w, 0, 0.0, 3.0, 0.0);
    for t in 1..=5000u64 {
        w.step(&[None]);
        if t % 500 == 0 {
            let expected = (-0.001 * t as f64).exp();
            for &e in &w.bodies()[0].essential {
                assert!(
                    ((e - expected) / expected).abs() < 1e-12,
                    "tick {t}: e = {e}, exp(-alpha t) = {expected}"
                );
            }
        }
    }
    assert_eq!(w.bodies()[0].fate, Fate::Alive);
    assert_eq!(w.tick(), 5000);
}

#[test]
fn a_body_starves_at_the_first_tick_below_threshold() {
    for (alpha, threshold, spread) in [(0.00051, 0.05, 0.0), (0.003, 0.2, 0.0), (0.002, 0.05, 0.5)]
    {
        let mut s = open_box(4);
        s.body.alpha = alpha;
        s.body.death_threshold = threshold;
        s.body.initial_e_spread = spread;
        let mut w = World::new(&s).unwrap();
        // Keep everyone off the goals.
        for (i, x) in [-4.0, -2.0, 0.0, 4.0].into_iter().enumerate() {
            put(&mut w, i as u32, x, 4.0, 0.0);
        }
        // After step t the body has decayed t + 1 times: it starves at the first t with
        // e0 * exp(-alpha (t + 1)) < threshold, that is t = floor(ln(e0 / threshold) / alpha).
        let expected: Vec<u64> = w
            .bodies()
            .iter()
            .map(|b| {
                let e0 = b.essential.iter().copied().fold(f64::INFINITY, f64::min);
                let x = (e0 / threshold).ln() / alpha;
                assert!((x - x.round()).abs() > 1e-6, "too close to call: {x}");
                x.floor() as u64
            })
            .collect();
        let mut deaths = [None; 4];
        let mut before = [0.0; 4];
        for _ in 0..=*expected.iter().max().unwrap() + 1 {
            for (i, b) in w.bodies().iter().enumerate() {
                if b.is_alive() {
                    before[i] = b.essential.iter().copied().fold(f64::INFINITY, f64::min);
                }
            }
            let t = w.tick();
            let ev = w.step(&[None, None, None, None]);
            for d in ev.deaths {
                assert_eq!(d.fate, Fate::Starved);
                assert_eq!(d.tick, t);
                assert!(deaths[d.robot as usize].is_none(), "died twice");
                deaths[d.robot as usize] = Some(t);
            }
        }
        for (i, b) in w.bodies().iter().enumerate() {
            assert_eq!(deaths[i], Some(expected[i]), "robot {i} (alpha {alpha})");
            assert_eq!(b.died_at, Some(expected[i]));
            assert_eq!(b.fate, Fate::Starved);
            assert!(before[i] >= threshold, "was already below before dying");
            assert!(b.essential.iter().any(|&e| e < threshold));
        }
    }
}

#[test]
fn touching_a_goal_refuels_and_is_discovered_once() {
    let mut s = open_box(1);
    s.body.alpha = 0.01;
    let mut w = World::new(&s).unwrap();
    put(&mut w, 0, 1.02, 0.0, 0.0);
    let goal = [2.0, 0.0];
    let reach = 0.5 + s.body.radius;
    let mut touched_at = None;
    let mut discoveries = vec![];
    for _ in 0..30 {
        let t = w.tick();
        // Drive to the goal, then stand on it.
        let cmd = if touched_at.is_none() {
            go(0.0, 1.0)
        } else {
            None
        };
        let ev = w.step(&[cmd]);
        discoveries.extend(ev.discoveries);
        let b = &w.bodies()[0];
        let touching = dist(b.pos(), goal) <= reach;
        assert_eq!(b.satisfied_mask & 1 == 1, touching, "tick {t}");
        assert_eq!(b.satisfied_mask & 2, 0);
        if touching {
            touched_at.get_or_insert(t);
            assert_eq!(b.essential[0], 1.0);
            assert!(b.essential[1] < 1.0);
        }
    }
    let first = touched_at.expect("the robot reached the goal");
    // Start 0.98 m from the centre, 0.05 m a tick: the 0.6 m reach is 0.38 m off, 8 moves.
    assert_eq!(first, 7);
    assert_eq!(discoveries.len(), 1);
    assert_eq!(discoveries[0].robot, 0);
    assert_eq!(discoveries[0].goal_type, 1);
    assert_eq!(discoveries[0].tick, first);
    assert_eq!(w.bodies()[0].discovered_at, vec![Some(first), None]);
    assert_eq!(w.bodies()[0].discovered(), 1);
    assert_eq!(perceive(&w, 0).satisfied_mask, 1);
    // Walk off again: the mask clears, e_1 decays, no second discovery.
    for _ in 0..40 {
        let ev = w.step(&[go(PI, 1.0)]);
        assert!(ev.discoveries.is_empty());
    }
    let b = &w.bodies()[0];
    assert_eq!(b.satisfied_mask, 0);
    assert!(b.essential[0] < 1.0);
    assert_eq!(perceive(&w, 0).satisfied_mask, 0);
}

// ---------------------------------------------------------------------------------------------
// Kinematics and collisions.

#[test]
fn turns_are_limited_and_take_the_shortest_way() {
    let mut w = World::new(&open_box(1)).unwrap();
    put(&mut w, 0, 0.0, 3.0, 3.0);
    // From 3.0 to -3.0 is +0.283 through pi, not -6.0.
    w.step(&[go(-3.0, 0.0)]);
    assert!((w.bodies()[0].heading - -3.0).abs() < 1e-12);
    put(&mut w, 0, 0.0, 3.0, 0.0);
    w.step(&[go(2.0, 0.0)]);
    assert!((w.bodies()[0].heading - 0.35).abs() < 1e-15);
    w.step(&[go(-2.0, 0.0)]);
    assert!(w.bodies()[0].heading.abs() < 1e-15);
    // Speed is clamped to [0, 1] of the top speed; a bad command is harmless.
    let before = w.bodies()[0].pos();
    w.step(&[go(0.0, 7.0)]);
    assert!((dist(before, w.bodies()[0].pos()) - 0.05).abs() < 1e-15);
    let before = w.bodies()[0].pos();
    w.step(&[go(0.0, -1.0)]);
    w.step(&[go(f64::NAN, f64::NAN)]);
    w.step(&[go(f64::INFINITY, f64::INFINITY)]);
    w.step(&[go(1e300, f64::NEG_INFINITY)]);
    assert_eq!(before, w.bodies()[0].pos());
    let h = w.bodies()[0].heading;
    assert!((-PI..PI).contains(&h));
    // Fewer commands than robots, or more, is fine.
    w.step(&[]);
    w.step(&[None, go(1.0, 1.0), None]);
}

#[test]
fn a_fast_body_cannot_tunnel_through_a_thin_wall() {
    let mut s = open_box(1);
    s.arena.walls = vec![[1.0, -2.0, 1.0, 2.0]];
    s.body.speed = 0.7;
    let mut w = World::new(&s).unwrap();
    put(&mut w, 0, 0.5, 0.0, 0.0);
    let mut refused = 0;
    for _ in 0..20 {
        let events = w.step(&[go(0.0, 1.0)]);
        assert!(w.bodies()[0].x <= 1.0 - s.body.radius);
        refused += events.collisions.len();
    }
    assert_eq!(refused, 20, "every move into the wall is a collision");
}

#[test]
fn crashed_bodies_stand_still_and_block() {
    for dead in [DeadBodies::Obstacle, DeadBodies::Removed] {
        let mut s = open_box(2);
        s.body.dead_bodies = dead;
        let mut w = World::new(&s).unwrap();
        put(&mut w, 0, -1.0, 3.0, 0.0);
        put(&mut w, 1, 0.013, 3.0, PI);
        w.step(&[None, None]);
        let death = w.crash(1).expect("a live body crashes");
        assert_eq!((death.robot, death.tick, death.fate), (1, 1, Fate::Crashed));
        assert!(w.crash(1).is_none());
        assert!(w.crash(99).is_none());
        let still = w.bodies()[1].clone();
        for _ in 0..60 {
            w.step(&[go(0.0, 1.0), go(1.0, 1.0)]);
        }
        let b1 = &w.bodies()[1];
        assert_eq!((b1.x, b1.y, b1.heading), (still.x, still.y, still.heading));
        assert_eq!(
            b1.essential, still.essential,
            "a crashed body does not decay"
        );
        assert_eq!((b1.fate, b1.died_at), (Fate::Crashed, Some(1)));
        let b0 = &w.bodies()[0];
        assert!(dist(b0.pos(), b1.pos()) >= 2.0 * s.body.radius);
        assert!(b0.x < 0.0, "robot 0 got past the crashed body");
        assert!(dist(b0.pos(), b1.pos()) < 2.0 * s.body.radius + 0.05 + 1e-12);
        // Its ray sees it, its robot list does not; the crashed robot perceives nothing.
        let p = perceive(&w, 0);
        let gap = dist(b0.pos(), b1.pos()) - 2.0 * s.body.radius;
        assert!((p.rays()[0] - gap).abs() < 1e-9);
        assert_eq!(p.robot_count, 0);
        let q = perceive(&w, 1);
        assert_eq!((q.alive, q.robot_count, q.landmark_count), (0, 0, 0));
    }
}

#[test]
fn removed_dead_bodies_do_not_block() {
    for dead in [DeadBodies::Removed, DeadBodies::Obstacle] {
        let mut s = open_box(2);
        s.body.dead_bodies = dead;
        let mut w = World::new(&s).unwrap();
        put(&mut w, 0, -0.5, 3.0, 0.0);
        put(&mut w, 1, 0.0, 3.0, 0.0);
        w.bodies[1].essential[0] = s.body.death_threshold;
        let ev = w.step(&[None, None]);
        assert_eq!(ev.deaths.len(), 1);
        assert_eq!(w.bodies()[1].fate, Fate::Starved);
        // Dead bodies are never seen as robots; a removed one does not show on the rays either.
        let p = perceive(&w, 0);
        assert_eq!(p.robot_count, 0);
        let ray_blocked = p.rays()[0] < s.perception.proximity_range;
        assert_eq!(ray_blocked, dead == DeadBodies::Obstacle);
        for _ in 0..60 {
            w.step(&[go(0.0, 1.0), go(0.0, 1.0)]);
        }
        let passed = w.bodies()[0].x > 1.0;
        assert_eq!(passed, dead == DeadBodies::Removed, "{dead:?}");
        assert_eq!(w.bodies()[1].pos(), [0.0, 3.0], "the dead do not move");
    }
}

#[test]
fn bodies_block_each_other_in_id_order() {
    let mut w = World::new(&open_box(2)).unwrap();
    // Robot 1 stands 0.26 ahead of robot 0; both drive forward. Robot 0 moves first: 0.21 away
    // after its move is still legal (>= 2r), so it moves; robot 1 then moves away too.
    put(&mut w, 0, 0.0, 3.0, 0.0);
    put(&mut w, 1, 0.26, 3.0, 0.0);
    let events = w.step(&[go(0.0, 1.0), go(0.0, 1.0)]);
    assert!((w.bodies()[0].x - 0.05).abs() < 1e-15);
    assert!((w.bodies()[1].x - 0.31).abs() < 1e-15);
    assert!(events.collisions.is_empty(), "no move was refused");
    // Head-on: only one of them can close the last gap.
    put(&mut w, 0, 0.0, 3.0, 0.0);
    put(&mut w, 1, 0.28, 3.0, PI);
    let events = w.step(&[go(0.0, 1.0), go(PI, 1.0)]);
    assert_eq!(events.collisions, vec![1], "robot 1's move was refused");
    assert!((w.bodies()[0].x - 0.05).abs() < 1e-15);
    assert_eq!(
        w.bodies()[1].x,
        0.28,
        "robot 1 is blocked by robot 0's new place"
    );
    assert_eq!(w.bodies()[1].heading, -PI, "the turn is kept");
}

#[test]
fn place_body_refuses_spots_that_are_not_free() {
    let mut w = World::new(&open_box(2)).unwrap();
    put(&mut w, 1, 0.0, 3.0, 0.0);
    assert!(w.place_body(0, 1.0, 1.0, 7.0).is_ok());
    assert_eq!(w.bodies()[0].pos(), [1.0, 1.0]);
    assert!((w.bodies()[0].heading - wrap_angle(7.0)).abs() < 1e-15);
    let blocked = |r: Result<(), WorldError>| matches!(r, Err(WorldError::Blocked { .. }));
    assert!(blocked(w.place_body(0, 0.15, 3.0, 0.0)), "overlaps robot 1");
    assert!(
        blocked(w.place_body(0, 4.95, 0.0, 0.0)),
        "within radius of the box"
    );
    assert!(blocked(w.place_body(0, 7.0, 0.0, 0.0)), "outside the box");
    assert!(blocked(w.place_body(0, f64::NAN, 0.0, 0.0)));
    assert!(matches!(
        w.place_body(5, 0.0, 0.0, 0.0),
        Err(WorldError::UnknownRobot { id: 5, robots: 2 })
    ));
    assert_eq!(
        w.bodies()[0].pos(),
        [1.0, 1.0],
        "a refused placement moves nothing"
    );
}

// ---------------------------------------------------------------------------------------------
// Placement.

#[test]
fn placement_respects_walls_bodies_and_goals() {
    let s = paper(60);
    let w = World::new(&s).unwrap();
    let r = s.body.radius;
    assert_eq!(w.robot_count(), 60);
    assert_eq!(w.walls().len(), 4 + s.arena.walls.len());
    for (i, b) in w.bodies().iter().enumerate() {
        assert_eq!(b.id as usize, i);
        assert_eq!(b.essential, vec![1.0; 3]);
        assert_eq!(b.discovered_at, vec![None; 3]);
        assert!((-PI..PI).contains(&b.heading));
        for wall in w.walls() {
            assert!(wall.dist2_to_point(b.pos()).sqrt() >= r + 0.05 - 1e-12);
        }
        for g in w.goals() {
            assert!(dist(b.pos(), [g.x, g.y]) > g.radius + r);
        }
        for o in &w.bodies()[..i] {
            assert!(dist(b.pos(), o.pos()) >= 2.0 * r);
        }
    }
    // A spread of initial e changes nobody's place.
    let mut spread = s.clone();
    spread.body.initial_e_spread = 0.4;
    let w2 = World::new(&spread).unwrap();
    for (a, b) in w.bodies().iter().zip(w2.bodies()) {
        assert_eq!((a.x, a.y, a.heading), (b.x, b.y, b.heading));
        assert!(b.essential.iter().all(|&e| (0.6..=1.0).contains(&e)));
    }
    assert!(w2
        .bodies()
        .iter()
        .any(|b| b.essential.iter().any(|&e| e < 0.9)));
}

#[test]
fn a_crowded_arena_is_an_error_naming_the_numbers() {
    let mut s = open_box(400);
    s.arena.width = 2.5;
    s.arena.height = 2.5;
    s.goals = vec![Goal {
        goal_type: 1,
        x: 0.0,
        y: 0.0,
        radius: 0.5,
    }];
    s.arena.landmarks = vec![[7.0, 0.0]];
    match World::new(&s) {
        Err(e @ WorldError::Crowded { robots: 400, .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("400") && msg.contains("2.5") && msg.contains("0.1"),
                "{msg}"
            );
        }
        other => panic!("expected a crowding error, got {other:?}"),
    }
    // An invalid scenario is an error too, not a panic.
    let mut bad = open_box(1);
    bad.body.radius = f64::NAN;
    assert!(matches!(World::new(&bad), Err(WorldError::Scenario(_))));
}

#[test]
fn same_scenario_same_world_other_seed_other_world() {
    let run = |seed: u64, trial: u64| {
        let mut s = paper(30);
        s.seed = seed;
        s.trial = trial;
        s.body.alpha = 0.002;
        let mut w = World::new(&s).unwrap();
        let start: Vec<_> = w.bodies().iter().map(|b| b.pos()).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let mut events = vec![];
        for _ in 0..1500 {
            let cmds = random_commands(&mut rng, 30);
            events.push(w.step(&cmds));
        }
        let perceptions: Vec<_> = (0..30).map(|i| perceive(&w, i)).collect();
        (start, w.bodies().to_vec(), events, perceptions)
    };
    let a = run(1, 0);
    let b = run(1, 0);
    assert_eq!(a, b);
    assert!(
        a.2.iter().any(|e| !e.deaths.is_empty()),
        "the run should see deaths"
    );
    let c = run(2, 0);
    let d = run(1, 1);
    assert_ne!(a.0, c.0);
    assert_ne!(a.0, d.0);
    assert_ne!(c.0, d.0);
}

// ---------------------------------------------------------------------------------------------
// Perception.

#[test]
fn perceived_azimuths_match_atan2() {
    let s = paper(2);
    let mut w = World::new(&s).unwrap();
    put(&mut w, 0, 1.3, -2.1, 0.7);
    put(&mut w, 1, 2.0, -1.6, 0.0);
    let p = perceive(&w, 0);
    assert_eq!((p.tick, p.robot_id, p.alive), (0, 0, 1));
    assert_eq!(p.compass, 0.7);
    assert_eq!(p.odometry, [1.3, -2.1, 0.7]);
    let ring = s.landmark_positions();
    assert_eq!(w.landmarks().len(), ring.len());
    for (a, b) in w.landmarks().iter().zip(&ring) {
        assert!(dist(*a, *b) < 1e-14);
    }
    assert_eq!(p.landmarks().len(), 16);
    for (j, l) in p.landmarks().iter().enumerate() {
        assert_eq!(l.id as usize, j);
        let expected = (ring[j][1] - -2.1).atan2(ring[j][0] - 1.3);
        assert!(
            wrap_angle(l.azimuth - expected).abs() < 1e-12,
            "landmark {j}"
        );
        assert!((-PI..PI).contains(&l.azimuth));
    }
    assert_eq!(p.robot_count, 1);
    let r = p.robots()[0];
    assert_eq!(r.id, 1);
    assert!((r.azimuth - (0.5f64).atan2(0.7)).abs() < 1e-12);
    assert!((r.distance - 0.5f64.hypot(0.7)).abs() < 1e-12);
    assert_eq!(p.goal_types, 3);
    assert_eq!(p.essential(), &[1.0, 1.0, 1.0]);
    assert_eq!(p.ray_count, 8);
}

#[test]
fn a_180_degree_view_drops_what_is_behind() {
    let mut s = paper(3);
    s.perception.fov_deg = 180.0;
    let mut w = World::new(&s).unwrap();
    put(&mut w, 0, 0.0, 0.0, 0.1);
    put(&mut w, 1, 1.0, 0.3, 0.0); // ahead
    put(&mut w, 2, -1.0, 0.3, 0.0); // behind
    let p = perceive(&w, 0);
    let seen: Vec<u32> = p.landmarks().iter().map(|l| l.id).collect();
    // Ring landmark i sits at 22.5 i degrees: within 90 degrees of the 0.1 rad heading are
    // i = 0..=4 and 13..=15.
    assert_eq!(seen, vec![0, 1, 2, 3, 4, 13, 14, 15]);
    for l in p.landmarks() {
        assert!(wrap_angle(l.azimuth - 0.1).abs() <= FRAC_PI_2);
    }
    assert_eq!(p.robots().iter().map(|r| r.id).collect::<Vec<_>>(), vec![1]);
    // The full view sees all.
    s.perception.fov_deg = 360.0;
    let mut w = World::new(&s).unwrap();
    put(&mut w, 0, 0.0, 0.0, 0.1);
    put(&mut w, 1, 1.0, 0.3, 0.0);
    put(&mut w, 2, -1.0, 0.3, 0.0);
    let p = perceive(&w, 0);
    assert_eq!(p.landmark_count, 16);
    assert_eq!(p.robot_count, 2);
}

#[test]
fn an_inner_wall_hides_a_landmark_and_the_outer_box_does_not() {
    let mut s = open_box(1);
    s.arena.walls = vec![[1.0, -1.0, 1.0, 1.0]];
    for occlusion in [true, false] {
        s.perception.landmark_occlusion = occlusion;
        let mut w = World::new(&s).unwrap();
        put(&mut w, 0, 0.0, 0.0, 0.0);
        let p = perceive(&w, 0);
        let seen: Vec<u32> = p.landmarks().iter().map(|l| l.id).collect();
        if occlusion {
            assert_eq!(seen, vec![1, 2, 3], "landmark 0 lies behind the wall");
        } else {
            assert_eq!(seen, vec![0, 1, 2, 3]);
        }
    }
    // A landmark range cuts far ones.
    s.arena.landmarks[1] = [0.0, 3.0];
    s.perception.landmark_occlusion = false;
    s.perception.landmark_range = 5.0;
    let mut w = World::new(&s).unwrap();
    put(&mut w, 0, 0.0, 0.0, 0.0);
    assert_eq!(perceive(&w, 0).landmarks()[0].id, 1);
    assert_eq!(perceive(&w, 0).landmark_count, 1);
}

#[test]
fn with_occlusion_an_inner_wall_hides_robots_and_goals_behind_it() {
    // Robot 0 at the origin; a wall at x = 1 from y = -0.5 to 0.5; robot 1 and goal 1 behind it
    // (at x = 1.6 and 2.0), robot 2 and goal 2 beside it, in the open (north).
    let mut s = open_box(3);
    s.arena.walls = vec![[1.0, -0.5, 1.0, 0.5]];
    s.goals[1].x = 0.0;
    s.goals[1].y = 1.2;
    s.perception.goal_sense_range = 2.5;
    for occlusion in [false, true] {
        s.perception.occlusion = occlusion;
        let mut w = World::new(&s).unwrap();
        put(&mut w, 0, 0.0, 0.0, 0.0);
        put(&mut w, 1, 1.6, 0.0, 0.0);
        put(&mut w, 2, 0.0, -1.0, 0.0);
        let p = perceive(&w, 0);
        let robots: Vec<u32> = p.robots().iter().map(|r| r.id).collect();
        let goals: Vec<u32> = p.goals().iter().map(|g| g.goal_type).collect();
        if occlusion {
            assert_eq!(robots, vec![2], "robot 1 stands behind the wall");
            assert_eq!(goals, vec![2], "goal 1 lies behind the wall");
        } else {
            assert_eq!(robots, vec![2, 1], "seen through the wall, nearest first");
            assert_eq!(goals, vec![2, 1]);
        }
        // Robot 1, behind the wall, does not see robot 0 either: occlusion is symmetric.
        let back: Vec<u32> = perceive(&w, 1).robots().iter().map(|r| r.id).collect();
        assert_eq!(back.contains(&0), !occlusion);
        // Landmark occlusion is a key of its own: robots and goals hide no landmark.
        assert_eq!(p.landmark_count, 4);
    }
}

#[test]
fn rays_measure_the_gap_to_walls_and_bodies() {
    let s = open_box(2);
    let r = s.body.radius;
    let range = s.perception.proximity_range;
    let mut w = World::new(&s).unwrap();
    put(&mut w, 0, 4.7, 0.0, 0.0);
    put(&mut w, 1, -3.0, 3.0, 0.0);
    let p = perceive(&w, 0);
    assert_eq!(p.ray_count, 8);
    let rays = p.rays();
    assert!((rays[0] - (0.3 - r)).abs() < 1e-12, "{rays:?}");
    assert!(
        (rays[1] - (0.3 * 2f64.sqrt() - r)).abs() < 1e-12,
        "{rays:?}"
    );
    assert!(
        (rays[7] - (0.3 * 2f64.sqrt() - r)).abs() < 1e-12,
        "{rays:?}"
    );
    for &i in &[2, 3, 4, 5, 6] {
        assert_eq!(rays[i], range, "ray {i}: {rays:?}");
    }
    // Turned to face the top wall.
    put(&mut w, 0, 0.0, 4.75, FRAC_PI_2);
    let p = perceive(&w, 0);
    assert!((p.rays()[0] - 0.15).abs() < 1e-12);
    assert_eq!(p.rays()[4], range);
    // A body 0.5 ahead: a gap of 0.3 between the surfaces.
    put(&mut w, 0, 0.0, 0.0, 0.0);
    put(&mut w, 1, 0.5, 0.0, 0.0);
    let p = perceive(&w, 0);
    assert!((p.rays()[0] - 0.3).abs() < 1e-12);
    assert_eq!(p.rays()[4], range);
    // Close to a wall.
    put(&mut w, 0, 4.89, 0.0, 0.0);
    assert!((perceive(&w, 0).rays()[0] - 0.01).abs() < 1e-12);
}

#[test]
fn robots_in_sight_are_sorted_by_distance_then_id_and_capped() {
    let mut s = open_box(45);
    s.perception.robot_sight_range = 10.0;
    let mut w = World::new(&s).unwrap();
    put(&mut w, 0, 0.0, 2.0, 0.0);
    // Park everyone on a grid around robot 0, two rings of equal distance included.
    let mut id = 1;
    'outer: for gy in -3i32..=3 {
        for gx in -3i32..=3 {
            if gx == 0 && gy == 0 {
                continue;
            }
            if id == 45 {
                break 'outer;
            }
            put(&mut w, id, 0.3 * gx as f64, 2.0 + 0.3 * gy as f64, 0.0);
            id += 1;
        }
    }
    let p = perceive(&w, 0);
    assert_eq!(p.robot_count as usize, MAX_VISIBLE_ROBOTS);
    let robots = p.robots();
    for pair in robots.windows(2) {
        assert!(
            pair[0].distance < pair[1].distance
                || (pair[0].distance == pair[1].distance && pair[0].id < pair[1].id),
            "{pair:?}"
        );
    }
    // The nearest 32 of 44: every robot left out is no nearer than the last one kept.
    let last = robots.last().unwrap().distance;
    let kept: Vec<u32> = robots.iter().map(|r| r.id).collect();
    for b in &w.bodies()[1..] {
        let d = dist(b.pos(), [0.0, 2.0]);
        if !kept.contains(&b.id) {
            assert!(d >= last - 1e-12);
        }
    }
    for r in robots {
        let b = &w.bodies()[r.id as usize];
        assert!((r.distance - dist(b.pos(), [0.0, 2.0])).abs() < 1e-12);
        let az = (b.y - 2.0).atan2(b.x);
        assert!(wrap_angle(r.azimuth - az).abs() < 1e-12);
    }
}

#[test]
fn goals_in_range_are_sorted_by_distance() {
    let mut s = open_box(1);
    s.goals.push(Goal {
        goal_type: 2,
        x: 3.4,
        y: 0.0,
        radius: 0.3,
    });
    s.perception.goal_sense_range = 1.5;
    let mut w = World::new(&s).unwrap();
    put(&mut w, 0, 2.8, 0.0, 0.0);
    let p = perceive(&w, 0);
    let goals = p.goals();
    assert_eq!(goals.len(), 2);
    assert_eq!(goals[0].goal_type, 2);
    assert!((goals[0].distance - 0.6).abs() < 1e-12);
    assert!(goals[0].azimuth.abs() < 1e-15);
    assert_eq!(goals[1].goal_type, 1);
    assert!((goals[1].distance - 0.8).abs() < 1e-12);
    assert_eq!(goals[1].azimuth, -PI, "atan2 = pi is wrapped to -pi");
}

#[test]
fn dead_or_unknown_robots_perceive_nothing() {
    let mut w = World::new(&open_box(2)).unwrap();
    let mut p = Perception::empty(0, 2);
    p.landmark_count = 3;
    p.robot_count = 1;
    w.perceive(7, &mut p);
    assert_eq!(
        (p.robot_id, p.alive, p.landmark_count, p.robot_count),
        (7, 0, 0, 0)
    );
    w.step(&[None, None]);
    w.crash(0);
    w.perceive(0, &mut p);
    assert_eq!((p.tick, p.robot_id, p.alive), (1, 0, 0));
    assert_eq!(
        (p.landmark_count, p.ray_count, p.robot_count, p.goal_count),
        (0, 0, 0, 0)
    );
    w.perceive(1, &mut p);
    assert_eq!((p.tick, p.robot_id, p.alive), (1, 1, 1));
    assert_eq!(p.robot_count, 0, "a crashed robot is not seen");
}

#[test]
fn perceive_may_run_on_many_threads_at_once() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<World>();
    let mut w = World::new(&paper(60)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..200 {
        let cmds = random_commands(&mut rng, 60);
        w.step(&cmds);
    }
    let sequential: Vec<Perception> = (0..60).map(|i| perceive(&w, i)).collect();
    let parallel: Vec<Vec<Perception>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..2u32)
            .map(|half| {
                let w = &w;
                scope.spawn(move || {
                    (half * 30..half * 30 + 30)
                        .map(|i| perceive(w, i))
                        .collect()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(sequential, parallel.concat());
}

// ---------------------------------------------------------------------------------------------
// Properties under random scenarios and commands.

fn random_scenario() -> impl Strategy<Value = Scenario> {
    (
        (4.0f64..10.0, 4.0f64..10.0),
        1usize..20,
        0.04f64..0.2,
        0.01f64..0.6,
        0.05f64..3.5,
        0.0f64..0.04,
        any::<bool>(),
        proptest::collection::vec((0.0f64..1.0, 0.0f64..1.0, 0.0f64..1.0, 0.0f64..1.0), 0..4),
        any::<u64>(),
        (1usize..16, 0.1f64..1.0),
    )
        .prop_map(
            |((width, height), n, radius, speed, max_turn, alpha, removed, walls, seed, rays)| {
                let mut s = open_box(n);
                s.seed = seed;
                s.arena.width = width;
                s.arena.height = height;
                let (hw, hh) = (width / 2.0, height / 2.0);
                s.arena.walls = walls
                    .into_iter()
                    .map(|(a, b, c, d)| {
                        [
                            (a - 0.5) * width,
                            (b - 0.5) * height,
                            (c - 0.5) * width,
                            (d - 0.5) * height,
                        ]
                    })
                    .filter(|w| (w[0] - w[2]).hypot(w[1] - w[3]) > 0.01)
                    .collect();
                s.goals[0].x = 0.3 * hw;
                s.goals[1].x = -0.5 * hw;
                s.goals[1].y = -0.5 * hh;
                for g in &mut s.goals {
                    g.radius = 0.3;
                }
                s.body.radius = radius;
                s.body.speed = speed;
                s.body.max_turn = max_turn;
                s.body.alpha = alpha;
                s.body.dead_bodies = if removed {
                    DeadBodies::Removed
                } else {
                    DeadBodies::Obstacle
                };
                s.perception.n_proximity = rays.0;
                s.perception.proximity_range = rays.1;
                s.perception.fov_deg = 120.0 + 240.0 * rays.1;
                s.perception.landmark_occlusion = removed;
                s.perception.occlusion = !removed;
                s
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Under any commands no body ends within `radius` of a wall, within `2 radius` of another
    /// obstacle body, outside the box, or on the far side of a wall it moved through.
    #[test]
    fn bodies_keep_clear_of_walls_and_each_other(s in random_scenario(), cmd_seed in any::<u64>()) {
        let Ok(mut w) = World::new(&s) else {
            return Ok(()); // too crowded: a legitimate error, covered elsewhere
        };
        let n = w.robot_count();
        let r = s.body.radius;
        let mut rng = ChaCha8Rng::seed_from_u64(cmd_seed);
        let mut p = Perception::empty(0, w.goal_types());
        for _ in 0..150 {
            let before: Vec<[f64; 2]> = w.bodies().iter().map(|b| b.pos()).collect();
            let was_alive: Vec<bool> = w.bodies().iter().map(|b| b.is_alive()).collect();
            if rng.random::<f64>() < 0.02 {
                w.crash(rng.random_range(0..n as u32));
            }
            let cmds = random_commands(&mut rng, n);
            w.step(&cmds);
            let bodies = w.bodies();
            for (i, b) in bodies.iter().enumerate() {
                prop_assert!((-PI..PI).contains(&b.heading));
                if !was_alive[i] && b.pos() != before[i] {
                    prop_assert!(false, "dead body {} moved", i);
                }
                if !b.is_obstacle(s.body.dead_bodies) {
                    continue;
                }
                prop_assert!(b.x.abs() <= w.arena().half_w - r && b.y.abs() <= w.arena().half_h - r,
                    "body {} left the box: ({}, {})", i, b.x, b.y);
                for (k, wall) in w.walls().iter().enumerate() {
                    prop_assert!(wall.dist2_to_point(b.pos()) >= r * r,
                        "body {} within radius of wall {}", i, k);
                    prop_assert!(!segments_cross(before[i], b.pos(), wall.a, wall.b),
                        "body {} went through wall {}", i, k);
                }
                for o in &bodies[i + 1..] {
                    if o.is_obstacle(s.body.dead_bodies) {
                        let (dx, dy) = (o.x - b.x, o.y - b.y);
                        prop_assert!(dx * dx + dy * dy >= 4.0 * r * r,
                            "bodies {} and {} overlap", i, o.id);
                    }
                }
            }
            // Perceptions are well formed.
            for id in 0..n as u32 {
                w.perceive(id, &mut p);
                prop_assert_eq!(p.tick, w.tick());
                if p.alive == 0 {
                    continue;
                }
                prop_assert_eq!(p.ray_count as usize, s.perception.n_proximity);
                for &ray in p.rays() {
                    prop_assert!((0.0..=s.perception.proximity_range).contains(&ray));
                }
                for l in p.landmarks() {
                    prop_assert!((-PI..PI).contains(&l.azimuth));
                }
                for pair in p.robots().windows(2) {
                    prop_assert!(pair[0].distance <= pair[1].distance);
                }
                for sighting in p.robots() {
                    prop_assert!(bodies[sighting.id as usize].is_alive() && sighting.id != id);
                    prop_assert!(sighting.distance <= s.perception.robot_sight_range);
                }
            }
        }
    }
}
