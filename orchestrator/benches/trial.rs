//! Criterion benchmark of a whole in-process trial: the paper scenario at 60 robots, shortened to
//! 2000 ticks per iteration (the full 20000-tick figure is measured by `cogswarm run` and reported
//! in the README).

use criterion::{criterion_group, criterion_main, Criterion};
use orchestrator::{run_trial, EngineKind, TrialOptions};
use proto::Scenario;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("inproc trial");
    group.sample_size(10);
    for robots in [20usize, 60] {
        let mut scenario = Scenario::paper();
        scenario.set_robot_count(robots);
        scenario.steps = 2000;
        group.bench_function(format!("paper, {robots} robots x 2000 ticks"), |b| {
            b.iter(|| run_trial(&scenario, EngineKind::Inproc, &TrialOptions::default()).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
