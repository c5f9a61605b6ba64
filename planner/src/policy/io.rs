//! Reading a policy directory: its JSON manifest and its module records.

use std::path::Path;

use burn::module::Module;
use serde::de::DeserializeOwned;

use super::error::{PolicyError, Result};

/// Reads and parses a JSON file, naming the file in any error.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| PolicyError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| PolicyError::Json {
        path: path.to_path_buf(),
        source: e,
    })
}

/// Loads a module record (burnpack) at `path` into `m`, checking that it fits.
pub fn load_module<M: Module>(m: M, path: &Path) -> Result<M> {
    if !path.is_file() {
        return Err(PolicyError::checkpoint(path, "no such file"));
    }
    let rec = burn::store::ModuleRecord::load(path)
        .map_err(|e| PolicyError::checkpoint(path, e.to_string()))?;
    m.try_load_record(rec)
        .map_err(|e| PolicyError::checkpoint(path, format!("does not fit the network: {e}")))
}
