//! Offline policies behind the planning service's `Planner` trait, and the loader that serves
//! every kind of model directory (diffusion planner, value-guided Diffuser, policy): defined in
//! `offdyn_planner::serve`, which the server calls, and re-exported here.

pub use offdyn_planner::serve::*;
