//! Helpers shared by the integration tests: small generated datasets and quiet run options.
#![allow(dead_code)] // each test crate uses its own subset

use offdyn_data::Dataset;
use offdyn_models::train::RunOptions;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Observation dimension of the generated datasets.
pub const OBS: usize = 3;
/// Action dimension of the generated datasets.
pub const ACT: usize = 2;

/// Linear toy dynamics `s' = s + gain * B a`, reward `s'_0`, `metadata.env = env`: source and
/// target differ in `gain`.
pub fn dataset(n_episodes: usize, len: usize, gain: f32, seed: u64, env: &str) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut d = Dataset {
        obs_dim: OBS,
        act_dim: ACT,
        metadata: serde_json::json!({ "env": env }),
        ..Dataset::default()
    };
    for _ in 0..n_episodes {
        let mut s: Vec<f32> = (0..OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
        for t in 0..len {
            let a: Vec<f32> = (0..ACT).map(|_| rng.random_range(-1.0..1.0)).collect();
            let s2: Vec<f32> = vec![
                s[0] + gain * a[0],
                s[1] + gain * a[1],
                s[2] + gain * (a[0] - a[1]),
            ];
            d.observations.extend_from_slice(&s);
            d.actions.extend_from_slice(&a);
            d.next_observations.extend_from_slice(&s2);
            d.rewards.push(s2[0]);
            d.terminals.push(false);
            d.timeouts.push(t + 1 == len);
            s = s2;
        }
    }
    d
}

/// Run options without progress bars, stopping after `step_budget` updates when given.
pub fn opts(step_budget: Option<usize>) -> RunOptions {
    RunOptions {
        quiet: true,
        step_budget,
        ..RunOptions::default()
    }
}
