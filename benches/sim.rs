#![allow(clippy::unwrap_used, missing_docs)]
//! End-to-end simulation (every corridor, 10 Hz scans, perception in the loop).

use criterion::{Criterion, criterion_group, criterion_main};
use olivar::perception::LogRecord;
use olivar::sim::{
    GrovePreset, GroveSpec, Pose, RunSink, RunStatus, SimSettings, generate_grove, simulate_into,
};

struct Count(usize);

impl RunSink for Count {
    fn record(&mut self, _: LogRecord, _: Pose, _: Pose) -> bool {
        self.0 += 1;
        true
    }
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("simulate");
    g.sample_size(10);
    let paper = generate_grove(&GrovePreset::PaperRegular.spec(), 1).unwrap();
    g.bench_function("paper_10x30", |b| {
        b.iter(|| {
            let mut sink = Count(0);
            let (r, _) =
                simulate_into(&paper, &SimSettings::default(), 1, &mut sink, &mut |_| true)
                    .unwrap();
            assert_eq!(r.status, RunStatus::Completed);
            sink.0
        })
    });
    let big = generate_grove(
        &GroveSpec {
            rows: 100,
            trees_per_row: 100,
            ..GrovePreset::PaperRegular.spec()
        },
        1,
    )
    .unwrap();
    g.sample_size(10);
    g.bench_function("grove_100x100", |b| {
        b.iter(|| {
            let mut sink = Count(0);
            let (r, _) =
                simulate_into(&big, &SimSettings::default(), 1, &mut sink, &mut |_| true).unwrap();
            assert_eq!(r.status, RunStatus::Completed, "{r:?}");
            sink.0
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
