//! Run directories: atomic JSON files, JSONL logs, the git revision.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde::Serialize;

use crate::ClientError;

/// Write `value` as pretty JSON to `path` atomically (temp file in the same folder, then rename).
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<(), ClientError> {
    let mut bytes = serde_json::to_vec_pretty(value)
        .map_err(|e| ClientError::io(path, std::io::Error::other(e)))?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// Write `bytes` to `path` atomically (temp file in the same folder, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ClientError> {
    let tmp = temp_path(path);
    std::fs::write(&tmp, bytes).map_err(|e| ClientError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| ClientError::io(path, e))
}

/// `dir/.name.tmp` for `dir/name`.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp"))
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

/// The git revision of the working tree (`git rev-parse HEAD`, `-dirty` appended when there
/// are uncommitted changes), or `OFFDYN_GIT_REVISION` when set (containers have no `.git`),
/// or `unknown`.
pub fn git_revision() -> String {
    if let Ok(rev) = std::env::var("OFFDYN_GIT_REVISION")
        && !rev.trim().is_empty()
    {
        return rev.trim().to_string();
    }
    let run = |args: &[&str]| {
        Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match run(&["rev-parse", "HEAD"]) {
        Some(rev) if !rev.is_empty() => {
            let dirty = run(&["status", "--porcelain", "--untracked-files=no"])
                .is_some_and(|s| !s.is_empty());
            if dirty { format!("{rev}-dirty") } else { rev }
        }
        _ => "unknown".to_string(),
    }
}

/// Seconds since the Unix epoch (for run names and timestamps).
pub fn unix_time() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}
