//! Figure 3: the mass interpolation, when a sweep exists under the runs directory.

use std::fmt::Write as _;
use std::path::Path;

use super::discussion;
use super::page::{dir_list, rel_fig};
use crate::error::{Context as _, Result};
use crate::rundir::read_json;
use crate::scan::find_sweep;

/// The Figure 3 section; copies the sweep's PNG into `fig_dir`.
pub(crate) fn figure3(w: &mut String, runs_dirs: &[&Path], fig_dir: &Path) -> Result<()> {
    writeln!(w, "\n## Figure 3: mass interpolation\n")?;
    let mut sweep = None;
    for d in runs_dirs {
        sweep = find_sweep(d)?;
        if sweep.is_some() {
            break;
        }
    }
    match sweep {
        Some((points, plot)) => {
            let dest = fig_dir.join("interpolation.png");
            std::fs::copy(&plot, &dest)
                .with_context(|| format!("cannot copy {} to {}", plot.display(), dest.display()))?;
            writeln!(
                w,
                "From `{}` (written by `offdyn-client sweep`):\n\n![interpolation]({})",
                points.display(),
                rel_fig(fig_dir, "interpolation.png")
            )?;
            let result: offdyn_client::sweep::SweepResult = read_json(&points)?;
            writeln!(w)?;
            discussion::write_sweep(w, &result)?;
        }
        None => writeln!(
            w,
            "Not run: no sweep (`points.json` + `sweep.png` from `offdyn-client sweep`) under \
             {}.",
            dir_list(runs_dirs)
        )?,
    }

    Ok(())
}
