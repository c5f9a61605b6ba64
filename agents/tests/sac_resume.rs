//! A SAC learner restored from its checkpoint is the learner that was checkpointed: the same
//! weights, targets, optimizer moments and temperature, so every later update is the same bit
//! for bit. (A resumed training run starts a fresh episode, so it is this equality, not an
//! equal return curve, that resume promises; see `offdyn_agents::train`.)

use offdyn_agents::{Batch, Sac, SacConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

const OBS: usize = 5;
const ACT: usize = 2;

fn batch(rng: &mut ChaCha8Rng, len: usize) -> Batch {
    let mut v = |n: usize| {
        (0..n)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect::<Vec<_>>()
    };
    Batch {
        len,
        obs: v(len * OBS),
        act: v(len * ACT),
        rew: v(len),
        next_obs: v(len * OBS),
        done: (0..len).map(|i| (i % 7 == 0) as u8 as f32).collect(),
    }
}

fn config() -> SacConfig {
    SacConfig {
        hidden: vec![16, 16],
        batch_size: 32,
        ..SacConfig::default()
    }
}

#[test]
fn a_restored_sac_learner_updates_exactly_like_the_checkpointed_one() {
    let mut data = ChaCha8Rng::seed_from_u64(1);
    let batches: Vec<Batch> = (0..12).map(|_| batch(&mut data, 32)).collect();
    let mut sac = Sac::new(config(), OBS, ACT, 7).unwrap();
    let mut noise = ChaCha8Rng::seed_from_u64(2);
    // Some updates first, so the Adam moments, the targets and the temperature have moved.
    for b in &batches[..6] {
        sac.update(b, &mut noise);
    }
    let dir = tempfile::tempdir().unwrap();
    sac.save(dir.path()).unwrap();
    let mut restored = Sac::load(dir.path()).unwrap();
    assert_eq!(restored.state(), sac.state());
    assert_eq!(
        restored.acting_actor().net.flat_params(),
        sac.acting_actor().net.flat_params()
    );
    // The same later updates from the same noise: the same losses, temperature and weights.
    let mut noise_b = noise.clone();
    for (i, b) in batches[6..].iter().enumerate() {
        let a = sac.update(b, &mut noise);
        let r = restored.update(b, &mut noise_b);
        assert_eq!(a, r, "update {i} after the restore");
    }
    assert_eq!(restored.state(), sac.state());
    assert_eq!(
        restored.acting_actor().net.flat_params(),
        sac.acting_actor().net.flat_params()
    );
}
