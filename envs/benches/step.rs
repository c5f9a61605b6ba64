//! Env steps per second: raw MuJoCo (`mj_step` x frame_skip + `mj_rnePostConstraint`), one
//! [`Env`], and a [`VecEnv`] of 16 envs on 1 and 2 threads.
//!
//! Run: `cargo bench -p offdyn-envs --bench step` (add `-- --quick` for a short run).
//! Every variant steps the same physics: a fixed cycle of 64 pseudo-random actions, no resets,
//! so the raw and wrapped numbers are comparable.

use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use offdyn_envs::mujoco_rs::prelude::MjData;
use offdyn_envs::{Env, EnvKind, EnvModel, Variant, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const VEC_ENVS: usize = 16;

fn actions(kind: EnvKind) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    (0..64)
        .map(|_| {
            (0..kind.act_dim())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect()
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    for kind in EnvKind::ALL {
        let model = Arc::new(EnvModel::new(&Variant::source(kind)).expect("model"));
        let acts = actions(kind);
        let mut g = c.benchmark_group(kind.name());
        g.throughput(Throughput::Elements(1));

        g.bench_function("raw_mj_step", |b| {
            let mut data = MjData::new(model.mj_model());
            data.forward();
            let mut t = 0;
            b.iter(|| {
                let a = &acts[t % acts.len()];
                for (c, x) in data.ctrl_mut().iter_mut().zip(a) {
                    *c = f64::from(*x as f32);
                }
                for _ in 0..model.frame_skip() {
                    data.step();
                }
                data.rne_post_constraint();
                t += 1;
                black_box(data.qpos()[0])
            })
        });

        g.bench_function("env_step", |b| {
            let mut env = Env::new(Arc::clone(&model));
            let qpos0 = model.mj_model().qpos0().to_vec();
            env.reset_to(&qpos0, &vec![0.0; qpos0.len()])
                .expect("reset");
            let mut t = 0;
            b.iter(|| {
                let r = env.step(&acts[t % acts.len()]).expect("step");
                t += 1;
                black_box(r.reward)
            })
        });

        g.throughput(Throughput::Elements(VEC_ENVS as u64));
        for threads in [1, 2] {
            g.bench_function(format!("vec_env_{VEC_ENVS}x_{threads}threads"), |b| {
                let mut v = VecEnv::new(Arc::clone(&model), VEC_ENVS, threads);
                v.reset(&(0..VEC_ENVS as u64).collect::<Vec<_>>())
                    .expect("reset");
                let mut t = 0;
                b.iter(|| {
                    let batch: Vec<&Vec<f64>> =
                        (0..VEC_ENVS).map(|i| &acts[(t + i) % acts.len()]).collect();
                    t += 1;
                    black_box(v.step(&batch).expect("step").len())
                })
            });
        }
        g.finish();
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(20)
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2));
    targets = bench
}
criterion_main!(benches);
