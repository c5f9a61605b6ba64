//! What every crate's output files share: atomic writes (a temporary file in the target's
//! directory, renamed into place, so readers never see a partial file) and the git revision
//! that run provenance records.

use std::path::Path;
use std::process::Command;

/// Write `bytes` to `path` atomically (see [`write_atomic_with`]).
///
/// # Errors
/// The I/O error of creating the directory, writing the temporary file or renaming it.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_atomic_with(path, |_, e| e, |tmp| std::fs::write(tmp, bytes))
}

/// Write `value` to `path` atomically as pretty JSON with a trailing newline (the run
/// directories' `*.json` files).
///
/// # Errors
/// A serialization error (as [`std::io::ErrorKind::Other`]) or [`write_atomic`]'s.
pub fn write_json_atomic<T: serde::Serialize>(path: &Path, value: &T) -> std::io::Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(std::io::Error::other)?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// Write the file at `path` atomically through `write`, which fills the temporary file at the
/// path it is given: a new file in `path`'s directory (created if missing) named `.<name>.…`
/// with `path`'s extension, so writers that pick a format by extension (image encoders) work.
/// Once `write` succeeds the temporary file replaces `path` (`tempfile`'s
/// `NamedTempFile::persist`, a rename); on any error it is removed and `path` is untouched.
/// I/O errors of the helper itself go through `io_err` with the path involved.
///
/// # Errors
/// `write`'s error, or an I/O error (through `io_err`) of creating the directory or the
/// temporary file, or of renaming it into place.
pub fn write_atomic_with<E>(
    path: &Path,
    io_err: impl Fn(&Path, std::io::Error) -> E,
    write: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or_else(|| Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "file".into());
    let suffix = path
        .extension()
        .map(|e| format!(".tmp.{}", e.to_string_lossy()))
        .unwrap_or_else(|| ".tmp".into());
    let tmp = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .suffix(&suffix)
        .tempfile_in(dir)
        .map_err(|e| io_err(dir, e))?;
    write(tmp.path())?;
    tmp.persist(path).map_err(|e| io_err(path, e.error))?;
    Ok(())
}

/// The git revision of the working tree (`git rev-parse HEAD`, `-dirty` appended when tracked
/// files have uncommitted changes), or `OFFDYN_GIT_REVISION` when set (containers have no
/// `.git`; long jobs pin the revision they started from), or `unknown`.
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
        _ => "unknown".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_writes_replace_the_file_and_leave_nothing_else() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("sub").join("a.json");
        write_atomic(&path, b"one").expect("first write");
        write_atomic(&path, b"two").expect("second write");
        assert_eq!(std::fs::read(&path).expect("read"), b"two");
        let failed: Result<(), std::io::Error> = write_atomic_with(
            &path,
            |_, e| e,
            |tmp| {
                assert_eq!(tmp.extension().and_then(|e| e.to_str()), Some("json"));
                std::fs::write(tmp, b"partial")?;
                Err(std::io::Error::other("writer failed"))
            },
        );
        assert!(failed.is_err());
        assert_eq!(std::fs::read(&path).expect("read"), b"two");
        let names: Vec<_> = std::fs::read_dir(path.parent().expect("parent"))
            .expect("list")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(names, ["a.json"]);
    }
}
