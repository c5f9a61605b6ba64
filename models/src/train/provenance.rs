//! What a run records about where it ran: the git revision and the CPU time.

pub use crate::io::git_revision;

/// CPU seconds (user + system) of this process so far, from `/proc/self/stat` (Linux;
/// `USER_HZ` is 100 on every Linux architecture offdyn runs on). `None` elsewhere.
pub fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = after.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}
