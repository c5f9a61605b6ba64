//! Sanity experiment of the method on generated data with a dynamics shift: linear toy
//! dynamics `s' = s + g * B a + noise` with gain `g = 0.3` in the source and `0.1` in the target.
//! Runs Algorithm 1 and prints the run's `summary.json`: classifier accuracy and AUC, inverse
//! model error on target vs source, and the mean dynamics score (Eq. 4) of plans sampled under
//! `[1, 1, 0]` vs `[1, -1, 0]`.
//!
//! Run: `cargo run --release -p offdyn-models --example sanity -- <run_dir> [tiny|cpu] [denoiser_steps]`.

use std::path::PathBuf;

use offdyn_data::Dataset;
use offdyn_models::Preset;
use offdyn_models::train::{RunOptions, TrainConfig, run_algorithm1_on};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const OBS: usize = 4;
const ACT: usize = 2;

fn dataset(n_episodes: usize, len: usize, gain: f32, seed: u64) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut d = Dataset {
        obs_dim: OBS,
        act_dim: ACT,
        metadata: serde_json::json!({ "env": "hopper-toy", "gain": gain }),
        ..Dataset::default()
    };
    for _ in 0..n_episodes {
        let mut s: Vec<f32> = (0..OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
        for t in 0..len {
            // A smooth behaviour policy with noise.
            let a: Vec<f32> = vec![
                (-0.5 * s[0] + rng.random_range(-0.5..0.5f32)).clamp(-1.0, 1.0),
                (-0.5 * s[1] + rng.random_range(-0.5..0.5f32)).clamp(-1.0, 1.0),
            ];
            let n = |rng: &mut ChaCha8Rng| rng.random_range(-0.01..0.01f32);
            let s2 = vec![
                s[0] + gain * a[0] + n(&mut rng),
                s[1] + gain * a[1] + n(&mut rng),
                0.9 * s[2] + gain * (a[0] - a[1]) + n(&mut rng),
                0.9 * s[3] + 0.1 * s[0] + n(&mut rng),
            ];
            d.observations.extend_from_slice(&s);
            d.actions.extend_from_slice(&a);
            d.next_observations.extend_from_slice(&s2);
            d.rewards.push(1.0 - s2[0].abs());
            d.terminals.push(false);
            d.timeouts.push(t + 1 == len);
            s = s2;
        }
    }
    d
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let run_dir = PathBuf::from(args.get(1).map(String::as_str).unwrap_or("runs/sanity"));
    let preset: Preset = args.get(2).map(String::as_str).unwrap_or("tiny").parse()?;
    let mut cfg = TrainConfig::new(
        "hopper-toy",
        PathBuf::from("<generated source, gain 0.3>"),
        PathBuf::from("<generated target, gain 0.1>"),
        run_dir.clone(),
        preset,
    );
    cfg.classifier.steps = 2_000;
    cfg.inverse.steps = 2_000;
    cfg.denoiser.steps = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1_500);
    cfg.denoiser.ema_start = cfg.denoiser.steps / 10;
    cfg.log_every = 50;
    cfg.checkpoint_every = 500;
    let source = dataset(50, 50, 0.3, 1);
    let target = dataset(10, 50, 0.1, 2);
    let info = serde_json::json!({"source": "generated gain 0.3, 50x50", "target": "generated gain 0.1, 10x50"});
    let bundle = run_algorithm1_on(&cfg, source, target, info, RunOptions::default())?;
    let summary = std::fs::read_to_string(run_dir.join("summary.json"))?;
    println!("bundle: {}", bundle.display());
    println!("{summary}");
    Ok(())
}
