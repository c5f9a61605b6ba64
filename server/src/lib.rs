//! The planning service: gRPC Plan API, dynamic batching, health, reflection, metrics.
