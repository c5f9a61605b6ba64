//! The one error type of this crate. Every variant that comes from a file names the file and the
//! field (HDF5 key) it is about.

use std::path::PathBuf;

/// Errors from reading, writing, validating or preparing datasets.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A required key is absent from an HDF5 file.
    #[error("{path}: missing required field `{field}`")]
    MissingField {
        /// The file.
        path: PathBuf,
        /// The missing HDF5 key.
        field: String,
    },
    /// A field's row count differs from the dataset's transition count.
    #[error(
        "{path}: field `{field}` has {found} rows, expected {expected} (the length of `{reference}`)"
    )]
    LengthMismatch {
        /// The file (or `<memory>` for an in-memory dataset).
        path: PathBuf,
        /// The field whose length is wrong.
        field: String,
        /// The field that fixes the expected length.
        reference: String,
        /// Expected number of rows.
        expected: usize,
        /// Found number of rows.
        found: usize,
    },
    /// A field has a shape this crate cannot interpret (wrong rank, zero width, ...).
    #[error("{path}: field `{field}` has shape {shape:?}: {why}")]
    BadShape {
        /// The file.
        path: PathBuf,
        /// The field.
        field: String,
        /// Its shape as stored.
        shape: Vec<usize>,
        /// What was expected.
        why: String,
    },
    /// A field's feature dimension differs from the one the caller expects for its environment.
    #[error(
        "{path}: field `{field}` has dimension {found}, expected {expected} for this environment"
    )]
    WrongDim {
        /// The file.
        path: PathBuf,
        /// The field (`observations`, `actions`, ...).
        field: String,
        /// Expected dimension.
        expected: usize,
        /// Found dimension.
        found: usize,
    },
    /// A NaN or infinite value in a float field.
    #[error("{path}: field `{field}` holds a non-finite value {value} at row {row}, column {col}")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// The field.
        field: String,
        /// Row (transition index).
        row: usize,
        /// Column within the row.
        col: usize,
        /// The value found.
        value: f32,
    },
    /// A field has an element type this crate cannot read (e.g. strings where numbers belong).
    #[error("{path}: field `{field}` has unsupported element type {dtype}")]
    BadType {
        /// The file.
        path: PathBuf,
        /// The field.
        field: String,
        /// Description of the stored type.
        dtype: String,
    },
    /// The metadata JSON could not be parsed or serialised.
    #[error("{path}: metadata field `{field}`: {source}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// The attribute or key holding the metadata.
        field: String,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// An error reported by the HDF5 library while touching `field` (or the file itself).
    #[error("{path}: HDF5 error on `{field}`: {source}")]
    Hdf5 {
        /// The file.
        path: PathBuf,
        /// The field, or `<file>` for file-level operations.
        field: String,
        /// The library error.
        #[source]
        source: hdf5::Error,
    },
    /// A file-system error (creating, syncing or renaming the file).
    #[error("{path}: {op}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Bad input to an in-memory operation (fitting a normalizer, building a sampler, ...).
    #[error("invalid input: {0}")]
    Invalid(String),
}

/// Result alias for this crate.
pub type Result<T, E = DataError> = std::result::Result<T, E>;

impl From<offdyn_planner::normalize::NormalizerError> for DataError {
    fn from(e: offdyn_planner::normalize::NormalizerError) -> Self {
        Self::Invalid(e.0)
    }
}
