//! What the client's integration tests share: the seeded plan request for the hopper-shaped
//! untrained bundle they serve as model `hop`.

use offdyn_client::grpc::{Overrides, PlanInput};

/// A plan request for model `hop` (obs 11) from the zero state, seed 1.
pub fn hop_input() -> PlanInput {
    PlanInput {
        model: "hop".into(),
        state: vec![0.0; 11],
        context: None,
        overrides: Overrides {
            seed: Some(1),
            ..Overrides::default()
        },
    }
}
