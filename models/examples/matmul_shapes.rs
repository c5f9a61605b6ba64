//! Time the eight-plane products of the Winograd path (`[8, out, in] x [8, in, tiles]`) at
//! given shapes on one rayon thread inside a pool (as the plan runs them), with the kernel
//! planes warm in cache or cycling through `NW` distinct ones (cold, as in a whole U-Net pass).
//!
//! Usage: `cargo run --release -p offdyn-models --example matmul_shapes -- 256x256x32 ...`
//! (each shape `OUTxINxTILES`), `NW=16` for cold kernels. Prints the best time of 300 calls
//! and its GFLOP/s.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::tensor::{Device, Distribution, Tensor};

fn main() -> Result<()> {
    let shapes = std::env::args()
        .skip(1)
        .map(|a| {
            let v: Vec<usize> = a
                .split('x')
                .map(str::parse)
                .collect::<Result<_, _>>()
                .with_context(|| format!("shape `{a}`: expected OUTxINxTILES"))?;
            match v[..] {
                [o, i, t] if o * i * t > 0 => Ok((o, i, t)),
                _ => bail!("shape `{a}`: expected three positive sizes OUTxINxTILES"),
            }
        })
        .collect::<Result<Vec<_>>>()?;
    let nw: usize = match std::env::var("NW") {
        Ok(v) => v.parse().context("NW: expected a positive count")?,
        Err(_) => 1,
    };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    pool.install(|| time(&shapes, nw.max(1)));
    Ok(())
}

fn time(shapes: &[(usize, usize, usize)], nw: usize) {
    let device = Device::default();
    for &(cout, cin, tiles) in shapes {
        let normal = Distribution::Normal(0.0, 1.0);
        let us: Vec<Tensor<3>> = (0..nw)
            .map(|_| Tensor::<3>::random([8, cout, cin], normal, &device))
            .collect();
        let v = Tensor::<3>::random([8, cin, tiles], normal, &device);
        let mut best = f64::MAX;
        for i in 0..300 {
            let t = Instant::now();
            let m = us[i % nw].clone().matmul(v.clone());
            let _ = m.into_data();
            best = best.min(t.elapsed().as_secs_f64());
        }
        let flops = 2.0 * 8.0 * (cout * cin * tiles) as f64;
        println!(
            "{cout}x{cin}x{tiles} (NW {nw}): {:.3} ms, {:.1} GFLOP/s",
            best * 1e3,
            flops / best / 1e9
        );
    }
}
