//! Where the page's figures go.

use std::path::{Path, PathBuf};

/// The directory of the page's figures: `<stem>/` beside the page.
pub(crate) fn fig_dir(out: &Path) -> PathBuf {
    out.with_extension("")
}

/// A figure's link from the page: `<stem>/<f>`.
pub(crate) fn rel_fig(fig_dir: &Path, f: &str) -> String {
    format!(
        "{}/{f}",
        fig_dir
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
    )
}

/// The runs directories as the page names them: each in backticks, comma-separated.
pub(crate) fn dir_list(dirs: &[&Path]) -> String {
    dirs.iter()
        .map(|d| format!("`{}`", d.display()))
        .collect::<Vec<_>>()
        .join(", ")
}
