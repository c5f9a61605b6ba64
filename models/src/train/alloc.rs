//! The allocator setting of the training processes.
//!
//! A training update allocates and frees the same large buffers (activations, gradients) every
//! step. glibc serves blocks above its mmap threshold with fresh `mmap`s and unmaps them on
//! free, so each update faults every page of them in again: on the CQL update (batch 256, 10
//! sampled actions of each kind) tens of thousands of minor page faults an update, about a
//! tenth of its time spent in the kernel. [`keep_freed_memory`] has the heap keep them instead.

/// Largest block served from the heap rather than a fresh mapping (bytes).
const MMAP_THRESHOLD: i32 = 256 << 20;
/// Free memory at the top of the heap kept rather than returned to the system (bytes).
const TRIM_THRESHOLD: i32 = 1 << 30;

/// Have glibc's allocator serve blocks up to 256 MiB from the heap and keep up to 1 GiB of
/// freed memory for reuse, so a training loop reuses its buffers' pages instead of faulting
/// fresh ones in every update. Call once at the start of a process that trains (the `offdyn`
/// command, the training benchmarks); a long-running service need not. Returns whether the
/// setting took (false on other C libraries, where it does nothing).
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: `mallopt` only changes allocator parameters; it is called with valid
        // parameter numbers and values, and glibc serialises it against allocations.
        #[allow(unsafe_code)]
        let ok = unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
        };
        ok
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
