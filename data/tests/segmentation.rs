//! Episodes, padded horizon windows, window returns R(tau), normalizers and the stratified
//! sampler, on small hand-built datasets whose answers are worked out by hand.

use offdyn_data::{
    Dataset, Episode, Normalizer, NormalizerKind, StratifiedSampler, episode_returns, summary,
    window_index, window_index_with, window_returns,
};

/// A dataset of `n` transitions (obs_dim 2, act_dim 1): obs[i] = [i, -i], act[i] = [i / 10],
/// reward[i] = rewards[i]; flags at the given rows.
fn dataset(rewards: &[f32], terminal_rows: &[usize], timeout_rows: &[usize]) -> Dataset {
    let n = rewards.len();
    let observations: Vec<f32> = (0..n).flat_map(|i| [i as f32, -(i as f32)]).collect();
    let next_observations: Vec<f32> = (0..n)
        .flat_map(|i| [i as f32 + 1.0, -(i as f32) - 1.0])
        .collect();
    Dataset {
        obs_dim: 2,
        act_dim: 1,
        observations,
        actions: (0..n).map(|i| i as f32 / 10.0).collect(),
        rewards: rewards.to_vec(),
        next_observations,
        terminals: (0..n).map(|i| terminal_rows.contains(&i)).collect(),
        timeouts: (0..n).map(|i| timeout_rows.contains(&i)).collect(),
        metadata: serde_json::json!({}),
    }
}

#[test]
fn episodes_split_on_terminals_and_timeouts_and_keep_trailing_run() {
    // rows 0..3 terminal at 2, rows 3..7 timeout at 6, rows 7..9 unfinished.
    let ds = dataset(&[1.0; 9], &[2], &[6]);
    assert_eq!(
        ds.episodes(),
        vec![
            Episode { start: 0, len: 3 },
            Episode { start: 3, len: 4 },
            Episode { start: 7, len: 2 },
        ]
    );
    // Both flags on one row end one episode, not two; a final flagged row leaves no tail.
    let ds = dataset(&[1.0; 4], &[1, 3], &[1]);
    assert_eq!(
        ds.episodes(),
        vec![Episode { start: 0, len: 2 }, Episode { start: 2, len: 2 }]
    );
    assert!(dataset(&[], &[], &[]).episodes().is_empty());
}

#[test]
fn padded_windows_start_everywhere_and_pad_with_zeros() {
    let ds = dataset(&[1.0; 9], &[2], &[6]);
    let idx = window_index(&ds, 3);
    assert_eq!(idx.len(), 9, "one padded window per transition");
    assert_eq!(idx.windows[4].episode, 1);
    assert_eq!(idx.windows[4].start, 4);
    assert_eq!(
        (0..9).map(|w| idx.valid_len(w)).collect::<Vec<_>>(),
        vec![3, 2, 1, 3, 3, 2, 1, 2, 1]
    );

    let mut obs = vec![f32::NAN; 3 * 2];
    let mut act = vec![f32::NAN; 3];
    // Window 5 starts at row 5 of episode 3..7: rows 5, 6, then one padded step.
    let valid = idx.gather(&ds, 5, &mut obs, &mut act);
    assert_eq!(valid, 2);
    assert_eq!(obs, vec![5.0, -5.0, 6.0, -6.0, 0.0, 0.0]);
    assert_eq!(act, vec![0.5, 0.6, 0.0]);
    // A full window never reads across an episode boundary.
    let valid = idx.gather(&ds, 0, &mut obs, &mut act);
    assert_eq!(valid, 3);
    assert_eq!(obs, vec![0.0, 0.0, 1.0, -1.0, 2.0, -2.0]);
}

#[test]
fn unpadded_windows_fit_inside_episodes() {
    let ds = dataset(&[1.0; 9], &[2], &[6]);
    // Episode lengths 3, 4, 2 with horizon 3: 1 + 2 + 0 windows.
    let idx = window_index_with(&ds, 3, false);
    let starts: Vec<usize> = idx.windows.iter().map(|w| w.start).collect();
    assert_eq!(starts, vec![0, 3, 4]);
    assert!((0..idx.len()).all(|w| idx.valid_len(w) == 3));
}

#[test]
fn window_returns_are_discounted_to_episode_end_and_scaled_to_unit_interval() {
    // Episode A: rows 0..3 rewards 1, 2, 3 (terminal at 2); episode B: rows 3..5 rewards 0, 10.
    let ds = dataset(&[1.0, 2.0, 3.0, 0.0, 10.0], &[2], &[]);
    let idx = window_index(&ds, 2);
    let (r, scale) = window_returns(&ds, &idx, 0.5, 0.0);
    // Raw: row0 = 1 + 0.5*2 + 0.25*3 = 2.75; row1 = 2 + 1.5 = 3.5; row2 = 3; row3 = 0 + 5 = 5;
    // row4 = 10. The return runs past the window (horizon 2) to the episode end.
    assert_eq!(scale.gamma, 0.5);
    assert_eq!(scale.min, 2.75);
    assert_eq!(scale.max, 10.0);
    let raw = [2.75f32, 3.5, 3.0, 5.0, 10.0];
    for (w, (&got, &raw)) in r.iter().zip(&raw).enumerate() {
        let want = (raw - 2.75) / 7.25;
        assert!((got - want).abs() < 1e-6, "window {w}: {got} vs {want}");
        assert!((0.0..=1.0).contains(&got));
        assert!((scale.unscale(got) - raw).abs() < 1e-5);
    }
    assert_eq!(r[0], 0.0);
    assert_eq!(r[4], 1.0);
}

#[test]
fn termination_penalty_lowers_windows_before_a_terminal_only() {
    // Episode A ends on a terminal at row 2; episode B (rows 3..5) on a timeout.
    let ds = dataset(&[1.0, 2.0, 3.0, 0.0, 10.0], &[2], &[4]);
    let idx = window_index(&ds, 2);
    let (plain, s0) = window_returns(&ds, &idx, 0.5, 0.0);
    let (pen, s1) = window_returns(&ds, &idx, 0.5, -8.0);
    let raw = |r: &[f32], s: &offdyn_data::ReturnScale| -> Vec<f32> {
        r.iter().map(|&v| s.unscale(v)).collect()
    };
    let (a, b) = (raw(&plain, &s0), raw(&pen, &s1));
    // Row 2 is the terminal itself: 3 - 8; rows 1 and 0 see it discounted by 0.5 and 0.25.
    for (w, want) in [(0, -2.0f32), (1, -4.0), (2, -8.0), (3, 0.0), (4, 0.0)] {
        assert!(
            (b[w] - a[w] - want).abs() < 1e-5,
            "window {w}: {} vs {}",
            b[w],
            a[w]
        );
    }
}

#[test]
fn episode_returns_give_every_window_its_whole_episode_return() {
    // Episode A: rows 0..3 rewards 1, 2, 3 (terminal at 2); episode B: rows 3..5 rewards 0, 10.
    let ds = dataset(&[1.0, 2.0, 3.0, 0.0, 10.0], &[2], &[]);
    let idx = window_index(&ds, 2);
    let (r, scale) = episode_returns(&ds, &idx, 0.0);
    assert_eq!(scale.gamma, 1.0);
    assert_eq!((scale.min, scale.max), (6.0, 10.0));
    assert_eq!(r, vec![0.0, 0.0, 0.0, 1.0, 1.0]);
    // The penalty lands once on A's total, on every one of its windows alike.
    let (p, sp) = episode_returns(&ds, &idx, -8.0);
    assert_eq!((sp.min, sp.max), (-2.0, 10.0));
    let raw: Vec<f32> = p.iter().map(|&v| sp.unscale(v)).collect();
    for (w, want) in [(0, -2.0f32), (1, -2.0), (2, -2.0), (3, 10.0), (4, 10.0)] {
        assert!(
            (raw[w] - want).abs() < 1e-5,
            "window {w}: {} vs {want}",
            raw[w]
        );
    }
}

#[test]
fn constant_returns_scale_to_one_half() {
    let ds = dataset(&[1.0, 1.0], &[0, 1], &[]);
    let (r, _) = window_returns(&ds, &window_index(&ds, 4), 0.99, 0.0);
    assert_eq!(r, vec![0.5, 0.5]);
}

#[test]
fn normalizers_round_trip_and_hit_their_targets() {
    // 4 rows of dim 3; the last dimension is constant (std and range floored).
    let data: Vec<f32> = vec![
        1.0, 10.0, 5.0, //
        2.0, 20.0, 5.0, //
        3.0, 30.0, 5.0, //
        4.0, 40.0, 5.0,
    ];
    for kind in [NormalizerKind::Gaussian, NormalizerKind::MinMax] {
        let norm = Normalizer::fit_kind(kind, &data, 3).expect("fit");
        norm.validate().expect("valid");
        let mut x = data.clone();
        norm.normalize(&mut x);
        let col = |c: usize| x.iter().skip(c).step_by(3).copied().collect::<Vec<f32>>();
        match kind {
            NormalizerKind::Gaussian => {
                for c in 0..2 {
                    let v = col(c);
                    let mean = v.iter().sum::<f32>() / 4.0;
                    let var = v.iter().map(|a| (a - mean) * (a - mean)).sum::<f32>() / 4.0;
                    assert!(
                        mean.abs() < 1e-5 && (var - 1.0).abs() < 1e-4,
                        "{kind:?} col {c}"
                    );
                }
            }
            NormalizerKind::MinMax => {
                assert_eq!(col(0), vec![-1.0, -1.0 / 3.0, 1.0 / 3.0, 1.0]);
                assert_eq!(col(1), vec![-1.0, -1.0 / 3.0, 1.0 / 3.0, 1.0]);
            }
        }
        assert!(
            col(2).iter().all(|v| v.abs() < 1e-6),
            "constant dim maps to 0"
        );
        norm.unnormalize(&mut x);
        for (a, b) in x.iter().zip(&data) {
            assert!((a - b).abs() < 1e-4, "{kind:?}: {a} vs {b}");
        }
        let json = serde_json::to_string(&norm).expect("serialize");
        let back: Normalizer = serde_json::from_str(&json).expect("deserialize");
        assert_eq!(back, norm);
    }
    assert_eq!(
        Normalizer::fit(&data, 3).expect("fit").kind,
        NormalizerKind::Gaussian
    );
}

#[test]
fn normalizer_rejects_bad_input() {
    assert!(Normalizer::fit(&[], 3).is_err());
    assert!(Normalizer::fit(&[1.0, 2.0], 3).is_err());
    assert!(Normalizer::fit(&[1.0, 2.0], 0).is_err());
    let err = Normalizer::fit(&[1.0, f32::NAN], 1).expect_err("NaN");
    assert!(err.to_string().contains("row 1"), "{err}");
    let bad: Normalizer =
        serde_json::from_str(r#"{"kind":"gaussian","dim":2,"shift":[0,0],"scale":[1,0]}"#)
            .expect("parses");
    assert!(bad.validate().is_err());
    assert!(
        serde_json::from_str::<Normalizer>(
            r#"{"kind":"gaussian","dim":1,"shift":[0],"scale":[1],"extra":1}"#
        )
        .is_err()
    );
}

#[test]
fn stratified_sampler_is_one_to_one_seeded_and_covers_each_stratum() {
    let mut a = StratifiedSampler::new(10, 3, 7).expect("sampler");
    let mut b = StratifiedSampler::new(10, 3, 7).expect("sampler");
    let mut c = StratifiedSampler::new(10, 3, 8).expect("sampler");
    let (ba, bb, bc) = (a.next_batch(5), b.next_batch(5), c.next_batch(5));
    assert_eq!(ba, bb, "same seed, same batches");
    assert_ne!(ba, bc, "different seed, different batches");
    assert_eq!(ba.source.len(), 5);
    assert_eq!(ba.target.len(), 5);
    // The second half of the source epoch completes a permutation of 0..10.
    let mut seen: Vec<usize> = ba.source.clone();
    seen.extend(a.next_batch(5).source);
    seen.sort_unstable();
    assert_eq!(seen, (0..10).collect::<Vec<_>>());
    // Target (3 windows) cycles: every 3 consecutive draws from an epoch start are a permutation.
    let mut t = StratifiedSampler::new(4, 3, 1).expect("sampler");
    let mut draws = Vec::new();
    for _ in 0..4 {
        draws.extend(t.next_batch(3).target);
    }
    for epoch in draws.chunks(3) {
        let mut e = epoch.to_vec();
        e.sort_unstable();
        assert_eq!(e, vec![0, 1, 2]);
    }
    assert!(StratifiedSampler::new(0, 3, 0).is_err());
    assert!(StratifiedSampler::new(3, 0, 0).is_err());
    // An uneven split draws each stratum's count and the 1:1 batch is its equal case.
    let (mut u, mut e) = (
        StratifiedSampler::new(10, 3, 7).expect("sampler"),
        StratifiedSampler::new(10, 3, 7).expect("sampler"),
    );
    let split = u.next_split(2, 6);
    assert_eq!((split.source.len(), split.target.len()), (2, 6));
    assert!(split.source.iter().all(|&i| i < 10) && split.target.iter().all(|&i| i < 3));
    assert_eq!(e.next_split(5, 5), ba);
}

#[test]
fn summary_counts_episodes_and_return_statistics() {
    // Episodes: [1, 2, 3] (terminal), [0, 10] (unfinished). Returns 6 and 10.
    let ds = dataset(&[1.0, 2.0, 3.0, 0.0, 10.0], &[2], &[]);
    let s = summary(&ds);
    assert_eq!(s.transitions, 5);
    assert_eq!(s.episodes, 2);
    assert_eq!(s.terminals, 1);
    assert_eq!(s.timeouts, 0);
    assert_eq!(s.return_mean, 8.0);
    assert_eq!(s.return_std, 2.0);
    assert_eq!(s.return_min, 6.0);
    assert_eq!(s.return_max, 10.0);
    assert_eq!(s.mean_episode_len, 2.5);
}

#[test]
fn validate_names_the_bad_field() {
    let mut ds = dataset(&[1.0; 3], &[], &[]);
    ds.validate().expect("valid");
    ds.actions.pop();
    let err = ds.validate().expect_err("short actions").to_string();
    assert!(err.contains("`actions`"), "{err}");
    let mut ds = dataset(&[1.0; 3], &[], &[]);
    ds.next_observations[3] = f32::INFINITY;
    let err = ds.validate().expect_err("inf").to_string();
    assert!(
        err.contains("`next_observations`") && err.contains("row 1, column 1"),
        "{err}"
    );
}

#[test]
fn push_and_append_build_medium_expert_style_datasets() {
    let mut medium = Dataset::new(2, 1);
    medium
        .push(&[0.0, 0.0], &[0.1], 1.0, &[1.0, -1.0], false, false)
        .expect("push");
    medium
        .push(&[1.0, -1.0], &[0.2], 2.0, &[2.0, -2.0], false, true)
        .expect("push");
    assert!(
        medium
            .push(&[0.0], &[0.1], 1.0, &[1.0, -1.0], false, false)
            .is_err()
    );
    assert!(
        medium
            .push(&[0.0, 0.0], &[], 1.0, &[1.0, -1.0], false, false)
            .is_err()
    );
    assert_eq!(medium.len(), 2, "a rejected push adds nothing");
    let expert = dataset(&[5.0, 6.0, 7.0], &[2], &[]);
    let mut me = medium.clone();
    me.append(&expert).expect("append");
    me.validate().expect("valid");
    assert_eq!(me.len(), 5);
    assert_eq!(me.obs(2), expert.obs(0));
    assert_eq!(me.episode_returns(), vec![3.0, 18.0]);
    assert!(me.append(&Dataset::new(3, 1)).is_err());
}
