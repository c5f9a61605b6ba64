//! Table 1 (normalized score on the target environment), `table1.json` beside the page, and
//! the comparison with the paper's claim.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use offdyn_client::stats::mean;

use super::cells::{Cell, CellMap, Cells, REFERENCE_METHODS, TABLE1_METHODS};
use crate::error::{Context as _, Result};
use crate::method::Method;
use crate::scan::FoundRun;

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
    cells: &CellMap,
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

/// The Table 1 section (and `table1.json` into `fig_dir`); returns each setting's target-data
/// score.
pub(crate) fn table1(
    w: &mut String,
    runs: &[FoundRun],
    settings: &[&str],
    c: &Cells,
    datasets_dir: &Path,
    fig_dir: &Path,
) -> Result<BTreeMap<String, f64>> {
    let (cells, cells_w0) = (&c.at_w, &c.w0);
    let (ours_w0, ours_w) = (c.ours_w0(), c.ours_w());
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
    for s in settings {
        match target_data.get(*s) {
            Some(v) => write!(w, "| {s} | {v:.1} |")?,
            None => write!(w, "| {s} | no data |")?,
        }
        for &(_, m, w0) in &columns {
            let cell = if w0 { cells_w0 } else { cells }.get(&(s.to_string(), m));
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
    let json = table1_json(&budget_names, settings, &target_data, cells);
    let json_path = fig_dir.join("table1.json");
    let text = serde_json::to_string_pretty(&json)? + "\n";
    offdyn_models::io::write_atomic(&json_path, text.as_bytes())
        .with_context(|| format!("cannot write {}", json_path.display()))?;

    Ok(target_data)
}

/// The comparison with the paper's claim (the method above every baseline), computed.
pub(crate) fn against_the_claim(
    w: &mut String,
    settings: &[&str],
    c: &Cells,
    target_data: &BTreeMap<String, f64>,
) -> Result<()> {
    let (cells, cells_w0) = (&c.at_w, &c.w0);
    let ours_w = c.ours_w();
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
    for s in settings {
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
    Ok(())
}
