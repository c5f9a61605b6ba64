//! MuJoCo Hopper, Walker2d and HalfCheetah with Gymnasium v4 semantics, the dynamics variants of the paper's Table 1, and D4RL normalized scores.
