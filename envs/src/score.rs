//! D4RL normalized score.

use crate::EnvKind;

/// D4RL's reference returns (`d4rl/infos.py`): (random policy, expert policy).
pub fn reference_returns(kind: EnvKind) -> (f64, f64) {
    match kind {
        EnvKind::Hopper => (-20.272305, 3234.3),
        EnvKind::Walker2d => (1.629008, 4592.3),
        EnvKind::HalfCheetah => (-280.178953, 12135.0),
    }
}

/// D4RL normalized score: `100 * (return - REF_MIN) / (REF_MAX - REF_MIN)`; 0 is a random
/// policy, 100 an expert.
pub fn normalized_score(kind: EnvKind, episode_return: f64) -> f64 {
    let (min, max) = reference_returns(kind);
    100.0 * (episode_return - min) / (max - min)
}
