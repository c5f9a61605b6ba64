//! The networks of SAC and the offline learners (a ReLU MLP, the tanh-Gaussian actor head, the
//! twin critics, behaviour cloning's network), defined in `offdyn_planner::policy::nets` so a
//! served policy loads without the training crates, and re-exported here.

pub use offdyn_planner::policy::nets::*;
