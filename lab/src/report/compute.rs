//! The Compute section: CPU-hours per budget and method, and the training cost of the same
//! runs trained again by another revision of the trainers.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use super::runs::short;
use crate::error::Result;
use crate::scan::FoundRun;

/// The Compute section; `rerun` holds runs of the same settings and methods trained again
/// (another grid's runs directory), whose training CPU is set against this page's.
pub(crate) fn compute(w: &mut String, runs: &[FoundRun], rerun: Option<&[FoundRun]>) -> Result<()> {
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
    for r in runs {
        if let Some(s) = &r.summary {
            per.entry((s.budget.name(), s.key.method.to_string()))
                .or_default()
                .push((s.compute.cpu_s(), s.compute.wall_s()));
        }
    }
    let row = |w: &mut String, b: &str, m: &str, v: &[(f64, f64)]| -> Result<()> {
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
        Ok(())
    };
    let mut total: BTreeMap<&str, Vec<(f64, f64)>> = BTreeMap::new();
    for ((b, m), v) in &per {
        row(w, b, m, v)?;
        total.entry(b).or_default().extend_from_slice(v);
    }
    // The grid's total: what the whole page cost to train and evaluate, per budget.
    for (b, v) in &total {
        row(w, b, "**all methods**", v)?;
    }
    if per.is_empty() {
        writeln!(w, "| - | - | 0 | - | - | - |")?;
    }
    if let Some(rerun) = rerun {
        retrained(w, runs, rerun)?;
    }
    Ok(())
}

/// Mean training CPU-s per (budget, setting, method) of the finished runs, with the set of
/// revisions that trained them.
type TrainCost<'a> = BTreeMap<(&'a str, String, String), (Vec<f64>, BTreeSet<String>)>;

fn train_cost(runs: &[FoundRun]) -> TrainCost<'_> {
    let mut per: TrainCost<'_> = BTreeMap::new();
    for s in runs.iter().filter_map(|r| r.summary.as_ref()) {
        let e = per
            .entry((
                s.budget.name(),
                s.key.setting.clone(),
                s.key.method.to_string(),
            ))
            .or_default();
        e.0.push(s.compute.train.cpu_s);
        e.1.insert(short(&s.started_revision).to_string());
    }
    per
}

/// The training CPU of each (setting, method) trained again, against this page's runs of it.
fn retrained(w: &mut String, runs: &[FoundRun], rerun: &[FoundRun]) -> Result<()> {
    let now = train_cost(rerun);
    let before = train_cost(runs);
    writeln!(
        w,
        "\nThe same cells trained again by later revisions of the trainers (the same budget, \
         config and datasets; another grid's runs directory, whose scores are on its own page): \
         training CPU per run, the process's user + system time of the training stage.\n"
    )?;
    writeln!(
        w,
        "| budget | setting | method | runs here | trained by | mean train CPU-s | runs again | trained by | mean train CPU-s | ratio |"
    )?;
    writeln!(w, "|---|---|---|---|---|---|---|---|---|---|")?;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let revs = |s: &BTreeSet<String>| {
        s.iter()
            .map(|r| format!("`{r}`"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut any = false;
    for (key, (again, again_revs)) in &now {
        let Some((here, here_revs)) = before.get(key) else {
            continue;
        };
        any = true;
        let (b, setting, method) = key;
        let (h, a) = (mean(here), mean(again));
        writeln!(
            w,
            "| {b} | {setting} | {method} | {} | {} | {h:.0} | {} | {} | {a:.0} | {:.2} |",
            here.len(),
            revs(here_revs),
            again.len(),
            revs(again_revs),
            a / h
        )?;
    }
    if !any {
        writeln!(w, "| - | - | - | 0 | - | - | 0 | - | - | - |")?;
    }
    Ok(())
}
