//! Throughput of the data path a diffusion trainer runs every step: sampling a stratified batch
//! and gathering its padded windows; and of reading a dataset file.
//!
//! `cargo bench -p offdyn-data --bench windows`

use criterion::{Criterion, criterion_group, criterion_main};
use offdyn_data::{Dataset, StratifiedSampler, read_hdf5, window_index, write_hdf5};

/// `n` transitions of Hopper's sizes, episodes of 1000 steps.
fn synthetic(n: usize) -> Dataset {
    let mut ds = Dataset::new(11, 3);
    let obs = [0.1f32; 11];
    for i in 0..n {
        let o: Vec<f32> = obs.iter().map(|v| v * (i % 97) as f32).collect();
        ds.push(&o, &[0.5; 3], 1.0, &o, false, i % 1000 == 999)
            .expect("push");
    }
    ds
}

fn bench(c: &mut Criterion) {
    let ds = synthetic(100_000);
    let idx = window_index(&ds, 32);
    let mut sampler = StratifiedSampler::new(idx.len(), idx.len(), 0).expect("sampler");
    let (mut obs, mut act) = (vec![0.0f32; 32 * 11], vec![0.0f32; 32 * 3]);
    c.bench_function("sample+gather 2x16 windows, H=32, hopper dims", |b| {
        b.iter(|| {
            let batch = sampler.next_batch(16);
            for &w in batch.source.iter().chain(&batch.target) {
                idx.gather(&ds, w, &mut obs, &mut act);
            }
        })
    });
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("bench.hdf5");
    let small = synthetic(20_000);
    write_hdf5(&small, &path).expect("write");
    c.bench_function("read_hdf5 20k transitions (gzip)", |b| {
        b.iter(|| read_hdf5(&path).expect("read"))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
