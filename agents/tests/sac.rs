//! SAC building blocks: the update, Polyak averaging, the tanh-Gaussian log-probability and
//! checkpoint round trips.

use burn::prelude::*;
use offdyn_agents::nets::{Mlp, tanh_gaussian_log_prob, tensor2};
use offdyn_agents::{ReplayBuffer, Sac, SacConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

fn tiny() -> SacConfig {
    SacConfig {
        hidden: vec![16, 16],
        batch_size: 8,
        buffer_capacity: 100,
        ..SacConfig::default()
    }
}

fn filled_buffer(o: usize, a: usize, n: usize, seed: u64) -> ReplayBuffer {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut b = ReplayBuffer::new(o, a, n);
    for i in 0..n {
        let s: Vec<f32> = (0..o).map(|_| rng.random_range(-1.0..1.0)).collect();
        let u: Vec<f32> = (0..a).map(|_| rng.random_range(-1.0..1.0)).collect();
        let s2: Vec<f32> = (0..o).map(|_| rng.random_range(-1.0..1.0)).collect();
        b.push(&s, &u, rng.random_range(-1.0..1.0), &s2, i % 7 == 0);
    }
    b
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn update_changes_actor_critic_and_moves_targets_by_tau() {
    let (o, a) = (5, 2);
    let mut sac = Sac::new(tiny(), o, a, 1).unwrap();
    let buf = filled_buffer(o, a, 64, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let actor0 = sac.actor.net.flat_params();
    let critic0 = sac.critic.q1.flat_params();
    let target0 = sac.target.q1.flat_params();
    assert_eq!(critic0, target0, "targets start as copies of the critics");
    let alpha0 = sac.alpha();
    let m = sac.update(&buf.sample(8, &mut rng), &mut rng);
    assert!(m.critic_loss.is_finite() && m.actor_loss.is_finite());
    let actor1 = sac.actor.net.flat_params();
    let critic1 = sac.critic.q1.flat_params();
    let target1 = sac.target.q1.flat_params();
    assert!(max_abs_diff(&actor0, &actor1) > 0.0, "actor did not change");
    assert!(
        max_abs_diff(&critic0, &critic1) > 0.0,
        "critic did not change"
    );
    // target1 = (1 - tau) target0 + tau critic1.
    let tau = sac.config.tau as f32;
    let expect: Vec<f32> = target0
        .iter()
        .zip(&critic1)
        .map(|(t, c)| (1.0 - tau) * t + tau * c)
        .collect();
    assert!(max_abs_diff(&target1, &expect) < 1e-6);
    assert!(max_abs_diff(&target1, &target0) > 0.0);
    assert_ne!(sac.alpha(), alpha0, "temperature did not move");
    assert_eq!(sac.updates(), 1);
}

#[test]
fn soft_update_is_polyak_average() {
    let device = Device::flex();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let online = Mlp::new(&[3, 4, 2], &mut rng, &device);
    let target = Mlp::new(&[3, 4, 2], &mut rng, &device);
    let (p_on, p_t) = (online.flat_params(), target.flat_params());
    let mixed = target.soft_update(&online, 0.25).flat_params();
    for ((m, o), t) in mixed.iter().zip(&p_on).zip(&p_t) {
        assert!((m - (0.75 * t + 0.25 * o)).abs() < 1e-7);
    }
    // tau = 1 copies the online network.
    let copy = Mlp::new(&[3, 4, 2], &mut rng, &device).soft_update(&online, 1.0);
    assert!(max_abs_diff(&copy.flat_params(), &p_on) < 1e-7);
}

#[test]
fn tanh_gaussian_log_prob_matches_hand_computation() {
    let device = Device::flex();
    let log_std = [[-0.5f64, 0.3], [0.0, -1.2]];
    let noise = [[0.7f64, -1.1], [0.0, 2.0]];
    let mean = [[0.2f64, -0.4], [1.5, 0.1]];
    let mut expect = [0.0f64; 2];
    let mut u = vec![];
    for i in 0..2 {
        for j in 0..2 {
            let ui = mean[i][j] + log_std[i][j].exp() * noise[i][j];
            u.push(ui as f32);
            let gauss = -0.5 * noise[i][j] * noise[i][j]
                - log_std[i][j]
                - 0.5 * (2.0 * std::f64::consts::PI).ln();
            expect[i] += gauss - (1.0 - ui.tanh().powi(2)).ln();
        }
    }
    let flat = |x: [[f64; 2]; 2]| x.iter().flatten().map(|&v| v as f32).collect::<Vec<_>>();
    let got = tanh_gaussian_log_prob(
        tensor2(u, 2, 2, &device),
        tensor2(flat(noise), 2, 2, &device),
        tensor2(flat(log_std), 2, 2, &device),
    );
    assert_eq!(got.dims(), [2, 1]);
    let got: Vec<f32> = got.into_data().iter::<f32>().collect();
    for i in 0..2 {
        assert!(
            (f64::from(got[i]) - expect[i]).abs() < 1e-4,
            "row {i}: {} vs {}",
            got[i],
            expect[i]
        );
    }
}

#[test]
fn checkpoint_round_trip_restores_weights_and_optimizer_state() {
    let (o, a) = (4, 3);
    let buf = filled_buffer(o, a, 64, 5);
    let mut sac = Sac::new(tiny(), o, a, 7).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..3 {
        sac.update(&buf.sample(8, &mut rng), &mut rng);
    }
    let dir = tempfile::tempdir().unwrap();
    sac.save(dir.path()).unwrap();
    let mut back = Sac::load(dir.path()).unwrap();
    assert_eq!(back.state(), sac.state());
    assert_eq!(back.actor.net.flat_params(), sac.actor.net.flat_params());
    assert_eq!(back.critic.q2.flat_params(), sac.critic.q2.flat_params());
    assert_eq!(back.target.q1.flat_params(), sac.target.q1.flat_params());
    // With Adam moments restored, the next update is the same in both.
    let batch = buf.sample(8, &mut rng);
    let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9));
    let m1 = sac.update(&batch, &mut r1);
    let m2 = back.update(&batch, &mut r2);
    assert_eq!(m1, m2);
    assert!(max_abs_diff(&back.actor.net.flat_params(), &sac.actor.net.flat_params()) < 1e-7);
    assert!(max_abs_diff(&back.critic.q1.flat_params(), &sac.critic.q1.flat_params()) < 1e-7);
}

#[test]
fn replay_buffer_round_trip_and_ring() {
    let mut b = filled_buffer(3, 2, 10, 1);
    b.push(&[1.0; 3], &[0.5; 2], 9.0, &[2.0; 3], true); // overwrites the oldest
    assert_eq!(b.len(), 10);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("replay.bin");
    b.save(&p).unwrap();
    assert_eq!(ReplayBuffer::load(&p, 3, 2).unwrap(), b);
    let err = ReplayBuffer::load(&p, 4, 2).unwrap_err().to_string();
    assert!(err.contains("replay.bin") && err.contains("obs 3"), "{err}");
}

#[test]
fn bad_config_is_rejected_with_field_name() {
    let c = SacConfig {
        gamma: 1.5,
        ..SacConfig::default()
    };
    let err = Sac::new(c, 3, 1, 0).unwrap_err().to_string();
    assert!(err.contains("gamma"), "{err}");
}
