//! Measures the wall time of one SAC update (batch 256, 2x256 MLPs) on the flex backend.
//!
//! `cargo run --release -p offdyn-agents --example sac_update_speed -- [obs_dim act_dim iters]`

mod common;

use offdyn_agents::{Sac, SacConfig};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

fn main() {
    let (o, a, iters) = common::dims_and_iters(17, 6, 200);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let buf = common::random_buffer(o, a, &mut rng);
    let mut sac = Sac::new(SacConfig::default(), o, a, 0).expect("valid config");
    let times = common::time_updates(iters, &buf, 256, &mut rng, |b, rng| {
        sac.update(b, rng);
    });
    common::report(&format!("SAC update obs {o} act {a} b=256"), times);
}
