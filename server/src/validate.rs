//! Validation of a domain [`PlanRequest`] against the model it is addressed to and the
//! server's limits. Runs before a request is queued, so a bad request never reaches a batch.

use offdyn_planner::diffusion::{MAX_NOISE_SCALE, noise_scale_in_range};
use offdyn_planner::{ModelInfo, PlanOptions, PlanRequest, PlannerKind};

use crate::config::Limits;
use crate::error::PlanError;

/// Each context value must lie in `[-CONTEXT_LIMIT, CONTEXT_LIMIT]`. Contexts are normalized so
/// that the target context is `[1, 1, 0]`; 1.5 leaves room to ask for more than the best seen.
pub const CONTEXT_LIMIT: f32 = 1.5;

/// The guidance weight must lie in `[0, GUIDANCE_LIMIT]`.
pub const GUIDANCE_LIMIT: f32 = 100.0;

/// Names of the three context entries, for messages.
const CONTEXT_NAMES: [&str; 3] = ["return", "dynamics_score", "inverse_context"];

/// A warm start a request asks for (`overrides.warm_start_steps`, PlanStream only); the
/// server supplies the previous plan of the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WarmAsk {
    /// Diffusion step to re-noise the previous plan to (0 = take it as it is).
    pub noise_steps: usize,
    /// Rows to shift the previous plan by.
    pub shift: usize,
}

/// Check the sampler options and warm start of a request for `info`; the error names the
/// field, its value and the allowed range.
pub fn validate_sampling(
    options: &PlanOptions,
    warm: Option<&WarmAsk>,
    info: &ModelInfo,
) -> Result<(), PlanError> {
    let bad = |msg: String| Err(PlanError::Invalid(msg));
    if let Some(s) = options.sampler
        && !(s.eta.is_finite() && (0.0..=1.0).contains(&s.eta))
    {
        return bad(format!(
            "overrides.ddim_eta is {}; it must be finite and within [0, 1]",
            s.eta
        ));
    }
    if let Some(n) = options.noise_scale
        && !noise_scale_in_range(n)
    {
        return bad(format!(
            "overrides.noise_scale is {n}; it must be finite and within [0, {MAX_NOISE_SCALE}]"
        ));
    }
    if info.kind == PlannerKind::Policy
        && (options.sampler.is_some() || options.noise_scale.is_some() || warm.is_some())
    {
        return bad(format!(
            "model `{}` is a one-step policy: overrides.sampler, ddim_eta, noise_scale and \
             warm_start_* apply to diffusion planners only",
            info.name
        ));
    }
    if options.candidate_rule.is_some() && info.default_candidate_rule.is_none() {
        return bad(format!(
            "model `{}` has no candidate rule to choose (a value-guided Diffuser keeps its best \
             candidate by value, a policy samples none): overrides.candidate_rule applies to \
             conditional diffusion planners only",
            info.name
        ));
    }
    if let Some(w) = warm {
        if w.noise_steps > info.max_steps {
            return bad(format!(
                "overrides.warm_start_steps is {}; model `{}` allows 0..={}",
                w.noise_steps, info.name, info.max_steps
            ));
        }
        if w.shift >= info.horizon {
            return bad(format!(
                "overrides.warm_start_shift is {}; model `{}` plans {} rows, so it must be in 0..{}",
                w.shift, info.name, info.horizon, info.horizon
            ));
        }
    }
    Ok(())
}

/// Check `request` for `info` under `limits`; the error says what is wrong and why.
pub fn validate(request: &PlanRequest, info: &ModelInfo, limits: &Limits) -> Result<(), PlanError> {
    let bad = |msg: String| Err(PlanError::Invalid(msg));
    if request.state.len() != info.obs_dim {
        return bad(format!(
            "state has {} values but model `{}` ({}) observes {}",
            request.state.len(),
            info.name,
            info.env,
            info.obs_dim
        ));
    }
    if let Some((i, v)) = request
        .state
        .iter()
        .enumerate()
        .find(|(_, v)| !v.is_finite())
    {
        return bad(format!(
            "state[{i}] is {v}; every state value must be finite"
        ));
    }
    if let Some((i, v, lo, hi)) = info
        .state_bounds
        .as_ref()
        .and_then(|b| b.violation(&request.state))
    {
        return bad(format!(
            "state[{i}] is {v}; model `{}` accepts state[{i}] within [{lo}, {hi}] (its training \
             data's mean ± {} standard deviations)",
            info.name,
            offdyn_planner::STATE_LIMIT_STD
        ));
    }
    for (name, v) in CONTEXT_NAMES.iter().zip(request.context) {
        if !v.is_finite() || v.abs() > CONTEXT_LIMIT {
            return bad(format!(
                "context.{name} is {v}; each context value must be finite and within \
                 [-{CONTEXT_LIMIT}, {CONTEXT_LIMIT}] (target context is [1, 1, 0])"
            ));
        }
    }
    if let Some(w) = request.guidance
        && (!w.is_finite() || !(0.0..=GUIDANCE_LIMIT).contains(&w))
    {
        return bad(format!(
            "overrides.guidance_weight is {w}; it must be finite and within [0, {GUIDANCE_LIMIT}]"
        ));
    }
    if let Some(steps) = request.steps
        && (steps == 0 || steps > info.max_steps)
    {
        return bad(format!(
            "overrides.denoising_steps is {steps}; model `{}` allows 1..={} (default {})",
            info.name, info.max_steps, info.default_steps
        ));
    }
    if let Some(c) = request.candidates
        && (c == 0 || c > limits.max_candidates)
    {
        return bad(format!(
            "overrides.candidates is {c}; this server allows 1..={}",
            limits.max_candidates
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use offdyn_planner::TARGET_CONTEXT;
    use std::time::Duration;

    fn info() -> ModelInfo {
        ModelInfo {
            name: "m".into(),
            kind: PlannerKind::ConditionalDiffusion,
            env: "hopper".into(),
            obs_dim: 3,
            act_dim: 2,
            horizon: 8,
            default_steps: 5,
            max_steps: 5,
            default_guidance: 0.9,
            default_noise_scale: 1.0,
            default_candidate_rule: Some(offdyn_planner::CandidateRule::BestDynamicsScore),
            preset: "tiny".into(),
            context_set: "r+ds+id".into(),
            provenance: serde_json::Value::Null,
            state_bounds: Some(offdyn_planner::StateBounds {
                low: vec![-10.0; 3],
                high: vec![10.0; 3],
            }),
        }
    }

    fn limits() -> Limits {
        Limits {
            max_concurrent: 4,
            max_candidates: 8,
            max_message_bytes: 1 << 20,
            request_timeout: Duration::from_secs(1),
        }
    }

    fn ok() -> PlanRequest {
        PlanRequest {
            state: vec![0.0; 3],
            context: TARGET_CONTEXT,
            guidance: None,
            steps: None,
            seed: None,
            candidates: None,
        }
    }

    /// Data-driven: each edit of a good request and the words its message must contain.
    #[test]
    fn each_bad_field_is_named() {
        type Edit = fn(&mut PlanRequest);
        let cases: &[(Edit, &str)] = &[
            (|r| r.state.push(1.0), "state has 4 values"),
            (|r| r.state[1] = f32::NAN, "state[1] is NaN"),
            (|r| r.state[2] = f32::INFINITY, "state[2] is inf"),
            // Finite but far outside the training data: would overflow into a NaN plan.
            (|r| r.state[0] = 1e38, "accepts state[0] within [-10, 10]"),
            (|r| r.state[1] = -10.5, "accepts state[1] within [-10, 10]"),
            (|r| r.context[0] = 2.0, "context.return is 2"),
            (|r| r.context[1] = f32::NAN, "context.dynamics_score"),
            (|r| r.context[2] = -1.6, "context.inverse_context"),
            (|r| r.guidance = Some(-1.0), "guidance_weight"),
            (|r| r.guidance = Some(f32::INFINITY), "guidance_weight"),
            (|r| r.steps = Some(0), "denoising_steps is 0"),
            (|r| r.steps = Some(6), "allows 1..=5"),
            (|r| r.candidates = Some(0), "candidates is 0"),
            (|r| r.candidates = Some(9), "allows 1..=8"),
        ];
        for (edit, want) in cases {
            let mut r = ok();
            edit(&mut r);
            match validate(&r, &info(), &limits()) {
                Err(PlanError::Invalid(msg)) => {
                    assert!(msg.contains(want), "`{msg}` lacks `{want}`")
                }
                other => panic!("{r:?}: expected Invalid, got {other:?}"),
            }
        }
    }

    #[test]
    fn bad_sampling_fields_are_named() {
        use offdyn_planner::Sampler;
        let ddim = |eta| PlanOptions {
            sampler: Some(Sampler::ddim(eta)),
            ..PlanOptions::default()
        };
        let noise = |n| PlanOptions {
            noise_scale: Some(n),
            ..PlanOptions::default()
        };
        let warm = |noise_steps, shift| WarmAsk { noise_steps, shift };
        let cases: &[(PlanOptions, Option<WarmAsk>, &str)] = &[
            (ddim(1.5), None, "ddim_eta is 1.5"),
            (ddim(-0.1), None, "ddim_eta is -0.1"),
            (ddim(f32::NAN), None, "ddim_eta is NaN"),
            (noise(-1.0), None, "noise_scale is -1"),
            (noise(f32::NAN), None, "noise_scale is NaN"),
            (noise(10.5), None, "within [0, 10]"),
            (PlanOptions::default(), Some(warm(6, 1)), "allows 0..=5"),
            (
                PlanOptions::default(),
                Some(warm(2, 8)),
                "warm_start_shift is 8",
            ),
        ];
        for (o, w, want) in cases {
            match validate_sampling(o, w.as_ref(), &info()) {
                Err(PlanError::Invalid(msg)) => {
                    assert!(msg.contains(want), "`{msg}` lacks `{want}`")
                }
                other => panic!("{o:?} {w:?}: expected Invalid, got {other:?}"),
            }
        }
        assert_eq!(
            validate_sampling(&ddim(0.0), Some(&warm(0, 7)), &info()),
            Ok(())
        );
        assert_eq!(
            validate_sampling(&ddim(1.0), Some(&warm(5, 0)), &info()),
            Ok(())
        );
        let mut policy = info();
        policy.kind = PlannerKind::Policy;
        assert!(matches!(
            validate_sampling(&ddim(0.0), None, &policy),
            Err(PlanError::Invalid(m)) if m.contains("one-step policy")
        ));
        assert!(matches!(
            validate_sampling(&noise(0.0), None, &policy),
            Err(PlanError::Invalid(m)) if m.contains("noise_scale")
        ));
        // A candidate rule needs a model with the choice.
        let mean = PlanOptions {
            candidate_rule: Some(offdyn_planner::CandidateRule::Mean),
            ..PlanOptions::default()
        };
        assert_eq!(validate_sampling(&mean, None, &info()), Ok(()));
        let mut no_rule = policy.clone();
        no_rule.default_candidate_rule = None;
        assert!(matches!(
            validate_sampling(&mean, None, &no_rule),
            Err(PlanError::Invalid(m)) if m.contains("candidate_rule")
        ));
        assert_eq!(validate_sampling(&noise(0.0), None, &info()), Ok(()));
        assert_eq!(validate_sampling(&noise(10.0), None, &info()), Ok(()));
        assert_eq!(
            validate_sampling(&PlanOptions::default(), None, &policy),
            Ok(())
        );
    }

    #[test]
    fn in_range_requests_pass() {
        let mut r = ok();
        r.context = [1.5, -1.5, 0.0];
        r.steps = Some(5);
        r.candidates = Some(8);
        r.guidance = Some(0.0);
        assert_eq!(validate(&r, &info(), &limits()), Ok(()));
    }
}
