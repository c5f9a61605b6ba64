//! The networks of SAC and the offline learners: a ReLU MLP, the tanh-Gaussian actor head, the
//! twin critics and behaviour cloning's policy network.
//!
//! Weights are initialised from a caller-supplied ChaCha stream (not burn's global RNG), so a
//! seed fixes every parameter. Target networks are separate modules on the plain (non-autodiff)
//! device, built by copying tensors: never a clone of a lazily initialised module, whose state
//! would be shared with the original.

use burn::module::{Param, ParamId};
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::{relu, softplus};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::config::BcConfig;

/// Lower clamp of the actor's log standard deviation.
pub const LOG_STD_MIN: f64 = -20.0;
/// Upper clamp of the actor's log standard deviation.
pub const LOG_STD_MAX: f64 = 2.0;

/// A multilayer perceptron with ReLU between layers and a linear output.
#[derive(Module, Debug)]
pub struct Mlp {
    /// The affine layers, input first.
    pub layers: Vec<Linear>,
}

/// A float tensor of shape `[rows, cols]` from row-major data.
pub fn tensor2(data: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

impl Mlp {
    /// An MLP with layer widths `sizes` (`[in, hidden.., out]`), weights and biases drawn from
    /// `U(-1/sqrt(fan_in), 1/sqrt(fan_in))` (PyTorch's default for `nn.Linear`).
    pub fn new(sizes: &[usize], rng: &mut ChaCha8Rng, device: &Device) -> Self {
        let layers = sizes
            .windows(2)
            .map(|w| {
                let (fan_in, fan_out) = (w[0], w[1]);
                let k = 1.0 / (fan_in as f32).sqrt();
                let weight: Vec<f32> = (0..fan_in * fan_out)
                    .map(|_| rng.random_range(-k..k))
                    .collect();
                let bias: Vec<f32> = (0..fan_out).map(|_| rng.random_range(-k..k)).collect();
                Linear {
                    weight: Param::from_tensor(tensor2(weight, fan_in, fan_out, device)),
                    bias: Some(Param::from_tensor(Tensor::from_data(
                        TensorData::new(bias, [fan_out]),
                        device,
                    ))),
                }
            })
            .collect();
        Self { layers }
    }

    /// Forward pass: `x` is `[batch, in]`, the result `[batch, out]`. On flex each layer
    /// (its product, bias and ReLU) is one fused operation with its own backward
    /// (`kernels::autodiff::linear`); elsewhere it is [`Mlp::forward_burn`]. Both give the
    /// same values and gradients to float round-off (tested).
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let n = self.layers.len();
        let mut h = x;
        for (i, layer) in self.layers.iter().enumerate() {
            let hidden = i + 1 < n;
            h = match crate::kernels::autodiff::linear(&h, layer, hidden) {
                Some(y) => y,
                None => {
                    let y = layer.forward(h);
                    if hidden { relu(y) } else { y }
                }
            };
        }
        h
    }

    /// [`Mlp::forward`] with burn's `Linear` and `relu` (the reference of the fused form).
    pub fn forward_burn(&self, x: Tensor<2>) -> Tensor<2> {
        let n = self.layers.len();
        let mut h = x;
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(h);
            if i + 1 < n {
                h = relu(h);
            }
        }
        h
    }

    /// A copy with fresh parameter ids whose tensors live on the plain device, detached from any
    /// graph. Used to create target networks and inference copies.
    pub fn plain_copy(&self) -> Self {
        let layers = self
            .layers
            .iter()
            .map(|l| Linear {
                weight: Param::initialized(ParamId::new(), l.weight.val().inner().detach()),
                bias: l
                    .bias
                    .as_ref()
                    .map(|b| Param::initialized(ParamId::new(), b.val().inner().detach())),
            })
            .collect();
        Self { layers }
    }

    /// Polyak averaging: `self <- (1 - tau) * self + tau * online`, parameter by parameter.
    /// `self` is a plain-device target network; `online` may live on the autodiff device.
    pub fn soft_update(self, online: &Mlp, tau: f64) -> Self {
        let layers = self
            .layers
            .into_iter()
            .zip(&online.layers)
            .map(|(t, o)| {
                let mix2 = |tp: Param<Tensor<2>>, op: &Param<Tensor<2>>| {
                    let id = tp.id;
                    let v = tp.val().mul_scalar(1.0 - tau) + op.val().inner().mul_scalar(tau);
                    Param::initialized(id, v.detach())
                };
                let mix1 = |tp: Param<Tensor<1>>, op: &Param<Tensor<1>>| {
                    let id = tp.id;
                    let v = tp.val().mul_scalar(1.0 - tau) + op.val().inner().mul_scalar(tau);
                    Param::initialized(id, v.detach())
                };
                Linear {
                    weight: mix2(t.weight, &o.weight),
                    bias: match (t.bias, &o.bias) {
                        (Some(tb), Some(ob)) => Some(mix1(tb, ob)),
                        (tb, _) => tb,
                    },
                }
            })
            .collect();
        Self { layers }
    }

    /// All parameters flattened to `f32`, in layer order (weight then bias). For tests and
    /// checksums.
    pub fn flat_params(&self) -> Vec<f32> {
        let mut out = Vec::new();
        for l in &self.layers {
            out.extend(l.weight.val().into_data().iter::<f32>());
            if let Some(b) = &l.bias {
                out.extend(b.val().into_data().iter::<f32>());
            }
        }
        out
    }
}

/// The layer widths `[input, hidden.., output]` of an MLP.
pub fn layer_sizes(input: usize, hidden: &[usize], output: usize) -> Vec<usize> {
    let mut s = vec![input];
    s.extend_from_slice(hidden);
    s.push(output);
    s
}

/// The twin Q networks of SAC, one module so one optimizer updates both.
#[derive(Module, Debug)]
pub struct TwinCritic {
    /// First Q network on `[obs | act]`.
    pub q1: Mlp,
    /// Second Q network on `[obs | act]`.
    pub q2: Mlp,
}

impl TwinCritic {
    /// Two independently initialised critics with the given hidden widths.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let sizes = layer_sizes(obs_dim + act_dim, hidden, 1);
        let q1 = Mlp::new(&sizes, rng, device);
        let q2 = Mlp::new(&sizes, rng, device);
        Self { q1, q2 }
    }

    /// Both Q values, each `[batch, 1]`, of `obs` `[batch, obs_dim]` and `act` `[batch, act_dim]`.
    pub fn forward(&self, obs: Tensor<2>, act: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let x = Tensor::cat(vec![obs, act], 1);
        (self.q1.forward(x.clone()), self.q2.forward(x))
    }

    /// Plain-device copy with fresh ids (a target network).
    pub fn plain_copy(&self) -> Self {
        Self {
            q1: self.q1.plain_copy(),
            q2: self.q2.plain_copy(),
        }
    }

    /// Polyak averaging of both critics towards `online`.
    pub fn soft_update(self, online: &TwinCritic, tau: f64) -> Self {
        Self {
            q1: self.q1.soft_update(&online.q1, tau),
            q2: self.q2.soft_update(&online.q2, tau),
        }
    }
}

/// The SAC actor: an MLP whose output is `[mean | log_std]` of a Gaussian squashed by tanh.
#[derive(Module, Debug)]
pub struct Actor {
    /// The network, `obs_dim -> hidden.. -> 2 * act_dim`.
    pub net: Mlp,
}

/// A batch of reparameterised tanh-Gaussian samples.
#[derive(Debug, Clone)]
pub struct ActorSample {
    /// Squashed actions `tanh(u)`, `[batch, act_dim]`, in (-1, 1).
    pub action: Tensor<2>,
    /// `log pi(a | s)`, `[batch, 1]`, including the tanh change of variables.
    pub log_prob: Tensor<2>,
}

impl Actor {
    /// A freshly initialised actor.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        Self {
            net: Mlp::new(&layer_sizes(obs_dim, hidden, 2 * act_dim), rng, device),
        }
    }

    /// Action dimension (half the output width).
    pub fn act_dim(&self) -> usize {
        self.net
            .layers
            .last()
            .map(|l| l.weight.shape().dims::<2>()[1] / 2)
            .unwrap_or(0)
    }

    /// Mean and clamped log standard deviation, each `[batch, act_dim]`.
    pub fn mean_log_std(&self, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let out = self.net.forward(obs);
        let a = self.act_dim();
        let mean = out.clone().narrow(1, 0, a);
        let log_std = out.narrow(1, a, a).clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mean, log_std)
    }

    /// Deterministic action `tanh(mean)`.
    pub fn deterministic(&self, obs: Tensor<2>) -> Tensor<2> {
        self.mean_log_std(obs).0.tanh()
    }

    /// Reparameterised sample `a = tanh(mean + std * noise)` with its log-probability; `noise`
    /// holds standard normal draws, `[batch, act_dim]`.
    pub fn sample(&self, obs: Tensor<2>, noise: Tensor<2>) -> ActorSample {
        let (mean, log_std) = self.mean_log_std(obs);
        let u = mean + log_std.clone().exp() * noise.clone();
        let log_prob = tanh_gaussian_log_prob(u.clone(), noise, log_std);
        ActorSample {
            action: u.tanh(),
            log_prob,
        }
    }

    /// A plain-device copy for acting.
    pub fn plain_copy(&self) -> Self {
        Self {
            net: self.net.plain_copy(),
        }
    }
}

/// `log pi(tanh(u))` of a diagonal Gaussian `u = mean + exp(log_std) * noise` squashed by tanh,
/// summed over action dimensions, `[batch, 1]`:
///
/// `sum_i [ -noise_i^2 / 2 - log_std_i - ln(2 pi) / 2 - ln(1 - tanh(u_i)^2) ]`, with the
/// Jacobian term in the stable form `ln(1 - tanh(u)^2) = 2 (ln 2 - u - softplus(-2u))`.
pub fn tanh_gaussian_log_prob(u: Tensor<2>, noise: Tensor<2>, log_std: Tensor<2>) -> Tensor<2> {
    let half_ln_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    let gauss = noise.square().mul_scalar(-0.5) - log_std - half_ln_2pi;
    let log_det = (u.clone().neg() - softplus(u.mul_scalar(-2.0), 1.0))
        .add_scalar(std::f64::consts::LN_2)
        .mul_scalar(2.0);
    (gauss - log_det).sum_dim(1)
}

/// Standard normal draws as a `[rows, cols]` tensor.
pub fn normal_tensor(rng: &mut ChaCha8Rng, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    let v: Vec<f32> = (0..rows * cols)
        .map(|_| StandardNormal.sample(rng))
        .collect();
    tensor2(v, rows, cols, device)
}

/// Each row of `data` (width `dim`) repeated `k` times in place: row `i * k + j` is row `i`.
pub fn repeat_rows(data: &[f32], dim: usize, k: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(data.len() * k);
    for row in data.chunks_exact(dim.max(1)) {
        for _ in 0..k {
            out.extend_from_slice(row);
        }
    }
    out
}

/// The plain-device network BC acts with: `tanh(net(s))`.
#[derive(Module, Debug)]
pub struct BcPolicyNet {
    /// `obs_dim -> hidden.. -> act_dim`, tanh applied to the output.
    pub net: Mlp,
}

impl BcPolicyNet {
    /// A fresh network (weights to be loaded).
    pub fn new(config: &BcConfig, obs_dim: usize, act_dim: usize, device: &Device) -> Self {
        use rand_chacha::ChaCha8Rng;
        use rand_chacha::rand_core::SeedableRng;
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        Self {
            net: Mlp::new(
                &layer_sizes(obs_dim, &config.hidden, act_dim),
                &mut rng,
                device,
            ),
        }
    }

    /// Actions `[batch, act_dim]` in (-1, 1) for normalized states `[batch, obs_dim]`.
    pub fn forward(&self, obs: Tensor<2>) -> Tensor<2> {
        self.net.forward(obs).tanh()
    }
}

#[cfg(test)]
mod tests {
    use burn::module::{ModuleVisitor, Param};
    use burn::optim::GradientsParams;
    use burn::tensor::Distribution;
    use rand_chacha::rand_core::SeedableRng;

    use super::*;

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().iter::<f32>().collect()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// The fused layers give burn's `Linear` + `relu` values on both devices, and under
    /// autodiff the gradient of every parameter and of the input, to float round-off; an
    /// untracked input (the critics' sampled actions) gets no gradient and the parameters
    /// still do.
    #[test]
    fn fused_layers_match_burn_layers_and_their_gradients() {
        let device = Device::flex().autodiff();
        device.seed(11);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for (sizes, rows) in [(vec![14, 64, 48, 1], 37), (vec![11, 256, 256, 256, 6], 300)] {
            let net = Mlp::new(&sizes, &mut rng, &device);
            let x0 = Tensor::<2>::random([rows, sizes[0]], Distribution::Normal(0.0, 1.0), &device);
            // The fused form applies on both devices (else this test compares burn to itself).
            let layer = &net.layers[0];
            assert!(crate::kernels::autodiff::linear(&x0, layer, true).is_some());
            let plain_layer = &net.plain_copy().layers[0];
            assert!(
                crate::kernels::autodiff::linear(&x0.clone().inner(), plain_layer, true).is_some()
            );
            let w = Tensor::<2>::random(
                [rows, *sizes.last().expect("sizes")],
                Distribution::Normal(0.0, 1.0),
                &device,
            );
            for tracked in [true, false] {
                let run = |fused: bool| {
                    let x = if tracked {
                        x0.clone().detach().require_grad()
                    } else {
                        x0.clone().detach()
                    };
                    let y = if fused {
                        net.forward(x.clone())
                    } else {
                        net.forward_burn(x.clone())
                    };
                    let grads = (y.clone() * w.clone()).sum().backward();
                    let gx = x.grad(&grads).map(values);
                    (
                        values(y.inner()),
                        gx,
                        GradientsParams::from_grads(grads, &net),
                    )
                };
                let (ya, gxa, mut ga) = run(false);
                let (yb, gxb, mut gb) = run(true);
                let d = max_diff(&ya, &yb);
                assert!(d < 1e-5, "{sizes:?}: values differ by {d}");
                match (gxa, gxb) {
                    (Some(a), Some(b)) => {
                        let d = max_diff(&a, &b);
                        assert!(d < 1e-4, "{sizes:?}: input gradients differ by {d}");
                    }
                    (None, None) => assert!(!tracked, "a tracked input has a gradient"),
                    _ => panic!("{sizes:?}: the input's gradient is on one side only"),
                }
                struct Compare<'a> {
                    a: &'a mut GradientsParams,
                    b: &'a mut GradientsParams,
                    checked: usize,
                    worst: f32,
                }
                impl ModuleVisitor for Compare<'_> {
                    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                        let (Some(a), Some(b)) =
                            (self.a.remove::<D>(param.id), self.b.remove::<D>(param.id))
                        else {
                            panic!("parameter {} has a gradient on one side only", param.id);
                        };
                        let (a, b) = (values(a), values(b));
                        let scale = a.iter().fold(1.0f32, |m, v| m.max(v.abs()));
                        self.worst = self.worst.max(max_diff(&a, &b) / scale);
                        self.checked += 1;
                    }
                }
                let mut cmp = Compare {
                    a: &mut ga,
                    b: &mut gb,
                    checked: 0,
                    worst: 0.0,
                };
                net.visit(&mut cmp);
                let (checked, worst) = (cmp.checked, cmp.worst);
                assert_eq!(checked, 2 * (sizes.len() - 1), "{sizes:?}: every parameter");
                assert!(
                    worst < 1e-5,
                    "{sizes:?}: parameter gradients differ by {worst}"
                );
            }
            // The plain device: the forward alone.
            let plain = net.plain_copy();
            let xp = x0.clone().inner();
            let d = max_diff(
                &values(plain.forward(xp.clone())),
                &values(plain.forward_burn(xp)),
            );
            assert!(d < 1e-5, "{sizes:?}: plain values differ by {d}");
        }
    }
}
