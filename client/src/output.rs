//! Run directories: atomic JSON files, JSONL logs, the git revision.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::ClientError;

/// Write `value` as pretty JSON to `path` atomically (`offdyn_planner::io::write_json_atomic`).
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<(), ClientError> {
    offdyn_planner::io::write_json_atomic(path, value).map_err(|e| ClientError::io(path, e))
}

/// Write `bytes` to `path` atomically (`offdyn_planner::io::write_atomic`: a temporary file in
/// the same folder, renamed into place).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ClientError> {
    offdyn_planner::io::write_atomic(path, bytes).map_err(|e| ClientError::io(path, e))
}

/// Create the run directory `dir`; refuse one that already holds a `marker` file (an earlier
/// run) unless `overwrite`.
pub fn prepare_run_dir(dir: &Path, marker: &str, overwrite: bool) -> Result<(), ClientError> {
    if dir.join(marker).exists() && !overwrite {
        return Err(ClientError::invalid(
            "--out",
            format!(
                "{} already holds a run ({marker} exists); choose another --out or pass --overwrite",
                dir.display()
            ),
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| ClientError::io(dir, e))
}

/// An append-only JSON Lines file, flushed after every line so a crash loses nothing written.
pub struct JsonlWriter {
    path: PathBuf,
    file: std::fs::File,
}

impl JsonlWriter {
    /// Create (truncate) `path`.
    pub fn create(path: &Path) -> Result<Self, ClientError> {
        let file = std::fs::File::create(path).map_err(|e| ClientError::io(path, e))?;
        Ok(JsonlWriter {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Append one value as one line.
    pub fn write<T: Serialize>(&mut self, value: &T) -> Result<(), ClientError> {
        let mut line = serde_json::to_vec(value)
            .map_err(|e| ClientError::io(&self.path, std::io::Error::other(e)))?;
        line.push(b'\n');
        self.file
            .write_all(&line)
            .and_then(|()| self.file.flush())
            .map_err(|e| ClientError::io(&self.path, e))
    }
}

pub use offdyn_planner::io::git_revision;

/// Seconds since the Unix epoch (for run names and timestamps).
pub fn unix_time() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}
