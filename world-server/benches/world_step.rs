//! One tick of the paper world with 60 robots: every robot's perception, then a step.
//!
//! The robots run a cheap correlated random walk that turns away from close rays, so the swarm
//! keeps moving and meeting walls and each other. `alpha` is set to 0 so that nobody starves
//! during a long measurement (a dead body is cheaper than a live one and would flatter the
//! figure); everything else is the `paper` scenario.

use criterion::{criterion_group, criterion_main, Criterion};
use proto::{Command, Perception, Scenario};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use world_server::World;

struct Swarm {
    world: World,
    perceptions: Vec<Perception>,
    commands: Vec<Option<Command>>,
    rng: ChaCha8Rng,
}

impl Swarm {
    fn new() -> Swarm {
        let mut scenario = Scenario::paper();
        scenario.body.alpha = 0.0;
        let world = World::new(&scenario).expect("the paper world builds");
        let n = world.robot_count();
        Swarm {
            perceptions: (0..n as u32)
                .map(|i| Perception::empty(i, world.goal_types()))
                .collect(),
            commands: vec![None; n],
            rng: ChaCha8Rng::seed_from_u64(1),
            world,
        }
    }

    fn tick(&mut self) {
        for (i, p) in self.perceptions.iter_mut().enumerate() {
            self.world.perceive(i as u32, p);
        }
        for (c, p) in self.commands.iter_mut().zip(&self.perceptions) {
            let rays = p.rays();
            let close = rays.iter().any(|&r| r < 0.2);
            let heading = if close {
                p.compass + std::f64::consts::PI * 0.5
            } else {
                p.compass + self.rng.random_range(-0.1..0.1)
            };
            *c = Some(Command {
                tick: p.tick,
                robot_id: p.robot_id,
                heading,
                speed: 1.0,
                ..Default::default()
            });
        }
        black_box(self.world.step(&self.commands));
    }
}

fn bench(c: &mut Criterion) {
    let mut swarm = Swarm::new();
    // Let the swarm spread out of its birth configuration first.
    for _ in 0..1000 {
        swarm.tick();
    }
    c.bench_function("paper_60_robots_perceive_all_and_step", |b| {
        b.iter(|| swarm.tick())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
