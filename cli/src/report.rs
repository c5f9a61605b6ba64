//! `offdyn report`: builds `docs/results.md` (Table 1, the Figure 2 ablation PNG, the Figure 3
//! interpolation PNG when a sweep exists, provenance and compute) from run directories only.
//! Every number in the page is read from a run's files; nothing is typed by hand.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::Args;
use offdyn_client::stats::{mean, std_dev};
use plotters::prelude::*;

use crate::experiment::{
    ERROR_FILE, Grid, Method, RUN_FILE, RunErrorFile, RunFile, RunSummary, SUMMARY_FILE, Status,
    read_json, status,
};
use crate::util::{command_line, git_revision};

mod discussion;

/// Behaviour cloning, the reference every method should at least match: Table 1's first
/// columns here (not in the paper), and baselines like the others.
pub const REFERENCE_METHODS: [Method; 2] = [Method::BcTarget, Method::BcAll];

/// Table 1's columns, in the paper's order.
pub const TABLE1_METHODS: [Method; 8] = [
    Method::DiffuserSource,
    Method::DiffuserTarget,
    Method::DiffuserFt,
    Method::CqlFt,
    Method::BcqFt,
    Method::CqlDara,
    Method::BcqDara,
    Method::Ours,
];

/// Figure 2's bars, in the paper's order (r+ds+id is the method, `ours`).
pub const ABLATION_METHODS: [Method; 5] = [
    Method::R,
    Method::ROh,
    Method::RDs,
    Method::Ours,
    Method::RDsIa,
];

/// The guidance weight of the extra Table 1 column and Figure 2 series: w = 0.
const W0: f32 = 0.0;

/// The configured guidance a finished conditional-planner run sampled at: the summary's
/// (from `GetModel`), else its training config's (summaries written before `guidance`).
fn configured_guidance(r: &FoundRun) -> Option<f32> {
    let s = r.summary.as_ref()?;
    s.guidance.or(match &r.run.spec.train {
        crate::experiment::TrainSpec::Diffusion(c) => Some(c.guidance),
        _ => None,
    })
}

/// `0.9` or `0.5, 0.9` (every distinct value, sorted).
fn list_w(ws: &[f32]) -> String {
    let mut v: Vec<f32> = ws.to_vec();
    v.sort_by(f32::total_cmp);
    v.dedup();
    if v.is_empty() {
        "the bundle's default".into()
    } else {
        v.iter()
            .map(|w| w.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

fn ablation_label(m: Method) -> &'static str {
    match m {
        Method::Ours => "r+ds+id",
        other => other.name(),
    }
}

/// A run directory found under the runs directory.
#[derive(Debug, Clone)]
pub struct FoundRun {
    /// `run.json`.
    pub run: RunFile,
    /// `summary.json`, when finished.
    pub summary: Option<RunSummary>,
    /// `error.json`, when the last attempt failed.
    pub error: Option<String>,
    /// `context_ranges` of `train/summary.json` (conditional planner runs): quantiles of each
    /// context entry over the source and target training windows.
    pub context_ranges: Option<serde_json::Value>,
}

/// Every run directory (holding `run.json`) at depth 1 or 2 under `root`, sorted by path.
pub fn scan(root: &Path) -> anyhow::Result<Vec<FoundRun>> {
    let mut dirs = Vec::new();
    let read = |d: &Path| -> anyhow::Result<Vec<PathBuf>> {
        let mut v = Vec::new();
        for e in std::fs::read_dir(d).with_context(|| format!("cannot list {}", d.display()))? {
            let p = e?.path();
            if p.is_dir() {
                v.push(p);
            }
        }
        Ok(v)
    };
    for d in read(root)? {
        if d.join(RUN_FILE).is_file() {
            dirs.push(d);
        } else {
            dirs.extend(read(&d)?.into_iter().filter(|c| c.join(RUN_FILE).is_file()));
        }
    }
    dirs.sort();
    dirs.into_iter()
        .map(|dir| {
            let run: RunFile = read_json(&dir.join(RUN_FILE))?;
            let summary = if dir.join(SUMMARY_FILE).is_file() {
                Some(read_json(&dir.join(SUMMARY_FILE))?)
            } else {
                None
            };
            let error = if summary.is_none() && dir.join(ERROR_FILE).is_file() {
                Some(read_json::<RunErrorFile>(&dir.join(ERROR_FILE))?.error)
            } else {
                None
            };
            let train_summary = dir.join("train").join("summary.json");
            let context_ranges = if train_summary.is_file() {
                read_json::<serde_json::Value>(&train_summary)?
                    .get("context_ranges")
                    .cloned()
            } else {
                None
            };
            Ok(FoundRun {
                run,
                summary,
                error,
                context_ranges,
            })
        })
        .collect()
}

/// One cell of a results table: the finished runs of a (setting, method).
#[derive(Debug, Clone, Default)]
struct Cell {
    /// Per run: mean normalized score, std over its evaluation seeds.
    runs: Vec<(f64, f64)>,
    /// Per run: std over its episodes and the number of episodes.
    episodes: Vec<(f64, usize)>,
}

impl Cell {
    fn mean(&self) -> Option<f64> {
        mean(&self.runs.iter().map(|r| r.0).collect::<Vec<_>>())
    }
    /// Std over training seeds, or (one run) over its evaluation seeds.
    fn std(&self) -> f64 {
        match self.runs.as_slice() {
            [one] => one.1,
            many => std_dev(&many.iter().map(|r| r.0).collect::<Vec<_>>()).unwrap_or(0.0),
        }
    }
    /// Standard error of the cell's mean: over training seeds with several seeds, over the
    /// run's episodes with one (`stats::sem_from_std`: the sample std over sqrt(n)).
    fn sem(&self) -> f64 {
        match (self.runs.as_slice(), self.episodes.as_slice()) {
            ([_], [(sd, n)]) => offdyn_client::stats::sem_from_std(*sd, *n),
            (many, _) => offdyn_client::stats::sem_from_std(self.std(), many.len()),
        }
    }
    /// Episodes per run (the smallest, when runs differ).
    fn episodes_per_run(&self) -> usize {
        self.episodes.iter().map(|e| e.1).min().unwrap_or(0)
    }
    fn push(
        &mut self,
        score: &offdyn_client::stats::Summary,
        over_seeds: &offdyn_client::stats::Summary,
    ) {
        self.runs.push((score.mean, over_seeds.std));
        self.episodes.push((score.std, score.n));
    }
    fn render(&self) -> Option<String> {
        let m = self.mean()?;
        Some(if self.runs.len() == 1 {
            format!("{m:.1} ± {:.1}†", self.std())
        } else {
            format!("{m:.1} ± {:.1} ({} seeds)", self.std(), self.runs.len())
        })
    }
}

/// Flags of `offdyn report`.
#[derive(Debug, Args)]
#[command(
    long_about = "Build the results page from run directories written by `offdyn experiment`: \
Table 1 (mean ± std normalized score per setting and method, the average row), the Figure 2 \
context ablation (PNG beside the page), the Figure 3 mass interpolation (PNG, when a sweep's \
points.json and sweep.png are found under the runs directory), the command, budget, seeds and \
revision of every run, and CPU-hours per method. Cells without a finished run say `not run`."
)]
pub struct ReportArgs {
    /// Directory of the run directories (searched two levels deep for run.json).
    #[arg(long, value_name = "DIR")]
    runs_dir: PathBuf,
    /// The page to write; its PNGs go to `<stem>/` beside it (docs/results/ for docs/results.md).
    #[arg(long, value_name = "FILE", default_value = "docs/results.md")]
    out: PathBuf,
    /// Grid files whose runs should be listed with their status (pending ones included).
    #[arg(long, value_name = "FILE")]
    grid: Vec<PathBuf>,
    /// Dataset directory, to tell `no data` from `not run` in the table.
    #[arg(long, value_name = "DIR", default_value = "runs/datasets")]
    datasets_dir: PathBuf,
}

/// Run `offdyn report`.
pub fn run(a: ReportArgs) -> anyhow::Result<()> {
    let grids = a
        .grid
        .iter()
        .map(|g| Grid::load(g))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let page = build(&a.runs_dir, &a.out, &grids, &a.datasets_dir)?;
    println!("wrote {} ({} bytes)", a.out.display(), page.len());
    Ok(())
}

fn has_data(datasets_dir: &Path, setting: &str) -> bool {
    let base = offdyn_envs::variant(setting).map(|v| v.kind.name());
    base.is_ok_and(|b| {
        datasets_dir
            .join(format!("{b}-medium-expert.hdf5"))
            .is_file()
            && datasets_dir
                .join(format!("{setting}-target.hdf5"))
                .is_file()
    })
}

/// The D4RL-normalized score of the complete episodes of `setting`'s target dataset under
/// `datasets_dir` (None when the file is missing or unreadable).
fn target_data_score(datasets_dir: &Path, setting: &str) -> Option<f64> {
    let kind = offdyn_envs::variant(setting).ok()?.kind;
    let ds = offdyn_data::read_hdf5(datasets_dir.join(format!("{setting}-target.hdf5"))).ok()?;
    let s = offdyn_data::summary(&ds);
    (s.complete_episodes > 0).then(|| offdyn_envs::normalized_score(kind, s.complete_return_mean))
}

/// `table1.json`: every Table 1 cell in machine-readable form (see `docs/results.md`).
fn table1_json(
    budgets: &[&str],
    settings: &[&str],
    target_data: &BTreeMap<String, f64>,
    cells: &BTreeMap<(String, Method), Cell>,
) -> serde_json::Value {
    let mut out = serde_json::Map::new();
    for s in settings {
        let mut methods = serde_json::Map::new();
        for m in REFERENCE_METHODS.iter().chain(&TABLE1_METHODS) {
            if let Some(c) = cells.get(&(s.to_string(), *m))
                && let Some(mean) = c.mean()
            {
                methods.insert(
                    m.name().to_string(),
                    serde_json::json!({
                        "mean": mean,
                        "std": c.std(),
                        "sem": c.sem(),
                        "seeds": c.runs.len(),
                        "episodes": c.episodes_per_run(),
                    }),
                );
            }
        }
        out.insert(
            s.to_string(),
            serde_json::json!({
                "target_data": target_data.get(*s),
                "methods": methods,
            }),
        );
    }
    serde_json::json!({
        "budget": {
            "names": budgets,
            "about": "The training budget of every run is in its summary's `compute` and in \
                      the page's Protocol section; std is over training seeds (over \
                      evaluation seeds with one), sem is the standard error of the mean.",
        },
        "settings": out,
    })
}

/// Builds the page into `out` (and its PNGs beside it); returns the page.
pub fn build(
    runs_dir: &Path,
    out: &Path,
    grids: &[Grid],
    datasets_dir: &Path,
) -> anyhow::Result<String> {
    let runs = scan(runs_dir)?;
    let fig_dir = out.with_extension("");
    std::fs::create_dir_all(&fig_dir)
        .with_context(|| format!("cannot create {}", fig_dir.display()))?;
    let rel_fig = |f: &str| {
        format!(
            "{}/{f}",
            fig_dir
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
        )
    };

    // Cells at the configured guidance, and at w = 0 for runs that have it.
    let mut cells: BTreeMap<(String, Method), Cell> = BTreeMap::new();
    let mut cells_w0: BTreeMap<(String, Method), Cell> = BTreeMap::new();
    let mut configured_w: BTreeMap<Method, Vec<f32>> = BTreeMap::new();
    for r in &runs {
        if let Some(s) = &r.summary {
            cells
                .entry((s.key.setting.clone(), s.key.method))
                .or_default()
                .push(&s.normalized_score, &s.normalized_score_over_eval_seeds);
            if let Some(g) = s.at_guidance(W0) {
                cells_w0
                    .entry((s.key.setting.clone(), s.key.method))
                    .or_default()
                    .push(&g.normalized_score, &g.normalized_score_over_eval_seeds);
            }
            if let Some(w) = configured_guidance(r) {
                configured_w.entry(s.key.method).or_default().push(w);
            }
        }
    }
    let ours_w0 = cells_w0.keys().any(|(_, m)| *m == Method::Ours);
    let ours_w = list_w(
        configured_w
            .get(&Method::Ours)
            .map_or(&[][..], Vec::as_slice),
    );
    let done = runs.iter().filter(|r| r.summary.is_some()).count();
    let failed = runs.iter().filter(|r| r.error.is_some()).count();
    let unfinished = runs.len() - done - failed;
    let settings = offdyn_envs::table1_names();

    let mut p = String::new();
    let w = &mut p;
    writeln!(w, "# Results: Table 1, Figure 2, Figure 3\n")?;
    writeln!(
        w,
        "Generated by `{}` at revision `{}` from the run directories under `{}`. Nothing on \
         this page is typed by hand: every number is read from a run's `summary.json`.\n",
        command_line(),
        git_revision(),
        runs_dir.display()
    )?;
    let budgets: std::collections::BTreeSet<&str> = runs
        .iter()
        .map(|r| r.run.spec.budget.name())
        .collect::<std::collections::BTreeSet<_>>();
    writeln!(
        w,
        "**Status: {done} run(s) finished, {unfinished} started but unfinished, {failed} \
         failed, of {} run directories found.** Cells that say `not run` have no finished \
         run yet; rerunning `offdyn report` after more runs finish fills them in.\n",
        runs.len()
    )?;
    writeln!(
        w,
        "Budgets present: {}.\n",
        if budgets.is_empty() {
            "none".to_string()
        } else {
            budgets.into_iter().collect::<Vec<_>>().join(", ")
        }
    )?;

    // Protocol, from the runs themselves.
    writeln!(w, "## Protocol\n")?;
    writeln!(
        w,
        "Evaluation protocols of the finished runs (from each `summary.json`):\n"
    )?;
    let mut protocols: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for s in runs.iter().filter_map(|r| r.summary.as_ref()) {
        let e = &s.eval;
        protocols
            .entry(format!(
                "budget `{}`: {} evaluation seeds {:?} x {} episodes each = {} episodes per \
                 evaluation (max {} steps), {} at once{}",
                s.budget.name(),
                e.seeds.len(),
                e.seeds,
                e.episodes_per_seed,
                e.seeds.len() * e.episodes_per_seed,
                e.max_steps,
                e.concurrency,
                if e.extra_guidance.is_empty() {
                    String::new()
                } else {
                    format!(
                        "; the conditional planner evaluated at its configured guidance and \
                         again at w = {}",
                        list_w(&e.extra_guidance)
                    )
                }
            ))
            .or_default()
            .push(s.normalized_score.n);
    }
    for (k, v) in &protocols {
        let (lo, hi) = (
            v.iter().min().copied().unwrap_or(0),
            v.iter().max().copied().unwrap_or(0),
        );
        let done = if lo == hi {
            format!("{lo}")
        } else {
            format!("{lo}-{hi}")
        };
        writeln!(
            w,
            "- {k}: {} run(s), {done} completed episodes each",
            v.len()
        )?;
    }
    if protocols.is_empty() {
        writeln!(w, "- (no finished runs)")?;
    }
    writeln!(
        w,
        "\nEvaluation cost (from each summary's `compute`; an episode is one evaluation episode \
         at one guidance weight):\n"
    )?;
    writeln!(
        w,
        "| budget | method | env | episodes per run | runs | eval CPU-s per episode | mean train CPU-s | eval share of the run's CPU (mean, max) |"
    )?;
    writeln!(w, "|---|---|---|---|---|---|---|---|")?;
    // (budget, method, env, episodes per run) -> per run (train CPU-s, eval CPU-s, episodes).
    type CostKey<'a> = (&'a str, String, String, usize);
    let mut costs: BTreeMap<CostKey, Vec<(f64, f64, usize)>> = BTreeMap::new();
    for s in runs.iter().filter_map(|r| r.summary.as_ref()) {
        let episodes = s.episodes_completed
            + s.episodes_failed
            + s.at_extra_guidance
                .iter()
                .map(|g| g.episodes_completed + g.episodes_failed)
                .sum::<usize>();
        costs
            .entry((
                s.budget.name(),
                s.key.method.to_string(),
                s.key
                    .setting
                    .split('-')
                    .next()
                    .unwrap_or_default()
                    .to_string(),
                episodes,
            ))
            .or_default()
            .push((s.compute.train.cpu_s, s.compute.eval.cpu_s, episodes));
    }
    for ((b, m, env, n), v) in &costs {
        let train: f64 = v.iter().map(|x| x.0).sum();
        let eval: f64 = v.iter().map(|x| x.1).sum();
        let eps: usize = v.iter().map(|x| x.2).sum();
        let share = v
            .iter()
            .map(|x| x.1 / (x.0 + x.1).max(f64::MIN_POSITIVE))
            .collect::<Vec<_>>();
        writeln!(
            w,
            "| {b} | {m} | {env} | {n} | {} | {:.2} | {:.0} | {:.0}%, {:.0}% |",
            v.len(),
            eval / eps.max(1) as f64,
            train / v.len() as f64,
            100.0 * mean(&share).unwrap_or(0.0),
            100.0 * share.iter().copied().fold(0.0, f64::max)
        )?;
    }
    writeln!(
        w,
        "\nThe `cpu` budget's episode count (`BudgetName::eval` in cli/src/experiment.rs, where \
         the measurement is written down) was chosen from this table as it stood under the \
         earlier, smaller protocol (its rows with fewer episodes per run): the largest count \
         that keeps evaluation a minor share of a run's CPU for the method (both guidance \
         weights) and the model-free baselines; the table's last column gives the shares \
         measured now. The value-guided Diffuser's guided sampling is dear at any count."
    )?;
    writeln!(
        w,
        "\nEvery method is trained by `offdyn experiment`, served by an in-process \
         `offdyn-server` on a loopback port and evaluated in the target environment by \
         `offdyn-client`'s evaluation library (the same service and client for every method). \
         The paper evaluates 300 episodes per seed over 3 seeds; the `cpu` budget evaluates far \
         fewer (above) so the grid fits this 2-core machine.\n"
    )?;
    writeln!(
        w,
        "Training budgets of the runs found (per method, from `run.json`):\n"
    )?;
    let mut seen_budget = std::collections::BTreeSet::new();
    for r in &runs {
        let line = match &r.run.spec.train {
            crate::experiment::TrainSpec::Diffusion(c) => format!(
                "`{}` {} ({}): Algorithm 1, preset `{}`, classifier {} + inverse model {} + denoiser {} updates (batch {}, lr {}, {}), guidance w = {}",
                r.run.spec.budget.name(),
                r.run.spec.key.method,
                r.run.spec.key.setting.split('-').next().unwrap_or_default(),
                c.preset,
                c.classifier.steps,
                c.inverse.steps,
                c.denoiser.steps,
                c.denoiser.batch_size,
                c.denoiser.lr,
                if c.denoiser.ema_decay == 0.0 {
                    "no EMA".to_string()
                } else {
                    format!(
                        "EMA {} every {} from update {}",
                        c.denoiser.ema_decay, c.denoiser.ema_every, c.denoiser.ema_start
                    )
                },
                c.guidance
            ),
            crate::experiment::TrainSpec::Diffuser(c) => format!(
                "`{}` {}: value-guided Diffuser ({}), preset `{}`, denoiser {} + value model {} updates{} (batch {}), guidance scale {} x {} gradient steps, {} candidates",
                r.run.spec.budget.name(),
                r.run.spec.key.method,
                c.mode.name(),
                c.preset,
                c.denoiser.steps,
                c.value.steps,
                if c.mode == offdyn_models::diffuser::DiffuserMode::Finetune {
                    format!(
                        " on source, then {} + {} on target",
                        c.denoiser.finetune_steps, c.value.finetune_steps
                    )
                } else {
                    String::new()
                },
                c.denoiser.batch_size,
                c.guide.scale,
                c.guide.n_guide_steps,
                c.guide.candidates
            ),
            crate::experiment::TrainSpec::Offline(c) => format!(
                "`{}` {}: {} updates{}{}",
                r.run.spec.budget.name(),
                r.run.spec.key.method,
                c.updates,
                if c.mode == offdyn_agents::offline::Mode::Finetune {
                    format!(" on source, then {} on target", c.finetune_updates)
                } else {
                    String::new()
                },
                match c.mode {
                    offdyn_agents::offline::Mode::Joint => format!(
                        " on source ∪ target (target fraction {}), DARA classifiers {} steps",
                        c.target_fraction, c.dara.steps
                    ),
                    offdyn_agents::offline::Mode::Union => format!(
                        " on source ∪ target (target fraction {})",
                        c.target_fraction
                    ),
                    offdyn_agents::offline::Mode::Target => " on target".to_string(),
                    _ => String::new(),
                }
            ),
        };
        if seen_budget.insert(line.clone()) {
            writeln!(w, "- {line}")?;
        }
    }
    if seen_budget.is_empty() {
        writeln!(w, "- (no runs found)")?;
    }

    // Table 1.
    writeln!(
        w,
        "\n## Table 1: normalized score on the target environment\n"
    )?;
    writeln!(
        w,
        "Mean ± std of the D4RL normalized score. With several training seeds the std is over \
         seeds; a cell marked † has one training seed and its std is over the evaluation seeds' \
         means. `not run`: no finished run; `no data`: the setting's datasets are missing.\n"
    )?;
    if ours_w0 {
        writeln!(
            w,
            "Column `ours` samples at its bundles' configured guidance (w = {ours_w}, from the \
             summaries); column `ours uncond. (w=0)` evaluates the same bundles with the same seeds and \
             episodes at w = 0, which is plain unconditional sampling: the context `[1, 1, 0]` is \
             ignored, so this column measures the network trained by Algorithm 1 without its \
             conditioning, not the method (docs/recipe.md compares the guidance weights). \
             Runs evaluated before w = 0 was added have no value in it.\n"
        )?;
    }
    // Columns: (label, method, at w = 0).
    let mut columns: Vec<(String, Method, bool)> = REFERENCE_METHODS
        .iter()
        .chain(&TABLE1_METHODS)
        .map(|&m| (m.to_string(), m, false))
        .collect();
    if ours_w0 {
        columns.push(("ours uncond. (w=0)".into(), Method::Ours, true));
    }
    writeln!(
        w,
        "Column `target data` is the normalized score of the target dataset's complete \
         episodes: the behaviour policy's own score in the target dynamics (read from the \
         dataset under `{}`). Each cell's standard error is in `table1.json` beside this page.\n",
        datasets_dir.display()
    )?;
    let target_data: BTreeMap<String, f64> = settings
        .iter()
        .filter_map(|s| target_data_score(datasets_dir, s).map(|v| (s.to_string(), v)))
        .collect();
    write!(w, "| setting | target data |")?;
    for (label, _, _) in &columns {
        write!(w, " {label} |")?;
    }
    writeln!(w)?;
    writeln!(w, "|---|---|{}", "---|".repeat(columns.len()))?;
    let mut col_means: BTreeMap<(Method, bool), Vec<f64>> = BTreeMap::new();
    for s in &settings {
        match target_data.get(*s) {
            Some(v) => write!(w, "| {s} | {v:.1} |")?,
            None => write!(w, "| {s} | no data |")?,
        }
        for &(_, m, w0) in &columns {
            let cell = if w0 { &cells_w0 } else { &cells }.get(&(s.to_string(), m));
            let text = match cell.and_then(Cell::render) {
                Some(t) => {
                    if let Some(v) = cell.and_then(Cell::mean) {
                        col_means.entry((m, w0)).or_default().push(v);
                    }
                    t
                }
                None if !has_data(datasets_dir, s) => "no data".into(),
                None => "not run".into(),
            };
            write!(w, " {text} |")?;
        }
        writeln!(w)?;
    }
    write!(
        w,
        "| **average** | {} |",
        if target_data.is_empty() {
            "no data".to_string()
        } else {
            format!(
                "{:.1} ({}/{} settings)",
                mean(&target_data.values().copied().collect::<Vec<_>>()).unwrap_or(0.0),
                target_data.len(),
                settings.len()
            )
        }
    )?;
    for &(_, m, w0) in &columns {
        match col_means.get(&(m, w0)) {
            Some(v) if !v.is_empty() => write!(
                w,
                " {:.1} ({}/{} settings) |",
                mean(v).unwrap_or(0.0),
                v.len(),
                settings.len()
            )?,
            _ => write!(w, " not run |")?,
        }
    }
    writeln!(w, "\n")?;
    let budget_names: Vec<&str> = runs
        .iter()
        .map(|r| r.run.spec.budget.name())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let json = table1_json(&budget_names, &settings, &target_data, &cells);
    let json_path = fig_dir.join("table1.json");
    let text = serde_json::to_string_pretty(&json)? + "\n";
    let tmp = json_path.with_extension("json.tmp");
    std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, &json_path)
        .with_context(|| format!("cannot write {}", json_path.display()))?;

    // Comparison with the paper's claim, computed.
    writeln!(w, "### Against the paper's claim\n")?;
    writeln!(
        w,
        "The paper reports the method averaging 74.7 against 37-48 for the baselines, and \
         beating every baseline in every setting. Here, over the settings where the method and \
         at least one baseline finished:\n"
    )?;
    let baselines: Vec<Method> = REFERENCE_METHODS
        .iter()
        .chain(&TABLE1_METHODS)
        .copied()
        .filter(|&m| m != Method::Ours)
        .collect();
    let (mut wins, mut compared, mut resolved) = (0, 0, 0);
    let (mut wins_w0, mut compared_w0) = (0, 0);
    for s in &settings {
        let ours = cells
            .get(&(s.to_string(), Method::Ours))
            .and_then(Cell::mean);
        let ours0 = cells_w0
            .get(&(s.to_string(), Method::Ours))
            .and_then(Cell::mean);
        let best = baselines
            .iter()
            .filter_map(|&b| {
                let c = cells.get(&(s.to_string(), b))?;
                c.mean().map(|v| (v, b, c.sem()))
            })
            .max_by(|a, b| a.0.total_cmp(&b.0));
        if let (Some(o), Some((bv, bm, b_sem))) = (ours, best) {
            compared += 1;
            if o > bv {
                wins += 1;
            }
            // Resolved: the gap is more than twice the combined standard error of the means.
            let o_sem = cells
                .get(&(s.to_string(), Method::Ours))
                .map_or(0.0, Cell::sem);
            if (o - bv).abs() > 2.0 * (o_sem * o_sem + b_sem * b_sem).sqrt() {
                resolved += 1;
            }
            let at_w0 = match ours0 {
                Some(o0) => {
                    compared_w0 += 1;
                    if o0 > bv {
                        wins_w0 += 1;
                    }
                    format!(
                        "; at w = 0: ours {o0:.1} ({})",
                        if o0 > bv {
                            "ours higher"
                        } else {
                            "baseline higher or equal"
                        }
                    )
                }
                None => String::new(),
            };
            writeln!(
                w,
                "- {s}: ours {o:.1}, best baseline {bm} {bv:.1} ({}){at_w0}",
                if o > bv {
                    "ours higher"
                } else {
                    "baseline higher or equal"
                }
            )?;
        }
    }
    let against_data: Vec<(f64, f64)> = settings
        .iter()
        .filter_map(|s| {
            let o = cells
                .get(&(s.to_string(), Method::Ours))
                .and_then(Cell::mean)?;
            Some((o, *target_data.get(*s)?))
        })
        .collect();
    if !against_data.is_empty() {
        writeln!(
            w,
            "\nOurs is at or above the target data's own score in {} of {} settings with both.",
            against_data.iter().filter(|(o, t)| o >= t).count(),
            against_data.len()
        )?;
    }
    if compared == 0 {
        writeln!(w, "- no setting has both yet.")?;
    } else {
        writeln!(
            w,
            "\nOurs is above the best baseline in {wins} of {compared} compared settings. In \
             {resolved} of the {compared} the gap between the two is more than twice their \
             combined standard error (the cells' sem); the others are not resolved by these \
             runs. These runs use the budget(s) listed above, far below the paper's."
        )?;
        if compared_w0 > 0 {
            writeln!(
                w,
                "\nAt w = 0 (the same bundles sampled unconditionally, ignoring the context), ours is above the best \
                 baseline in {wins_w0} of {compared_w0} compared settings; the lines above give \
                 ours at its configured guidance (w = {ours_w}) first."
            )?;
        }
    }
    writeln!(w)?;
    discussion::write(w, &settings, &cells, &cells_w0)?;
    // The method's training windows against its target context, one run per setting.
    let mut ranges: BTreeMap<String, serde_json::Value> = BTreeMap::new();
    for r in &runs {
        if let (Some(s), Some(cr)) = (&r.summary, &r.context_ranges)
            && s.key.method == Method::Ours
        {
            ranges
                .entry(s.key.setting.clone())
                .or_insert_with(|| cr.clone());
        }
    }
    writeln!(w)?;
    discussion::write_context_ranges(w, &settings, &ranges)?;

    // Figure 2.
    writeln!(w, "\n## Figure 2: context ablation\n")?;
    let abl_settings: Vec<&str> = settings
        .iter()
        .copied()
        .filter(|s| {
            ABLATION_METHODS
                .iter()
                .filter(|&&m| m != Method::Ours)
                .any(|&m| cells.contains_key(&(s.to_string(), m)))
        })
        .collect();
    if abl_settings.is_empty() {
        writeln!(
            w,
            "Not run: no finished ablation run (r, r+oh, r+ds, r+ds+ia)."
        )?;
    } else {
        let png = fig_dir.join("ablation.png");
        let bars = |map: &BTreeMap<(String, Method), Cell>, s: &str| -> Vec<Option<(f64, f64)>> {
            ABLATION_METHODS
                .iter()
                .map(|&m| {
                    map.get(&(s.to_string(), m))
                        .and_then(|c| c.mean().map(|v| (v, c.std())))
                })
                .collect()
        };
        let groups: Vec<BarGroup> = abl_settings
            .iter()
            .map(|s| (s.to_string(), bars(&cells, s), bars(&cells_w0, s)))
            .collect();
        let any_w0 = groups.iter().any(|g| g.2.iter().any(Option::is_some));
        plot_ablation(&png, &groups)?;
        writeln!(w, "![ablation]({})\n", rel_fig("ablation.png"))?;
        let abl_w: Vec<f32> = ABLATION_METHODS
            .iter()
            .filter_map(|m| configured_w.get(m))
            .flatten()
            .copied()
            .collect();
        let abl_w = list_w(&abl_w);
        if any_w0 {
            writeln!(
                w,
                "Solid bars and rows `configured`: each bundle's configured guidance (w = \
                 {abl_w}); outlined bars and rows `w = 0`: the same bundles, seeds and episodes \
                 sampled at w = 0 (unconditionally: the context is ignored).\n"
            )?;
        }
        write!(w, "| setting | guidance |")?;
        for m in ABLATION_METHODS {
            write!(w, " {} |", ablation_label(m))?;
        }
        writeln!(w)?;
        writeln!(w, "|---|---|{}", "---|".repeat(ABLATION_METHODS.len()))?;
        for s in &abl_settings {
            let mut rows = vec![(format!("configured (w = {abl_w})"), &cells)];
            if any_w0 {
                rows.push(("w = 0".to_string(), &cells_w0));
            }
            for (label, map) in rows {
                write!(w, "| {s} | {label} |")?;
                for m in ABLATION_METHODS {
                    let t = map
                        .get(&(s.to_string(), m))
                        .and_then(Cell::render)
                        .unwrap_or_else(|| "not run".into());
                    write!(w, " {t} |")?;
                }
                writeln!(w)?;
            }
        }
    }

    // Figure 3.
    writeln!(w, "\n## Figure 3: mass interpolation\n")?;
    match find_sweep(runs_dir)? {
        Some((points, plot)) => {
            let dest = fig_dir.join("interpolation.png");
            std::fs::copy(&plot, &dest)
                .with_context(|| format!("cannot copy {} to {}", plot.display(), dest.display()))?;
            writeln!(
                w,
                "From `{}` (written by `offdyn-client sweep`):\n\n![interpolation]({})",
                points.display(),
                rel_fig("interpolation.png")
            )?;
            let result: offdyn_client::sweep::SweepResult = read_json(&points)?;
            writeln!(w)?;
            discussion::write_sweep(w, &result)?;
        }
        None => writeln!(
            w,
            "Not run: no sweep (`points.json` + `sweep.png` from `offdyn-client sweep`) under \
             `{}`.",
            runs_dir.display()
        )?,
    }

    // Compute.
    writeln!(w, "\n## Compute\n")?;
    writeln!(
        w,
        "CPU seconds are the whole process's (training, the in-process server and the client), \
         from /proc/self/stat; time of killed calls is not counted.\n"
    )?;
    writeln!(
        w,
        "| budget | method | finished runs | CPU-hours | mean CPU-min per run | mean wall-min per run |"
    )?;
    writeln!(w, "|---|---|---|---|---|---|")?;
    let mut per: BTreeMap<(&str, String), Vec<(f64, f64)>> = BTreeMap::new();
    for r in &runs {
        if let Some(s) = &r.summary {
            per.entry((s.budget.name(), s.key.method.to_string()))
                .or_default()
                .push((s.compute.cpu_s(), s.compute.wall_s()));
        }
    }
    for ((b, m), v) in &per {
        let cpu: f64 = v.iter().map(|x| x.0).sum();
        let wall: f64 = v.iter().map(|x| x.1).sum();
        writeln!(
            w,
            "| {b} | {m} | {} | {:.3} | {:.1} | {:.1} |",
            v.len(),
            cpu / 3600.0,
            cpu / 60.0 / v.len() as f64,
            wall / 60.0 / v.len() as f64
        )?;
    }
    if per.is_empty() {
        writeln!(w, "| - | - | 0 | - | - | - |")?;
    }

    // Grids.
    for g in grids {
        writeln!(
            w,
            "\n## Grid `{}` (budget `{}`)\n\n{}\n",
            g.name,
            g.budget.name(),
            g.about
        )?;
        writeln!(w, "| index | run | status |\n|---|---|---|")?;
        let dir = runs_dir;
        for (i, key) in g.runs()?.iter().enumerate() {
            // A grid's runs live in the runs directory itself or in <runs-dir>/<grid name>.
            let st = match status(g, key, dir)? {
                Status::Pending => status(g, key, &dir.join(&g.name))?,
                s => s,
            };
            writeln!(
                w,
                "| {i} | {} | {} |",
                key.dir_name(),
                st.label().replace('|', "/")
            )?;
        }
    }

    // Every run.
    writeln!(w, "\n## Runs\n")?;
    writeln!(
        w,
        "| run | budget | status | score | served as | train wall s / CPU s | eval wall s / CPU s | revision |"
    )?;
    writeln!(w, "|---|---|---|---|---|---|---|---|")?;
    for r in &runs {
        let name = r.run.spec.key.dir_name();
        match &r.summary {
            Some(s) => writeln!(
                w,
                "| {name} | {} | done | {:.1} ± {:.1} (n={}){} | {} | {:.0} / {:.0} | {:.0} / {:.0} | {} |",
                s.budget.name(),
                s.normalized_score.mean,
                s.normalized_score.std,
                s.normalized_score.n,
                s.at_guidance(W0).map_or_else(String::new, |g| format!(
                    "; w=0: {:.1} ± {:.1} (n={})",
                    g.normalized_score.mean, g.normalized_score.std, g.normalized_score.n
                )),
                s.served_kind,
                s.compute.train.wall_s,
                s.compute.train.cpu_s,
                s.compute.eval.wall_s,
                s.compute.eval.cpu_s,
                if s.started_revision == s.git_revision {
                    format!("`{}`", short(&s.git_revision))
                } else {
                    format!(
                        "`{}` (finished at `{}`)",
                        short(&s.started_revision),
                        short(&s.git_revision)
                    )
                }
            )?,
            None => writeln!(
                w,
                "| {name} | {} | {} | - | - | - | - | `{}` |",
                r.run.spec.budget.name(),
                match &r.error {
                    Some(e) => format!("failed: {}", e.replace('|', "/").replace('\n', " ")),
                    None => "unfinished".into(),
                },
                short(&r.run.started.git_revision)
            )?,
        }
    }
    writeln!(
        w,
        "\nCommands (as recorded in each run's `run.json` and `summary.json`):\n"
    )?;
    let mut cmds: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for r in &runs {
        let c = r
            .summary
            .as_ref()
            .map_or(&r.run.started.command, |s| &s.command);
        cmds.entry(c.clone())
            .or_default()
            .push(r.run.spec.key.dir_name());
    }
    for (c, v) in &cmds {
        writeln!(w, "- `{c}`: {} run(s)", v.len())?;
    }
    writeln!(
        w,
        "\nTraining seeds per run are in the run names (`seed<k>`); each run's full resolved \
         config is its `run.json`."
    )?;

    let tmp = out.with_extension("md.tmp");
    std::fs::write(&tmp, &p).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, out).with_context(|| format!("cannot write {}", out.display()))?;
    Ok(p)
}

fn short(rev: &str) -> &str {
    rev.get(..12).unwrap_or(rev)
}

fn find_sweep(root: &Path) -> anyhow::Result<Option<(PathBuf, PathBuf)>> {
    let mut stack = vec![(root.to_path_buf(), 0)];
    while let Some((d, depth)) = stack.pop() {
        let (p, png) = (d.join("points.json"), d.join("sweep.png"));
        if p.is_file() && png.is_file() {
            return Ok(Some((p, png)));
        }
        if depth < 2 {
            for e in
                std::fs::read_dir(&d).with_context(|| format!("cannot list {}", d.display()))?
            {
                let path = e?.path();
                if path.is_dir() {
                    stack.push((path, depth + 1));
                }
            }
        }
    }
    Ok(None)
}

/// One group of bars: a setting and, per ablation method, `(mean, std)` when it has runs, at
/// the configured guidance and at w = 0.
type BarGroup = (String, Vec<Option<(f64, f64)>>, Vec<Option<(f64, f64)>>);

/// Grouped bars: one group per setting, per ablation method a solid bar at the configured
/// guidance and, where a run has it, a light bar at w = 0 beside it (mean, whisker ± std).
fn plot_ablation(path: &Path, groups: &[BarGroup]) -> anyhow::Result<()> {
    let colors = [
        RGBColor(255, 140, 0),   // r: orange
        RGBColor(135, 206, 250), // r+oh: light blue
        RGBColor(30, 90, 200),   // r+ds: blue
        RGBColor(0, 150, 60),    // r+ds+id: green
        RGBColor(150, 220, 140), // r+ds+ia: light green
    ];
    let tmp = path.with_extension("tmp.png");
    let err = |e: String| anyhow::anyhow!("plot {}: {e}", path.display());
    {
        let width = (240 * groups.len() as u32 + 200).max(700);
        let root = BitMapBackend::new(&tmp, (width, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let vals = groups
            .iter()
            .flat_map(|g| g.1.iter().chain(g.2.iter()).flatten());
        let y_max = vals.clone().map(|(m, s)| m + s).fold(10.0f64, f64::max) * 1.4; // headroom for the legend
        let y_min = vals.map(|(m, s)| m - s).fold(0.0f64, f64::min);
        let n = groups.len();
        let names: Vec<String> = groups.iter().map(|g| g.0.clone()).collect();
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Ablation: normalized score by context set",
                ("sans-serif", 22),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..n as f64, y_min..y_max)
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n.max(1) * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                if (x - i as f64 - 0.5).abs() < 0.01 && i < names.len() {
                    names[i].clone()
                } else {
                    String::new()
                }
            })
            .y_desc("normalized score")
            .draw()
            .map_err(|e| err(e.to_string()))?;
        let any_w0 = groups.iter().any(|g| g.2.iter().any(Option::is_some));
        // Bars per method: configured guidance, and w = 0 beside it when any run has it.
        let per = if any_w0 { 2.0 } else { 1.0 };
        let k = ABLATION_METHODS.len() as f64 * per;
        for (mi, m) in ABLATION_METHODS.iter().enumerate() {
            let color = colors[mi];
            for (si, light) in [false, true].into_iter().enumerate() {
                if light && !any_w0 {
                    continue;
                }
                let bar = |gi: usize| {
                    let x0 = gi as f64 + 0.1 + 0.8 * (mi as f64 * per + si as f64) / k;
                    (x0, x0 + 0.8 / k * 0.9)
                };
                let value = |g: &BarGroup| if light { g.2[mi] } else { g.1[mi] };
                // w = 0: an outline in the method's colour (the fills stay distinct).
                let style = if light {
                    color.stroke_width(3)
                } else {
                    color.filled()
                };
                let drawn = chart
                    .draw_series(groups.iter().enumerate().filter_map(|(gi, g)| {
                        let (v, _) = value(g)?;
                        let (x0, x1) = bar(gi);
                        Some(Rectangle::new([(x0, 0.0), (x1, v)], style))
                    }))
                    .map_err(|e| err(e.to_string()))?;
                if !light {
                    drawn.label(ablation_label(*m)).legend(move |(x, y)| {
                        Rectangle::new([(x, y - 5), (x + 15, y + 5)], color.filled())
                    });
                }
                chart
                    .draw_series(groups.iter().enumerate().filter_map(|(gi, g)| {
                        let (v, s) = value(g)?;
                        let (x0, x1) = bar(gi);
                        let xc = (x0 + x1) / 2.0;
                        Some(PathElement::new(vec![(xc, v - s), (xc, v + s)], BLACK))
                    }))
                    .map_err(|e| err(e.to_string()))?;
            }
        }
        if any_w0 {
            chart
                .draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())
                .map_err(|e| err(e.to_string()))?
                .label("solid: configured w; outlined: w = 0")
                .legend(|(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 15, y + 5)], BLACK.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::{
        BudgetName, Compute, EvalSpec, Provenance, RunKey, RunSpec, StageCost, TrainSpec,
        write_json_atomic,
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
                },
                normalized_score: Summary::of(&[v - 1.0, v + 1.0]),
                normalized_score_over_eval_seeds: Summary::of(&[v - 1.0, v + 1.0]),
                episode_return: Summary::of(&[1.0]),
                episodes_completed: 2,
                episodes_failed: 0,
                guidance: w0.map(|_| 0.9),
                at_extra_guidance: w0
                    .map(|x| crate::experiment::GuidanceEval {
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
        write_run(&runs, "hopper-foot-friction", Method::CqlFt, 0, None);
        let out = tmp.path().join("docs").join("results.md");
        std::fs::create_dir_all(out.parent().unwrap()).unwrap();
        let page = build(&runs, &out, &[], tmp.path()).unwrap();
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
        assert!(
            page.contains("`0123456789ab` (finished at `fedcba987654`)"),
            "{page}"
        );
        let png = tmp.path().join("docs").join("results").join("ablation.png");
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
        assert!(page.contains("![ablation](results/ablation.png)"));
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
        let page = build(&runs, &out, &[], tmp.path()).unwrap();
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
            page.contains("| hopper-leg-size | w = 0 | 25.0 ± 2.0† | not run | not run | 52.0 ± 2.0† | not run |"),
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
        let page = build(&runs, &out, &[], &data).unwrap();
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
}
