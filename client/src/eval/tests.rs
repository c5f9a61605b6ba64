//! Episode records, summaries and reports of made-up runs.

use std::time::Duration;

use super::config::MAX_EPISODES_PER_SEED;
use super::episode::{EpisodeRecord, EpisodeSpec, EpisodeStatus, EvalOutcome, mean_batch_size};
use super::summary::{Counts, EpisodeStats};

fn record(index: usize, seed: u64, episode: usize, score: f64, ok: bool) -> EpisodeRecord {
    EpisodeRecord {
        index,
        seed,
        episode,
        reset_seed: EpisodeSpec {
            index,
            seed,
            episode,
        }
        .reset_seed(),
        env: "hopper".into(),
        model: "m".into(),
        status: if ok {
            EpisodeStatus::Ok
        } else {
            EpisodeStatus::Failed
        },
        error: (!ok).then(|| format!("episode {index} failed")),
        episode_return: 10.0 * score,
        normalized_score: score,
        length: 100 + index,
        terminated: false,
        truncated: ok,
        plans: 4,
        retries: index as u64,
        failovers: 1,
        servers: vec!["a".into()],
        mean_batch_size: 2.0,
        plan_latency_p50_ms: 1.0,
        wall_s: 0.5,
    }
}

#[test]
fn the_statistics_are_those_of_the_completed_episodes_by_hand() {
    // Seed 0: scores 10, 20 and a failed 1000; seed 1: 40; seed 2: only a failure.
    let episodes = vec![
        record(0, 0, 0, 10.0, true),
        record(1, 0, 1, 20.0, true),
        record(2, 0, 2, 1000.0, false),
        record(3, 1, 0, 40.0, true),
        record(4, 2, 0, 5.0, false),
    ];
    let s = EpisodeStats::of(&[0, 1, 2], 6, &episodes);
    assert_eq!(
        s.counts,
        Counts {
            requested: 6,
            completed: 3,
            failed: 2
        }
    );
    // Completed scores 10, 20, 40: mean 70/3; population std sqrt(((10-m)^2+(20-m)^2+(40-m)^2)/3).
    let m = 70.0 / 3.0;
    let std = (((10.0 - m) * (10.0f64 - m) + (20.0 - m) * (20.0 - m) + (40.0 - m) * (40.0 - m))
        / 3.0)
        .sqrt();
    assert_eq!(s.normalized_score.n, 3);
    assert!((s.normalized_score.mean - m).abs() < 1e-12);
    assert!((s.normalized_score.std - std).abs() < 1e-12);
    assert_eq!(
        (s.normalized_score.min, s.normalized_score.max),
        (10.0, 40.0)
    );
    assert!((s.episode_return.mean - 10.0 * m).abs() < 1e-9);
    // Lengths 100, 101, 103.
    assert!((s.length.mean - 304.0 / 3.0).abs() < 1e-12);
    // Per seed, in the order given: seed 0 has 2 completed and 1 failed; seed 2 none.
    let per: Vec<(u64, usize, usize, f64)> = s
        .per_seed
        .iter()
        .map(|p| (p.seed, p.completed, p.failed, p.normalized_score.mean))
        .collect();
    assert_eq!(per, vec![(0, 2, 1, 15.0), (1, 1, 0, 40.0), (2, 0, 1, 0.0)]);
    // Over seeds: the means of the seeds that completed something (15 and 40).
    assert_eq!(s.normalized_score_over_seeds.n, 2);
    assert!((s.normalized_score_over_seeds.mean - 27.5).abs() < 1e-12);
    assert!((s.normalized_score_over_seeds.std - 12.5).abs() < 1e-12);
    // Failures listed with their errors; retries and failovers summed over all episodes.
    let failed: Vec<(usize, u64, usize)> = s
        .failures
        .iter()
        .map(|f| (f.index, f.seed, f.episode))
        .collect();
    assert_eq!(failed, vec![(2, 0, 2), (4, 2, 0)]);
    assert_eq!(s.failures[0].error, "episode 2 failed");
    assert_eq!(s.retries, 1 + 2 + 3 + 4);
    assert_eq!(s.failovers, 5);
}

#[test]
fn the_summary_agrees_with_its_episodes_file() {
    // Written as episodes.jsonl lines and read back, the records give the same statistics.
    let episodes: Vec<EpisodeRecord> = (0..6)
        .map(|i| record(i, (i / 3) as u64, i % 3, (i * i) as f64, i != 4))
        .collect();
    let lines: String = episodes
        .iter()
        .map(|e| serde_json::to_string(e).unwrap() + "\n")
        .collect();
    let read: Vec<EpisodeRecord> = lines
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(read, episodes);
    let a = EpisodeStats::of(&[0, 1], 6, &episodes);
    assert_eq!(a, EpisodeStats::of(&[0, 1], 6, &read));
    let scores = [0.0, 1.0, 4.0, 9.0, 25.0];
    assert!((a.normalized_score.mean - scores.iter().sum::<f64>() / 5.0).abs() < 1e-12);
    assert_eq!(a.per_seed[1].completed, 2);
    assert!((a.per_seed[1].normalized_score.mean - 17.0).abs() < 1e-12);
}

#[test]
fn an_empty_run_summarizes_to_zeros_and_reset_seeds_never_collide() {
    let s = EpisodeStats::of(&[0], 3, &[]);
    assert_eq!(s.counts.completed + s.counts.failed, 0);
    assert_eq!(s.normalized_score.n, 0);
    assert_eq!(s.normalized_score.mean, 0.0);
    assert_eq!(s.per_seed.len(), 1);
    assert_eq!(mean_batch_size(10, 0), 0.0);
    assert_eq!(mean_batch_size(10, 4), 2.5);
    // Reset seeds are unique across seeds and episodes within the per-seed limit.
    let mut seen = std::collections::HashSet::new();
    for seed in 0..4u64 {
        for episode in [0, 1, MAX_EPISODES_PER_SEED - 1] {
            let spec = EpisodeSpec {
                index: 0,
                seed,
                episode,
            };
            assert!(seen.insert(spec.reset_seed()), "{seed} {episode}");
        }
    }
    // Throughput: rates over the run's wall time.
    let outcome = EvalOutcome {
        episodes: vec![record(0, 0, 0, 1.0, true), record(1, 0, 1, 1.0, true)],
        latencies_us: vec![],
        batch_size_sum: 16,
        wall: Duration::from_secs(2),
    };
    let t = outcome.throughput();
    assert_eq!((t.plans, t.env_steps), (8, 201));
    assert!((t.plans_per_s - 4.0).abs() < 1e-12);
    assert!((t.env_steps_per_s - 100.5).abs() < 1e-12);
    assert!((t.mean_batch_size - 2.0).abs() < 1e-12);
}
