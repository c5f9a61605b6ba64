//! The cells of the results tables, and the method lists and labels every section shares.

use std::collections::BTreeMap;

use offdyn_client::stats::{mean, std_dev};

use crate::method::Method;
use crate::rundir::TrainSpec;
use crate::scan::FoundRun;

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
pub(crate) const W0: f32 = 0.0;

/// The configured guidance a finished conditional-planner run sampled at: the summary's
/// (from `GetModel`), else its training config's (summaries written before `guidance`).
pub(crate) fn configured_guidance(r: &FoundRun) -> Option<f32> {
    let s = r.summary.as_ref()?;
    s.guidance.or(match &r.run.spec.train {
        TrainSpec::Diffusion(c) => Some(c.guidance),
        _ => None,
    })
}

/// `0.9` or `0.5, 0.9` (every distinct value, sorted).
pub(crate) fn list_w(ws: &[f32]) -> String {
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

/// The ablation's name of `m` (the method is `r+ds+id` there).
pub(crate) fn ablation_label(m: Method) -> &'static str {
    match m {
        Method::Ours => "r+ds+id",
        other => other.name(),
    }
}

/// One cell of a results table: the finished runs of a (setting, method).
#[derive(Debug, Clone, Default)]
pub(crate) struct Cell {
    /// Per run: mean normalized score, std over its evaluation seeds.
    pub(crate) runs: Vec<(f64, f64)>,
    /// Per run: std over its episodes and the number of episodes.
    pub(crate) episodes: Vec<(f64, usize)>,
}

impl Cell {
    pub(crate) fn mean(&self) -> Option<f64> {
        mean(&self.runs.iter().map(|r| r.0).collect::<Vec<_>>())
    }
    /// Std over training seeds, or (one run) over its evaluation seeds.
    pub(crate) fn std(&self) -> f64 {
        match self.runs.as_slice() {
            [one] => one.1,
            many => std_dev(&many.iter().map(|r| r.0).collect::<Vec<_>>()).unwrap_or(0.0),
        }
    }
    /// Standard error of the cell's mean: over training seeds with several seeds, over the
    /// run's episodes with one (`stats::sem_from_std`: the sample std over sqrt(n)).
    pub(crate) fn sem(&self) -> f64 {
        match (self.runs.as_slice(), self.episodes.as_slice()) {
            ([_], [(sd, n)]) => offdyn_client::stats::sem_from_std(*sd, *n),
            (many, _) => offdyn_client::stats::sem_from_std(self.std(), many.len()),
        }
    }
    /// Episodes per run (the smallest, when runs differ).
    pub(crate) fn episodes_per_run(&self) -> usize {
        self.episodes.iter().map(|e| e.1).min().unwrap_or(0)
    }
    pub(crate) fn push(
        &mut self,
        score: &offdyn_client::stats::Summary,
        over_seeds: &offdyn_client::stats::Summary,
    ) {
        self.runs.push((score.mean, over_seeds.std));
        self.episodes.push((score.std, score.n));
    }
    pub(crate) fn render(&self) -> Option<String> {
        let m = self.mean()?;
        Some(if self.runs.len() == 1 {
            format!("{m:.1} ± {:.1}†", self.std())
        } else {
            format!("{m:.1} ± {:.1} ({} seeds)", self.std(), self.runs.len())
        })
    }
}

/// Cells keyed by (setting, method).
pub(crate) type CellMap = BTreeMap<(String, Method), Cell>;

/// Every finished run's result, as cells: at the configured guidance and at w = 0.
#[derive(Debug, Default)]
pub(crate) struct Cells {
    /// At each bundle's configured guidance.
    pub(crate) at_w: CellMap,
    /// At w = 0, for runs that have it.
    pub(crate) w0: CellMap,
    /// The configured guidance weights, per method.
    pub(crate) configured_w: BTreeMap<Method, Vec<f32>>,
}

impl Cells {
    /// The cells of the finished runs among `runs`.
    pub(crate) fn of(runs: &[FoundRun]) -> Cells {
        let mut c = Cells::default();
        for r in runs {
            if let Some(s) = &r.summary {
                c.at_w
                    .entry((s.key.setting.clone(), s.key.method))
                    .or_default()
                    .push(&s.normalized_score, &s.normalized_score_over_eval_seeds);
                if let Some(g) = s.at_guidance(W0) {
                    c.w0.entry((s.key.setting.clone(), s.key.method))
                        .or_default()
                        .push(&g.normalized_score, &g.normalized_score_over_eval_seeds);
                }
                if let Some(w) = configured_guidance(r) {
                    c.configured_w.entry(s.key.method).or_default().push(w);
                }
            }
        }
        c
    }

    /// Whether the method has any result at w = 0.
    pub(crate) fn ours_w0(&self) -> bool {
        self.w0.keys().any(|(_, m)| *m == Method::Ours)
    }

    /// The method's configured guidance weights, listed.
    pub(crate) fn ours_w(&self) -> String {
        list_w(
            self.configured_w
                .get(&Method::Ours)
                .map_or(&[][..], Vec::as_slice),
        )
    }
}
