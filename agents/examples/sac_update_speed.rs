//! Measures the wall time of one SAC update (batch 256, 2x256 MLPs) on the flex backend.
//!
//! `cargo run --release -p offdyn-agents --example sac_update_speed -- [obs_dim act_dim iters]`

use std::time::Instant;

use offdyn_agents::{ReplayBuffer, Sac, SacConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let (o, a, iters) = (
        args.first().copied().unwrap_or(17),
        args.get(1).copied().unwrap_or(6),
        args.get(2).copied().unwrap_or(200),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut buf = ReplayBuffer::new(o, a, 10_000);
    for _ in 0..10_000 {
        let s: Vec<f32> = (0..o).map(|_| rng.random_range(-1.0..1.0)).collect();
        let u: Vec<f32> = (0..a).map(|_| rng.random_range(-1.0..1.0)).collect();
        buf.push(&s, &u, rng.random_range(-1.0..1.0), &s, false);
    }
    let mut sac = Sac::new(SacConfig::default(), o, a, 0).expect("valid config");
    let mut times = Vec::new();
    for _ in 0..iters {
        let b = buf.sample(256, &mut rng);
        let t = Instant::now();
        sac.update(&b, &mut rng);
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "SAC update obs {o} act {a} b=256: median {:.2} ms, p10 {:.2}, p90 {:.2} over {iters}",
        times[iters / 2],
        times[iters / 10],
        times[iters * 9 / 10]
    );
}
