//! A whole evaluation run: the episodes, then `episodes.jsonl` and `summary.json` in the run
//! directory.

use std::path::Path;
use std::path::PathBuf;

use indicatif::ProgressBar;
use indicatif::ProgressStyle;

use super::config::{EvalConfig, Prepared};
use super::episode::{EpisodeStatus, run_episodes};
use super::summary::{EPISODES_FILE, EvalSummary, SUMMARY_FILE, summarize};
use crate::ClientError;
use crate::grpc::Pool;
use crate::output::JsonlWriter;
use crate::output::prepare_run_dir;
use crate::output::unix_time;
use crate::output::write_json_atomic;

/// Run an evaluation into `out`: `episodes.jsonl` (one line per episode as it finishes) and
/// `summary.json` (written atomically at the end). Shows a progress bar on stderr when
/// `progress` is set and stderr is a terminal.
pub async fn run_eval(
    pool: &Pool,
    prepared: &Prepared,
    config: &EvalConfig,
    out: &Path,
    overwrite: bool,
    progress: bool,
) -> Result<EvalSummary, ClientError> {
    prepare_run_dir(out, SUMMARY_FILE, overwrite)?;
    let mut jsonl = JsonlWriter::create(&out.join(EPISODES_FILE))?;
    let bar = if progress {
        ProgressBar::new(config.total_episodes() as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} episodes {elapsed_precise} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix(format!("{} on {}", config.model, config.env));
    let started_unix = unix_time();
    let mut write_error = None;
    let (mut sum, mut done, mut failed) = (0.0, 0usize, 0usize);
    let outcome = run_episodes(pool, prepared, config, |e| {
        if let Err(err) = jsonl.write(e)
            && write_error.is_none()
        {
            write_error = Some(err);
        }
        if e.status == EpisodeStatus::Ok {
            sum += e.episode_return;
            done += 1;
        } else {
            failed += 1;
        }
        bar.set_message(format!(
            "mean return {:.1}{}",
            if done > 0 { sum / done as f64 } else { 0.0 },
            if failed > 0 {
                format!(", {failed} failed")
            } else {
                String::new()
            }
        ));
        bar.inc(1);
    })
    .await;
    bar.finish_and_clear();
    if let Some(e) = write_error {
        return Err(e);
    }
    let summary = summarize(pool, prepared, config, &outcome, started_unix);
    write_json_atomic(&out.join(SUMMARY_FILE), &summary)?;
    Ok(summary)
}

/// Default run directory: `runs/eval-<env>-<model>-<unix time>`.
pub fn default_out(env: &str, model: &str) -> PathBuf {
    PathBuf::from("runs").join(format!("eval-{env}-{model}-{}", unix_time()))
}
