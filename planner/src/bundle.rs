//! The model bundle: a directory that alone is enough to plan.
//!
//! Layout (format version 1):
//! - `manifest.json`: [`Manifest`] (serde, unknown fields refused);
//! - `denoiser.bpk`: the temporal U-Net weights (EMA weights for trained models), a burn
//!   `ModuleRecord` in the burnpack format;
//! - `classifier.bpk`, `inverse.bpk`: the dynamics classifier and target inverse model.
//!
//! The manifest records each weight file's SHA-256 and parameter count; loading refuses a
//! bundle whose files are missing, whose hashes differ (corrupt), or whose weights do not fit
//! the shapes the manifest describes. Bundles are written to a temporary sibling directory and
//! renamed into place, so a reader never sees half a bundle.

use std::fs;
use std::path::{Path, PathBuf};

use crate::normalize::Normalizer;
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::api::{CandidateRule, ModelInfo, PlannerKind};
use crate::context::{ContextModels, ContextSet, ContextStats, context_mlp_configs};
use crate::diffusion::{DiffusionConfig, Sampler};
use crate::error::ModelError;
use crate::nn::{Mlp, MlpConfig};
use crate::preset::Preset;
use crate::unet::{TemporalUnet, UnetConfig};

/// Manifest file name inside a bundle.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Denoiser weights file name.
pub const DENOISER_FILE: &str = "denoiser.bpk";
/// Classifier weights file name.
pub const CLASSIFIER_FILE: &str = "classifier.bpk";
/// Inverse-dynamics weights file name.
pub const INVERSE_FILE: &str = "inverse.bpk";
/// Bundle format version written by this crate.
pub const FORMAT_VERSION: u32 = 1;

/// Sampling defaults of a planner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuidanceDefaults {
    /// Classifier-free guidance weight w in `eps_u + w (eps_c - eps_u)` (paper: 0.9).
    pub weight: f32,
    /// Default reverse steps (at most `diffusion.n_steps`; fewer means respaced DDPM).
    pub steps: usize,
    /// Default candidates per request.
    pub candidates: usize,
    /// Largest candidates per request accepted.
    pub max_candidates: usize,
    /// Default sampler (absent in older manifests: DDPM, their behaviour).
    #[serde(default)]
    pub sampler: Sampler,
    /// How a request's candidates become its plan (absent in older manifests: the best by
    /// dynamics score, their behaviour).
    #[serde(default)]
    pub candidate_rule: CandidateRule,
}

/// The two context MLPs and the statistics that turn their outputs into contexts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContextModelsManifest {
    /// Dynamics classifier shape.
    pub classifier: MlpConfig,
    /// Inverse dynamics shape.
    pub inverse: MlpConfig,
    /// Min-max statistics, kappa and return scale.
    pub stats: ContextStats,
}

/// One weight file of a bundle (the default, all empty, stands until the bundle is written).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeightFile {
    /// File name inside the bundle.
    pub file: String,
    /// Lower-case hex SHA-256 of the file.
    pub sha256: String,
    /// Number of scalar parameters.
    pub params: usize,
}

/// Weight files of a diffusion planner bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BundleWeights {
    /// The denoiser.
    pub denoiser: WeightFile,
    /// The dynamics classifier.
    pub classifier: WeightFile,
    /// The inverse dynamics model.
    pub inverse: WeightFile,
}

/// `manifest.json` of a bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Bundle format version ([`FORMAT_VERSION`]).
    pub format_version: u32,
    /// Kind of model.
    pub kind: PlannerKind,
    /// Env variant name the model was trained for (e.g. `hopper-foot-friction`).
    pub env: String,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Planning horizon H.
    pub horizon: usize,
    /// Size preset.
    pub preset: Preset,
    /// Context set.
    pub context_set: ContextSet,
    /// U-Net shape.
    pub unet: UnetConfig,
    /// Diffusion settings.
    pub diffusion: DiffusionConfig,
    /// Observation normalizer (fitted on source and target).
    pub obs_normalizer: Normalizer,
    /// Action normalizer (fitted on source and target).
    pub act_normalizer: Normalizer,
    /// Context models and statistics.
    pub context_models: ContextModelsManifest,
    /// Sampling defaults.
    pub guidance: GuidanceDefaults,
    /// Weight files and their hashes.
    pub weights: BundleWeights,
    /// Command, config, dataset hashes, steps, seed, git revision, measured score.
    pub provenance: serde_json::Value,
}

impl Manifest {
    /// Check the manifest is self-consistent (dims, shapes, defaults).
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        check_header(
            self.format_version,
            self.kind,
            PlannerKind::ConditionalDiffusion,
            "a diffusion planner",
            self.obs_dim,
            self.act_dim,
        )?;
        if self.unet.transition_dim != self.obs_dim + self.act_dim {
            return bad(format!(
                "unet.transition_dim {} != obs_dim {} + act_dim {}",
                self.unet.transition_dim, self.obs_dim, self.act_dim
            ));
        }
        self.unet.validate(self.horizon)?;
        self.diffusion.validate()?;
        let (o, a) = (self.obs_dim, self.act_dim);
        check_normalizers(&self.obs_normalizer, &self.act_normalizer, o, a)?;
        let (c, i) = context_mlp_configs(self.obs_dim, self.act_dim, &[]);
        let cm = &self.context_models;
        if cm.classifier.input != c.input || cm.classifier.output != 1 {
            return bad(format!(
                "context_models.classifier must map {} inputs to 1, got {} -> {}",
                c.input, cm.classifier.input, cm.classifier.output
            ));
        }
        if cm.inverse.input != i.input || cm.inverse.output != self.act_dim {
            return bad(format!(
                "context_models.inverse must map {} inputs to {}, got {} -> {}",
                i.input, self.act_dim, cm.inverse.input, cm.inverse.output
            ));
        }
        cm.stats.validate(self.act_dim)?;
        let g = &self.guidance;
        if !g.weight.is_finite() {
            return bad("guidance.weight must be finite".into());
        }
        if g.steps == 0 || g.steps > self.diffusion.n_steps {
            return bad(format!(
                "guidance.steps {} must be in 1..={}",
                g.steps, self.diffusion.n_steps
            ));
        }
        g.sampler
            .validate()
            .map_err(|e| ModelError::Config(format!("guidance.{e}")))?;
        if g.candidates == 0 || g.candidates > g.max_candidates {
            return bad(format!(
                "guidance.candidates {} must be in 1..=max_candidates {}",
                g.candidates, g.max_candidates
            ));
        }
        Ok(())
    }

    /// The service-facing description of this model.
    pub fn info(&self, name: &str) -> ModelInfo {
        ModelInfo {
            name: name.to_string(),
            kind: self.kind,
            env: self.env.clone(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            horizon: self.horizon,
            default_steps: self.guidance.steps,
            max_steps: self.diffusion.n_steps,
            default_guidance: self.guidance.weight,
            default_noise_scale: self.diffusion.noise_scale,
            default_candidate_rule: Some(self.guidance.candidate_rule),
            preset: self.preset.name().to_string(),
            context_set: self.context_set.name().to_string(),
            provenance: self.provenance.clone(),
            state_bounds: Some(crate::api::StateBounds::of_normalizer(&self.obs_normalizer)),
        }
    }
}

/// Everything a diffusion planner is made of, in memory.
#[derive(Debug)]
pub struct PlannerParts {
    /// The manifest (its `weights` are filled in when written).
    pub manifest: Manifest,
    /// The denoiser.
    pub unet: TemporalUnet,
    /// The context models.
    pub context: ContextModels,
}

/// A [`ModelError::Bundle`] naming `path`.
pub fn bundle_err(path: &Path, message: impl Into<String>) -> ModelError {
    ModelError::Bundle {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// The checks every bundle manifest starts with: the format version, the `kind` (`want`,
/// described as `what` in the error), and positive dimensions.
pub fn check_header(
    format_version: u32,
    kind: PlannerKind,
    want: PlannerKind,
    what: &str,
    obs_dim: usize,
    act_dim: usize,
) -> Result<(), ModelError> {
    let bad = |m: String| Err(ModelError::Config(m));
    if format_version != FORMAT_VERSION {
        return bad(format!(
            "format_version {format_version} is not supported (this build reads {FORMAT_VERSION})"
        ));
    }
    if kind != want {
        return bad(format!("kind {kind:?} is not {what} bundle"));
    }
    if obs_dim == 0 || act_dim == 0 {
        return bad(format!(
            "obs_dim {obs_dim} and act_dim {act_dim} must be positive"
        ));
    }
    Ok(())
}

/// Both normalizers of a manifest are valid and as wide as the observations and actions.
pub fn check_normalizers(
    obs_normalizer: &Normalizer,
    act_normalizer: &Normalizer,
    obs_dim: usize,
    act_dim: usize,
) -> Result<(), ModelError> {
    for (name, n, dim) in [
        ("obs_normalizer", obs_normalizer, obs_dim),
        ("act_normalizer", act_normalizer, act_dim),
    ] {
        n.validate()
            .map_err(|e| ModelError::Config(format!("{name}: {e}")))?;
        if n.dim != dim {
            return Err(ModelError::Config(format!("{name}.dim {} != {dim}", n.dim)));
        }
    }
    Ok(())
}

/// The lowercase hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// Hex SHA-256 of a file (dataset hashes in run directories use the same function).
pub fn sha256_file(path: &Path) -> Result<String, ModelError> {
    let bytes = fs::read(path).map_err(|e| bundle_err(path, format!("cannot read: {e}")))?;
    Ok(sha256_hex(&bytes))
}

/// The burnpack bytes of `module`'s record (`path` names the file in errors).
pub fn record_bytes<M: Module>(module: M, path: &Path) -> Result<Vec<u8>, ModelError> {
    let bytes = module
        .into_record()
        .into_bytes()
        .map_err(|e| bundle_err(path, format!("cannot serialize weights: {e}")))?;
    Ok(bytes.to_vec())
}

/// Writes `bytes` as `file` in `dir` and gives its [`WeightFile`] entry: name, hash and
/// parameter count.
pub fn weight_file(
    dir: &Path,
    file: &str,
    bytes: &[u8],
    params: usize,
) -> Result<WeightFile, ModelError> {
    let path = dir.join(file);
    fs::write(&path, bytes).map_err(|e| bundle_err(&path, format!("cannot write: {e}")))?;
    Ok(WeightFile {
        file: file.to_string(),
        sha256: sha256_hex(bytes),
        params,
    })
}

/// Write `value` as pretty JSON with a trailing newline to `path` atomically
/// ([`crate::io::write_json_atomic`]).
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<(), ModelError> {
    crate::io::write_json_atomic(path, value)
        .map_err(|e| bundle_err(path, format!("cannot write atomically: {e}")))
}

/// Write `bytes` to `path` atomically (temp file in the same directory, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ModelError> {
    crate::io::write_atomic_with(
        path,
        |p, e| bundle_err(p, format!("cannot write atomically: {e}")),
        |tmp| fs::write(tmp, bytes).map_err(|e| bundle_err(tmp, format!("cannot write: {e}"))),
    )
}

/// Write a bundle directory atomically: `write` fills a temporary sibling directory, which
/// then replaces `dir` ([`crate::io::replace_dir_atomic`]). A failed `write` leaves nothing
/// behind.
pub fn write_dir_atomic(
    dir: &Path,
    write: impl FnOnce(&Path) -> Result<(), ModelError>,
) -> Result<(), ModelError> {
    crate::io::replace_dir_atomic(
        dir,
        |p, e| bundle_err(p, format!("cannot replace the bundle directory: {e}")),
        write,
    )
}

/// Write `manifest` as pretty JSON to [`MANIFEST_FILE`] in the bundle directory `dir`.
pub fn write_manifest<T: Serialize>(dir: &Path, manifest: &T) -> Result<(), ModelError> {
    let text = serde_json::to_string_pretty(manifest)
        .map_err(|e| bundle_err(dir, format!("cannot serialize manifest: {e}")))?;
    let mpath = dir.join(MANIFEST_FILE);
    fs::write(&mpath, text).map_err(|e| bundle_err(&mpath, format!("cannot write: {e}")))
}

/// Read [`MANIFEST_FILE`] of the bundle at `dir` as a `T` (unknown fields refused by `T`) and
/// check it with `validate`, naming the file in every error.
pub fn read_manifest_with<T: DeserializeOwned>(
    dir: &Path,
    validate: impl FnOnce(&T) -> Result<(), ModelError>,
) -> Result<T, ModelError> {
    let path = dir.join(MANIFEST_FILE);
    let text = fs::read_to_string(&path)
        .map_err(|e| bundle_err(&path, format!("cannot read manifest: {e}")))?;
    let manifest: T = serde_json::from_str(&text)
        .map_err(|e| bundle_err(&path, format!("invalid manifest: {e}")))?;
    validate(&manifest).map_err(|e| bundle_err(&path, e.to_string()))?;
    Ok(manifest)
}

/// Write a bundle directory atomically: everything goes into a temporary sibling directory,
/// which is then renamed to `dir` (an existing bundle at `dir` is replaced).
pub fn write_bundle(dir: &Path, parts: &PlannerParts) -> Result<(), ModelError> {
    write_dir_atomic(dir, |tmp| {
        let mut manifest = parts.manifest.clone();
        let unet_bytes = record_bytes(parts.unet.clone(), &tmp.join(DENOISER_FILE))?;
        let cls_bytes = record_bytes(parts.context.classifier.clone(), &tmp.join(CLASSIFIER_FILE))?;
        let inv_bytes = record_bytes(parts.context.inverse.clone(), &tmp.join(INVERSE_FILE))?;
        manifest.weights = BundleWeights {
            denoiser: weight_file(tmp, DENOISER_FILE, &unet_bytes, parts.unet.num_params())?,
            classifier: weight_file(
                tmp,
                CLASSIFIER_FILE,
                &cls_bytes,
                parts.context.classifier.num_params(),
            )?,
            inverse: weight_file(
                tmp,
                INVERSE_FILE,
                &inv_bytes,
                parts.context.inverse.num_params(),
            )?,
        };
        manifest.validate()?;
        write_manifest(tmp, &manifest)
    })
}

/// Read and validate `manifest.json` of the bundle at `dir`.
pub fn read_manifest(dir: &Path) -> Result<Manifest, ModelError> {
    read_manifest_with(dir, Manifest::validate)
}

/// Loads the weight file `w` of the bundle at `dir` into `fresh`, checking its hash and that it
/// fits the network.
pub fn load_module<M: Module>(dir: &Path, w: &WeightFile, fresh: M) -> Result<M, ModelError> {
    let path: PathBuf = dir.join(&w.file);
    let bytes = fs::read(&path)
        .map_err(|e| bundle_err(&path, format!("missing or unreadable weights: {e}")))?;
    let hash = sha256_hex(&bytes);
    if hash != w.sha256 {
        return Err(bundle_err(
            &path,
            format!(
                "corrupt weights: sha256 {hash} does not match the manifest's {}",
                w.sha256
            ),
        ));
    }
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| bundle_err(&path, format!("unreadable weights: {e}")))?;
    let module = fresh.try_load_record(record).map_err(|e| {
        bundle_err(
            &path,
            format!("weights do not match the manifest's shapes: {e}"),
        )
    })?;
    if module.num_params() != w.params {
        return Err(bundle_err(
            &path,
            format!(
                "weights hold {} parameters, the manifest says {}",
                module.num_params(),
                w.params
            ),
        ));
    }
    Ok(module)
}

/// Load every part of the bundle at `dir` onto `device`.
pub fn load_parts(dir: &Path, device: &Device) -> Result<PlannerParts, ModelError> {
    let manifest = read_manifest(dir)?;
    let unet = load_module(dir, &manifest.weights.denoiser, manifest.unet.init(device))?;
    let cm = &manifest.context_models;
    let classifier: Mlp = load_module(
        dir,
        &manifest.weights.classifier,
        cm.classifier.init(device),
    )?;
    let inverse: Mlp = load_module(dir, &manifest.weights.inverse, cm.inverse.init(device))?;
    let context = ContextModels {
        classifier,
        inverse,
        obs_dim: manifest.obs_dim,
        act_dim: manifest.act_dim,
    };
    Ok(PlannerParts {
        manifest,
        unet,
        context,
    })
}

/// A manifest with default (untrained) statistics for `env`, `preset` and `context_set`.
pub fn default_manifest(
    env: &str,
    obs_dim: usize,
    act_dim: usize,
    preset: Preset,
    context_set: ContextSet,
) -> Manifest {
    let horizon = preset.horizon(env);
    let diffusion = preset.diffusion();
    let hidden = preset.context_hidden();
    let (classifier, inverse) = context_mlp_configs(obs_dim, act_dim, &hidden);
    let identity = |dim: usize| Normalizer {
        kind: crate::normalize::NormalizerKind::Gaussian,
        dim,
        shift: vec![0.0; dim],
        scale: vec![1.0; dim],
    };
    Manifest {
        format_version: FORMAT_VERSION,
        kind: PlannerKind::ConditionalDiffusion,
        env: env.to_string(),
        obs_dim,
        act_dim,
        horizon,
        preset,
        context_set,
        unet: preset.unet(env, obs_dim + act_dim),
        guidance: GuidanceDefaults {
            weight: 0.9,
            steps: diffusion.n_steps,
            candidates: 1,
            max_candidates: 64,
            sampler: Sampler::default(),
            candidate_rule: CandidateRule::default(),
        },
        diffusion,
        obs_normalizer: identity(obs_dim),
        act_normalizer: identity(act_dim),
        context_models: ContextModelsManifest {
            classifier,
            inverse,
            stats: ContextStats::identity(act_dim),
        },
        weights: BundleWeights {
            denoiser: WeightFile::default(),
            classifier: WeightFile::default(),
            inverse: WeightFile::default(),
        },
        provenance: serde_json::Value::Null,
    }
}

/// Write a bundle with randomly initialised weights of the right shapes (for tests and
/// bring-up): identity normalizers, neutral context statistics, context set `r+ds+id`.
pub fn write_untrained_bundle(
    dir: &Path,
    env: &str,
    obs_dim: usize,
    act_dim: usize,
    preset: Preset,
    seed: u64,
) -> Result<(), ModelError> {
    if obs_dim == 0 || act_dim == 0 {
        return Err(ModelError::Config(format!(
            "obs_dim {obs_dim} and act_dim {act_dim} must be positive"
        )));
    }
    // burn flex has one random generator per process, and parameters draw from it lazily
    // (when first read, here while the bundle is written). Two bundles written at once, say
    // by tests on parallel threads, would interleave their draws and get weights that depend
    // on timing; the lock makes seeding, drawing and writing one step, so the same seed always
    // gives the same weights.
    static SEEDED_INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one_at_a_time = SEEDED_INIT
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let device = Device::flex();
    device.seed(seed);
    let mut manifest = default_manifest(env, obs_dim, act_dim, preset, ContextSet::RDsId);
    manifest.provenance = serde_json::json!({
        "untrained": true,
        "seed": seed,
        "command": "write_untrained_bundle",
    });
    manifest.validate()?;
    let unet = manifest.unet.init(&device);
    let context = ContextModels {
        classifier: manifest.context_models.classifier.init(&device),
        inverse: manifest.context_models.inverse.init(&device),
        obs_dim,
        act_dim,
    };
    write_bundle(
        dir,
        &PlannerParts {
            manifest,
            unet,
            context,
        },
    )
}
