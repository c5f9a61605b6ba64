//! Horizon windows over episodes (the training examples of the diffusion planner) and their
//! normalized returns R(tau).
//!
//! Layout follows Diffuser's `SequenceDataset` with `use_padding=True`: a window of `horizon`
//! steps may start at every transition of an episode; steps that fall past the episode's end are
//! *padding* and are filled with zeros (in raw, un-normalized units, as Diffuser's replay buffer
//! stores zeros after each path). [`WindowIndex::gather`] reports how many steps are real so a
//! caller can mask the padding out of a loss if it wants to. Unlike Diffuser we do not cap starts
//! at `max_path_length - horizon` and we keep the last start of each episode (Diffuser's
//! `range(max_start)` drops it).

use serde::{Deserialize, Serialize};

use crate::dataset::{Dataset, Episode};

/// One window: `horizon` steps starting at transition `start` of episode `episode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Window {
    /// Index into [`WindowIndex::episodes`].
    pub episode: usize,
    /// Transition index (into the dataset) of the window's first step.
    pub start: usize,
}

/// Every window of a dataset for one horizon.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WindowIndex {
    /// Steps per window.
    pub horizon: usize,
    /// The windows, ordered by episode and then by start.
    pub windows: Vec<Window>,
    /// The episodes the windows refer to (those of [`Dataset::episodes`]).
    pub episodes: Vec<Episode>,
}

/// Builds the padded window index: one window per transition (every start in every episode),
/// windows running past an episode's end are zero-padded by [`WindowIndex::gather`].
/// The number of windows therefore equals `ds.len()`.
///
/// # Panics
/// If `horizon == 0` (validate horizons where configs are parsed).
pub fn window_index(ds: &Dataset, horizon: usize) -> WindowIndex {
    window_index_with(ds, horizon, true)
}

/// Like [`window_index`]; with `padding == false` only windows that fit entirely inside their
/// episode are kept (`len - horizon + 1` per episode, none for episodes shorter than
/// `horizon`): Diffuser's `use_padding=False`.
///
/// # Panics
/// If `horizon == 0`.
pub fn window_index_with(ds: &Dataset, horizon: usize, padding: bool) -> WindowIndex {
    assert!(horizon > 0, "window horizon must be positive");
    let episodes = ds.episodes();
    let mut windows = Vec::with_capacity(ds.len());
    for (e, ep) in episodes.iter().enumerate() {
        let starts = if padding {
            ep.len
        } else {
            (ep.len + 1).saturating_sub(horizon)
        };
        windows.extend((0..starts).map(|k| Window {
            episode: e,
            start: ep.start + k,
        }));
    }
    WindowIndex {
        horizon,
        windows,
        episodes,
    }
}

impl WindowIndex {
    /// Number of windows.
    pub fn len(&self) -> usize {
        self.windows.len()
    }
    /// Whether there are no windows.
    pub fn is_empty(&self) -> bool {
        self.windows.is_empty()
    }

    /// Number of real (non-padding) steps of window `w`: `min(horizon, episode end - start)`.
    pub fn valid_len(&self, w: usize) -> usize {
        let win = self.windows[w];
        let end = self.episodes[win.episode].end();
        self.horizon.min(end - win.start)
    }

    /// Copies window `w` into `obs_out` (`horizon x obs_dim`, row-major) and `act_out`
    /// (`horizon x act_dim`); steps past the episode's end are zeros. Returns the number of
    /// real steps ([`WindowIndex::valid_len`]).
    ///
    /// # Panics
    /// If `w` is out of range, the buffers have the wrong length, or `ds` is not the dataset the
    /// index was built from (episodes out of its range).
    pub fn gather(
        &self,
        ds: &Dataset,
        w: usize,
        obs_out: &mut [f32],
        act_out: &mut [f32],
    ) -> usize {
        let (od, ad) = (ds.obs_dim, ds.act_dim);
        assert_eq!(
            obs_out.len(),
            self.horizon * od,
            "obs_out must hold horizon x obs_dim"
        );
        assert_eq!(
            act_out.len(),
            self.horizon * ad,
            "act_out must hold horizon x act_dim"
        );
        let start = self.windows[w].start;
        let valid = self.valid_len(w);
        let end = start + valid;
        obs_out[..valid * od].copy_from_slice(&ds.observations[start * od..end * od]);
        obs_out[valid * od..].fill(0.0);
        act_out[..valid * ad].copy_from_slice(&ds.actions[start * ad..end * ad]);
        act_out[valid * ad..].fill(0.0);
        valid
    }
}

pub use offdyn_planner::normalize::ReturnScale;

/// R(tau) for every window: the discounted return from the window's start to the end of its
/// episode, `sum_{t=start}^{end-1} gamma^(t-start) r_t` (Decision Diffuser's return condition,
/// which looks past the window to the episode end), then min-max scaled over all windows of the
/// index into `[0, 1]` (see [`ReturnScale`]). `termination_penalty` is added to the reward of
/// every transition flagged `terminals` (a fall, not a time limit), as Diffuser's datasets do
/// (its locomotion config: -100), so windows that lead into a fall read lower than windows of
/// the same speed that do not; 0 leaves the rewards as they are. Returns the scaled values, in
/// window order, and the scale. Accumulates in f64. An empty index gives an empty vector and a
/// zero scale.
pub fn window_returns(
    ds: &Dataset,
    idx: &WindowIndex,
    gamma: f32,
    termination_penalty: f32,
) -> (Vec<f32>, ReturnScale) {
    let g = f64::from(gamma);
    let penalty = f64::from(termination_penalty);
    // Suffix discounted returns of each transition within its episode.
    let mut to_go = vec![0.0f64; ds.len()];
    for ep in &idx.episodes {
        let mut acc = 0.0f64;
        for t in (ep.start..ep.end()).rev() {
            acc = penalized_reward(ds, t, penalty) + g * acc;
            to_go[t] = acc;
        }
    }
    let raw: Vec<f32> = idx.windows.iter().map(|w| to_go[w.start] as f32).collect();
    scale_returns(raw, gamma)
}

/// The return of each window's whole episode, `sum_{t in episode} r_t` (undiscounted, the same
/// for every window of an episode, `termination_penalty` added at terminal transitions as in
/// [`window_returns`]), min-max scaled over all windows of the index as [`window_returns`]
/// scales its returns (the scale's `gamma` is 1). Unlike the return-to-go it separates the
/// windows of an episode that ends in a fall from those of one that does not, however far
/// before the fall a window starts. A dataset's cut-off trailing run counts its own rewards
/// only. Returns the scaled values, in window order, and the scale.
pub fn episode_returns(
    ds: &Dataset,
    idx: &WindowIndex,
    termination_penalty: f32,
) -> (Vec<f32>, ReturnScale) {
    let penalty = f64::from(termination_penalty);
    let totals: Vec<f64> = idx
        .episodes
        .iter()
        .map(|ep| {
            (ep.start..ep.end())
                .map(|t| penalized_reward(ds, t, penalty))
                .sum()
        })
        .collect();
    let raw: Vec<f32> = idx
        .windows
        .iter()
        .map(|w| totals[w.episode] as f32)
        .collect();
    scale_returns(raw, 1.0)
}

/// Transition `t`'s reward with `penalty` added where it is a terminal (a fall).
fn penalized_reward(ds: &Dataset, t: usize, penalty: f64) -> f64 {
    f64::from(ds.rewards[t]) + if ds.terminals[t] { penalty } else { 0.0 }
}

/// Min-max scale of raw window returns into `[0, 1]` (clamped), and the scale.
fn scale_returns(raw: Vec<f32>, gamma: f32) -> (Vec<f32>, ReturnScale) {
    let (min, max) = raw
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &r| {
            (lo.min(r), hi.max(r))
        });
    let scale = if raw.is_empty() {
        ReturnScale {
            gamma,
            min: 0.0,
            max: 0.0,
        }
    } else {
        ReturnScale { gamma, min, max }
    };
    let scaled = raw
        .iter()
        .map(|&r| scale.scale(r).clamp(0.0, 1.0))
        .collect();
    (scaled, scale)
}
