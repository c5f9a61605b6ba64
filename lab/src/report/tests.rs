//! The page from hand-written run directories.

use super::*;
use crate::budget::{BudgetName, EvalSpec};
use crate::grid::RunKey;
use crate::rundir::{
    Compute, GuidanceEval, Provenance, RUN_FILE, RunFile, RunSpec, RunSummary, SUMMARY_FILE,
    StageCost, TrainSpec, write_json_atomic,
};
use offdyn_client::stats::Summary;

fn spec(setting: &str, method: Method, seed: u64) -> RunSpec {
    let budget = BudgetName::Tiny;
    RunSpec {
        grid: "t".into(),
        key: RunKey {
            setting: setting.into(),
            method,
            seed,
        },
        budget,
        source: "s.hdf5".into(),
        target: "t.hdf5".into(),
        train: TrainSpec::Offline(Box::new(budget.offline_config(
            offdyn_agents::offline::Algo::Bcq,
            offdyn_agents::offline::Mode::Finetune,
            setting,
            seed,
        ))),
        eval: budget.eval(),
        variants: None,
    }
}

fn write_run(root: &Path, setting: &str, method: Method, seed: u64, score: Option<f64>) {
    write_run_w0(root, setting, method, seed, score, None);
}

/// As [`write_run`], with a w = 0 result (configured w 0.9) when `w0` is given.
fn write_run_w0(
    root: &Path,
    setting: &str,
    method: Method,
    seed: u64,
    score: Option<f64>,
    w0: Option<f64>,
) {
    let s = spec(setting, method, seed);
    let dir = root.join(s.key.dir_name());
    std::fs::create_dir_all(&dir).unwrap();
    let prov = Provenance {
        command: "offdyn experiment run --grid g.json".into(),
        git_revision: "0123456789abcdef".into(),
        unix: 1,
    };
    write_json_atomic(
        &dir.join(RUN_FILE),
        &RunFile {
            index: 0,
            spec: s.clone(),
            started: prov,
        },
    )
    .unwrap();
    if let Some(v) = score {
        let sum = RunSummary {
            grid: "t".into(),
            index: 0,
            key: s.key.clone(),
            budget: s.budget,
            served_kind: "policy".into(),
            bundle: "train/policy".into(),
            eval: EvalSpec {
                seeds: vec![0],
                episodes_per_seed: 1,
                concurrency: 1,
                max_steps: 5,
                extra_guidance: Vec::new(),
                dynamics_score_at_target: false,
            },
            normalized_score: Summary::of(&[v - 1.0, v + 1.0]),
            normalized_score_over_eval_seeds: Summary::of(&[v - 1.0, v + 1.0]),
            episode_return: Summary::of(&[1.0]),
            episodes_completed: 2,
            episodes_failed: 0,
            guidance: w0.map(|_| 0.9),
            at_extra_guidance: w0
                .map(|x| GuidanceEval {
                    guidance: 0.0,
                    eval_dir: "eval-w0".into(),
                    normalized_score: Summary::of(&[x - 2.0, x + 2.0]),
                    normalized_score_over_eval_seeds: Summary::of(&[x - 2.0, x + 2.0]),
                    episode_return: Summary::of(&[1.0]),
                    episodes_completed: 2,
                    episodes_failed: 0,
                })
                .into_iter()
                .collect(),
            compute: Compute {
                train: StageCost {
                    wall_s: 60.0,
                    cpu_s: 3600.0,
                    calls: 1,
                },
                eval: StageCost::default(),
                superseded_eval: StageCost::default(),
            },
            command: "offdyn experiment run --grid g.json".into(),
            git_revision: "fedcba9876543210".into(),
            started_revision: "0123456789abcdef".into(),
            finished_unix: 2,
        };
        write_json_atomic(&dir.join(SUMMARY_FILE), &sum).unwrap();
    }
}

#[test]
fn table_has_scores_marks_missing_cells_and_draws_the_ablation() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = tmp.path().join("runs");
    std::fs::create_dir_all(&runs).unwrap();
    write_run(&runs, "hopper-leg-size", Method::BcqFt, 0, Some(40.0));
    write_run(&runs, "hopper-leg-size", Method::BcqFt, 1, Some(50.0));
    write_run(&runs, "hopper-leg-size", Method::Ours, 0, Some(61.5));
    write_run(&runs, "hopper-leg-size", Method::R, 0, Some(30.0));
    write_run(&runs, "hopper-leg-size", Method::ROh, 0, Some(35.0));
    write_run(&runs, "hopper-leg-size", Method::RDs, 0, Some(20.0));
    write_run(&runs, "hopper-foot-friction", Method::CqlFt, 0, None);
    let out = tmp.path().join("docs").join("results.md");
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    let page = build(&[runs.as_path()], &out, &[], tmp.path(), None).unwrap();
    assert_eq!(std::fs::read_to_string(&out).unwrap(), page);
    let row = page
        .lines()
        .find(|l| l.starts_with("| hopper-leg-size |"))
        .expect("leg-size row");
    // Two seeds: mean 45, std over seeds 5; one seed: std over eval seeds (1) and a dagger.
    assert!(row.contains("45.0 ± 5.0 (2 seeds)"), "{row}");
    assert!(row.contains("61.5 ± 1.0†"), "{row}");
    assert!(!row.contains("n/a"), "every method is implemented: {row}");
    // No datasets in the tempdir: cells without runs say `no data` there.
    assert!(row.contains("no data"), "{row}");
    let avg = page
        .lines()
        .find(|l| l.starts_with("| **average**"))
        .unwrap();
    assert!(avg.contains("45.0 (1/9 settings)"), "{avg}");
    assert!(avg.contains("not run"), "{avg}");
    assert!(page.contains("1 started but unfinished"), "{page}");
    assert!(page.contains("hopper-leg-size: ours 61.5, best baseline bcq-ft 45.0"));
    assert!(page.contains("Ours is above the best baseline in 1 of 1"));
    // Compute: 2 bcq-ft runs of 3600 CPU-s each = 2 CPU-hours.
    assert!(
        page.contains("| tiny | bcq-ft | 2 | 2.000 | 60.0 | 1.0 |"),
        "{page}"
    );
    // Six finished runs of 3600 CPU-s each: the page's total.
    assert!(
        page.contains("| tiny | **all methods** | 6 | 6.000 | 60.0 | 1.0 |"),
        "{page}"
    );
    assert!(
        page.contains("`0123456789ab` (finished at `fedcba987654`)"),
        "{page}"
    );
    let png = tmp.path().join("docs").join("results").join("ablation.png");
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    assert!(page.contains("![ablation](results/ablation.png)"));
    // The paper's order per setting: r 30 < r+oh 35 holds, r+oh < r+ds 20 fails, r+ds <
    // r+ds+id 61.5 holds, each gap beyond twice the combined sem (1.0 per cell here); r+ds+ia
    // did not run.
    let order = page
        .lines()
        .rfind(|l| l.starts_with("| hopper-leg-size |"))
        .expect("order row");
    assert_eq!(
        order,
        "| hopper-leg-size | holds (+5.0, resolved) | fails (-15.0, resolved) | holds (+41.5, \
         resolved) | not run | 2 of 3 |"
    );
    assert!(page.contains(
        "| setting | r < r+oh | r+oh < r+ds | r+ds < r+ds+id | r+ds+ia < r+ds | holds |"
    ));
    assert!(page.contains("Figure 3: mass interpolation\n\nNot run"));
    // Old summaries (no w = 0 result): no w = 0 column, series or text.
    assert!(
        !page.contains("ours uncond. (w=0)") && !page.contains("w = 0"),
        "{page}"
    );
    // The protocol and its cost come from the summaries.
    assert!(
        page.contains("1 evaluation seeds [0] x 1 episodes each = 1 episodes per evaluation"),
        "{page}"
    );
    assert!(
        page.contains("| tiny | bcq-ft | hopper | 2 | 2 | 0.00 | 3600 | 0%, 0% |"),
        "{page}"
    );
}

#[test]
fn w0_results_get_their_own_column_series_and_comparison() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = tmp.path().join("runs");
    std::fs::create_dir_all(&runs).unwrap();
    write_run(&runs, "hopper-leg-size", Method::BcqFt, 0, Some(40.0));
    write_run_w0(
        &runs,
        "hopper-leg-size",
        Method::Ours,
        0,
        Some(30.0),
        Some(52.0),
    );
    write_run_w0(
        &runs,
        "hopper-leg-size",
        Method::R,
        0,
        Some(20.0),
        Some(25.0),
    );
    // A run evaluated before w = 0 existed renders without it.
    write_run(&runs, "hopper-foot-friction", Method::Ours, 0, Some(12.0));
    let out = tmp.path().join("results.md");
    let page = build(&[runs.as_path()], &out, &[], tmp.path(), None).unwrap();
    let header = page
        .lines()
        .find(|l| l.starts_with("| setting | target data | bc-target |"))
        .unwrap();
    assert!(
        header.ends_with("| ours | ours uncond. (w=0) |"),
        "{header}"
    );
    let row = page
        .lines()
        .find(|l| l.starts_with("| hopper-leg-size |"))
        .unwrap();
    assert!(row.ends_with("| 30.0 ± 1.0† | 52.0 ± 2.0† |"), "{row}");
    let old = page
        .lines()
        .find(|l| l.starts_with("| hopper-foot-friction |"))
        .unwrap();
    assert!(old.ends_with("| 12.0 ± 1.0† | no data |"), "{old}");
    let avg = page
        .lines()
        .find(|l| l.starts_with("| **average**"))
        .unwrap();
    assert!(
        avg.ends_with("| 21.0 (2/9 settings) | 52.0 (1/9 settings) |"),
        "{avg}"
    );
    assert!(page.contains("configured guidance (w = 0.9"), "{page}");
    assert!(
        page.contains(
            "hopper-leg-size: ours 30.0, best baseline bcq-ft 40.0 (baseline higher or \
             equal); at w = 0: ours 52.0 (ours higher)"
        ),
        "{page}"
    );
    assert!(
        page.contains("Ours is above the best baseline in 0 of 1"),
        "{page}"
    );
    assert!(
        page.contains("ours is above the best baseline in 1 of 1"),
        "{page}"
    );
    assert!(
        page.contains(
            "| hopper-leg-size | w = 0 | 25.0 ± 2.0† | not run | not run | 52.0 ± 2.0† | not run |"
        ),
        "{page}"
    );
    assert!(
        page.contains("| hopper-leg-size | configured (w = 0.9) | 20.0 ± 1.0† |"),
        "{page}"
    );
    assert!(page.contains("; w=0: 52.0 ± 2.0 (n=2)"), "{page}");
    let png = tmp.path().join("results").join("ablation.png");
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
}

#[test]
fn with_datasets_present_an_empty_cell_says_not_run() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = tmp.path().join("runs");
    std::fs::create_dir_all(&runs).unwrap();
    write_run(&runs, "hopper-leg-size", Method::Ours, 0, Some(10.0));
    let data = tmp.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    std::fs::write(data.join("hopper-medium-expert.hdf5"), b"x").unwrap();
    std::fs::write(data.join("hopper-leg-size-target.hdf5"), b"x").unwrap();
    let out = tmp.path().join("results.md");
    let page = build(&[runs.as_path()], &out, &[], &data, None).unwrap();
    let row = page
        .lines()
        .find(|l| l.starts_with("| hopper-leg-size |"))
        .unwrap();
    assert!(row.contains("| not run |"), "{row}");
    let other = page
        .lines()
        .find(|l| l.starts_with("| hopper-foot-friction |"))
        .unwrap();
    assert!(
        other.contains("no data") && !other.contains("not run"),
        "{other}"
    );
    assert!(page.contains("Not run: no finished ablation run"));
}

/// With several runs directories a cell comes from the first that holds it; the later ones add
/// only the cells the earlier ones lack, and the header names every directory.
#[test]
fn a_cell_trained_again_in_an_earlier_runs_directory_replaces_the_later_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let (again, first) = (tmp.path().join("again"), tmp.path().join("first"));
    for d in [&again, &first] {
        std::fs::create_dir_all(d).unwrap();
    }
    write_run(&again, "hopper-leg-size", Method::Ours, 0, Some(70.0));
    write_run(&first, "hopper-leg-size", Method::Ours, 0, Some(20.0));
    write_run(&first, "hopper-leg-size", Method::BcqFt, 0, Some(40.0));
    let out = tmp.path().join("results.md");
    let page_and_row = |dirs: &[&Path]| {
        let page = build(dirs, &out, &[], tmp.path(), None).unwrap();
        let row = page
            .lines()
            .find(|l| l.starts_with("| hopper-leg-size |"))
            .unwrap()
            .to_string();
        (page, row)
    };
    let (page, row) = page_and_row(&[again.as_path(), first.as_path()]);
    assert!(row.contains("70.0 ± 1.0†"), "{row}");
    assert!(!row.contains("20.0"), "{row}");
    assert!(row.contains("40.0 ± 1.0†"), "{row}");
    assert!(page.contains("2 run(s) finished"), "{page}");
    for d in [&again, &first] {
        assert!(page.contains(&format!("`{}`", d.display())), "{page}");
    }
    // In the other order the earlier run supplies the cell.
    let (_, row) = page_and_row(&[first.as_path(), again.as_path()]);
    assert!(
        row.contains("20.0 ± 1.0†") && !row.contains("70.0"),
        "{row}"
    );
    assert!(build(&[], &out, &[], tmp.path(), None).is_err());
}
