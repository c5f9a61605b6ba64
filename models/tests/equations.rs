//! Each equation against hand-computed values.

use burn::tensor::{Device, Tensor, TensorData};
use offdyn_models::context::{
    ContextSet, ContextStats, dynamics_log_ratio, dynamics_rank_knots, dynamics_score,
    inverse_context, minmax, ranked_dynamics_score,
};
use offdyn_models::diffusion::{Schedule, cfg_combine, cosine_betas, inpaint, loss_weights};
use offdyn_models::nn::{mish, to_vec};
use offdyn_models::train::auc;

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn eq4_dynamics_score_on_known_classifier_outputs() {
    let eps = 1e-3f32;
    // P_target = 0.9 and 0.5 over H = 2: ln(0.901/0.101) and ln(0.501/0.501) = 0.
    let l1 = (0.901f32 / 0.101).ln();
    assert!(close(dynamics_log_ratio(0.9, eps), l1, 1e-5));
    assert!(close(dynamics_log_ratio(0.5, eps), 0.0, 1e-7));
    let kappa = 2.0;
    let expected = (l1 + 0.0) / (kappa * 2.0);
    assert!(close(
        dynamics_score(&[0.9, 0.5], eps, kappa),
        expected,
        1e-5
    ));
    // Symmetric: swapping source and target flips the sign.
    assert!(close(
        dynamics_score(&[0.1, 0.5], eps, kappa),
        -expected,
        1e-5
    ));
    // Clamped into [-1, 1] when kappa is too small for the window.
    assert_eq!(dynamics_score(&[1.0, 1.0], eps, 1.0), 1.0);
    assert_eq!(dynamics_score(&[0.0], eps, 1.0), -1.0);
    // kappa = |window mean| maps that window to exactly +-1.
    let m = (l1 + dynamics_log_ratio(0.7, eps)) / 2.0;
    assert!(close(dynamics_score(&[0.9, 0.7], eps, m), 1.0, 1e-6));
    assert_eq!(dynamics_score(&[], eps, 1.0), 0.0);
}

/// The rank form of the dynamics score: the balanced mixture's quantiles, interpolated.
#[test]
fn ranked_dynamics_score_by_hand() {
    // Source windows' mean logits -3..-1 (weight 1/12 each), target 1..3 (1/6 each: a set
    // half the size still gets half the weight): knots at the mixture's 0, 1/4, ..., 1.
    let source = [-3.0, -2.0, -1.0, -2.5, -1.5, -3.0];
    let target = [1.0, 2.0, 3.0];
    let knots = dynamics_rank_knots(&source, &target, 5);
    assert_eq!(knots, vec![-3.0, -2.5, -1.0, 2.0, 3.0], "{knots:?}");
    // A value on a knot reads its quantile; between knots, linear (the window's mean logit).
    assert_eq!(ranked_dynamics_score(&[2.0], &knots), 2.0 * 0.75 - 1.0);
    assert!(close(
        ranked_dynamics_score(&[-1.0, 2.0], &knots),
        0.25,
        1e-6
    ));
    assert!(close(
        ranked_dynamics_score(&[1.0], &knots),
        2.0 * (2.0 + 2.0 / 3.0) / 4.0 - 1.0,
        1e-6
    ));
    // Outside the knots: -1 and 1; an empty window 0.
    assert_eq!(ranked_dynamics_score(&[-50.0], &knots), -1.0);
    assert_eq!(ranked_dynamics_score(&[50.0], &knots), 1.0);
    assert_eq!(ranked_dynamics_score(&[], &knots), 0.0);
    // Tied knots (a saturated region) read the middle of the tie.
    assert_eq!(
        ranked_dynamics_score(&[2.0], &[0.0, 2.0, 2.0, 2.0, 4.0]),
        0.0
    );
    // However confident the classifier, the order of windows is kept: Eq. 4 caps a logit at
    // about ln(1 / eps), the rank form does not.
    let sure = dynamics_rank_knots(&[-40.0, -30.0], &[30.0, 40.0], 5);
    assert!(ranked_dynamics_score(&[35.0], &sure) < ranked_dynamics_score(&[39.0], &sure));
    assert!(ranked_dynamics_score(&[35.0], &sure) > 0.0);
    // The stats dispatch: with knots, the rank form; without, Eq. 4 on sigmoid(logit).
    let mut stats = ContextStats::identity(2);
    let z = [2.0f32, -0.5];
    let p: Vec<f32> = z.iter().map(|&v| 1.0 / (1.0 + (-v).exp())).collect();
    assert!(close(
        stats.window_dynamics_score(&z),
        dynamics_score(&p, stats.eps, stats.kappa),
        1e-6
    ));
    stats.dynamics_ranks = Some(knots.clone());
    assert_eq!(
        stats.window_dynamics_score(&z),
        ranked_dynamics_score(&z, &knots)
    );
    stats.validate(2).expect("valid knots");
    stats.dynamics_ranks = Some(vec![1.0, 0.0]);
    assert!(
        stats.validate(2).is_err(),
        "decreasing knots must be refused"
    );
}

#[test]
fn eq5_inverse_context_by_hand() {
    // act_dim 2, H 2: errors (3, 4) -> norm 5, and (0, 0) -> 0.
    let pred = [3.0, 4.0, 1.0, 1.0];
    let act = [0.0, 0.0, 1.0, 1.0];
    let expected = ((1.0f32 + 5.0).ln() + (1.0f32).ln()) / 2.0;
    assert!(close(inverse_context(&pred, &act, 2), expected, 1e-6));
    assert_eq!(inverse_context(&act, &act, 2), 0.0);
}

#[test]
fn minmax_normalization() {
    assert_eq!(minmax(0.5, 0.0, 2.0), 0.25);
    assert_eq!(minmax(-1.0, 0.0, 2.0), 0.0);
    assert_eq!(minmax(9.0, 0.0, 2.0), 1.0);
    assert_eq!(minmax(3.0, 1.0, 1.0), 0.5);
}

#[test]
fn cosine_schedule_values() {
    // K = 2, s = 0.008: f(t) = cos^2(((t/2) + s)/(1+s) * pi/2).
    let s = 0.008f64;
    let f = |t: f64| {
        (((t / 2.0) + s) / (1.0 + s) * std::f64::consts::FRAC_PI_2)
            .cos()
            .powi(2)
    };
    let b1 = 1.0 - f(1.0) / f(0.0);
    let betas = cosine_betas(2);
    assert!((betas[0] - b1).abs() < 1e-12, "{betas:?}");
    // The last beta is 1 - f(2)/f(1) > 0.999 before clipping, so it is clipped.
    assert!(1.0 - f(2.0) / f(1.0) > 0.999);
    assert_eq!(betas[1], 0.999);
    // Known value for K = 20: beta_1 = 1 - f(1)/f(0).
    let f20 = |t: f64| {
        (((t / 20.0) + s) / (1.0 + s) * std::f64::consts::FRAC_PI_2)
            .cos()
            .powi(2)
    };
    assert!((cosine_betas(20)[0] - (1.0 - f20(1.0) / f20(0.0))).abs() < 1e-12);
    assert!(cosine_betas(20).iter().all(|b| (0.0..=0.999).contains(b)));
    // abar is decreasing; the posterior at the first step has zero variance (clipped log).
    let sched = Schedule::new(20);
    assert!(sched.alphas_cumprod.windows(2).all(|w| w[1] < w[0]));
    let (c0, ct, logvar) = sched.posterior(0);
    assert!((c0 - 1.0).abs() < 1e-9 && ct.abs() < 1e-9, "{c0} {ct}");
    assert!((logvar - (1e-20f64).ln()).abs() < 1e-6);
    // Respaced: 5 of 20 steps visits 3, 7, 11, 15, 19.
    assert_eq!(Schedule::respaced(20, 5).steps, vec![3, 7, 11, 15, 19]);
}

#[test]
fn cfg_combination_is_uncond_plus_w_times_difference() {
    let d = Device::flex();
    let c = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 3.0], [1, 1, 2]), &d);
    let u = Tensor::<3>::from_data(TensorData::new(vec![0.5f32, -1.0], [1, 1, 2]), &d);
    let out = to_vec(cfg_combine(c, u, 0.9)).expect("vec");
    assert!(close(out[0], 0.5 + 0.9 * 0.5, 1e-6));
    assert!(close(out[1], -1.0 + 0.9 * 4.0, 1e-6));
}

#[test]
fn inpainting_overwrites_only_the_first_state() {
    let d = Device::flex();
    // B 1, H 2, act 1, obs 2.
    let x = Tensor::<3>::from_data(TensorData::new(vec![9.0f32; 6], [1, 2, 3]), &d);
    let s0 = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 2.0], [1, 2]), &d);
    let out = to_vec(inpaint(x, s0, 1)).expect("vec");
    assert_eq!(out, vec![9.0, 1.0, 2.0, 9.0, 9.0, 9.0]);
}

#[test]
fn loss_weights_weight_the_first_action() {
    let w = loss_weights(2, 2, 1, 10.0);
    assert_eq!(w, vec![10.0, 10.0, 1.0, 1.0, 1.0, 1.0]);
}

#[test]
fn closed_form_mish_matches_definition() {
    let d = Device::flex();
    let xs = vec![-30.0f32, -5.0, -1.0, 0.0, 0.5, 3.0, 19.0, 25.0, 80.0];
    let t = Tensor::<1>::from_data(TensorData::new(xs.clone(), [xs.len()]), &d);
    let out = to_vec(mish(t)).expect("vec");
    for (x, y) in xs.iter().zip(out) {
        let sp = (1.0f64 + f64::from(*x).exp()).ln();
        let want = (f64::from(*x) * sp.tanh()) as f32;
        assert!(
            (y - want).abs() <= 1e-5 * want.abs().max(1.0),
            "mish({x}) = {y}, want {want}"
        );
    }
}

#[test]
fn context_sets_parse_and_mask() {
    for c in ContextSet::ALL {
        assert_eq!(c.name().parse::<ContextSet>().expect("parse"), c);
    }
    assert!("r+xx".parse::<ContextSet>().is_err());
    assert_eq!(ContextSet::RDsId.active(), [1.0, 1.0, 1.0]);
    assert_eq!(ContextSet::R.active(), [1.0, 0.0, 0.0]);
    assert!(ContextSet::RDsIa.inverse_action());
}

#[test]
fn auc_by_hand() {
    assert_eq!(auc(&[0.9, 0.8], &[0.1, 0.2]), 1.0);
    assert_eq!(auc(&[0.1], &[0.9]), 0.0);
    assert_eq!(auc(&[0.5], &[0.5]), 0.5);
}
