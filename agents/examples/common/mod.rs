//! Shared by the update-speed examples: the command line, a replay buffer of random
//! transitions, and the timing report.

use std::time::Instant;

use offdyn_agents::{Batch, ReplayBuffer};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// `[obs_dim act_dim iters]` from the command line, each defaulting to the given value.
pub fn dims_and_iters(obs_dim: usize, act_dim: usize, iters: usize) -> (usize, usize, usize) {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    (
        args.first().copied().unwrap_or(obs_dim),
        args.get(1).copied().unwrap_or(act_dim),
        args.get(2).copied().unwrap_or(iters),
    )
}

/// 10,000 transitions with uniform states, actions and rewards in `[-1, 1]`.
pub fn random_buffer(o: usize, a: usize, rng: &mut ChaCha8Rng) -> ReplayBuffer {
    let mut buf = ReplayBuffer::new(o, a, 10_000);
    for _ in 0..10_000 {
        let s: Vec<f32> = (0..o).map(|_| rng.random_range(-1.0..1.0)).collect();
        let u: Vec<f32> = (0..a).map(|_| rng.random_range(-1.0..1.0)).collect();
        buf.push(&s, &u, rng.random_range(-1.0..1.0), &s, false);
    }
    buf
}

/// Wall times of `update` on `iters` fresh batches of `batch` rows from `buf` (the draw of a
/// batch is not timed), in milliseconds.
pub fn time_updates(
    iters: usize,
    buf: &ReplayBuffer,
    batch: usize,
    rng: &mut ChaCha8Rng,
    mut update: impl FnMut(&Batch, &mut ChaCha8Rng),
) -> Vec<f64> {
    (0..iters)
        .map(|_| {
            let b = buf.sample(batch, rng);
            ms(|| update(&b, rng))
        })
        .collect()
}

/// Wall time of `f` in milliseconds.
pub fn ms(f: impl FnOnce()) -> f64 {
    let t = Instant::now();
    f();
    t.elapsed().as_secs_f64() * 1e3
}

/// Prints the median, p10 and p90 of `times` (milliseconds).
pub fn report(name: &str, mut times: Vec<f64>) {
    times.sort_by(f64::total_cmp);
    let n = times.len();
    println!(
        "{name}: median {:.2} ms, p10 {:.2}, p90 {:.2} over {n}",
        times[n / 2],
        times[n / 10],
        times[n * 9 / 10]
    );
}
