//! Measures the wall time of one CQL update (paper sizes: batch 256, 3x256 nets, 10 sampled
//! actions), one BCQ update (batch 100, VAE 750-750, actor and critics 400-300) and one BCQ
//! action selection (100 candidates) on the flex backend.
//!
//! `cargo run --release -p offdyn-agents --example offline_update_speed -- [obs_dim act_dim iters]`

mod common;

use burn::prelude::*;
use offdyn_agents::bcq::{Bcq, BcqConfig};
use offdyn_agents::cql::{Cql, CqlConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use common::{ms, report, time_updates};

fn main() {
    let (o, a, iters) = common::dims_and_iters(11, 3, 30);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let buf = common::random_buffer(o, a, &mut rng);

    let mut cql = Cql::new(CqlConfig::default(), o, a, 0).expect("valid config");
    let times = time_updates(iters, &buf, 256, &mut rng, |b, rng| {
        cql.update(b, rng);
    });
    report(
        &format!("CQL update obs {o} act {a} b=256 3x256 n_actions=10"),
        times,
    );

    let mut bcq = Bcq::new(BcqConfig::default(), o, a, 0).expect("valid config");
    let times = time_updates(iters, &buf, 100, &mut rng, |b, rng| {
        bcq.update(b, rng);
    });
    report(&format!("BCQ update obs {o} act {a} b=100"), times);

    let nets = bcq.acting_nets();
    let dev = Device::flex();
    let state: Vec<f32> = (0..o).map(|_| rng.random_range(-1.0..1.0)).collect();
    let cfg = bcq.config.clone();
    let times = (0..iters)
        .map(|_| {
            ms(|| {
                nets.act(&state, o, &cfg, 100, &mut rng, &dev);
            })
        })
        .collect();
    report("BCQ act, 1 state, 100 candidates", times);
}
