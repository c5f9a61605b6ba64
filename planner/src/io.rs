//! What every crate's output files share: atomic writes (a temporary file in the target's
//! directory, renamed into place, so readers never see a partial file), atomic directory
//! replacement (bundles, checkpoints) and the git revision that run provenance records.

use std::path::{Path, PathBuf};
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

/// Put the directory that `write` fills at `dir`, replacing any directory there, so that a
/// reader finds the old directory or the new one, whole, never a mix.
///
/// `write` fills `.<name>.tmp` beside `dir` (created empty; a leftover of a crashed write is
/// removed first). Then an existing `dir` is renamed to [`replaced_dir`] (`<name>.old`), the
/// new directory is renamed to `dir`, and `<name>.old` is removed. A crash between the two
/// renames leaves the old directory complete at `<name>.old`, where a reader that resumes can
/// look. On an error of `write` the temporary directory is removed and `dir` is untouched.
/// One writer per directory at a time (the temporary and old paths are fixed). I/O errors of
/// the helper itself go through `io_err` with the path involved.
///
/// # Errors
/// `write`'s error, or an I/O error (through `io_err`) of creating, renaming or removing a
/// directory.
pub fn replace_dir_atomic<E>(
    dir: &Path,
    io_err: impl Fn(&Path, std::io::Error) -> E,
    write: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    let name = dir_name(dir);
    let tmp = dir.with_file_name(format!(".{name}.tmp"));
    let old = replaced_dir(dir);
    let remove = |p: &Path| match std::fs::remove_dir_all(p) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(io_err(p, e)),
        _ => Ok(()),
    };
    remove(&tmp)?;
    std::fs::create_dir_all(&tmp).map_err(|e| io_err(&tmp, e))?;
    if let Err(e) = write(&tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    remove(&old)?;
    if dir.exists() {
        std::fs::rename(dir, &old).map_err(|e| io_err(dir, e))?;
    }
    std::fs::rename(&tmp, dir).map_err(|e| io_err(dir, e))?;
    remove(&old)
}

/// Where [`replace_dir_atomic`] moves the directory it replaces until the new one is in
/// place: `<name>.old` beside `dir`.
pub fn replaced_dir(dir: &Path) -> PathBuf {
    dir.with_file_name(format!("{}.old", dir_name(dir)))
}

/// The final component of `dir` (`dir` for a path without one, such as `/` or `..`).
fn dir_name(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "dir".into())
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

    #[test]
    fn directory_replacement_swaps_whole_directories_and_leaves_nothing_else() {
        let root = tempfile::tempdir().expect("tempdir");
        let dir = root.path().join("sub").join("ckpt");
        let fill = |text: &'static str| {
            move |tmp: &Path| {
                std::fs::write(tmp.join("a"), text)?;
                std::fs::write(tmp.join(text), text)
            }
        };
        replace_dir_atomic(&dir, |_, e| e, fill("one")).expect("first write");
        replace_dir_atomic(&dir, |_, e| e, fill("two")).expect("second write");
        assert_eq!(std::fs::read(dir.join("a")).expect("read"), b"two");
        assert!(
            !dir.join("one").exists(),
            "the old directory's files are gone"
        );
        // A crash's leftovers (a temporary and a parked directory) are cleared by the next
        // write; a failed write leaves the directory as it was.
        std::fs::create_dir_all(dir.with_file_name(".ckpt.tmp").join("x")).expect("leftover");
        std::fs::create_dir_all(replaced_dir(&dir).join("y")).expect("leftover");
        let failed = replace_dir_atomic(
            &dir,
            |_, e| e,
            |tmp| {
                std::fs::write(tmp.join("a"), "partial")?;
                Err(std::io::Error::other("writer failed"))
            },
        );
        assert!(failed.is_err());
        assert_eq!(std::fs::read(dir.join("a")).expect("read"), b"two");
        replace_dir_atomic(&dir, |_, e| e, fill("three")).expect("third write");
        let mut names: Vec<_> = std::fs::read_dir(root.path().join("sub"))
            .expect("list")
            .map(|e| e.expect("entry").file_name())
            .collect();
        names.sort();
        assert_eq!(names, ["ckpt"]);
        assert_eq!(replaced_dir(&dir), root.path().join("sub").join("ckpt.old"));
    }
}
