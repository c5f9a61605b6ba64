//! Which burn backend runs the networks: picked at run time, as burn 0.22 does, through the
//! [`Device`] a model is built on.
//!
//! - [`Backend::Flex`]: burn's pure-Rust CPU backend, always compiled in, and the default for
//!   the server and for training (measured against the others in docs/performance.md
//!   "Backends"). The kernels in [`crate::kernels`] and [`crate::kernels::autodiff`] and the
//!   data-parallel training step (`offdyn_models::parallel`) are written for it.
//! - [`Backend::Tch`]: LibTorch through burn-tch (cargo feature `tch`), on its CPU device, or
//!   on CUDA device `n` as `tch-cuda:n`.
//! - [`Backend::Wgpu`]: burn's CubeCL wgpu backend (cargo feature `wgpu`; Vulkan on Linux),
//!   the GPU backend: `wgpu` takes wgpu's best adapter, `wgpu:n` discrete GPU `n`, and
//!   `wgpu-cpu` a CPU adapter (a software Vulkan driver such as Mesa's lavapipe, which is how
//!   it is tested without a GPU). burn's CUDA backend is not offered: its cubecl-cuda
//!   downloads LLVM at build time, which no machine of this project can.
//!
//! On a device other than flex the U-Net's fused host kernels and the data-parallel training
//! step stand aside ([`is_flex`]): their host loops would copy every activation off the device.
//! A backend that was not compiled in is refused with an error naming the feature to build.

use std::fmt;
use std::str::FromStr;

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::error::ModelError;

/// A burn backend and its device, as named on command lines and in configs (`flex`, `tch`,
/// `tch-cuda:0`, `wgpu`, `wgpu:0`, `wgpu-cpu`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Backend {
    /// burn flex, the pure-Rust CPU backend (always available; the default).
    #[default]
    Flex,
    /// LibTorch (burn-tch) on the CPU, or on a CUDA device when `cuda` is `Some(index)`.
    Tch {
        /// CUDA device index; `None` runs LibTorch on the CPU.
        cuda: Option<usize>,
    },
    /// burn's CubeCL wgpu backend on an adapter.
    Wgpu(WgpuAdapter),
}

/// Which wgpu adapter [`Backend::Wgpu`] runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WgpuAdapter {
    /// wgpu's best adapter (a high-power GPU first; `CUBECL_WGPU_DEFAULT_DEVICE` overrides).
    Default,
    /// The discrete GPU with this index.
    Discrete(usize),
    /// A CPU adapter (a software driver).
    Cpu,
}

impl Backend {
    /// Every backend this build can run (flex first), with device 0 for the GPU ones.
    pub fn compiled() -> Vec<Backend> {
        let mut out = vec![Backend::Flex];
        if cfg!(feature = "tch") {
            out.push(Backend::Tch { cuda: None });
            out.push(Backend::Tch { cuda: Some(0) });
        }
        if cfg!(feature = "wgpu") {
            out.push(Backend::Wgpu(WgpuAdapter::Cpu));
            out.push(Backend::Wgpu(WgpuAdapter::Default));
        }
        out
    }

    /// Whether this backend runs on the CPU (flex, tch, wgpu-cpu), as against a GPU.
    pub fn is_cpu(self) -> bool {
        matches!(
            self,
            Backend::Flex | Backend::Tch { cuda: None } | Backend::Wgpu(WgpuAdapter::Cpu)
        )
    }

    /// The cargo feature this backend needs, `None` for flex.
    pub fn feature(self) -> Option<&'static str> {
        match self {
            Backend::Flex => None,
            Backend::Tch { .. } => Some("tch"),
            Backend::Wgpu(_) => Some("wgpu"),
        }
    }

    /// The burn device for this backend, without autodiff (training wraps it with
    /// `.autodiff()`). Refuses a backend whose feature was not compiled in.
    pub fn device(self) -> Result<Device, ModelError> {
        match self {
            Backend::Flex => Ok(Device::flex()),
            Backend::Tch { cuda } => tch_device(cuda),
            Backend::Wgpu(adapter) => wgpu_device(adapter),
        }
    }
}

#[cfg(feature = "tch")]
#[allow(deprecated)] // burn-tch is deprecated upstream; offered here as the measured comparison
fn tch_device(cuda: Option<usize>) -> Result<Device, ModelError> {
    Ok(match cuda {
        None => Device::libtorch(),
        Some(i) => Device::libtorch_cuda(i),
    })
}

#[cfg(not(feature = "tch"))]
fn tch_device(cuda: Option<usize>) -> Result<Device, ModelError> {
    Err(not_compiled(Backend::Tch { cuda }))
}

#[cfg(feature = "wgpu")]
fn wgpu_device(adapter: WgpuAdapter) -> Result<Device, ModelError> {
    use burn::tensor::DeviceKind;
    Ok(Device::wgpu(match adapter {
        WgpuAdapter::Default => DeviceKind::DefaultDevice,
        WgpuAdapter::Discrete(i) => DeviceKind::DiscreteGpu(i),
        WgpuAdapter::Cpu => DeviceKind::Cpu,
    }))
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_device(adapter: WgpuAdapter) -> Result<Device, ModelError> {
    Err(not_compiled(Backend::Wgpu(adapter)))
}

#[allow(dead_code)] // unused when every backend is compiled in
fn not_compiled(b: Backend) -> ModelError {
    let feature = b.feature().unwrap_or_default();
    ModelError::Config(format!(
        "backend `{b}` is not compiled into this binary: rebuild with `--features {feature}` \
         (compiled in: {})",
        Backend::compiled()
            .iter()
            .map(|b| b.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    ))
}

/// Whether `device` (with or without autodiff) is burn flex, where this crate's host kernels
/// apply.
pub fn is_flex(device: &Device) -> bool {
    device.clone().without_autodiff() == Device::flex()
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Backend::Flex => f.write_str("flex"),
            Backend::Tch { cuda: None } => f.write_str("tch"),
            Backend::Tch { cuda: Some(i) } => write!(f, "tch-cuda:{i}"),
            Backend::Wgpu(WgpuAdapter::Default) => f.write_str("wgpu"),
            Backend::Wgpu(WgpuAdapter::Discrete(i)) => write!(f, "wgpu:{i}"),
            Backend::Wgpu(WgpuAdapter::Cpu) => f.write_str("wgpu-cpu"),
        }
    }
}

impl FromStr for Backend {
    type Err = ModelError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (name, index) = match s.trim().split_once(':') {
            Some((n, i)) => {
                let i = i.parse::<usize>().map_err(|_| {
                    ModelError::Config(format!(
                        "backend `{s}`: the device index after `:` must be a non-negative integer"
                    ))
                })?;
                (n, Some(i))
            }
            None => (s.trim(), None),
        };
        match (name, index) {
            ("flex", None) => Ok(Backend::Flex),
            ("tch", None) => Ok(Backend::Tch { cuda: None }),
            ("tch-cuda", i) => Ok(Backend::Tch {
                cuda: Some(i.unwrap_or(0)),
            }),
            ("wgpu", None) => Ok(Backend::Wgpu(WgpuAdapter::Default)),
            ("wgpu", Some(i)) => Ok(Backend::Wgpu(WgpuAdapter::Discrete(i))),
            ("wgpu-cpu", None) => Ok(Backend::Wgpu(WgpuAdapter::Cpu)),
            ("flex" | "tch" | "wgpu-cpu", Some(_)) => Err(ModelError::Config(format!(
                "backend `{s}`: `{name}` runs on the CPU and takes no device index"
            ))),
            _ => Err(ModelError::Config(format!(
                "unknown backend `{s}`: expected flex, tch, tch-cuda[:N], wgpu[:N] or wgpu-cpu"
            ))),
        }
    }
}

impl TryFrom<String> for Backend {
    type Error = ModelError;

    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<Backend> for String {
    fn from(b: Backend) -> Self {
        b.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_bad_names_are_refused() {
        for b in [
            Backend::Flex,
            Backend::Tch { cuda: None },
            Backend::Tch { cuda: Some(1) },
            Backend::Wgpu(WgpuAdapter::Default),
            Backend::Wgpu(WgpuAdapter::Discrete(2)),
            Backend::Wgpu(WgpuAdapter::Cpu),
        ] {
            assert_eq!(b.to_string().parse::<Backend>().unwrap(), b);
            let json = serde_json::to_string(&b).unwrap();
            assert_eq!(serde_json::from_str::<Backend>(&json).unwrap(), b);
        }
        assert_eq!(
            "tch-cuda".parse::<Backend>().unwrap(),
            Backend::Tch { cuda: Some(0) }
        );
        for bad in [
            "",
            "gpu",
            "cuda",
            "flex:0",
            "wgpu:x",
            "wgpu:-1",
            "tch:1",
            "wgpu-cpu:0",
        ] {
            let e = bad.parse::<Backend>().unwrap_err().to_string();
            assert!(e.contains("backend"), "{bad}: {e}");
        }
        assert!(serde_json::from_str::<Backend>("\"vulkan\"").is_err());
    }

    #[test]
    fn flex_is_always_there_and_missing_features_are_named() {
        assert!(is_flex(&Backend::Flex.device().unwrap()));
        assert!(is_flex(&Backend::Flex.device().unwrap().autodiff()));
        assert_eq!(Backend::compiled()[0], Backend::Flex);
        if !cfg!(feature = "wgpu") {
            let e = Backend::Wgpu(WgpuAdapter::Cpu)
                .device()
                .unwrap_err()
                .to_string();
            assert!(e.contains("--features wgpu"), "{e}");
        }
        if !cfg!(feature = "tch") {
            let e = Backend::Tch { cuda: None }
                .device()
                .unwrap_err()
                .to_string();
            assert!(e.contains("--features tch"), "{e}");
        }
    }
}
