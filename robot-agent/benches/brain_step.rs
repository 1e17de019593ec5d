//! Criterion benchmark of the brain step, the hot path of every robot: a cognitive robot walking a
//! random course through a ring of 16 landmarks, with drives switching on and off so that place
//! recognition, transition learning, propagation and planning all run.

use criterion::{criterion_group, criterion_main, Criterion};
use proto::Scenario;
use robot_agent::synthetic::ring_perception;
use robot_agent::{Brain, BrainConfig};
use std::hint::black_box;

fn course(ticks: u64) -> Vec<proto::Perception> {
    // A deterministic looping course over a 8 m x 8 m square, heading changing smoothly.
    let mut out = Vec::with_capacity(ticks as usize);
    let (mut x, mut y, mut h) = (0.0f64, 0.0f64, 0.0f64);
    for t in 0..ticks {
        h += 0.02 * ((t as f64) * 0.013).sin() + 0.01;
        x = (x + 0.05 * h.cos()).clamp(-4.0, 4.0);
        y = (y + 0.05 * h.sin()).clamp(-4.0, 4.0);
        let e = 1.0 - (t % 3000) as f64 / 3000.0;
        let touched = if t % 3000 == 0 { 0b111 } else { 0 };
        let heading = proto::math::wrap_angle(h);
        out.push(ring_perception(
            t,
            [x, y, heading],
            16,
            7.5,
            &[e, 1.0, e],
            touched,
        ));
    }
    out
}

fn bench(c: &mut Criterion) {
    let scenario = Scenario::paper();
    let perceptions = course(20_000);
    c.bench_function("brain step (cognitive, 20000-tick course, per tick)", |b| {
        b.iter_custom(|iters| {
            let mut total = std::time::Duration::ZERO;
            let mut done = 0u64;
            while done < iters {
                let mut brain = Brain::new(0, BrainConfig::for_robot(&scenario, 0), 1, 0);
                let n = (iters - done).min(perceptions.len() as u64) as usize;
                let start = std::time::Instant::now();
                for p in &perceptions[..n] {
                    black_box(brain.step(black_box(p), &[]));
                }
                total += start.elapsed();
                done += n as u64;
            }
            total
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
