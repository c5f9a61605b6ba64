//! Public API behaviour: names, bad input, resets, time limit, scores.

use std::sync::Arc;

use offdyn_envs::*;

#[test]
fn every_registered_variant_builds_and_steps() {
    for name in variant_names() {
        let mut env = Env::from_name(name).unwrap();
        let obs = env.reset(1);
        assert_eq!(obs.len(), env.obs_dim(), "{name}");
        let a = vec![0.3; env.act_dim()];
        let r = env.step(&a).unwrap();
        assert!(
            r.reward.is_finite() && r.obs.iter().all(|x| x.is_finite()),
            "{name}"
        );
    }
}
