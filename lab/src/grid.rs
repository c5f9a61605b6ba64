//! The grid file (`experiments/<name>.json`): blocks of settings x methods x seeds, in index
//! order.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use offdyn_envs::Registry;
use serde::{Deserialize, Serialize};

use crate::budget::BudgetName;
use crate::error::{Context as _, Result, bail};
use crate::method::Method;
use crate::variants::trainable;

fn default_datasets_dir() -> PathBuf {
    PathBuf::from("runs/datasets")
}

/// One cross product of the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Block {
    /// Table 1 settings (names of `envs/variants.json`), or variants of the grid's variants
    /// file.
    pub settings: Vec<String>,
    /// Methods.
    pub methods: Vec<Method>,
    /// Training seeds.
    pub seeds: Vec<u64>,
}

/// A grid file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    /// Name (default run directory: `runs/experiments/<name>`).
    pub name: String,
    /// What the grid is for.
    #[serde(default)]
    pub about: String,
    /// Budget of every run.
    pub budget: BudgetName,
    /// Multiplier of the budget's training updates (the denoiser's, the offline baselines'
    /// pre-training and fine-tuning, the value-guided Diffuser's), e.g. 0.25 or 3: one point of
    /// a learning curve per grid. The classifier, inverse model and DARA keep the budget's
    /// counts. Absent: 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
    /// Where the datasets are (relative to the working directory).
    #[serde(default = "default_datasets_dir")]
    pub datasets_dir: PathBuf,
    /// A variants file (`envs/variants.json`'s schema, docs/variants.md) whose variants the
    /// settings may name besides Table 1's, to train and evaluate in; in the file, relative to
    /// the grid file ([`Grid::load`] resolves it). Absent: Table 1's settings only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variants: Option<PathBuf>,
    /// The cross products.
    pub blocks: Vec<Block>,
}

/// One run of a grid.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunKey {
    /// Table 1 setting.
    pub setting: String,
    /// Method.
    pub method: Method,
    /// Training seed.
    pub seed: u64,
}

impl RunKey {
    /// The run directory's name: `<setting>__<method>__seed<k>`.
    pub fn dir_name(&self) -> String {
        format!("{}__{}__seed{}", self.setting, self.method, self.seed)
    }
}

impl Grid {
    /// Reads and validates a grid file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read grid {}", path.display()))?;
        let mut grid: Grid = serde_json::from_str(&text)
            .with_context(|| format!("grid {}: invalid", path.display()))?;
        if let Some(v) = &grid.variants
            && v.is_relative()
        {
            grid.variants = Some(path.parent().unwrap_or(Path::new("")).join(v));
        }
        grid.runs()
            .with_context(|| format!("grid {}", path.display()))?;
        Ok(grid)
    }

    /// Every run, in index order (seed first, then block, setting, method; no duplicates).
    pub fn runs(&self) -> Result<Vec<RunKey>> {
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            bail!(
                "name {:?}: use letters, digits, '-', '_', '.' (it names a directory)",
                self.name
            );
        }
        if let Some(x) = self.scale
            && !(x.is_finite() && x > 0.0)
        {
            bail!("scale must be a positive number, got {x}");
        }
        if self.blocks.is_empty() {
            bail!("blocks: give at least one block");
        }
        let valid = offdyn_envs::table1_names();
        // The variants file is validated in full, named settings or not.
        let registry = self.registry()?;
        let mut keyed = Vec::new();
        for (b, block) in self.blocks.iter().enumerate() {
            if block.settings.is_empty() || block.methods.is_empty() || block.seeds.is_empty() {
                bail!("blocks[{b}]: settings, methods and seeds must each be non-empty");
            }
            for s in &block.settings {
                if let Some(r) = &registry
                    && r.user_variants().iter().any(|u| u.name == *s)
                {
                    trainable(r, s).with_context(|| format!("blocks[{b}].settings"))?;
                } else if !valid.contains(&s.as_str()) {
                    if let Some(f) = &self.variants {
                        bail!(
                            "blocks[{b}].settings: unknown setting {s:?}; the Table 1 settings are \
                             {}, and the variants of {} are {}",
                            valid.join(", "),
                            f.display(),
                            registry.as_ref().map_or_else(String::new, |r| r
                                .user_variants()
                                .iter()
                                .map(|u| u.name.as_str())
                                .collect::<Vec<_>>()
                                .join(", "))
                        );
                    }
                    bail!(
                        "blocks[{b}].settings: unknown setting {s:?}; the Table 1 settings are {}",
                        valid.join(", ")
                    );
                }
            }
            for &seed in &block.seeds {
                for (si, s) in block.settings.iter().enumerate() {
                    for (mi, &m) in block.methods.iter().enumerate() {
                        keyed.push((
                            (seed, b, si, mi),
                            RunKey {
                                setting: s.clone(),
                                method: m,
                                seed,
                            },
                        ));
                    }
                }
            }
        }
        keyed.sort_by_key(|(k, _)| *k);
        let mut seen = BTreeSet::new();
        Ok(keyed
            .into_iter()
            .map(|(_, r)| r)
            .filter(|r| seen.insert(r.dir_name()))
            .collect())
    }

    /// The source and target dataset paths of `setting`.
    pub fn datasets(&self, setting: &str) -> Result<(PathBuf, PathBuf)> {
        let v = match (offdyn_envs::variant(setting), &self.variants) {
            (Ok(v), _) => v,
            (Err(_), Some(f)) => Registry::with_file(f)?.variant(setting)?,
            (Err(e), None) => return Err(e.into()),
        };
        Ok((
            self.datasets_dir
                .join(format!("{}-medium-expert.hdf5", v.kind.name())),
            self.datasets_dir.join(format!("{setting}-target.hdf5")),
        ))
    }

    /// The registry of the grid's variants file, when it has one (validated in full).
    pub fn registry(&self) -> Result<Option<Registry>> {
        Ok(match &self.variants {
            Some(f) => Some(Registry::with_file(f)?),
            None => None,
        })
    }

    /// The default run directory: `runs/experiments/<name>`.
    pub fn default_runs_dir(&self) -> PathBuf {
        PathBuf::from("runs/experiments").join(&self.name)
    }
}

/// Which of `key`'s datasets are missing, as a message, or `None` when both exist.
pub(crate) fn missing_data(grid: &Grid, key: &RunKey) -> Result<Option<String>> {
    let (s, t) = grid.datasets(&key.setting)?;
    let missing: Vec<String> = [s, t]
        .iter()
        .filter(|p| !p.is_file())
        .map(|p| p.display().to_string())
        .collect();
    Ok((!missing.is_empty()).then(|| {
        format!(
            "{} missing (collect it with `offdyn collect`)",
            missing.join(" and ")
        )
    }))
}
