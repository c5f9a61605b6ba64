//! The datasets of a run: reading and checking them, fitting the normalizers, and the normalized,
//! windowed form the stages train on.

use std::path::Path;

use offdyn_data::Dataset;
use offdyn_data::Normalizer;
use offdyn_data::WindowIndex;
use offdyn_data::window_index;

use crate::ModelError;
use crate::bundle::sha256_file;

/// A dataset prepared for training: transitions normalized, windows indexed.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The raw dataset.
    pub data: Dataset,
    /// Its padded windows.
    pub windows: WindowIndex,
    /// Normalized observations.
    pub obs: Vec<f32>,
    /// Normalized actions.
    pub act: Vec<f32>,
    /// Normalized next observations.
    pub next_obs: Vec<f32>,
}

impl Prepared {
    /// Normalize `data` with the given normalizers and index its windows.
    pub fn new(data: Dataset, horizon: usize, obs_n: &Normalizer, act_n: &Normalizer) -> Self {
        let windows = window_index(&data, horizon);
        let mut obs = data.observations.clone();
        let mut act = data.actions.clone();
        let mut next_obs = data.next_observations.clone();
        obs_n.normalize(&mut obs);
        obs_n.normalize(&mut next_obs);
        act_n.normalize(&mut act);
        Prepared {
            data,
            windows,
            obs,
            act,
            next_obs,
        }
    }
}

/// Check a dataset fits the run: dimensions agree with the other dataset and, when its metadata
/// names an env, the env family matches the config's.
pub fn check_dataset(
    path: &Path,
    ds: &Dataset,
    env: &str,
    obs_dim: usize,
    act_dim: usize,
) -> Result<(), ModelError> {
    if ds.obs_dim != obs_dim || ds.act_dim != act_dim {
        return Err(ModelError::Config(format!(
            "dataset {} has obs_dim {} / act_dim {}, expected {obs_dim} / {act_dim}",
            path.display(),
            ds.obs_dim,
            ds.act_dim
        )));
    }
    if ds.is_empty() {
        return Err(ModelError::Config(format!(
            "dataset {} is empty",
            path.display()
        )));
    }
    let family = |s: &str| -> String {
        let s = s.to_ascii_lowercase().replace(['_', ' '], "-");
        for f in ["halfcheetah", "hopper", "walker2d", "ant"] {
            if s.replace('-', "").contains(f) {
                return f.to_string();
            }
        }
        s
    };
    let meta_env = ds
        .metadata
        .get("env")
        .or_else(|| ds.metadata.get("base_env"))
        .and_then(|v| v.as_str());
    if let Some(m) = meta_env
        && family(m) != family(env)
    {
        return Err(ModelError::Config(format!(
            "dataset {} was collected in env `{m}`, but this run is for `{env}`",
            path.display()
        )));
    }
    Ok(())
}

/// Read an HDF5 dataset, naming the file in the error.
pub fn read_dataset(path: &Path) -> Result<Dataset, ModelError> {
    offdyn_data::read_hdf5(path)
        .map_err(|e| ModelError::Config(format!("dataset {}: {e}", path.display())))
}

/// Fit the joint normalizers on source ∪ target transitions.
pub fn fit_normalizers(
    source: &Dataset,
    target: &Dataset,
) -> Result<(Normalizer, Normalizer), ModelError> {
    fit_normalizers_over(&[source, target])
}

/// Fit the observation and action normalizers on the transitions of all `sets` together
/// (dimensions from the first).
pub(crate) fn fit_normalizers_over(
    sets: &[&Dataset],
) -> Result<(Normalizer, Normalizer), ModelError> {
    let (o, a) = sets.first().map_or((0, 0), |d| (d.obs_dim, d.act_dim));
    let obs: Vec<f32> = sets
        .iter()
        .flat_map(|d| d.observations.iter().copied())
        .collect();
    let act: Vec<f32> = sets
        .iter()
        .flat_map(|d| d.actions.iter().copied())
        .collect();
    let on = Normalizer::fit(&obs, o)
        .map_err(|e| ModelError::Config(format!("observation normalizer: {e}")))?;
    let an = Normalizer::fit(&act, a)
        .map_err(|e| ModelError::Config(format!("action normalizer: {e}")))?;
    Ok((on, an))
}

/// The provenance entry of the dataset `data` read from `path`: its path, the file's SHA-256,
/// the content's ([`Dataset::content_sha256`]: equal for equal transitions across machines and
/// HDF5 versions, where the file's bytes need not be), the revision that collected it (from
/// its metadata, when recorded) and its size.
pub(crate) fn dataset_entry(path: &Path, data: &Dataset) -> Result<serde_json::Value, ModelError> {
    Ok(serde_json::json!({
        "path": path.display().to_string(),
        "sha256": sha256_file(path)?,
        "content_sha256": data.content_sha256(),
        "collected_at_revision": data.metadata.get("revision").cloned().unwrap_or(serde_json::Value::Null),
        "transitions": data.len(),
    }))
}
