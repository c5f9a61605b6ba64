//! The robustness sweep of the paper's Section V-D (Figure 3): HalfCheetah with total mass
//! 3..14 kg, each model evaluated at every mass with the context of [`SweepSchedule`]
//! (interpolated between the target context at 7 kg and the source context at 14 kg, held at
//! the target context below 7 kg); the mean returns go to `points.json` and `sweep.png`.

use std::path::Path;

use offdyn_envs::halfcheetah_mass;
use serde::{Deserialize, Serialize};

use crate::ClientError;
use crate::context::{Context, SweepSchedule};
use crate::eval::{EvalConfig, check_dims, prepare, run_eval};
use crate::grpc::{Pool, RemoteModel};
use crate::output::{git_revision, prepare_run_dir, unix_time, write_json_atomic};
use crate::plot::{Line, plot_sweep};
use crate::stats::Summary;

/// The paper's masses: 3..=14 kg.
pub const PAPER_MASSES: [f64; 12] = [
    3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0,
];

/// One line of the plot: a served model under a label.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SweepModel {
    /// Legend label (and sub-directory name).
    pub label: String,
    /// Model name on the server.
    pub model: String,
}

impl std::str::FromStr for SweepModel {
    type Err = ClientError;

    /// `LABEL=NAME`, or `NAME` (labelled by its name).
    fn from_str(s: &str) -> Result<Self, ClientError> {
        let (label, model) = match s.split_once('=') {
            Some((l, m)) => (l.trim(), m.trim()),
            None => (s.trim(), s.trim()),
        };
        let ok = |x: &str| {
            !x.is_empty()
                && x.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.+".contains(c))
        };
        if !ok(label) || !ok(model) {
            return Err(ClientError::invalid(
                "--model",
                format!(
                    "{s:?}: expected NAME or LABEL=NAME using letters, digits, '-', '_', '.', '+'"
                ),
            ));
        }
        Ok(SweepModel {
            label: label.to_string(),
            model: model.to_string(),
        })
    }
}

/// What to sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepConfig {
    /// The models (one line each).
    pub models: Vec<SweepModel>,
    /// Total masses (kg).
    pub masses: Vec<f64>,
    /// Which context at which mass.
    pub schedule: SweepSchedule,
    /// Episodes, seeds, concurrency, steps, overrides (its `model`, `env` and `context` are
    /// replaced for every point).
    pub eval: EvalConfig,
}

impl SweepConfig {
    /// Check the models, masses and schedule.
    pub fn validate(&self) -> Result<(), ClientError> {
        if self.models.is_empty() {
            return Err(ClientError::invalid("--model", "give at least one model"));
        }
        let mut labels = std::collections::BTreeSet::new();
        if let Some(m) = self
            .models
            .iter()
            .find(|m| !labels.insert(m.label.as_str()))
        {
            return Err(ClientError::invalid(
                "--model",
                format!("label `{}` is given twice", m.label),
            ));
        }
        if self.masses.is_empty() {
            return Err(ClientError::invalid("--masses", "give at least one mass"));
        }
        for &m in &self.masses {
            halfcheetah_mass(m).map_err(|e| ClientError::invalid("--masses", e.to_string()))?;
        }
        self.schedule.validate()?;
        self.eval.validate()
    }
}

/// One point of the plot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepPoint {
    /// Model label.
    pub label: String,
    /// Model name.
    pub model: String,
    /// Total mass (kg).
    pub mass: f64,
    /// Env variant evaluated.
    pub env: String,
    /// Context sent.
    pub context: Context,
    /// Completed episodes.
    pub completed: usize,
    /// Failed episodes.
    pub failed: usize,
    /// Returns of the completed episodes.
    #[serde(rename = "return")]
    pub episode_return: Summary,
    /// Normalized scores (HalfCheetah's D4RL constants at every mass).
    pub normalized_score: Summary,
    /// Run directory of this point.
    pub run_dir: String,
}

/// `points.json` of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepResult {
    /// Always `sweep`.
    pub command: String,
    /// The configuration.
    pub config: SweepConfig,
    /// Servers used.
    pub servers: Vec<String>,
    /// The models, from `GetModel`.
    pub models: Vec<RemoteModel>,
    /// Revision of the client's checkout.
    pub git_revision: String,
    /// Start, seconds since the Unix epoch.
    pub started_unix: u64,
    /// Every point, model-major, masses in the order given.
    pub points: Vec<SweepPoint>,
    /// The plot, relative to the run directory.
    pub plot: String,
}

/// Points file name.
pub const POINTS_FILE: &str = "points.json";
/// Plot file name.
pub const PLOT_FILE: &str = "sweep.png";

/// Run the sweep into `out`: `<label>/mass-<m>/` per point (an evaluation run directory),
/// `points.json` and `sweep.png`. Every model is checked (exists, HalfCheetah dims) before any
/// episode starts.
pub async fn run_sweep(
    pool: &Pool,
    config: &SweepConfig,
    out: &Path,
    overwrite: bool,
    progress: bool,
) -> Result<SweepResult, ClientError> {
    config.validate()?;
    prepare_run_dir(out, POINTS_FILE, overwrite)?;
    let probe = halfcheetah_mass(PAPER_MASSES[0])
        .map_err(|e| ClientError::invalid("--masses", e.to_string()))?;
    let mut models = Vec::new();
    for m in &config.models {
        let info = pool.get_model(&m.model).await?;
        check_dims(&probe, &info)?;
        models.push(info);
    }
    let started_unix = unix_time();
    let mut points = Vec::new();
    for m in &config.models {
        for &mass in &config.masses {
            let variant = halfcheetah_mass(mass)
                .map_err(|e| ClientError::invalid("--masses", e.to_string()))?;
            let context = config.schedule.context_at(mass);
            let eval = EvalConfig {
                model: m.model.clone(),
                env: variant.name.clone(),
                context: Some(context),
                ..config.eval.clone()
            };
            let prepared = prepare(pool, &eval).await?;
            let dir = out.join(&m.label).join(format!("mass-{mass}"));
            let s = run_eval(pool, &prepared, &eval, &dir, overwrite, progress).await?;
            tracing::info!(label = %m.label, mass, mean_return = s.episode_return.mean, "sweep point done");
            points.push(SweepPoint {
                label: m.label.clone(),
                model: m.model.clone(),
                mass,
                env: variant.name,
                context,
                completed: s.episodes.completed,
                failed: s.episodes.failed,
                episode_return: s.episode_return,
                normalized_score: s.normalized_score,
                run_dir: dir.strip_prefix(out).unwrap_or(&dir).display().to_string(),
            });
        }
    }
    let result = SweepResult {
        command: "sweep".into(),
        config: config.clone(),
        servers: pool.addrs(),
        models,
        git_revision: git_revision(),
        started_unix,
        points,
        plot: PLOT_FILE.into(),
    };
    write_json_atomic(&out.join(POINTS_FILE), &result)?;
    plot_points(&result, &out.join(PLOT_FILE))?;
    Ok(result)
}

/// Draw `sweep.png` from a sweep's points (mean return +- std against mass, one line per label).
pub fn plot_points(result: &SweepResult, path: &Path) -> Result<(), ClientError> {
    let lines: Vec<Line> = result
        .config
        .models
        .iter()
        .map(|m| Line {
            label: m.label.clone(),
            points: result
                .points
                .iter()
                .filter(|p| p.label == m.label && p.completed > 0)
                .map(|p| (p.mass, p.episode_return.mean, p.episode_return.std))
                .collect(),
        })
        .collect();
    let s = &result.config.schedule;
    plot_sweep(
        path,
        "HalfCheetah: mean return against total mass",
        &lines,
        (s.target_mass, s.source_mass),
    )
}

/// Human-readable table of a sweep.
pub fn report(r: &SweepResult, out: &Path) -> String {
    let mut t = format!(
        "sweep: {} model(s) x {} masses via {}\n",
        r.config.models.len(),
        r.config.masses.len(),
        r.servers.join(", ")
    );
    t.push_str(
        "label            mass  context               return (mean +- std)   score   ok/failed\n",
    );
    for p in &r.points {
        t.push_str(&format!(
            "{:<16} {:>5} {:<21} {:>10.2} +- {:<8.2} {:>7.2}   {}/{}\n",
            p.label,
            p.mass,
            format!(
                "[{:.3}, {:.3}, {:.3}]",
                p.context.0[0], p.context.0[1], p.context.0[2]
            ),
            p.episode_return.mean,
            p.episode_return.std,
            p.normalized_score.mean,
            p.completed,
            p.failed
        ));
    }
    t.push_str(&format!(
        "wrote {} and {}\n",
        out.join(POINTS_FILE).display(),
        out.join(PLOT_FILE).display()
    ));
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_labels_parse() {
        let m: SweepModel = "ours=cheetah-r+ds+id".parse().expect("valid");
        assert_eq!(
            (m.label.as_str(), m.model.as_str()),
            ("ours", "cheetah-r+ds+id")
        );
        let m: SweepModel = "cheetah".parse().expect("valid");
        assert_eq!(m.label, "cheetah");
        assert!("a b=c".parse::<SweepModel>().is_err());
        assert!("=c".parse::<SweepModel>().is_err());
    }
}
