//! Where a result came from: the revision, the command line, the time.

/// The revision the binary was built from when `OFFDYN_GIT_REVISION` says so (set it for long
/// jobs: the checkout's HEAD moves while they run), else `git rev-parse HEAD` of the working
/// directory, or `unknown` outside a repository.
pub fn git_revision() -> String {
    if let Ok(rev) = std::env::var("OFFDYN_GIT_REVISION")
        && !rev.trim().is_empty()
    {
        return rev.trim().to_string();
    }
    offdyn_models::train::git_revision()
}

/// The command line as typed, for provenance.
pub fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

/// Seconds since the Unix epoch (0 if the clock is before it).
pub fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}
