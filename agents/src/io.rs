//! Atomic file and directory writes and JSON helpers.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

use offdyn_planner::policy::PolicyError;

use crate::error::{AgentError, Result};

/// Writes `bytes` to `path` through a temporary file in the same directory, then renames it,
/// so readers never see a partial file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    offdyn_planner::io::write_atomic(path, bytes).map_err(|e| AgentError::io(path, e))
}

/// Puts the directory `write` fills at `dir`, replacing the one there
/// (`offdyn_planner::io::replace_dir_atomic`): until the new one is in place the old one is
/// kept at [`replaced_dir`], so a crash leaves one of them complete.
pub fn replace_dir(dir: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    offdyn_planner::io::replace_dir_atomic(dir, AgentError::io, write)
}

pub use offdyn_planner::io::replaced_dir;

/// Serialises `value` as pretty JSON and writes it atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut s = serde_json::to_string_pretty(value).map_err(|e| {
        AgentError::Policy(PolicyError::Json {
            path: path.to_path_buf(),
            source: e,
        })
    })?;
    s.push('\n');
    write_atomic(path, s.as_bytes())
}

/// Reads and parses a JSON file, naming the file in any error.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| AgentError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| {
        AgentError::Policy(PolicyError::Json {
            path: path.to_path_buf(),
            source: e,
        })
    })
}
