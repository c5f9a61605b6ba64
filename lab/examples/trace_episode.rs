//! Trace one closed-loop episode of a planner bundle in-process, step by step: where an
//! episode goes wrong (a fall, a lean past the healthy range) without a server in between.
//! Each step is one JSON line: the step, the observation's first entries (Hopper and Walker2d:
//! torso height and angle, the health bounds' inputs), the executed action, the reward and
//! whether the episode ended. Plans are seeded by step, at the bundle's guidance, with the
//! target context `[1, 1, 0]` unless one is given.
//!
//! Run: `cargo run --release -p offdyn-lab --example trace_episode -- BUNDLE SETTING
//! [MAX_STEPS (1000)] [RESET_SEED (0)] [CONTEXT r,ds,ic]`.

use std::error::Error;
use std::path::Path;

use offdyn_models::{PlanJob, PlanRequest, TARGET_CONTEXT, load_planner};

fn main() -> Result<(), Box<dyn Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [bundle, setting, rest @ ..] = args.as_slice() else {
        return Err(
            "usage: trace_episode BUNDLE SETTING [MAX_STEPS] [RESET_SEED] [CONTEXT r,ds,ic]".into(),
        );
    };
    let max_steps: usize = rest.first().map_or(Ok(1000), |s| s.parse())?;
    let reset_seed: u64 = rest.get(1).map_or(Ok(0), |s| s.parse())?;
    let context = match rest.get(2) {
        None => TARGET_CONTEXT,
        Some(s) => {
            let v: Vec<f32> = s.split(',').map(str::parse).collect::<Result<_, _>>()?;
            <[f32; 3]>::try_from(v).map_err(|_| "CONTEXT takes three comma-separated numbers")?
        }
    };
    let mut planner = load_planner(Path::new(bundle), "m")?;
    let mut env = offdyn_envs::Env::from_name(setting)?;
    let mut obs = env.reset(reset_seed);
    let mut total = 0.0;
    for t in 0..max_steps {
        let request = PlanRequest {
            state: obs.iter().map(|&x| x as f32).collect(),
            context,
            guidance: None,
            steps: None,
            seed: Some(t as u64),
            candidates: None,
        };
        let plan = planner
            .plan(&PlanJob::cold(&[request]))?
            .pop()
            .ok_or("the planner returned no plan")?;
        let action: Vec<f64> = plan.action.iter().map(|&v| f64::from(v)).collect();
        let step = env.step(&action)?;
        total += step.reward;
        let line = serde_json::json!({
            "t": t,
            "obs_head": &obs[..obs.len().min(2)],
            "action": plan.action,
            "reward": step.reward,
            "return": total,
            "terminated": step.terminated,
        });
        println!("{line}");
        obs = step.obs;
        if step.terminated || step.truncated {
            break;
        }
    }
    Ok(())
}
