//! The one error type of this crate.

/// Everything that can go wrong when building or stepping an environment.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// An env or variant name that the registry does not know.
    #[error("unknown environment or variant {name:?}; valid names: {}, or the families halfcheetah-mass-<kg>, <env>-gravity-<scale>, <env>-friction-<scale>, <env>-mass-scale-<scale> (env: hopper, walker2d, halfcheetah), or a variant of a file given with --variants", valid.join(", "))]
    UnknownVariant {
        /// The name asked for.
        name: String,
        /// Every name the registry knows.
        valid: Vec<String>,
    },
    /// A base environment name that is not hopper, walker2d or halfcheetah.
    #[error("unknown environment kind {name:?}; valid kinds: hopper, walker2d, halfcheetah")]
    UnknownKind {
        /// The name asked for.
        name: String,
    },
    /// A parameter edit names a MuJoCo object that the model does not have.
    #[error("variant {variant:?}: the {env} model has no {object} named {name:?}; it has: {}", available.join(", "))]
    UnknownObject {
        /// The variant being built.
        variant: String,
        /// The base environment.
        env: &'static str,
        /// Kind of object: body, geom, joint or actuator.
        object: &'static str,
        /// The name asked for.
        name: String,
        /// The names of that kind of object in the model.
        available: Vec<String>,
    },
    /// A parameter edit with a value that MuJoCo cannot use (negative mass, NaN, ...).
    #[error("variant {variant:?}: invalid edit of {field}: {reason}")]
    InvalidEdit {
        /// The variant being built.
        variant: String,
        /// The field edited, e.g. `body_mass[torso]`.
        field: String,
        /// Why the value is rejected.
        reason: String,
    },
    /// MuJoCo failed to compile a model.
    #[error("variant {variant:?}: MuJoCo could not compile the model: {message}")]
    Compile {
        /// The variant being built.
        variant: String,
        /// MuJoCo's message.
        message: String,
    },
    /// A user's variants file that cannot be loaded.
    #[error("variants file {}: {}{reason}", path.display(), variant.as_ref().map(|v| format!("variant {v:?}: ")).unwrap_or_default())]
    VariantsFile {
        /// The file.
        path: std::path::PathBuf,
        /// The variant at fault (its name, or its position when it has none); `None` for the
        /// file as a whole.
        variant: Option<String>,
        /// What is wrong, naming the field.
        reason: String,
    },
    /// The variant registry (`variants.json`) is malformed.
    #[error("variant registry variants.json is invalid: {0}")]
    Registry(String),
    /// An action of the wrong length.
    #[error("{env}: action has {got} components, expected {expected}")]
    ActionLength {
        /// The environment.
        env: &'static str,
        /// Components given.
        got: usize,
        /// Components expected.
        expected: usize,
    },
    /// An action with a NaN or infinite component.
    #[error("{env}: action component {index} is {value}, not a finite single-precision number")]
    ActionNotFinite {
        /// The environment.
        env: &'static str,
        /// Index of the first bad component.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A state given to [`crate::Env::reset_to`] of the wrong length or not finite.
    #[error("{env}: invalid state for reset_to: {reason}")]
    InvalidState {
        /// The environment.
        env: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// Mismatched batch sizes in [`crate::VecEnv`].
    #[error("vec env of {envs} environments given {got} {what}")]
    BatchSize {
        /// Number of environments.
        envs: usize,
        /// Number of items given.
        got: usize,
        /// What was given (actions, seeds).
        what: &'static str,
    },
    /// A MuJoCo data operation failed.
    #[error("MuJoCo: {0}")]
    Mujoco(String),
}
