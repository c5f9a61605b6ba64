//! Offline datasets in the D4RL HDF5 layout: reading, writing, episodes, horizon windows and
//! normalizers.
//!
//! This crate owns the on-disk format of offdyn's datasets ([`read_hdf5`], [`write_hdf5`]: the
//! D4RL layout, also readable from real D4RL files), the in-memory [`Dataset`], and everything
//! that turns it into diffusion training examples: [`Dataset::episodes`], padded horizon windows
//! ([`window_index`], [`WindowIndex::gather`]), the normalized window returns R(tau)
//! ([`window_returns`]), per-dimension [`Normalizer`]s (defined in `offdyn-planner`, which
//! serving needs without HDF5, and re-exported here), and the 1:1 source/target
//! [`StratifiedSampler`]. It never steps environments or trains models.
#![deny(missing_docs)]

mod dataset;
mod error;
mod hdf5io;
mod sampler;
mod summary;
mod window;

pub use dataset::{Dataset, Episode};
pub use error::{DataError, Result};
pub use hdf5io::{METADATA_ATTR, read_hdf5, read_hdf5_expect, write_hdf5};
pub use offdyn_planner::normalize::{Normalizer, NormalizerError, NormalizerKind};
pub use sampler::{StratifiedBatch, StratifiedSampler};
pub use summary::{DatasetSummary, TIME_LIMIT, complete_episode_returns, summary};
pub use window::{
    ReturnScale, Window, WindowIndex, episode_returns, window_index, window_index_with,
    window_returns,
};
