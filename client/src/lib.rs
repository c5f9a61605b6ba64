//! The client: closed-loop episodes through the planning service, the mass sweep and the load test.
