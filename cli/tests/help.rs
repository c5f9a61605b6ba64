//! `offdyn <command> --help` shows each command's long description and the possible values
//! of the flags that take a library enum; `-h` keeps to the one-line summary.

mod common;

use common::{offdyn, text};

/// `offdyn ARGS` in a scratch directory; its stdout.
fn help(args: &[&str]) -> String {
    let dir = tempfile::tempdir().expect("temp dir");
    let o = offdyn(args, dir.path());
    assert!(o.status.success(), "{}", text(&o));
    String::from_utf8(o.stdout).expect("utf-8 help")
}

#[test]
fn long_help_shows_each_long_description() {
    for (command, opening) in [
        (
            &["train"][..],
            "Run Algorithm 1 end to end for one off-dynamics setting",
        ),
        (
            &["train-diffuser"],
            "Train the value-guided Diffuser baseline (Janner et al. 2022)",
        ),
        (
            &["experiment"],
            "Run the paper's experiments as a grid of runs",
        ),
        (&["report"], "Build the results page from run directories"),
        (
            &["curves"],
            "Draw learning curves: normalized score against training",
        ),
    ] {
        let long = help(&[command, &["--help"]].concat());
        assert!(long.contains(opening), "{command:?} --help:\n{long}");
        let short = help(&[command, &["-h"]].concat());
        assert!(!short.contains(opening), "{command:?} -h:\n{short}");
    }
}

#[test]
fn enum_flags_list_their_values() {
    let train = help(&["train", "--help"]);
    for value in ["tiny:", "cpu:", "paper:", "r-oh:", "r-ds-id:", "r-ds-ia:"] {
        assert!(
            train.contains(value),
            "train --help lacks {value}:\n{train}"
        );
    }
    let diffuser = help(&["train-diffuser", "--help"]);
    for value in ["source:", "target:", "finetune:"] {
        assert!(
            diffuser.contains(value),
            "train-diffuser --help lacks {value}:\n{diffuser}"
        );
    }
}
