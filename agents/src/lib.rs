//! Model-free actor-critic agents in burn: SAC behaviour policies, and the CQL, BCQ and DARA baselines.
