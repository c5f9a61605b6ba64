//! Small helpers shared by subcommands.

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
