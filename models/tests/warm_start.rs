//! Warm-started plans (`diffusion::sample_warm`, `Planner::plan` with a `PlanJob`'s warm start): the shift, the
//! exact zero-noise case, determinism, batching next to cold requests, and bad input.

use offdyn_models::PlanJob;
use offdyn_models::diffusion::shift_plan;
use offdyn_models::{
    PlanOptions, PlanRequest, Planner, Preset, Sampler, TARGET_CONTEXT, WarmStart, load_planner,
    write_untrained_bundle,
};

const OBS: usize = 3;
const ACT: usize = 2;

fn request(state: Vec<f32>, seed: u64) -> PlanRequest {
    PlanRequest {
        state,
        context: TARGET_CONTEXT,
        guidance: None,
        steps: None,
        seed: Some(seed),
        candidates: None,
    }
}

fn planner(dir: &std::path::Path) -> Box<dyn Planner> {
    let b = dir.join("tiny");
    write_untrained_bundle(&b, "hopper-foot-friction", OBS, ACT, Preset::Tiny, 5).expect("bundle");
    load_planner(&b, "tiny").expect("load")
}

#[test]
fn shift_moves_rows_forward_and_repeats_the_last() {
    let prev: Vec<f32> = (0..8).map(|v| v as f32).collect(); // 4 rows of 2
    assert_eq!(shift_plan(&prev, 4, 2, 0), prev);
    assert_eq!(shift_plan(&prev, 4, 2, 1), [2., 3., 4., 5., 6., 7., 6., 7.]);
    assert_eq!(shift_plan(&prev, 4, 2, 3), [6., 7., 6., 7., 6., 7., 6., 7.]);
}

#[test]
fn zero_noise_warm_start_returns_the_shifted_previous_plan() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut p = planner(tmp.path());
    let h = p.info().horizon;
    let first = p
        .plan(&PlanJob::cold(&[request(vec![0.1, -0.2, 0.3], 1)]))
        .expect("cold")
        .remove(0);
    // The next state the controller sees: the plan's second state, nudged.
    let now: Vec<f32> = first.states[OBS..2 * OBS]
        .iter()
        .map(|v| v + 0.01)
        .collect();
    let warm = WarmStart {
        states: first.states.clone(),
        actions: first.actions.clone(),
        shift: 1,
        noise_steps: 0,
    };
    let got = p
        .plan(&[PlanJob::new(request(now.clone(), 2)).with_warm(Some(warm))])
        .expect("warm")
        .remove(0);
    assert_eq!(
        &got.states[..OBS],
        &now[..],
        "the first state is the request's"
    );
    let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4);
    for t in 1..h {
        let src = (t + 1).min(h - 1);
        assert!(
            close(
                &got.states[t * OBS..(t + 1) * OBS],
                &first.states[src * OBS..(src + 1) * OBS]
            ),
            "state row {t}"
        );
        assert!(
            close(
                &got.actions[t * ACT..(t + 1) * ACT],
                &first.actions[src * ACT..(src + 1) * ACT]
            ),
            "action row {t}"
        );
    }
}

#[test]
fn warm_starts_are_seeded_batch_with_cold_requests_and_refuse_bad_input() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut p = planner(tmp.path());
    let k = p.info().max_steps;
    let s = vec![0.2, 0.0, -0.1];
    let first = p
        .plan(&PlanJob::cold(&[request(s.clone(), 4)]))
        .expect("cold")
        .remove(0);
    let warm = |noise_steps, shift| WarmStart {
        states: first.states.clone(),
        actions: first.actions.clone(),
        shift,
        noise_steps,
    };
    let ddim = PlanOptions {
        sampler: Some(Sampler::ddim(0.0)),
        ..PlanOptions::default()
    };
    let run = |p: &mut Box<dyn Planner>, w: Option<WarmStart>, o: PlanOptions| {
        p.plan(&[PlanJob::new(request(s.clone(), 9))
            .with_options(o)
            .with_warm(w)])
            .expect("plan")
            .remove(0)
    };
    let a = run(&mut p, Some(warm(2, 1)), ddim);
    assert_eq!(
        a,
        run(&mut p, Some(warm(2, 1)), ddim),
        "same seed, same plan"
    );
    assert_ne!(
        a,
        run(&mut p, Some(warm(0, 1)), ddim),
        "denoising changes the plan"
    );
    assert_ne!(
        a,
        run(&mut p, None, ddim),
        "a warm plan is not the cold one"
    );
    let b = run(&mut p, Some(warm(k, 2)), PlanOptions::default());

    // One batch: cold, warm(2), warm(K) each get what they get alone.
    let cold = run(&mut p, None, PlanOptions::default());
    let reqs = vec![request(s.clone(), 9); 3];
    let mixed = p
        .plan(&[
            PlanJob::new(reqs[0].clone()),
            PlanJob::new(reqs[1].clone())
                .with_options(ddim)
                .with_warm(Some(warm(2, 1))),
            PlanJob::new(reqs[2].clone()).with_warm(Some(warm(k, 2))),
        ])
        .expect("mixed batch");
    assert_eq!(mixed, vec![cold, a, b]);

    let h = p.info().horizon;
    for (w, want) in [
        (warm(1, h), "shift"),
        (warm(k + 1, 0), "noise steps"),
        (
            WarmStart {
                states: vec![0.0; OBS],
                ..warm(1, 1)
            },
            "state and",
        ),
        (
            WarmStart {
                actions: vec![f32::NAN; h * ACT],
                ..warm(1, 1)
            },
            "not finite",
        ),
    ] {
        let e = p
            .plan(&[PlanJob::new(request(s.clone(), 1)).with_warm(Some(w))])
            .expect_err("bad warm start");
        assert!(e.to_string().contains(want), "`{e}` lacks `{want}`");
    }
}

#[test]
fn respaced_to_ends_at_its_top_and_the_serving_default_follows_the_measurement() {
    use offdyn_models::diffusion::{Schedule, serving_default};
    assert_eq!(Schedule::respaced_to(20, 3, 9).steps, vec![2, 5, 9]);
    assert_eq!(Schedule::respaced_to(20, 20, 4).steps, vec![0, 1, 2, 3, 4]);
    assert_eq!(Schedule::respaced_to(20, 5, 19), Schedule::respaced(20, 5));
    assert_eq!(serving_default(20), (Sampler::ddim(0.0), 3));
    assert_eq!(serving_default(40), (Sampler::ddim(0.0), 6));
    assert_eq!(serving_default(10), (Sampler::ddpm(), 10));
}
