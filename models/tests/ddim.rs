//! DDIM against hand-computed coefficients and against DDPM (eta = 1 is the same process).

use burn::tensor::Device;
use offdyn_models::Preset;
use offdyn_models::diffusion::{Denoiser, Dims, SampleSpec, Sampler, Schedule, sample};
use offdyn_models::unet::N_CONTEXTS;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn ddim_one_step_by_hand() {
    // A two-entry schedule written out: abar = 0.9 then 0.5.
    let sched = Schedule {
        steps: vec![0, 1],
        alphas_cumprod: vec![0.9, 0.5],
        alphas_cumprod_prev: vec![1.0, 0.9],
    };
    // eta = 0: b = sqrt(1 - 0.9) / sqrt(1 - 0.5) = sqrt(0.2), a = sqrt(0.9) - b sqrt(0.5).
    let (a, b, s) = sched.ddim(1, 0.0);
    assert!((b - 0.447_213_6).abs() < 1e-6, "{b}");
    assert!((a - 0.632_455_5).abs() < 1e-6, "{a}");
    assert_eq!(s, 0.0);
    // eta = 1: sigma^2 = (0.1 / 0.5)(1 - 0.5 / 0.9) = 0.0888..., b = sqrt(0.1 - sigma^2) /
    // sqrt(0.5) = 0.1490712, a = sqrt(0.9) - b sqrt(0.5) = 0.8432740.
    let (a, b, s) = sched.ddim(1, 1.0);
    assert!((s * s - 0.088_888_9).abs() < 1e-6, "{s}");
    assert!((b - 0.149_071_2).abs() < 1e-6, "{b}");
    assert!((a - 0.843_274_0).abs() < 1e-6, "{a}");
    // The last step returns the x0 prediction.
    assert_eq!(sched.ddim(0, 0.0), (1.0, 0.0, 0.0));
}

#[test]
fn ddim_eta1_has_the_ddpm_posterior_and_eta0_follows_the_ode() {
    for (k, visit) in [(20, 20), (20, 5), (10, 3), (5, 1)] {
        let sched = Schedule::respaced(k, visit);
        for i in 0..sched.steps.len() {
            let (c0, ct, logvar) = sched.posterior(i);
            let (a, b, s) = sched.ddim(i, 1.0);
            assert!(
                (a - c0).abs() < 1e-9 && (b - ct).abs() < 1e-9,
                "K{k} v{visit} i{i}"
            );
            if i > 0 {
                assert!((s * s - logvar.exp()).abs() < 1e-9, "K{k} v{visit} i{i}");
            }
            // eta = 0 maps x_k = sqrt(abar) x0 + sqrt(1 - abar) eps to the same (x0, eps) one
            // entry earlier.
            let (x0, eps) = (0.7, -1.3);
            let (ac, acp) = (sched.alphas_cumprod[i], sched.alphas_cumprod_prev[i]);
            let xk = ac.sqrt() * x0 + (1.0 - ac).sqrt() * eps;
            let (a, b, s) = sched.ddim(i, 0.0);
            let want = acp.sqrt() * x0 + (1.0 - acp).sqrt() * eps;
            assert!((a * x0 + b * xk - want).abs() < 1e-9 && s == 0.0);
        }
    }
}

fn run(sampler: Sampler, steps: usize, noise_scale: f32) -> Vec<f32> {
    let device = Device::flex();
    device.seed(11);
    let (env, obs, act) = ("hopper", 3, 2);
    let preset = Preset::Tiny;
    let h = preset.horizon(env);
    let unet = preset.unet(env, obs + act).init(&device);
    let mut cfg = preset.diffusion();
    cfg.noise_scale = noise_scale;
    let rows = 2;
    let state0 = vec![0.3f32, -0.2, 0.1, 0.0, 0.5, -0.4];
    let context = vec![[1.0f32, 0.5, 0.0]; rows];
    let spec = SampleSpec {
        state0: &state0,
        context: &context,
        keep: [1.0; N_CONTEXTS],
        guidance: 0.9,
        steps,
        sampler,
    };
    let mut rngs: Vec<ChaCha8Rng> = (0..rows as u64).map(ChaCha8Rng::seed_from_u64).collect();
    let den = Denoiser {
        model: &unet,
        cfg: &cfg,
        dims: Dims {
            act_dim: act,
            obs_dim: obs,
            horizon: h,
        },
        device: &device,
    };
    sample(&den, &spec, &mut rngs).expect("sample")
}

#[test]
fn ddim_sampler_eta1_equals_ddpm_and_eta0_draws_no_noise() {
    for steps in [5, 2] {
        let ddpm = run(Sampler::ddpm(), steps, 1.0);
        let ddim1 = run(Sampler::ddim(1.0), steps, 1.0);
        let d = ddpm
            .iter()
            .zip(&ddim1)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(d < 1e-4, "steps {steps}: DDIM(eta=1) vs DDPM differ by {d}");
        // eta = 0: nothing after the initial noise is random.
        assert_eq!(
            run(Sampler::ddim(0.0), steps, 1.0),
            run(Sampler::ddim(0.0), steps, 0.0)
        );
        assert_ne!(run(Sampler::ddim(0.0), steps, 1.0), ddpm);
    }
}

#[test]
fn ddim_eta_out_of_range_is_refused() {
    assert!(Sampler::ddim(1.5).validate().is_err());
    assert!(Sampler::ddim(f32::NAN).validate().is_err());
    assert!(Sampler::ddim(0.0).validate().is_ok());
}
