//! The offline baselines on tiny data: CQL's penalty (hand values and its sign after updates),
//! BCQ's perturbation bound and action selection, DARA's reward correction against hand
//! values, and the offline training modes (resume, export, load).

use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;
use offdyn_agents::ReplayBuffer;
use offdyn_agents::bcq::{Bcq, BcqConfig};
use offdyn_agents::cql::{Cql, CqlConfig, conservative_penalty};
use offdyn_agents::dara::{
    DaraConfig, DomainClassifiers, corrected_reward, delta_r, delta_r_from_logits,
    train_classifiers,
};
use offdyn_agents::nets::{Mlp, tensor2};
use offdyn_agents::offline::{
    Algo, Mode, OfflineConfig, OfflineLog, OfflinePolicy, read_offline_log, train_offline,
};
use offdyn_data::{Dataset, Normalizer};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

const O: usize = 3;
const A: usize = 2;

/// The behaviour action of the tiny datasets: a smooth function of the state.
fn behaviour(s: &[f32]) -> [f32; A] {
    [0.6 * s[0].tanh(), -0.4 + 0.2 * s[1].tanh()]
}

/// `n` transitions; `sign` sets the dynamics `s' = 0.9 s + sign * 0.5 [a, a0]`.
fn dataset(n: usize, sign: f32, seed: u64) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut d = Dataset::new(O, A);
    for i in 0..n {
        let s: Vec<f32> = (0..O).map(|_| rng.random_range(-1.0..1.0)).collect();
        let a = behaviour(&s);
        let s2 = vec![
            0.9 * s[0] + sign * 0.5 * a[0],
            0.9 * s[1] + sign * 0.5 * a[1],
            0.9 * s[2] + sign * 0.5 * a[0],
        ];
        let r = s[0] + a[0];
        d.push(&s, &a, r, &s2, i % 31 == 30, false).unwrap();
    }
    d
}

fn buffer_of(d: &Dataset) -> ReplayBuffer {
    let mut b = ReplayBuffer::new(O, A, d.len());
    for i in 0..d.len() {
        b.push(
            d.obs(i),
            d.action(i),
            d.rewards[i],
            d.next_obs(i),
            d.terminals[i],
        );
    }
    b
}

fn tiny_cql() -> CqlConfig {
    CqlConfig {
        actor_hidden: vec![32, 32],
        critic_hidden: vec![32, 32],
        batch_size: 32,
        n_actions: 4,
        cql_alpha: 5.0,
        ..CqlConfig::default()
    }
}

fn tiny_bcq() -> BcqConfig {
    BcqConfig {
        actor_hidden: vec![16, 16],
        critic_hidden: vec![16, 16],
        vae_hidden: vec![16, 16],
        batch_size: 16,
        target_candidates: 4,
        act_candidates: 8,
        ..BcqConfig::default()
    }
}

#[test]
fn conservative_penalty_matches_hand_computation() {
    let dev = Device::flex();
    let q_ood = tensor2(vec![0.0, 3f32.ln(), 1.0, 1.0], 2, 2, &dev);
    let q_data = tensor2(vec![1.0, 0.0], 2, 1, &dev);
    // Row 1: ln(e^0 + e^ln3) - 1 = ln 4 - 1; row 2: ln(2e) - 0 = 1 + ln 2.
    let expect = ((4f64.ln() - 1.0) + (1.0 + 2f64.ln())) / 2.0;
    let got: f32 = conservative_penalty(q_ood.clone(), q_data.clone(), 1.0).into_scalar();
    assert!((f64::from(got) - expect).abs() < 1e-5, "{got} vs {expect}");
    // Temperature 2: 2 ln(e^0 + e^(ln3/2)) - 1 and 2 ln(2 e^0.5) - 0.
    let expect2 = ((2.0 * (1.0 + 3f64.sqrt()).ln() - 1.0) + 2.0 * (2.0 * 0.5f64.exp()).ln()) / 2.0;
    let got2: f32 = conservative_penalty(q_ood, q_data, 2.0).into_scalar();
    assert!(
        (f64::from(got2) - expect2).abs() < 1e-5,
        "{got2} vs {expect2}"
    );
}

/// `mean Q1(s, a_data) - mean Q1(s, a_uniform)` over fixed states and fixed uniform actions.
fn data_minus_ood_gap(cql: &Cql, d: &Dataset, uniform: &[f32]) -> f32 {
    let n = d.len();
    let qd = cql.q1_values(&d.observations, &d.actions);
    let qu = cql.q1_values(&d.observations, uniform);
    qd.iter().sum::<f32>() / n as f32 - qu.iter().sum::<f32>() / n as f32
}

#[test]
fn cql_penalty_raises_dataset_actions_over_ood_actions() {
    let d = dataset(64, 1.0, 1);
    let buf = buffer_of(&d);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let uniform: Vec<f32> = (0..d.len() * A)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut cql = Cql::new(tiny_cql(), O, A, 3).unwrap();
    let before = data_minus_ood_gap(&cql, &d, &uniform);
    let first = cql.update(&buf.sample(32, &mut rng), &mut rng);
    let mut last = first;
    for _ in 0..150 {
        last = cql.update(&buf.sample(32, &mut rng), &mut rng);
    }
    let after = data_minus_ood_gap(&cql, &d, &uniform);
    assert!(first.td_loss.is_finite() && last.critic_loss.is_finite());
    assert!(
        after > 0.0,
        "dataset actions must score above uniform actions: gap {after}"
    );
    assert!(
        after > before + 0.1,
        "gap did not grow: {before} -> {after}"
    );
    assert!(
        last.cql_penalty < first.cql_penalty,
        "penalty {} -> {}",
        first.cql_penalty,
        last.cql_penalty
    );
}

#[test]
fn cql_checkpoint_round_trip() {
    let d = dataset(32, 1.0, 2);
    let buf = buffer_of(&d);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut cql = Cql::new(tiny_cql(), O, A, 4).unwrap();
    for _ in 0..3 {
        cql.update(&buf.sample(32, &mut rng), &mut rng);
    }
    let dir = tempfile::tempdir().unwrap();
    cql.save(dir.path()).unwrap();
    let back = Cql::load(dir.path()).unwrap();
    assert_eq!(back.updates(), 3);
    assert_eq!(back.alpha(), cql.alpha());
    assert_eq!(
        back.q1_values(&d.observations, &d.actions),
        cql.q1_values(&d.observations, &d.actions)
    );
}

#[test]
fn bcq_perturbation_is_bounded_by_phi_max_action() {
    for (phi, max_action) in [(0.05, 1.0), (0.05, 2.0), (0.3, 1.0)] {
        let cfg = BcqConfig {
            phi,
            max_action,
            ..tiny_bcq()
        };
        let bcq = Bcq::new(cfg, O, A, 5).unwrap();
        let nets = bcq.acting_nets();
        let dev = Device::flex();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let n = 256;
        // Large states saturate the tanh, so the bound is reached, not just respected.
        let s: Vec<f32> = (0..n * O).map(|_| rng.random_range(-50.0..50.0)).collect();
        let lim = 0.9 * max_action as f32;
        let a: Vec<f32> = (0..n * A).map(|_| rng.random_range(-lim..lim)).collect();
        let out: Vec<f32> = nets
            .actor
            .forward(
                tensor2(s, n, O, &dev),
                tensor2(a.clone(), n, A, &dev),
                phi,
                max_action,
            )
            .into_data()
            .iter::<f32>()
            .collect();
        let bound = (phi * max_action) as f32 + 1e-6;
        let largest = out
            .iter()
            .zip(&a)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(
            largest <= bound,
            "perturbation {largest} exceeds phi * max_action = {bound}"
        );
        assert!(
            largest > 0.5 * bound,
            "perturbation {largest} never approaches the bound {bound}"
        );
        assert!(out.iter().all(|x| x.abs() <= max_action as f32));
    }
}

#[test]
fn bcq_updates_learn_the_behaviour_and_act_within_bounds() {
    let d = dataset(64, 1.0, 3);
    let buf = buffer_of(&d);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut bcq = Bcq::new(tiny_bcq(), O, A, 6).unwrap();
    let first = bcq.update(&buf.sample(16, &mut rng), &mut rng);
    let mut last = first;
    for _ in 0..200 {
        last = bcq.update(&buf.sample(16, &mut rng), &mut rng);
    }
    assert!(last.critic_loss.is_finite() && last.actor_loss.is_finite());
    assert!(
        last.vae_loss < first.vae_loss,
        "VAE loss {} -> {}",
        first.vae_loss,
        last.vae_loss
    );
    let nets = bcq.acting_nets();
    let dev = Device::flex();
    let cfg = bcq.config.clone();
    let act = |seed: u64, k: usize| {
        nets.act(
            &d.observations,
            O,
            &cfg,
            k,
            &mut ChaCha8Rng::seed_from_u64(seed),
            &dev,
        )
    };
    let a1 = act(11, 8);
    assert_eq!(a1.len(), d.len() * A);
    assert!(a1.iter().all(|x| x.is_finite() && x.abs() <= 1.0));
    assert_eq!(a1, act(11, 8), "same seed, same actions");
    // Acting moves towards the behaviour policy (VAE samples moved by at most phi).
    let l1 = |acts: &[f32]| {
        acts.chunks(A)
            .enumerate()
            .map(|(i, a)| {
                let b = behaviour(d.obs(i));
                (a[0] - b[0]).abs() + (a[1] - b[1]).abs()
            })
            .sum::<f32>()
            / d.len() as f32
    };
    let fresh = Bcq::new(tiny_bcq(), O, A, 6).unwrap().acting_nets();
    let untrained = fresh.act(
        &d.observations,
        O,
        &cfg,
        8,
        &mut ChaCha8Rng::seed_from_u64(11),
        &dev,
    );
    let (err, err0) = (l1(&a1), l1(&untrained));
    assert!(
        err < 0.7 * err0,
        "acting did not approach the behaviour: mean L1 {err0} -> {err}"
    );
}

#[test]
fn dara_delta_matches_hand_values() {
    // ln(0.8/0.2) - ln(0.5/0.5) = ln 4.
    assert!((delta_r(0.8, 0.5) - 4f64.ln()).abs() < 1e-12);
    // ln(0.3/0.7) - ln(0.6/0.4).
    assert!((delta_r(0.3, 0.6) - ((0.3f64 / 0.7).ln() - 1.5f64.ln())).abs() < 1e-12);
    assert!((delta_r(0.3, 0.6) - (-1.252_762_968_495_368)).abs() < 1e-9);
    // The logit form agrees: logit(p) = ln(p / (1 - p)).
    let logit = |p: f64| (p / (1.0 - p)).ln() as f32;
    let from_logits = delta_r_from_logits(logit(0.3), logit(0.6));
    assert!((f64::from(from_logits) - delta_r(0.3, 0.6)).abs() < 1e-5);
    // r' = r + 0.1 * clip(delta, -10, 10).
    assert!((corrected_reward(1.0, 4f32.ln(), 0.1, 10.0) - (1.0 + 0.1 * 4f32.ln())).abs() < 1e-6);
    assert!((corrected_reward(1.0, 25.0, 0.1, 10.0) - 2.0).abs() < 1e-6);
    assert!((corrected_reward(1.0, -25.0, 0.1, 10.0) - 0.0).abs() < 1e-6);
}

/// A one-layer "MLP" whose weights are zero and whose bias is `b`: it outputs `b` everywhere.
fn constant_logit(input: usize, b: f32, dev: &Device) -> Mlp {
    Mlp {
        layers: vec![Linear {
            weight: Param::from_tensor(Tensor::zeros([input, 1], dev)),
            bias: Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![b], [1]),
                dev,
            ))),
        }],
    }
}

#[test]
fn dara_correction_with_known_classifier_probabilities() {
    let dev = Device::flex();
    let src = dataset(20, 1.0, 4);
    let tgt = dataset(10, -1.0, 5);
    let obs_norm = Normalizer::fit(&src.observations, O).unwrap();
    let act_norm = Normalizer::fit(&src.actions, A).unwrap();
    let mut c = DomainClassifiers::new(O, A, &[4], obs_norm, act_norm, 0, &dev);
    let cfg = DaraConfig::default();
    // q_sas(target) = 0.8 everywhere, q_sa(target) = 0.5: delta_r = ln 4, r' = r + 0.1 ln 4.
    c.sas = constant_logit(2 * O + A, 4f32.ln(), &dev);
    c.sa = constant_logit(O + A, 0.0, &dev);
    let (r, stats) = c.correct_rewards(&src, &tgt, &cfg).unwrap();
    for (new, old) in r.iter().zip(&src.rewards) {
        assert!(
            (new - (old + 0.1 * 4f32.ln())).abs() < 1e-5,
            "{new} vs {old} + 0.1 ln 4"
        );
    }
    assert!((stats.delta_mean - 4f64.ln()).abs() < 1e-5);
    assert!((stats.p_sas_source - 0.8).abs() < 1e-5 && (stats.p_sas_target - 0.8).abs() < 1e-5);
    assert_eq!(stats.clipped_fraction, 0.0);
    // Logits 20 and -5: delta_r = 25, clipped to 10, so r' = r + 1.
    c.sas = constant_logit(2 * O + A, 20.0, &dev);
    c.sa = constant_logit(O + A, -5.0, &dev);
    let (r, stats) = c.correct_rewards(&src, &tgt, &cfg).unwrap();
    for (new, old) in r.iter().zip(&src.rewards) {
        assert!((new - (old + 1.0)).abs() < 1e-5);
    }
    assert_eq!(stats.clipped_fraction, 1.0);
}

#[test]
fn dara_classifiers_tell_the_domains_apart_with_the_right_sign() {
    let src = dataset(256, 1.0, 6);
    let tgt = dataset(256, -1.0, 7);
    let cfg = DaraConfig {
        hidden: vec![32, 32],
        batch_size: 64,
        steps: 300,
        lr: 3e-3,
        noise_std: 0.3,
        ..DaraConfig::default()
    };
    let (c, (l_sas, _)) = train_classifiers(&src, &tgt, &cfg, 1).unwrap();
    assert!(
        l_sas < 2f64.ln(),
        "sas classifier no better than chance: loss {l_sas}"
    );
    let mean = |d: &Dataset| {
        let v = c.delta_r(&d.observations, &d.actions, &d.next_observations);
        v.iter().sum::<f32>() / v.len() as f32
    };
    let (on_src, on_tgt) = (mean(&src), mean(&tgt));
    assert!(
        on_tgt > 0.0 && on_src < 0.0,
        "delta_r on target {on_tgt} (want > 0), source {on_src} (want < 0)"
    );
    // Saved and loaded classifiers score the same.
    let dir = tempfile::tempdir().unwrap();
    c.save(dir.path(), &cfg, (l_sas, 0.0)).unwrap();
    let (back, state) = DomainClassifiers::load(dir.path()).unwrap();
    assert_eq!(state.config, cfg);
    assert_eq!(
        back.delta_r(&src.observations, &src.actions, &src.next_observations),
        c.delta_r(&src.observations, &src.actions, &src.next_observations)
    );
}

fn tiny_offline(algo: Algo, mode: Mode) -> OfflineConfig {
    OfflineConfig {
        updates: 6,
        finetune_updates: 4,
        log_every: 2,
        checkpoint_every: 3,
        cql: CqlConfig {
            batch_size: 16,
            ..tiny_cql()
        },
        bcq: tiny_bcq(),
        dara: DaraConfig {
            hidden: vec![8],
            batch_size: 16,
            steps: 5,
            ..DaraConfig::default()
        },
        ..OfflineConfig::cpu(algo, mode, "hopper-tiny", 3)
    }
}

#[test]
fn finetune_run_resumes_to_the_same_policy() {
    let src = dataset(48, 1.0, 8);
    let tgt = dataset(24, -1.0, 9);
    let cfg = tiny_offline(Algo::Cql, Mode::Finetune);
    let whole = tempfile::tempdir().unwrap();
    let s = train_offline(whole.path(), &cfg, &src, &tgt, None).unwrap();
    assert!(s.complete);
    assert_eq!(s.updates, 10);

    let parts = tempfile::tempdir().unwrap();
    let first = train_offline(parts.path(), &cfg, &src, &tgt, Some(4)).unwrap();
    assert!(!first.complete);
    assert_eq!(first.updates, 4);
    let second = train_offline(parts.path(), &cfg, &src, &tgt, Some(4)).unwrap();
    assert_eq!((second.complete, second.updates), (false, 8));
    let rest = train_offline(parts.path(), &cfg, &src, &tgt, None).unwrap();
    assert!(rest.complete);
    assert_eq!((rest.updates, rest.updates_this_call), (10, 2));

    let a = OfflinePolicy::load(&whole.path().join("policy")).unwrap();
    let b = OfflinePolicy::load(&parts.path().join("policy")).unwrap();
    let act_a = a.act(&tgt.observations, None, 0).unwrap();
    assert_eq!(
        act_a,
        b.act(&tgt.observations, None, 0).unwrap(),
        "resumed run differs"
    );
    assert!(act_a.iter().all(|x| x.abs() <= 1.0));
    assert_eq!(a.manifest().updates, 10);
    // The pre-trained (source) policy is kept too.
    let pre = OfflinePolicy::load(&whole.path().join("policy-pretrain")).unwrap();
    assert_eq!(pre.manifest().updates, 6);

    let log_a = read_offline_log(&whole.path().join("log.jsonl")).unwrap();
    let log_b = read_offline_log(&parts.path().join("log.jsonl")).unwrap();
    let steps = |l: &[OfflineLog]| -> Vec<(String, u64)> {
        l.iter()
            .filter_map(|r| match r {
                OfflineLog::Update { phase, step, .. } => Some((phase.clone(), *step)),
                _ => None,
            })
            .collect()
    };
    assert_eq!(
        steps(&log_a),
        steps(&log_b),
        "log lines after the checkpoint must be cut on resume"
    );
    assert_eq!(steps(&log_a).len(), 3 + 2);

    // A different config in the same directory is refused, naming the file.
    let other = OfflineConfig {
        seed: 99,
        ..cfg.clone()
    };
    let err = train_offline(whole.path(), &other, &src, &tgt, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("config.json"), "{err}");
    // So are other datasets.
    let err = train_offline(whole.path(), &cfg, &tgt, &src, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("data.json"), "{err}");
}

#[test]
fn joint_bcq_with_dara_trains_exports_and_acts() {
    let src = dataset(48, 1.0, 10);
    let tgt = dataset(24, -1.0, 11);
    let cfg = tiny_offline(Algo::Bcq, Mode::Joint);
    let dir = tempfile::tempdir().unwrap();
    let s = train_offline(dir.path(), &cfg, &src, &tgt, None).unwrap();
    assert!(s.complete && s.updates == 6);
    assert!(dir.path().join("dara").join("dara.json").is_file());
    let log = read_offline_log(&dir.path().join("log.jsonl")).unwrap();
    assert!(
        matches!(log.first(), Some(OfflineLog::Dara { fit_s: Some(_), .. })),
        "{log:?}"
    );
    assert!(
        log.iter()
            .any(|r| matches!(r, OfflineLog::PhaseDone { phase, .. } if phase == "joint"))
    );
    let p = OfflinePolicy::load(&dir.path().join("policy")).unwrap();
    assert_eq!((p.obs_dim(), p.act_dim()), (O, A));
    let a = p.act(&tgt.observations, Some(4), 1).unwrap();
    assert_eq!(a.len(), tgt.len() * A);
    assert!(a.iter().all(|x| x.is_finite() && x.abs() <= 1.0));
    // Bad requests are errors, not panics.
    assert!(p.act(&[0.0; O + 1], None, 0).is_err());
    assert!(p.act(&[f32::NAN; O], None, 0).is_err());
    assert!(p.act(&[0.0; O], Some(0), 0).is_err());
}

#[test]
fn bad_configs_and_policies_are_rejected_with_names() {
    let mut cfg = tiny_offline(Algo::Cql, Mode::Source);
    cfg.cql.cql_alpha = -1.0;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("cql.cql_alpha"), "{err}");
    let mut cfg = tiny_offline(Algo::Bcq, Mode::Joint);
    cfg.target_fraction = 1.5;
    assert!(
        cfg.validate()
            .unwrap_err()
            .to_string()
            .contains("target_fraction")
    );
    let json = r#"{"algo":"cql","mode":"source","env":"x","seed":0,"updates":1,"finetune_updates":0,
        "target_fraction":0.5,"normalize_obs":true,"log_every":1,"checkpoint_every":1,"typo":1}"#;
    assert!(
        serde_json::from_str::<OfflineConfig>(json).is_err(),
        "unknown fields are refused"
    );

    // A policy whose manifest disagrees with its weights does not load.
    let src = dataset(32, 1.0, 12);
    let cfg = tiny_offline(Algo::Cql, Mode::Source);
    let dir = tempfile::tempdir().unwrap();
    train_offline(dir.path(), &cfg, &src, &Dataset::new(O, A), None).unwrap();
    let mp = dir.path().join("policy").join("policy.json");
    let text = std::fs::read_to_string(&mp).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["obs_dim"] = serde_json::json!(O + 1);
    v["obs_norm"] = serde_json::Value::Null;
    std::fs::write(&mp, serde_json::to_string(&v).unwrap()).unwrap();
    let err = OfflinePolicy::load(&dir.path().join("policy"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("actor.bpk"), "{err}");
}

#[test]
fn target_mode_ignores_the_empty_source() {
    let tgt = dataset(32, -1.0, 13);
    let cfg = tiny_offline(Algo::Bcq, Mode::Target);
    let dir = tempfile::tempdir().unwrap();
    let s = train_offline(dir.path(), &cfg, &Dataset::new(O, A), &tgt, None).unwrap();
    assert!(s.complete && s.updates == 6);
}

#[test]
fn bc_learns_the_behaviour_and_resumes_to_the_same_policy() {
    let src = dataset(64, 1.0, 20);
    let tgt = dataset(64, -1.0, 21);
    let mut cfg = tiny_offline(Algo::Bc, Mode::Target);
    cfg.updates = 300;
    cfg.checkpoint_every = 100;
    cfg.log_every = 50;
    cfg.bc.hidden = vec![32, 32];
    cfg.bc.batch_size = 32;
    let whole = tempfile::tempdir().unwrap();
    let s = train_offline(whole.path(), &cfg, &Dataset::new(O, A), &tgt, None).unwrap();
    assert!(s.complete && s.updates == 300);
    // The loss falls well below that of predicting the mean action.
    let log = read_offline_log(&whole.path().join("log.jsonl")).unwrap();
    let losses: Vec<f64> = log
        .iter()
        .filter_map(|r| match r {
            OfflineLog::Update { metrics, .. } => metrics.get("loss").and_then(|v| v.as_f64()),
            _ => None,
        })
        .collect();
    assert_eq!(losses.len(), 6);
    let policy = OfflinePolicy::load(&whole.path().join("policy")).unwrap();
    let acts = policy.act(&tgt.observations, None, 0).unwrap();
    let mse: f64 = acts
        .iter()
        .zip(&tgt.actions)
        .map(|(p, a)| f64::from(p - a).powi(2))
        .sum::<f64>()
        / acts.len() as f64;
    let mean_a: Vec<f64> = (0..A)
        .map(|k| {
            tgt.actions
                .iter()
                .skip(k)
                .step_by(A)
                .map(|&v| f64::from(v))
                .sum::<f64>()
                / tgt.len() as f64
        })
        .collect();
    let var: f64 = tgt
        .actions
        .iter()
        .enumerate()
        .map(|(i, &v)| (f64::from(v) - mean_a[i % A]).powi(2))
        .sum::<f64>()
        / tgt.actions.len() as f64;
    assert!(
        mse < 0.2 * var,
        "BC mse {mse} against action variance {var}"
    );
    assert!(losses.last().unwrap() < &losses[0], "{losses:?}");
    // Deterministic: the seed argument changes nothing.
    assert_eq!(acts, policy.act(&tgt.observations, None, 7).unwrap());

    // Interrupted twice, then finished: the same weights as the uninterrupted run.
    let parts = tempfile::tempdir().unwrap();
    let first = train_offline(parts.path(), &cfg, &Dataset::new(O, A), &tgt, Some(120)).unwrap();
    assert!(!first.complete);
    let rest = train_offline(parts.path(), &cfg, &Dataset::new(O, A), &tgt, None).unwrap();
    assert!(rest.complete && rest.updates == 300);
    let resumed = OfflinePolicy::load(&parts.path().join("policy")).unwrap();
    assert_eq!(acts, resumed.act(&tgt.observations, None, 0).unwrap());

    // Union mode trains on both datasets with mixed batches and no DARA classifiers.
    let union = tiny_offline(Algo::Bc, Mode::Union);
    let dir = tempfile::tempdir().unwrap();
    let s = train_offline(dir.path(), &union, &src, &tgt, None).unwrap();
    assert!(s.complete && s.updates == 6);
    assert!(!dir.path().join("dara").exists());
    let log = read_offline_log(&dir.path().join("log.jsonl")).unwrap();
    assert!(
        log.iter()
            .any(|r| matches!(r, OfflineLog::PhaseDone { phase, .. } if phase == "union"))
    );
    // A bad BC config is refused with the field's name.
    let mut bad = tiny_offline(Algo::Bc, Mode::Target);
    bad.bc.lr = 0.0;
    let err = train_offline(dir.path(), &bad, &src, &tgt, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("bc.lr"), "{err}");
}
