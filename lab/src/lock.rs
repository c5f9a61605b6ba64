//! One writer per run directory: an OS file lock on `<run-dir>/.lock`.

use crate::error::{Context as _, Result, bail};

/// The lock file of a run directory.
const LOCK_FILE: &str = ".lock";

/// An exclusive lock on a run directory, held until dropped. It is an OS file lock (`flock`),
/// so the kernel releases it when the process ends: a killed run never leaves a stale lock.
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
}

/// Take the lock of run directory `dir` (created if missing), or fail with a message naming
/// the process that holds it. Every command that writes a run directory (`train-sac`, `train`,
/// `train-diffuser`, each run of `experiment`) holds it for as long as it writes, so two
/// processes never write one run directory at once.
pub fn lock_run_dir(dir: &std::path::Path) -> Result<RunLock> {
    use std::io::Write as _;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let path = dir.join(LOCK_FILE);
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let holder = std::fs::read_to_string(&path).unwrap_or_default();
            let holder = holder.trim();
            bail!(
                "{} is in use by another offdyn process ({}); wait for it to finish or use \
                 another run directory",
                dir.display(),
                if holder.is_empty() {
                    "pid unknown"
                } else {
                    holder
                }
            );
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(e).with_context(|| format!("cannot lock {}", path.display()));
        }
    }
    file.set_len(0)
        .and_then(|()| write!(file, "pid {}", std::process::id()))
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(RunLock { _file: file })
}

/// Who holds the lock of run directory `dir` (`pid N`), when another process does.
pub fn run_dir_holder(dir: &std::path::Path) -> Option<String> {
    let path = dir.join(LOCK_FILE);
    let file = std::fs::File::open(&path).ok()?;
    match file.try_lock() {
        Err(std::fs::TryLockError::WouldBlock) => Some(
            std::fs::read_to_string(&path)
                .map(|s| s.trim().to_string())
                .unwrap_or_default(),
        ),
        // Free (acquired here and released on drop) or not lockable: nobody is running it.
        _ => None,
    }
}

/// Whether the lock of run directory `dir` is free, waiting up to ten seconds for it. A release
/// is seen once every process sharing the lock's open file has let go: a child process forked by
/// another thread of this process (such as the `git` that a bundle's provenance runs) shares it
/// until it execs, so right after a drop the lock can still read as held for a moment.
#[cfg(test)]
pub(crate) fn freed_soon(dir: &std::path::Path) -> bool {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        if run_dir_holder(dir).is_none() {
            return true;
        }
        if std::time::Instant::now() > deadline {
            return false;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_directory_has_one_writer_at_a_time() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run");
        assert_eq!(run_dir_holder(&dir), None);
        let lock = lock_run_dir(&dir).unwrap();
        let holder = run_dir_holder(&dir).expect("held");
        assert_eq!(holder, format!("pid {}", std::process::id()));
        let err = lock_run_dir(&dir).unwrap_err().to_string();
        assert!(
            err.contains("in use by another offdyn process (pid "),
            "{err}"
        );
        assert!(err.contains(&dir.display().to_string()), "{err}");
        drop(lock);
        assert!(freed_soon(&dir), "the lock is still held after its drop");
        let _again = lock_run_dir(&dir).unwrap();
    }
}
