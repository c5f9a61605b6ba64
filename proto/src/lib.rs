//! The offdyn.planner.v1 gRPC API: generated prost/tonic code and the descriptor set for reflection.
