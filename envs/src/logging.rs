//! Route MuJoCo's log messages to `tracing`, so that MuJoCo never writes `MUJOCO_LOG.TXT`.
//!
//! MuJoCo's default handler appends every warning (for example the deprecation warning that
//! `settotalmass` in `half_cheetah.xml` triggers, or a simulation-instability warning) to a
//! file in the working directory. [`install`] replaces it once per process, before this crate
//! first touches MuJoCo.

use std::sync::Once;

use mujoco_rs::prelude::*;

static INSTALL: Once = Once::new();

fn to_tracing(message: &MjLogMessage) {
    let subject = message.subject();
    let body = message.body().unwrap_or_default();
    match message.level() {
        MjtLogLevel::mjLOG_ERROR => tracing::error!(target: "mujoco", "{subject} {body}"),
        // Gymnasium's half_cheetah.xml uses `settotalmass`, which MuJoCo 3.17 flags as
        // deprecated on every compile; that is expected here, so it is not a warning for users.
        MjtLogLevel::mjLOG_WARNING if body.contains("settotalmass") => {
            tracing::debug!(target: "mujoco", "{subject} {body}")
        }
        MjtLogLevel::mjLOG_WARNING => tracing::warn!(target: "mujoco", "{subject} {body}"),
        MjtLogLevel::mjLOG_INFO => tracing::debug!(target: "mujoco", "{subject} {body}"),
        MjtLogLevel::mjLOG_DEBUG => tracing::trace!(target: "mujoco", "{subject} {body}"),
    }
}

/// Install the `tracing` log handler (idempotent, thread-safe through a `Once`).
///
/// Every path in this crate that loads or compiles a model calls this first, and models are
/// the entry to all other MuJoCo use here, so no other thread of ours is inside MuJoCo while
/// the handler is swapped.
pub(crate) fn install() {
    INSTALL.call_once(|| {
        // SAFETY: mujoco-rs requires that no other thread uses MuJoCo during the swap. All
        // MuJoCo use in this crate starts from `EnvModel::new`, which calls `install` first and
        // blocks on this `Once` until the swap is done. The topics bitmask that mujoco-rs
        // enables is reset to 0 so that no per-step info messages are formatted.
        #[allow(unsafe_code)]
        unsafe {
            set_log_handler(to_tracing);
            set_log_config(log_config().with_topics(0));
        }
    });
}
