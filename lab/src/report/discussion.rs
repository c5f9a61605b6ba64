//! The results page's discussion: each claim of the paper's Sections V-B and V-C checked
//! against the finished runs. Every sentence is computed from the cells; the paper's own
//! numbers (its Table 1) are the only constants, quoted from the paper with their source.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use super::cells::{Cell, TABLE1_METHODS, ablation_label};
use crate::method::Method;

/// The paper's Table 1 (normalized scores, 900 episodes), one row per setting, columns in
/// [`TABLE1_METHODS`] order: Diffuser source, target, fine-tuned, CQL-FT, BCQ-FT, CQL+DARA,
/// BCQ+DARA, the method.
pub(crate) const PAPER_TABLE1: [(&str, [f64; 8]); 9] = [
    (
        "halfcheetah-total-mass",
        [30.2, 30.5, 32.6, 26.3, 28.7, 27.3, 19.8, 56.8],
    ),
    (
        "halfcheetah-torso-size",
        [43.6, 43.9, 38.2, 32.0, 46.8, 45.9, 32.2, 54.1],
    ),
    (
        "halfcheetah-control-range",
        [41.7, 43.1, 25.2, 52.2, 2.2, 53.2, 53.1, 61.5],
    ),
    (
        "walker2d-thigh-action",
        [22.6, 24.4, 39.1, 28.8, -0.3, 32.2, 10.2, 58.5],
    ),
    (
        "walker2d-foot-gear",
        [42.9, 43.1, 36.7, 46.8, 51.0, -0.2, 44.2, 63.4],
    ),
    (
        "walker2d-foot-length",
        [42.7, 42.9, 41.6, 48.3, 43.6, -0.2, 5.3, 63.0],
    ),
    (
        "hopper-foot-friction",
        [50.7, 51.3, 52.5, 32.1, 40.2, 49.7, 109.5, 124.2],
    ),
    (
        "hopper-torso-stiffness",
        [73.9, 75.8, 72.2, 65.7, 72.5, 51.8, 42.9, 95.0],
    ),
    (
        "hopper-leg-size",
        [74.2, 76.0, 57.3, 36.8, 82.8, 75.6, 93.1, 95.9],
    ),
];

/// The paper's score of `method` in `setting` (Table 1), if it is one of Table 1's columns.
pub(crate) fn paper_score(setting: &str, method: Method) -> Option<f64> {
    let col = TABLE1_METHODS.iter().position(|&m| m == method)?;
    PAPER_TABLE1
        .iter()
        .find(|(s, _)| *s == setting)
        .map(|(_, row)| row[col])
}

type Cells = BTreeMap<(String, Method), Cell>;

fn get(cells: &Cells, s: &str, m: Method) -> Option<(f64, f64)> {
    cells
        .get(&(s.to_string(), m))
        .and_then(|c| c.mean().map(|v| (v, c.std())))
}

/// A pairwise comparison over the settings where both sides finished.
#[derive(Debug, Default, PartialEq)]
struct Tally {
    /// Settings compared.
    n: usize,
    /// Settings where the claim holds (strictly).
    holds: usize,
    /// Of those, by more than the larger of the two cells' std.
    clear: usize,
    /// Settings where it fails by more than the larger std.
    clearly_fails: usize,
}

impl Tally {
    fn add(&mut self, a: (f64, f64), b: (f64, f64)) {
        // Claim: a > b.
        let margin = a.1.max(b.1);
        self.n += 1;
        if a.0 > b.0 {
            self.holds += 1;
            if a.0 - b.0 > margin {
                self.clear += 1;
            }
        } else if b.0 - a.0 > margin {
            self.clearly_fails += 1;
        }
    }
    fn verdict(&self) -> &'static str {
        if self.n == 0 {
            "not comparable yet"
        } else if self.holds == self.n {
            "agrees"
        } else if self.holds == 0 {
            "disagrees"
        } else if self.holds * 2 > self.n {
            "mostly agrees"
        } else if self.holds * 2 == self.n {
            "mixed"
        } else {
            "mostly disagrees"
        }
    }
    fn describe(&self) -> String {
        format!(
            "holds in {} of {} settings ({} by more than the larger std; it fails by more than \
             the larger std in {})",
            self.holds, self.n, self.clear, self.clearly_fails
        )
    }
}

/// Tally of the claim "`a` beats `b`" over `settings`, where `a` is read from `ca` and `b`
/// from `cb`, on the settings where both finished.
fn pairwise(settings: &[&str], ca: &Cells, a: Method, cb: &Cells, b: Method) -> Tally {
    let mut t = Tally::default();
    for &s in settings {
        if let (Some(x), Some(y)) = (get(ca, s, a), get(cb, s, b)) {
            t.add(x, y);
        }
    }
    t
}

/// Mean of each method's cells over `settings` where every method in `methods` finished.
fn common_averages(
    cells: &Cells,
    settings: &[&str],
    methods: &[Method],
) -> (usize, Vec<(Method, f64)>) {
    let common: Vec<&str> = settings
        .iter()
        .copied()
        .filter(|s| methods.iter().all(|&m| get(cells, s, m).is_some()))
        .collect();
    let avgs = methods
        .iter()
        .map(|&m| {
            let v: Vec<f64> = common
                .iter()
                .filter_map(|s| get(cells, s, m).map(|c| c.0))
                .collect();
            (m, v.iter().sum::<f64>() / v.len().max(1) as f64)
        })
        .collect();
    (common.len(), avgs)
}

/// Write the discussion section.
pub(crate) fn write(
    w: &mut String,
    settings: &[&str],
    cells: &Cells,
    cells_w0: &Cells,
) -> std::fmt::Result {
    writeln!(w, "### Where this agrees and disagrees with the paper\n")?;
    writeln!(
        w,
        "Each claim of the paper's Sections V-B and V-C, checked against the cells above. \
         `std` is a cell's std (over training seeds, or over evaluation seeds for cells marked \
         †); a difference smaller than the larger std of the two cells is within the noise of \
         these short runs. The paper's numbers are its Table 1 (300 episodes x 3 seeds per \
         cell; its planners follow Diffuser's default hyperparameters, 1e6 training steps, and its \
         classifier and inverse model get 200k updates each).\n"
    )?;

    // Side by side: the method and the best baseline, here and in the paper.
    writeln!(
        w,
        "| setting | ours here | ours in the paper | best baseline here | best baseline in the paper |"
    )?;
    writeln!(w, "|---|---|---|---|---|")?;
    let baselines: Vec<Method> = TABLE1_METHODS
        .iter()
        .copied()
        .filter(|&m| m != Method::Ours)
        .collect();
    let best = |score: &dyn Fn(Method) -> Option<f64>| {
        baselines
            .iter()
            .filter_map(|&b| score(b).map(|v| (v, b)))
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .map_or_else(|| "not run".into(), |(v, b)| format!("{b} {v:.1}"))
    };
    for &s in settings {
        let here = |m| get(cells, s, m).map(|c| c.0);
        let paper = |m| paper_score(s, m);
        writeln!(
            w,
            "| {s} | {} | {} | {} | {} |",
            here(Method::Ours).map_or_else(|| "not run".into(), |v| format!("{v:.1}")),
            paper(Method::Ours).map_or_else(|| "-".into(), |v| format!("{v:.1}")),
            best(&here),
            best(&paper),
        )?;
    }
    writeln!(w)?;

    let mut claims: Vec<(String, &'static str, String)> = Vec::new();

    // V-B: the method has the best average, by a wide margin. Compared pairwise, each baseline
    // against the method over the settings where both finished.
    let claim = "The method has a higher average than every baseline (paper: 74.7 against \
                 37.3-47.9)";
    let mut pairs = Vec::new();
    for &b in &baselines {
        let (n, avgs) = common_averages(cells, settings, &[Method::Ours, b]);
        if n > 0 {
            pairs.push((b, n, avgs[0].1, avgs[1].1));
        }
    }
    let above = pairs.iter().filter(|p| p.2 > p.3).count();
    claims.push((
        claim.into(),
        if pairs.is_empty() {
            "not comparable yet"
        } else if above == pairs.len() {
            "agrees"
        } else if above == 0 {
            "disagrees"
        } else if above * 2 > pairs.len() {
            "mostly agrees"
        } else {
            "mostly disagrees"
        },
        if pairs.is_empty() {
            "no setting has the method and a baseline finished".into()
        } else {
            format!(
                "ours averages above {above} of {} baselines, each over the settings both \
                 finished: {}",
                pairs.len(),
                pairs
                    .iter()
                    .map(|(b, n, o, v)| format!("ours {o:.1} vs {b} {v:.1} ({n} settings)"))
                    .collect::<Vec<_>>()
                    .join("; ")
            )
        },
    ));

    // V-B: the method beats every baseline in every setting.
    let mut t = Tally::default();
    for &s in settings {
        let ours = get(cells, s, Method::Ours);
        let top = baselines
            .iter()
            .filter_map(|&b| get(cells, s, b))
            .max_by(|a, b| a.0.total_cmp(&b.0));
        if let (Some(o), Some(b)) = (ours, top) {
            t.add(o, b);
        }
    }
    claims.push((
        "The method beats the best baseline in every setting".into(),
        t.verdict(),
        t.describe(),
    ));

    // V-B: training on target only is slightly better than on source only (Diffuser).
    let t = pairwise(
        settings,
        cells,
        Method::DiffuserTarget,
        cells,
        Method::DiffuserSource,
    );
    claims.push((
        "The target-only Diffuser is slightly better than the source-only one (all 9 in the paper)"
            .into(),
        t.verdict(),
        t.describe(),
    ));

    // V-B: fine-tuning generally performs worse than the source-only Diffuser.
    for ft in [Method::DiffuserFt, Method::CqlFt, Method::BcqFt] {
        let t = pairwise(settings, cells, Method::DiffuserSource, cells, ft);
        let paper = |m| {
            PAPER_TABLE1
                .iter()
                .filter_map(|(s, _)| paper_score(s, m))
                .sum::<f64>()
                / 9.0
        };
        claims.push((
            format!(
                "Fine-tuning ({ft}) is worse than the source-only Diffuser (paper averages {:.1} \
                 against {:.1})",
                paper(ft),
                paper(Method::DiffuserSource)
            ),
            t.verdict(),
            t.describe(),
        ));
    }

    // V-B: DARA struggles in the low-data regime (paper: CQL+DARA below CQL-FT, BCQ+DARA above).
    for (dara, ft, paper_says) in [
        (
            Method::CqlDara,
            Method::CqlFt,
            "CQL+DARA 37.3 below CQL-FT 41.0",
        ),
        (
            Method::BcqDara,
            Method::BcqFt,
            "BCQ+DARA 45.6 above BCQ-FT 40.8",
        ),
    ] {
        let t = pairwise(settings, cells, dara, cells, ft);
        claims.push((
            format!("{dara} beats {ft} (paper: {paper_says} on average; not a claim of the text)"),
            t.verdict(),
            t.describe(),
        ));
    }

    // V-C, Figure 2: each context adds to the one before, and applying the inverse action hurts.
    for (better, worse, what) in [
        (
            Method::ROh,
            Method::R,
            "the one-hot label helps over return only",
        ),
        (
            Method::RDs,
            Method::ROh,
            "the soft dynamics score beats the one-hot label",
        ),
        (
            Method::Ours,
            Method::RDs,
            "the inverse-dynamics context adds to the dynamics score",
        ),
        (
            Method::RDs,
            Method::RDsIa,
            "applying the inverse action to r+ds hurts",
        ),
        (
            Method::Ours,
            Method::RDsIa,
            "the inverse-dynamics context beats applying the inverse action",
        ),
    ] {
        let t = pairwise(settings, cells, better, cells, worse);
        if t.n > 0 {
            claims.push((
                format!(
                    "Figure 2: {what} ({} > {})",
                    ablation_label(better),
                    ablation_label(worse)
                ),
                t.verdict(),
                t.describe(),
            ));
        }
    }

    // Sampling at the target context (w = 0.9) beats ignoring it (w = 0).
    let t = pairwise(settings, cells, Method::Ours, cells_w0, Method::Ours);
    if t.n > 0 {
        claims.push((
            "Guidance towards the target context [1, 1, 0] beats unconditional sampling \
             (implied by the method; the paper reports no w = 0 run)"
                .into(),
            t.verdict(),
            t.describe(),
        ));
    }

    writeln!(w, "| claim | verdict here | evidence |")?;
    writeln!(w, "|---|---|---|")?;
    for (claim, verdict, evidence) in &claims {
        writeln!(w, "| {claim} | **{verdict}** | {evidence} |")?;
    }
    writeln!(w)?;
    let agree = claims.iter().filter(|c| c.1 == "agrees").count();
    let against = claims
        .iter()
        .filter(|c| matches!(c.1, "disagrees" | "mostly disagrees"))
        .count();
    writeln!(
        w,
        "Of {} checks, {agree} agree fully and {against} disagree or mostly disagree (the rest \
         agree mostly, are mixed, or cannot be compared yet).",
        claims.len()
    )?;
    if against == 0 {
        return Ok(());
    }
    writeln!(
        w,
        "\nWhy the results here and the paper's differ is not settled by these runs; the known \
         differences of this setup from \
         the paper's are: (1) budgets orders of magnitude smaller (the Protocol section above \
         lists the training steps of every run), (2) our own SAC-collected datasets instead of \
         D4RL's, 200,000 source transitions instead of about 2,000,000, (3) evaluation over \
         the episode counts listed above instead of 900 per cell, and (4) the `cpu` preset's \
         recipe where it departs from Diffuser's and the paper's settings (docs/recipe.md's \
         first table: learning rate, EMA, return label, the dynamics score's unit). \
         docs/method-diagnostics.md measures where the target context [1, 1, 0] lies relative \
         to the contexts of the target windows the planner was trained on."
    )?;
    Ok(())
}

/// Quantiles [min, 10%, 50%, 90%, max] of one context entry over one dataset's windows.
fn quantiles(ranges: &serde_json::Value, set: &str, entry: &str) -> Option<[f64; 5]> {
    let v = ranges.get(set)?.get(entry)?.as_array()?;
    let q: Vec<f64> = v.iter().filter_map(serde_json::Value::as_f64).collect();
    q.try_into().ok()
}

/// Write where the target context `[1, 1, 0]` lies among the contexts of the target windows the
/// method was trained on (`context_ranges` of its runs' `train/summary.json`).
pub(crate) fn write_context_ranges(
    w: &mut String,
    settings: &[&str],
    ranges: &BTreeMap<String, serde_json::Value>,
) -> std::fmt::Result {
    writeln!(
        w,
        "### Where the target context [1, 1, 0] lies
"
    )?;
    writeln!(
        w,
        "Quantiles of each context entry over the **target** training windows of the method's \
         run (`context_ranges` in its `train/summary.json`; R is the normalized return, ds the \
         dynamics score of Eq. 4, ic the inverse-dynamics context of Eq. 5). Planning asks for \
         R = 1, ds = 1, ic = 0: where R = 1 lies above every target window, the denoiser is \
         asked for a return it only saw on source windows.\n"
    )?;
    writeln!(
        w,
        "| setting | R (50%, 90%, max) | ds (10%, 50%, 90%) | ic (min, 50%) | R = 1 | ds = 1 |"
    )?;
    writeln!(w, "|---|---|---|---|---|---|")?;
    let mut above = (0, 0);
    for &s in settings {
        let Some(r) = ranges.get(s) else { continue };
        let (Some(rq), Some(dq), Some(iq)) = (
            quantiles(r, "target", "return"),
            quantiles(r, "target", "dynamics_score"),
            quantiles(r, "target", "inverse_context"),
        ) else {
            continue;
        };
        above.1 += 1;
        let r_text = if rq[4] < 1.0 {
            above.0 += 1;
            format!("above every target window (max {:.2})", rq[4])
        } else {
            "reached by target windows".to_string()
        };
        let d_text = if dq[3] < 0.995 {
            format!("above 90% of target windows (90%: {:.2})", dq[3])
        } else {
            "inside the top 10%".to_string()
        };
        writeln!(
            w,
            "| {s} | {:.2}, {:.2}, {:.2} | {:.2}, {:.2}, {:.2} | {:.3}, {:.3} | {r_text} | {d_text} |",
            rq[2], rq[3], rq[4], dq[1], dq[2], dq[3], iq[0], iq[2]
        )?;
    }
    if above.1 == 0 {
        writeln!(
            w,
            "| (no finished run of the method with context ranges) | | | | | |"
        )?;
    }
    writeln!(
        w,
        "\nIn {} of {} settings no target window reaches R = 1: the context `[1, 1, 0]` pairs \
         the best source return with target dynamics, a combination absent from the training \
         data, so the planner extrapolates there.",
        above.0, above.1
    )?;
    Ok(())
}

/// Write Figure 3's numbers: mean return per mass and model, and the paper's robustness claim
/// (Section V-D: the model keeps its performance at interpolated masses 8..13) checked.
pub(crate) fn write_sweep(
    w: &mut String,
    result: &offdyn_client::sweep::SweepResult,
) -> std::fmt::Result {
    let labels: Vec<&str> = result
        .config
        .models
        .iter()
        .map(|m| m.label.as_str())
        .collect();
    let at = |label: &str, mass: f64| {
        result
            .points
            .iter()
            .find(|p| p.label == label && (p.mass - mass).abs() < 1e-9)
    };
    write!(w, "| total mass (kg) | context sent |")?;
    for l in &labels {
        write!(w, " {l}: mean return ± std |")?;
    }
    writeln!(w)?;
    writeln!(w, "|---|---|{}", "---|".repeat(labels.len()))?;
    for &m in &result.config.masses {
        let ctx = labels
            .iter()
            .find_map(|l| at(l, m))
            .map(|p| {
                let [r, d, i] = p.context.0;
                format!("[{r:.2}, {d:.2}, {i:.2}]")
            })
            .unwrap_or_default();
        write!(w, "| {m} | {ctx} |")?;
        for l in &labels {
            match at(l, m) {
                Some(p) => write!(
                    w,
                    " {:.0} ± {:.0} ({} ep.) |",
                    p.episode_return.mean, p.episode_return.std, p.completed
                )?,
                None => write!(w, " - |")?,
            }
        }
        writeln!(w)?;
    }
    writeln!(w)?;
    let target = result.config.schedule.target_mass;
    for l in &labels {
        let mean_over = |lo: f64, hi: f64| {
            let v: Vec<f64> = result
                .points
                .iter()
                .filter(|p| p.label == *l && p.mass >= lo && p.mass <= hi)
                .map(|p| p.episode_return.mean)
                .collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        let (Some(t), Some(inter)) = (
            at(l, target).map(|p| p.episode_return.mean),
            mean_over(target + 0.5, result.config.schedule.source_mass - 0.5),
        ) else {
            continue;
        };
        writeln!(
            w,
            "- {l}: mean return {t:.0} at the target mass {target}; {inter:.0} averaged over the \
             interpolated masses ({:.0}% of the target mass's){}",
            100.0 * inter / t.abs().max(1e-9),
            mean_over(0.0, target - 0.5)
                .map(|e| format!("; {e:.0} averaged over the extrapolated masses below {target}"))
                .unwrap_or_default()
        )?;
    }
    if let [first, rest @ ..] = labels.as_slice() {
        for other in rest {
            let mut t = Tally::default();
            for &m in &result.config.masses {
                if let (Some(a), Some(b)) = (at(first, m), at(other, m)) {
                    t.add(
                        (a.episode_return.mean, a.episode_return.std),
                        (b.episode_return.mean, b.episode_return.std),
                    );
                }
            }
            writeln!(
                w,
                "- {first} above {other}: {}.",
                t.describe().replace("settings", "masses")
            )?;
        }
    }
    writeln!(
        w,
        "\nThe paper (Section V-D, Figure 3) reports smooth interpolation: the method keeps its \
         return at the interpolated masses 8-13 and degrades gracefully when extrapolating to \
         3-6."
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(v: f64, sd: f64) -> Cell {
        Cell {
            runs: vec![(v, sd)],
            episodes: vec![(sd, 12)],
        }
    }

    #[test]
    fn paper_table_averages_match_the_paper_row() {
        // The paper's average row: 46.9 47.9 43.9 41.0 40.8 37.3 45.6 74.7.
        let want = [46.9, 47.9, 43.9, 41.0, 40.8, 37.3, 45.6, 74.7];
        for (col, &m) in TABLE1_METHODS.iter().enumerate() {
            let avg = PAPER_TABLE1.iter().map(|(_, r)| r[col]).sum::<f64>() / 9.0;
            assert!(
                (avg - want[col]).abs() < 0.06,
                "{m}: {avg} vs {}",
                want[col]
            );
        }
        assert_eq!(paper_score("hopper-leg-size", Method::Ours), Some(95.9));
        assert_eq!(paper_score("hopper-leg-size", Method::R), None);
    }

    #[test]
    fn tally_counts_clear_wins_and_losses() {
        let mut t = Tally::default();
        t.add((10.0, 1.0), (5.0, 1.0)); // clear win
        t.add((10.0, 3.0), (9.0, 1.0)); // win within noise
        t.add((1.0, 1.0), (5.0, 1.0)); // clear loss
        assert_eq!(
            t,
            Tally {
                n: 3,
                holds: 2,
                clear: 1,
                clearly_fails: 1
            }
        );
        assert_eq!(t.verdict(), "mostly agrees");
        assert_eq!(Tally::default().verdict(), "not comparable yet");
    }

    #[test]
    fn claims_are_computed_from_the_cells() {
        let settings = ["hopper-leg-size", "hopper-foot-friction"];
        let mut cells = Cells::new();
        let mut w0 = Cells::new();
        for (i, s) in settings.iter().enumerate() {
            for (j, &m) in TABLE1_METHODS.iter().enumerate() {
                cells.insert((s.to_string(), m), cell(10.0 + j as f64 + i as f64, 0.1));
            }
            w0.insert((s.to_string(), Method::Ours), cell(1.0, 0.1));
        }
        // Ours loses one setting to BCQ+DARA.
        cells.insert(
            ("hopper-foot-friction".into(), Method::BcqDara),
            cell(50.0, 0.1),
        );
        let mut out = String::new();
        write(&mut out, &settings, &cells, &w0).unwrap();
        assert!(out.contains("| The method beats the best baseline in every setting | **mixed** | holds in 1 of 2 settings"), "{out}");
        assert!(
            out.contains(
                "| hopper-foot-friction | 18.0 | 124.2 | bcq-dara 50.0 | bcq-dara 109.5 |"
            ),
            "{out}"
        );
        assert!(
            out.contains("ours averages above 6 of 7 baselines"),
            "{out}"
        );
        assert!(
            out.contains("ours 17.5 vs bcq-dara 33.0 (2 settings)"),
            "{out}"
        );
        assert!(out.contains("beats unconditional sampling"));
        assert!(
            out.contains("**agrees** | holds in 2 of 2 settings (2 by more"),
            "{out}"
        );
        // No ablation cells: no Figure 2 claims.
        assert!(!out.contains("Figure 2:"));
    }

    #[test]
    fn context_ranges_say_where_the_target_context_lies() {
        let ranges: BTreeMap<String, serde_json::Value> = [(
            "hopper-leg-size".to_string(),
            serde_json::json!({
                "source": {"return": [0, 0.1, 0.5, 0.9, 1], "dynamics_score": [-1, -1, -1, -1, 0],
                           "inverse_context": [0, 0.1, 0.2, 0.3, 0.4]},
                "target": {"return": [0, 0.2, 0.5, 0.6, 0.7], "dynamics_score": [0, 0.4, 0.8, 0.95, 1],
                           "inverse_context": [0.01, 0.02, 0.04, 0.07, 0.2]}
            }),
        )]
        .into();
        let mut out = String::new();
        write_context_ranges(
            &mut out,
            &["hopper-leg-size", "hopper-foot-friction"],
            &ranges,
        )
        .unwrap();
        assert!(
            out.contains("| hopper-leg-size | 0.50, 0.60, 0.70 | 0.40, 0.80, 0.95 | 0.010, 0.040 | above every target window (max 0.70) | above 90% of target windows (90%: 0.95) |"),
            "{out}"
        );
        assert!(out.contains("In 1 of 1 settings"), "{out}");
    }

    #[test]
    fn sweep_numbers_and_the_robustness_check() {
        use offdyn_client::context::{Context, SweepSchedule};
        use offdyn_client::eval::EvalConfig;
        use offdyn_client::stats::Summary;
        use offdyn_client::sweep::{SweepConfig, SweepModel, SweepPoint, SweepResult};
        let summary = |mean: f64, std: f64| Summary {
            n: 2,
            mean,
            std,
            min: mean - std,
            max: mean + std,
        };
        let masses = vec![6.0, 7.0, 10.0, 14.0];
        let mut points = Vec::new();
        for (label, base) in [("ours", 1000.0), ("cql-ft", 100.0)] {
            for &m in &masses {
                points.push(SweepPoint {
                    label: label.into(),
                    model: label.into(),
                    mass: m,
                    env: format!("halfcheetah-mass-{m}"),
                    context: Context::TARGET,
                    completed: 2,
                    failed: 0,
                    episode_return: summary(base * m / 7.0, 10.0),
                    normalized_score: summary(1.0, 0.1),
                    run_dir: format!("{label}/mass-{m}"),
                });
            }
        }
        let result = SweepResult {
            command: "sweep".into(),
            config: SweepConfig {
                models: ["ours", "cql-ft"]
                    .iter()
                    .map(|l| SweepModel {
                        label: l.to_string(),
                        model: l.to_string(),
                    })
                    .collect(),
                masses,
                schedule: SweepSchedule::default(),
                eval: EvalConfig::new("ours", "halfcheetah-total-mass"),
            },
            servers: vec![],
            models: vec![],
            git_revision: "x".into(),
            started_unix: 0,
            points,
            plot: "sweep.png".into(),
        };
        let mut out = String::new();
        write_sweep(&mut out, &result).unwrap();
        assert!(
            out.contains("| 7 | [1.00, 1.00, 0.00] | 1000 ± 10 (2 ep.) | 100 ± 10 (2 ep.) |"),
            "{out}"
        );
        // Interpolated masses: only 10 (14 is the source mass) -> 1429 = 143% of 1000.
        assert!(out.contains("- ours: mean return 1000 at the target mass 7; 1429 averaged over the interpolated masses (143% of the target mass's); 857 averaged over the extrapolated masses below 7"), "{out}");
        assert!(
            out.contains("- ours above cql-ft: holds in 4 of 4 masses"),
            "{out}"
        );
    }
}
