//! [`DiffusionPlanner`]: the conditional diffusion planner behind the [`Planner`] trait.
//!
//! The path of a batch: validate each request -> normalize its state -> one row per candidate,
//! each row with its own seeded noise -> guided sampling of all rows together (conditional and
//! unconditional halves in one U-Net batch per step) -> per request, make its candidates one
//! plan by its [`CandidateRule`] (keep the best by dynamics score, Eq. 4, under the classifier,
//! or take their mean) -> with `r+ds+ia`, replace the first action by the inverse model's
//! `I_target(s_0, s_1)` -> unnormalize.

use std::path::Path;

use burn::tensor::Device;

use crate::api::{
    CandidateRows, CandidateRule, ModelInfo, Plan, PlanJob, PlanOptions, PlanRequest, Planner,
    PlannerKind, WarmStart, check_count, check_state, collect_plans, finish_plan, group_by,
    request_err,
};
use crate::backend::Backend;
use crate::bundle::{Manifest, PlannerParts, load_parts};
use crate::context::ContextModels;
use crate::diffusion::{
    Denoiser, DiffusionConfig, Dims, MAX_NOISE_SCALE, SampleSpec, Sampler, join_trajectory,
    noise_scale_in_range, sample, sample_warm, seeded_rngs, shift_plan, split_trajectory,
};
use crate::error::ModelError;
use crate::unet::{N_CONTEXTS, TemporalUnet};

/// The conditional diffusion planner of the paper.
#[derive(Debug)]
pub struct DiffusionPlanner {
    info: ModelInfo,
    manifest: Manifest,
    unet: TemporalUnet,
    context: ContextModels,
    device: Device,
}

/// One sampled trajectory, normalized, `[horizon, act | obs]` row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledPlans {
    /// Trajectories, `rows * horizon * (act_dim + obs_dim)`.
    pub trajectories: Vec<f32>,
    /// Number of rows.
    pub rows: usize,
}

impl DiffusionPlanner {
    /// Build a planner from loaded parts, exposed under `name`.
    pub fn new(name: &str, parts: PlannerParts, device: Device) -> Self {
        let info = parts.manifest.info(name);
        DiffusionPlanner {
            info,
            manifest: parts.manifest,
            unet: parts.unet,
            context: parts.context,
            device,
        }
    }

    /// The bundle manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The context models.
    pub fn context_models(&self) -> &ContextModels {
        &self.context
    }

    fn validate(
        &self,
        r: &PlanRequest,
        o: &PlanOptions,
        i: usize,
    ) -> Result<(usize, f32, usize, Sampler, f32), ModelError> {
        let m = &self.manifest;
        let bad = |msg: String| Err(request_err(i, msg));
        check_state(i, &r.state, m.obs_dim, &self.info.name)?;
        if let Some(j) = r.context.iter().position(|v| !v.is_finite()) {
            return bad(format!("context[{j}] is not finite"));
        }
        let steps = check_count(
            i,
            "steps",
            r.steps.unwrap_or(m.guidance.steps),
            m.diffusion.n_steps,
        )?;
        let w = r.guidance.unwrap_or(m.guidance.weight);
        if !w.is_finite() || w.abs() > 100.0 {
            return bad(format!(
                "guidance {w} must be finite and within [-100, 100]"
            ));
        }
        let cands = r.candidates.unwrap_or(m.guidance.candidates);
        let cands = check_count(i, "candidates", cands, m.guidance.max_candidates)?;
        let sampler = o.sampler.unwrap_or(m.guidance.sampler);
        if let Err(e) = sampler.validate() {
            return bad(e.to_string());
        }
        let noise = o.noise_scale.unwrap_or(m.diffusion.noise_scale);
        if !noise_scale_in_range(noise) {
            return bad(format!(
                "noise scale {noise} must be finite and within [0, {MAX_NOISE_SCALE}]"
            ));
        }
        Ok((steps, w, cands, sampler, noise))
    }

    fn validate_warm(&self, warm: &WarmStart, i: usize) -> Result<(), ModelError> {
        let m = &self.manifest;
        let bad = |msg: String| {
            Err(ModelError::Request(format!(
                "request {i}: warm start {msg}"
            )))
        };
        let (h, o, a) = (m.horizon, m.obs_dim, m.act_dim);
        if warm.states.len() != h * o || warm.actions.len() != h * a {
            return bad(format!(
                "has {} state and {} action values, model `{}` plans {h} x {o} and {h} x {a}",
                warm.states.len(),
                warm.actions.len(),
                self.info.name
            ));
        }
        if warm
            .states
            .iter()
            .chain(&warm.actions)
            .any(|v| !v.is_finite())
        {
            return bad("holds a value that is not finite".into());
        }
        if warm.shift >= h {
            return bad(format!("shift {} out of range 0..{h}", warm.shift));
        }
        if warm.noise_steps > m.diffusion.n_steps {
            return bad(format!(
                "noise steps {} out of range 0..={}",
                warm.noise_steps, m.diffusion.n_steps
            ));
        }
        Ok(())
    }

    /// The shifted previous plan of `warm` in normalized `[horizon, act | obs]` layout.
    fn warm_trajectory(&self, warm: &WarmStart) -> Vec<f32> {
        let m = &self.manifest;
        let (h, o, a) = (m.horizon, m.obs_dim, m.act_dim);
        let mut states = warm.states.clone();
        let mut actions = warm.actions.clone();
        m.obs_normalizer.normalize(&mut states);
        m.act_normalizer.normalize(&mut actions);
        let mut traj = Vec::with_capacity(h * (a + o));
        join_trajectory(&states, &actions, h, a, o, &mut traj);
        shift_plan(&traj, h, a + o, warm.shift)
    }

    /// Sample `rows` normalized trajectories from normalized first states with one shared
    /// step count and guidance weight, with the bundle's default sampler; `seeds[i]` seeds
    /// row `i`.
    pub fn sample_normalized(
        &self,
        state0: &[f32],
        contexts: &[[f32; N_CONTEXTS]],
        seeds: &[u64],
        steps: usize,
        guidance: f32,
    ) -> Result<SampledPlans, ModelError> {
        let sampler = self.manifest.guidance.sampler;
        let noise = self.manifest.diffusion.noise_scale;
        self.sample_normalized_with(state0, contexts, seeds, steps, guidance, sampler, noise)
    }

    /// [`DiffusionPlanner::sample_normalized`] with a chosen sampler and noise scale.
    #[allow(clippy::too_many_arguments)]
    pub fn sample_normalized_with(
        &self,
        state0: &[f32],
        contexts: &[[f32; N_CONTEXTS]],
        seeds: &[u64],
        steps: usize,
        guidance: f32,
        sampler: Sampler,
        noise_scale: f32,
    ) -> Result<SampledPlans, ModelError> {
        let m = &self.manifest;
        let mut rngs = seeded_rngs(seeds);
        let spec = SampleSpec {
            state0,
            context: contexts,
            keep: m.context_set.active(),
            guidance,
            steps,
            sampler,
        };
        let cfg = self.diffusion_with(noise_scale);
        let trajectories = sample(&self.denoiser(&cfg), &spec, &mut rngs)?;
        Ok(SampledPlans {
            trajectories,
            rows: seeds.len(),
        })
    }

    /// Eq. 4 dynamics score of each normalized trajectory under the classifier.
    pub fn trajectory_dynamics_scores(
        &self,
        trajectories: &[f32],
        rows: usize,
    ) -> Result<Vec<f32>, ModelError> {
        let m = &self.manifest;
        let (a, o, h) = (m.act_dim, m.obs_dim, m.horizon);
        if h < 2 {
            return Ok(vec![0.0; rows]);
        }
        let c = a + o;
        let n = rows * (h - 1);
        let (mut s, mut act, mut s2) = (
            Vec::with_capacity(n * o),
            Vec::with_capacity(n * a),
            Vec::with_capacity(n * o),
        );
        for r in 0..rows {
            let traj = &trajectories[r * h * c..(r + 1) * h * c];
            for t in 0..h - 1 {
                act.extend_from_slice(&traj[t * c..t * c + a]);
                s.extend_from_slice(&traj[t * c + a..(t + 1) * c]);
                s2.extend_from_slice(&traj[(t + 1) * c + a..(t + 2) * c]);
            }
        }
        let z = self
            .context
            .classifier_logits(&s, &act, &s2, &self.device)?;
        let stats = &m.context_models.stats;
        Ok(z.chunks_exact(h - 1)
            .map(|w| stats.window_dynamics_score(w))
            .collect())
    }
}

impl DiffusionPlanner {
    /// The bundle's diffusion settings with `noise_scale` in place of its own.
    fn diffusion_with(&self, noise_scale: f32) -> DiffusionConfig {
        DiffusionConfig {
            noise_scale,
            ..self.manifest.diffusion.clone()
        }
    }

    /// The reverse process's fixed parts for this model, with the diffusion settings `cfg`.
    fn denoiser<'a>(&'a self, cfg: &'a DiffusionConfig) -> Denoiser<'a> {
        let m = &self.manifest;
        Denoiser {
            model: &self.unet,
            cfg,
            dims: Dims {
                act_dim: m.act_dim,
                obs_dim: m.obs_dim,
                horizon: m.horizon,
            },
            device: &self.device,
        }
    }
}

impl Planner for DiffusionPlanner {
    fn info(&self) -> &ModelInfo {
        &self.info
    }

    fn plan(&mut self, jobs: &[PlanJob]) -> Result<Vec<Plan>, ModelError> {
        if jobs.is_empty() {
            return Ok(Vec::new());
        }
        let warm_of = |i: usize| jobs[i].warm.as_ref();
        for i in 0..jobs.len() {
            if let Some(w) = warm_of(i) {
                self.validate_warm(w, i)?;
            }
        }
        let m = &self.manifest;
        let (a, o, h) = (m.act_dim, m.obs_dim, m.horizon);
        let c = a + o;
        let checked: Vec<(usize, f32, usize, Sampler, f32)> = jobs
            .iter()
            .enumerate()
            .map(|(i, j)| self.validate(&j.request, &j.options, i))
            .collect::<Result<_, _>>()?;

        // Requests sharing (steps, guidance, sampler, noise scale, warm-start noise steps) are
        // sampled together; usually that is all of them.
        let groups = group_by(checked.iter().enumerate().map(
            |(i, &(steps, w, _, sampler, noise))| {
                (
                    steps,
                    w.to_bits(),
                    sampler,
                    noise.to_bits(),
                    warm_of(i).map(|w| w.noise_steps),
                )
            },
        ));

        let mut plans: Vec<Option<Plan>> = vec![None; jobs.len()];
        for ((steps, wbits, sampler, noise_bits, noise_steps), members) in groups {
            let w = f32::from_bits(wbits);
            let noise = f32::from_bits(noise_bits);
            let mut rows = CandidateRows::default();
            let mut contexts = Vec::new();
            let mut init = Vec::new();
            for &i in &members {
                let r = &jobs[i].request;
                rows.push(i, r, &m.obs_normalizer, checked[i].2);
                let prev = warm_of(i).map(|ws| self.warm_trajectory(ws));
                for _ in 0..checked[i].2 {
                    if let Some(p) = &prev {
                        init.extend_from_slice(p);
                    }
                    contexts.push(m.context_models.stats.planned_context(r.context));
                }
            }
            let (state0, seeds) = (&rows.state0, &rows.seeds);
            let sampled = match noise_steps {
                None => {
                    self.sample_normalized_with(state0, &contexts, seeds, steps, w, sampler, noise)?
                }
                Some(n) => {
                    let spec = SampleSpec {
                        state0,
                        context: &contexts,
                        keep: m.context_set.active(),
                        guidance: w,
                        steps,
                        sampler,
                    };
                    let mut rngs = seeded_rngs(seeds);
                    let cfg = self.diffusion_with(noise);
                    let trajectories =
                        sample_warm(&self.denoiser(&cfg), &spec, &init, n, &mut rngs)?;
                    SampledPlans {
                        trajectories,
                        rows: seeds.len(),
                    }
                }
            };
            let rule_of = |i: usize| {
                jobs[i]
                    .options
                    .candidate_rule
                    .unwrap_or(m.guidance.candidate_rule)
            };
            // Eq. 4's scores are needed only where a request keeps its best of several.
            let scores = if members
                .iter()
                .any(|&i| checked[i].2 > 1 && rule_of(i) == CandidateRule::BestDynamicsScore)
            {
                self.trajectory_dynamics_scores(&sampled.trajectories, sampled.rows)?
            } else {
                vec![0.0; rows.owner.len()]
            };
            let row_len = h * c;
            let mut mean = Vec::new();
            for &i in &members {
                let traj = match rule_of(i) {
                    CandidateRule::BestDynamicsScore => {
                        // Best candidate by dynamics score; ties keep the first.
                        let row = rows
                            .best(i, &scores)
                            .ok_or_else(|| request_err(i, "no candidate sampled".into()))?;
                        &sampled.trajectories[row * row_len..(row + 1) * row_len]
                    }
                    CandidateRule::Mean => {
                        mean_of_rows(&sampled.trajectories, rows.rows_of(i), row_len, &mut mean)
                            .ok_or_else(|| request_err(i, "no candidate sampled".into()))?
                    }
                };
                let (states, mut actions) = split_trajectory(traj, h, a, o);
                if m.context_set.inverse_action() && h >= 2 {
                    let inv = self.context.inverse_actions(
                        &states[..o],
                        &states[o..2 * o],
                        &self.device,
                    )?;
                    actions[..a].copy_from_slice(&inv);
                }
                plans[i] = Some(finish_plan(
                    states,
                    actions,
                    &m.obs_normalizer,
                    &m.act_normalizer,
                    &jobs[i].request.state,
                    a,
                    PlannerKind::ConditionalDiffusion,
                ));
            }
        }
        collect_plans(plans)
    }
}

/// The mean of the `rows` of `trajectories` (each `row_len` wide), computed in `out` and
/// returned as its slice; `None` when `rows` is empty.
fn mean_of_rows<'a>(
    trajectories: &[f32],
    rows: impl Iterator<Item = usize>,
    row_len: usize,
    out: &'a mut Vec<f32>,
) -> Option<&'a [f32]> {
    out.clear();
    out.resize(row_len, 0.0);
    let mut n = 0usize;
    for row in rows {
        let t = &trajectories[row * row_len..(row + 1) * row_len];
        for (o, v) in out.iter_mut().zip(t) {
            *o += v;
        }
        n += 1;
    }
    if n == 0 {
        return None;
    }
    let inv = 1.0 / n as f32;
    out.iter_mut().for_each(|o| *o *= inv);
    Some(out)
}

/// Load the bundle at `dir` as a planner exposed under `name`, on the CPU (flex) backend.
/// Refuses missing or corrupt weights or manifest, and weights whose shapes disagree with the
/// manifest, naming the file and what was wrong.
pub fn load_planner(dir: &Path, name: &str) -> Result<Box<dyn Planner>, ModelError> {
    load_planner_on(dir, name, Backend::Flex)
}

/// [`load_planner`] on `backend` (refused if this build lacks it).
pub fn load_planner_on(
    dir: &Path,
    name: &str,
    backend: Backend,
) -> Result<Box<dyn Planner>, ModelError> {
    let device = backend.device()?;
    let parts = load_parts(dir, &device)?;
    Ok(Box::new(DiffusionPlanner::new(name, parts, device)))
}
