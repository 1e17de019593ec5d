//! Criterion benchmark of the brain's hot path against the number of place cells: recognition
//! (`best_match_near` and `best_match_tracked`, beside `best_match`, the plain scan they must agree with)
//! and propagation (`dijkstra`) through a transition graph over those cells.
//!
//! The cells are patterns of a ring of 16 landmarks seen from points spread over an 8 m x 8 m
//! square (as a robot recruits them); the queries are patterns seen from other points, with the
//! previous query's winner as the hint; and along a walk, where `best_match_tracked` (the brain's
//! search since it keeps bounds between recognitions) is measured beside `best_match_near`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use proto::Perception;
use robot_agent::place_cells::{LandmarkPattern, PlaceCellMap};
use robot_agent::propagation::{dijkstra, DijkstraScratch};
use robot_agent::synthetic::ring_perception;
use robot_agent::transitions::{TransitionGraph, TransitionRates};
use std::hint::black_box;

fn pattern_at(x: f64, y: f64) -> LandmarkPattern {
    let p: Perception = ring_perception(0, [x, y, 0.0], 16, 7.5, &[1.0], 0);
    LandmarkPattern::from_sightings(&p.landmarks[..p.landmark_count as usize])
}

/// A deterministic point of the square for index i (a low-discrepancy walk).
fn point(i: usize) -> (f64, f64) {
    let a = (i as f64 * 0.618_033_988_75).fract();
    let b = (i as f64 * 0.754_877_666_2).fract();
    (-4.0 + 8.0 * a, -4.0 + 8.0 * b)
}

fn bench(c: &mut Criterion) {
    let sizes = [100usize, 500, 2000];
    let queries: Vec<LandmarkPattern> = (0..256)
        .map(|i| {
            let (x, y) = point(10_007 + i);
            pattern_at(x, y)
        })
        .collect();
    let walk: Vec<LandmarkPattern> = {
        let (mut x, mut y, mut heading) = (-3.5f64, -3.0f64, 0.3f64);
        (0..4096)
            .map(|i| {
                heading += 0.02 * ((i as f64) * 0.01).sin();
                let (dx, dy) = (0.05 * heading.cos(), 0.05 * heading.sin());
                // Turn back at the square's edge.
                if !(-4.0..4.0).contains(&(x + dx)) || !(-4.0..4.0).contains(&(y + dy)) {
                    heading += std::f64::consts::FRAC_PI_2;
                } else {
                    (x, y) = (x + dx, y + dy);
                }
                pattern_at(x, y)
            })
            .collect()
    };
    let mut group = c.benchmark_group("place-cell recognition (per query)");
    for &n in &sizes {
        let mut map = PlaceCellMap::new();
        for i in 0..n {
            let (x, y) = point(i);
            map.recruit(&pattern_at(x, y), [x, y]);
        }
        group.bench_with_input(BenchmarkId::new("best_match_near", n), &map, |b, map| {
            let mut hint = None;
            let mut q = 0;
            b.iter(|| {
                let r = map.best_match_near(black_box(&queries[q % queries.len()]), hint);
                hint = r.map(|(w, _)| w);
                q += 1;
                r
            })
        });
        // A robot's walk: 0.05 m a query (the paper scenario's speed), turning slowly, where
        // the brain's tracked search carries its bounds from one query to the next.
        group.bench_with_input(
            BenchmarkId::new("best_match_near (walk)", n),
            &map,
            |b, map| {
                let mut hint = None;
                let mut q = 0;
                b.iter(|| {
                    let r = map.best_match_near(black_box(&walk[q % walk.len()]), hint);
                    hint = r.map(|(w, _)| w);
                    q += 1;
                    r
                })
            },
        );
        group.bench_with_input(
            BenchmarkId::new("best_match_tracked (walk)", n),
            &map,
            |b, map| {
                let mut map = map.clone();
                let mut hint = None;
                let mut q = 0;
                b.iter(|| {
                    let r = map.best_match_tracked(black_box(&walk[q % walk.len()]), hint);
                    hint = r.map(|(w, _)| w);
                    q += 1;
                    r
                })
            },
        );
        group.bench_with_input(BenchmarkId::new("best_match (scan)", n), &map, |b, map| {
            let mut q = 0;
            b.iter(|| {
                let r = map.best_match(black_box(&queries[q % queries.len()]));
                q += 1;
                r
            })
        });
    }
    group.finish();

    let mut group = c.benchmark_group("propagation (dijkstra, per call)");
    for &n in &sizes {
        let mut graph = TransitionGraph::new(TransitionRates {
            gamma: 0.9,
            lambda1: 0.7,
            lambda2: 1e-4,
            w_min: 1e-3,
        });
        // About three out-edges per cell, to cells recruited nearby, learnt over time.
        for i in 0..n {
            for step in [1usize, 7, 31] {
                let j = (i + step) % n;
                graph.learn(i as u32, j as u32, Some(0.1 * step as f64), (i * 3) as u64);
            }
        }
        let sources: Vec<bool> = (0..n).map(|i| i % 97 == 0).collect();
        let mut activity = Vec::new();
        let mut scratch = DijkstraScratch::default();
        let tick = (n * 3) as u64;
        group.bench_function(BenchmarkId::from_parameter(n), |b| {
            b.iter(|| {
                dijkstra(
                    &graph,
                    black_box(&sources),
                    tick,
                    &mut activity,
                    &mut scratch,
                );
                activity[0]
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
