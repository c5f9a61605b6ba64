//! Stratified source/target batches: each batch holds a fixed number of windows from the source
//! and from the target dataset (equally many in the paper), so the small target set is not
//! drowned out by the large source set.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::error::{DataError, Result};

/// One stratified batch of window indices (into each dataset's [`crate::WindowIndex`]).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct StratifiedBatch {
    /// Window indices into the source dataset's index.
    pub source: Vec<usize>,
    /// Window indices into the target dataset's index.
    pub target: Vec<usize>,
}

/// One stratum: a permutation of `0..n` consumed in order and reshuffled when exhausted
/// (epoch-style sampling without replacement, like a shuffling data loader).
#[derive(Debug, Clone)]
struct Stratum {
    order: Vec<usize>,
    pos: usize,
}

impl Stratum {
    fn new(n: usize, rng: &mut ChaCha8Rng) -> Self {
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(rng);
        Self { order, pos: 0 }
    }
    fn next(&mut self, rng: &mut ChaCha8Rng) -> usize {
        if self.pos == self.order.len() {
            self.order.shuffle(rng);
            self.pos = 0;
        }
        self.pos += 1;
        self.order[self.pos - 1]
    }
}

/// Seeded sampler of source and target window indices (1:1 through
/// [`StratifiedSampler::next_batch`]). Each stratum is drawn without replacement until it is
/// exhausted, then reshuffled, independently of the other; the same seed and sizes give the same
/// sequence of batches (ChaCha8).
#[derive(Debug, Clone)]
pub struct StratifiedSampler {
    rng: ChaCha8Rng,
    source: Stratum,
    target: Stratum,
    epochs_source: u64,
}

impl StratifiedSampler {
    /// A sampler over `n_source` source windows and `n_target` target windows. Errors if either
    /// is zero.
    pub fn new(n_source: usize, n_target: usize, seed: u64) -> Result<Self> {
        if n_source == 0 || n_target == 0 {
            return Err(DataError::Invalid(format!(
                "stratified sampler needs windows in both strata (source {n_source}, target {n_target})"
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let source = Stratum::new(n_source, &mut rng);
        let target = Stratum::new(n_target, &mut rng);
        Ok(Self {
            rng,
            source,
            target,
            epochs_source: 0,
        })
    }

    /// The next batch: `per_stratum` source and `per_stratum` target indices (a total batch of
    /// `2 * per_stratum`).
    pub fn next_batch(&mut self, per_stratum: usize) -> StratifiedBatch {
        self.next_split(per_stratum, per_stratum)
    }

    /// The next batch of `n_source` source and `n_target` target indices.
    pub fn next_split(&mut self, n_source: usize, n_target: usize) -> StratifiedBatch {
        let mut b = StratifiedBatch {
            source: vec![0; n_source],
            target: vec![0; n_target],
        };
        self.fill(&mut b.source, &mut b.target);
        b
    }

    /// Fills `source` and `target` with the next indices of each stratum (any lengths; use equal
    /// lengths for a 1:1 batch). Allocation-free variant of [`StratifiedSampler::next_batch`].
    pub fn fill(&mut self, source: &mut [usize], target: &mut [usize]) {
        for s in source.iter_mut() {
            if self.source.pos == self.source.order.len() {
                self.epochs_source += 1;
            }
            *s = self.source.next(&mut self.rng);
        }
        for t in target.iter_mut() {
            *t = self.target.next(&mut self.rng);
        }
    }

    /// Number of completed passes over the source stratum.
    pub fn source_epochs(&self) -> u64 {
        self.epochs_source
    }
}
