//! Moving parameters between modules through the host: the EMA of weights and copies of a
//! trained (autodiff) module into a fresh inference module.
//!
//! Copies never clone a module: a lazily initialised module shares state with its clones
//! (seen with burn 0.22.1), so the destination is always built fresh from its config and the
//! values are written into it parameter by parameter, in the (deterministic) visiting order.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Tensor, TensorData};

struct Collect {
    out: Vec<Vec<f32>>,
}

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let v = param
            .val()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap_or_default();
        self.out.push(v);
    }
}

struct Write<'a> {
    values: &'a [Vec<f32>],
    next: usize,
}

impl ModuleMapper for Write<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let i = self.next;
        self.next += 1;
        match self.values.get(i) {
            Some(v) => param.map(|t| {
                let shape = t.shape();
                let device = t.device();
                if shape.num_elements() == v.len() {
                    Tensor::from_data(TensorData::new(v.clone(), shape), &device)
                } else {
                    t
                }
            }),
            None => param,
        }
    }
}

/// Every float parameter of `module`, in visiting order, as host vectors.
pub fn collect_params<M: Module>(module: &M) -> Vec<Vec<f32>> {
    let mut c = Collect { out: Vec::new() };
    module.visit(&mut c);
    c.out
}

/// Overwrite the float parameters of `module` with `values` (from [`collect_params`] of a
/// module of the same config). Returns the module and whether every parameter matched.
pub fn write_params<M: Module>(module: M, values: &[Vec<f32>]) -> (M, bool) {
    let expected = collect_shapes(&module);
    let ok =
        expected.len() == values.len() && expected.iter().zip(values).all(|(n, v)| *n == v.len());
    let mut w = Write { values, next: 0 };
    (module.map(&mut w), ok)
}

fn collect_shapes<M: Module>(module: &M) -> Vec<usize> {
    struct Sizes(Vec<usize>);
    impl ModuleVisitor for Sizes {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.push(param.lazy_shape().num_elements());
        }
    }
    let mut s = Sizes(Vec::new());
    module.visit(&mut s);
    s.0
}

/// Exponential moving average of weights, kept on the host.
#[derive(Debug, Clone, PartialEq)]
pub struct Ema {
    /// Decay (Diffuser: 0.995).
    pub decay: f32,
    /// The averaged parameters.
    pub values: Vec<Vec<f32>>,
}

impl Ema {
    /// Start the average at `params`.
    pub fn new(decay: f32, params: Vec<Vec<f32>>) -> Self {
        Ema {
            decay,
            values: params,
        }
    }

    /// Reset the average to `params` (Diffuser does this until EMA starts).
    pub fn reset(&mut self, params: Vec<Vec<f32>>) {
        self.values = params;
    }

    /// The EMA schedule after optimizer update `done` of `model`: every `every` updates, copy
    /// the weights before update `start` ([`Ema::reset`]) and average them from it on
    /// ([`Ema::update`]).
    pub fn track<M: Module>(&mut self, model: &M, done: usize, start: usize, every: usize) {
        if done.is_multiple_of(every) {
            let params = collect_params(model);
            if done < start {
                self.reset(params);
            } else {
                self.update(&params);
            }
        }
    }

    /// `ema = decay * ema + (1 - decay) * params`.
    pub fn update(&mut self, params: &[Vec<f32>]) {
        let d = self.decay;
        for (e, p) in self.values.iter_mut().zip(params) {
            for (x, y) in e.iter_mut().zip(p) {
                *x = d * *x + (1.0 - d) * y;
            }
        }
    }
}
