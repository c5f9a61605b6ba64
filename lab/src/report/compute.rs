//! The Compute section: CPU-hours per budget and method.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use crate::error::Result;
use crate::scan::FoundRun;

/// The Compute section.
pub(crate) fn compute(w: &mut String, runs: &[FoundRun]) -> Result<()> {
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

    Ok(())
}
