//! Small network pieces shared by the U-Net and the context models: Mish, an MLP, the sinusoidal
//! step embedding, and host/tensor conversions.

use burn::backend::Flex;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{DType, Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::error::ModelError;

/// Mish, `x * tanh(softplus(x))`, in the closed form `x * n / (n + 2)` with `n = e^x (e^x + 2)`.
///
/// burn's built-in Mish measured several times slower on the flex backend (docs/performance.md).
/// The exponent is clamped at 20: beyond it `n / (n + 2)` is 1 to f32 precision, so
/// `mish(x) = x` there and nothing overflows.
pub fn mish<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    // Under autodiff on flex: one recorded operation with a host backward.
    match crate::kernels::autodiff::mish(&x) {
        Some(y) => y,
        None => mish_ops(x),
    }
}

/// [`mish`] in burn tensor ops (any backend; the reference of the autodiff op).
pub(crate) fn mish_ops<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let e = x.clone().clamp_max(20.0).exp();
    let n = e.clone() * (e + 2.0);
    let ratio = n.clone() / (n + 2.0);
    x * ratio
}

/// Configuration of a multi-layer perceptron with Mish between layers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MlpConfig {
    /// Input width.
    pub input: usize,
    /// Hidden layer widths (the paper: `[32, 32]`).
    pub hidden: Vec<usize>,
    /// Output width.
    pub output: usize,
}

impl MlpConfig {
    /// Build the MLP with fresh random weights on `device`.
    pub fn init(&self, device: &Device) -> Mlp {
        let mut widths = vec![self.input];
        widths.extend(&self.hidden);
        widths.push(self.output);
        let layers = widths
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        Mlp { layers }
    }
}

/// A multi-layer perceptron: Linear, then Mish and Linear for each further layer.
#[derive(Module, Debug)]
pub struct Mlp {
    /// The linear layers, input first.
    pub layers: Vec<Linear>,
}

impl Mlp {
    /// Apply the MLP to `[batch, input]`, giving `[batch, output]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let mut h = x;
        for (i, layer) in self.layers.iter().enumerate() {
            if i > 0 {
                h = mish(h);
            }
            h = layer.forward(h);
        }
        h
    }
}

/// Sinusoidal embedding of integer diffusion steps, `[sin(k f_j) | cos(k f_j)]` with
/// `f_j = exp(-j ln(10000) / (dim/2 - 1))` (Diffuser's `SinusoidalPosEmb`). Built on the host.
pub fn sinusoidal_embedding(steps: &[usize], dim: usize, device: &Device) -> Tensor<2> {
    let half = dim / 2;
    let scale = if half > 1 {
        (10000f64).ln() / (half as f64 - 1.0)
    } else {
        0.0
    };
    let mut out = Vec::with_capacity(steps.len() * dim);
    for &k in steps {
        let row_start = out.len();
        for j in 0..half {
            out.push((k as f64 * (-(j as f64) * scale).exp()).sin() as f32);
        }
        for j in 0..half {
            out.push((k as f64 * (-(j as f64) * scale).exp()).cos() as f32);
        }
        // An odd `dim` gets a zero last column.
        while out.len() - row_start < dim {
            out.push(0.0);
        }
    }
    tensor2(out, [steps.len(), dim], device)
}

/// A `[rows, cols]` tensor from row-major host data.
pub fn tensor2(data: Vec<f32>, shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// A `[a, b, c]` tensor from row-major host data.
pub fn tensor3(data: Vec<f32>, shape: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// `f` applied to a tensor's row-major f32 values: read in place from a flex tensor (no copy
/// where it is contiguous), copied out of any other.
pub(crate) fn with_values<const D: usize, R>(
    t: Tensor<D>,
    f: impl FnOnce(&[f32]) -> R,
) -> Result<R, ModelError> {
    match t.clone().try_into_primitive::<Flex>() {
        Ok(p) if p.dtype() == DType::F32 => crate::kernels::host::with_host(&p, f)
            .ok_or_else(|| ModelError::Request("reading a tensor in place".into())),
        _ => Ok(f(&to_vec(t)?)),
    }
}

/// Read a tensor back to the host as row-major f32.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, ModelError> {
    t.into_data()
        .try_into_vec::<f32>()
        .map_err(|e| ModelError::Request(format!("reading a tensor back: {e:?}")))
}
