//! Measures the wall time of one CQL update (paper sizes: batch 256, 3x256 nets, 10 sampled
//! actions), one BCQ update (batch 100, VAE 750-750, actor and critics 400-300) and one BCQ
//! action selection (100 candidates) on the flex backend.
//!
//! `cargo run --release -p offdyn-agents --example offline_update_speed -- [obs_dim act_dim iters]`

use std::time::Instant;

use burn::prelude::*;
use offdyn_agents::ReplayBuffer;
use offdyn_agents::bcq::{Bcq, BcqConfig};
use offdyn_agents::cql::{Cql, CqlConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

fn report(name: &str, mut times: Vec<f64>) {
    times.sort_by(f64::total_cmp);
    let n = times.len();
    println!(
        "{name}: median {:.2} ms, p10 {:.2}, p90 {:.2} over {n}",
        times[n / 2],
        times[n / 10],
        times[n * 9 / 10]
    );
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let (o, a, iters) = (
        args.first().copied().unwrap_or(11),
        args.get(1).copied().unwrap_or(3),
        args.get(2).copied().unwrap_or(30),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut buf = ReplayBuffer::new(o, a, 10_000);
    for _ in 0..10_000 {
        let s: Vec<f32> = (0..o).map(|_| rng.random_range(-1.0..1.0)).collect();
        let u: Vec<f32> = (0..a).map(|_| rng.random_range(-1.0..1.0)).collect();
        buf.push(&s, &u, rng.random_range(-1.0..1.0), &s, false);
    }
    let time = |f: &mut dyn FnMut()| {
        let t = Instant::now();
        f();
        t.elapsed().as_secs_f64() * 1e3
    };

    let mut cql = Cql::new(CqlConfig::default(), o, a, 0).expect("valid config");
    let mut times = Vec::new();
    for _ in 0..iters {
        let b = buf.sample(256, &mut rng);
        times.push(time(&mut || {
            cql.update(&b, &mut rng);
        }));
    }
    report(
        &format!("CQL update obs {o} act {a} b=256 3x256 n_actions=10"),
        times,
    );

    let mut bcq = Bcq::new(BcqConfig::default(), o, a, 0).expect("valid config");
    let mut times = Vec::new();
    for _ in 0..iters {
        let b = buf.sample(100, &mut rng);
        times.push(time(&mut || {
            bcq.update(&b, &mut rng);
        }));
    }
    report(&format!("BCQ update obs {o} act {a} b=100"), times);

    let nets = bcq.acting_nets();
    let dev = Device::flex();
    let state: Vec<f32> = (0..o).map(|_| rng.random_range(-1.0..1.0)).collect();
    let cfg = bcq.config.clone();
    let mut times = Vec::new();
    for _ in 0..iters {
        times.push(time(&mut || {
            nets.act(&state, o, &cfg, 100, &mut rng, &dev);
        }));
    }
    report("BCQ act, 1 state, 100 candidates", times);
}
