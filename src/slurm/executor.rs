//! `swatch watch --executor slurm`: the daemon's scan and journal, with Slurm in place of the
//! worker threads. Ready captures are gathered for `slurm.batch_ms` into one array job; squeue
//! is asked about swatch's jobs at most every `slurm.poll_s` (one call for all of them), and a
//! capture whose task is no longer queued or running and that is not journalled done or failed
//! (cancelled, timed out, its node lost without a requeue) is submitted again, up to
//! `max_submissions` times. `--once` returns when every complete capture is journalled done or
//! failed (or given up) and none is still settling.

use std::collections::HashSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tracing::{info, warn};

use super::submit::{self, BatchSettings, QueueView, SubmitSummary};
use crate::error::{Error, Result};
use crate::owner::Owner;
use crate::watch::config::StationConfig;
use crate::watch::daemon::RunSummary;
use crate::watch::job;
use crate::watch::scan::{Ready, Scanner};

/// Submissions of one capture version before the daemon gives up on it.
pub const MAX_SUBMISSIONS: usize = 3;

/// The batch settings a station configuration asks for.
pub fn batch_settings(cfg: &StationConfig) -> Result<BatchSettings> {
    Ok(BatchSettings {
        outbox: cfg.outbox.clone(),
        speed: cfg.speed,
        response: cfg.response.clone(),
        slurm: cfg.slurm.clone(),
        swatch_bin: std::env::current_exe().map_err(|e| Error::Usage(format!("finding the swatch binary for the job script: {e}")))?,
        max_submissions: MAX_SUBMISSIONS,
    })
}

/// Runs the Slurm executor until `stop`, or with `once` until the captures complete at
/// complete are finished.
pub fn run(cfg: &StationConfig, once: bool, stop: Arc<AtomicBool>) -> Result<RunSummary> {
    let settings = batch_settings(cfg)?;
    let me = Owner::this();
    let settle = Duration::from_millis(cfg.settle_ms);
    let poll = Duration::from_millis(cfg.poll_interval_ms);
    let confirm = poll.min(Duration::from_millis(100));
    let squeue_every = Duration::from_secs(cfg.slurm.poll_s);
    let batch_wait = Duration::from_millis(cfg.slurm.batch_ms);
    info!(inbox = %cfg.inbox.display(), outbox = %cfg.outbox.display(), poll_s = cfg.slurm.poll_s, once, "station started (Slurm executor)");

    let mut scanner = Scanner::default();
    let mut view = QueueView::read(&cfg.outbox)?;
    let mut view_at = Instant::now();
    job::remove_stale_staging(&cfg.outbox, &me, &view.liveness(), None);
    // Submitted since the last squeue answer (the answer may predate them).
    let mut just_submitted: HashSet<(String, String)> = HashSet::new();
    let mut waiting_since: Option<Instant> = None;
    let mut counted: HashSet<(String, String)> = HashSet::new();
    let mut summary = RunSummary::default();
    let mut given_up: HashSet<(String, String)> = HashSet::new();
    // Finished before this run: not counted in its summary.
    let journal = crate::watch::Journal::new(&cfg.outbox);
    let finished_before: HashSet<(String, String)> = journal.finished_versions()?;
    loop {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        if view_at.elapsed() >= squeue_every {
            match QueueView::read(&cfg.outbox) {
                Ok(v) => {
                    view = v;
                    view_at = Instant::now();
                    just_submitted.clear();
                    job::remove_stale_staging(&cfg.outbox, &me, &view.liveness(), None);
                }
                Err(e) => {
                    warn!("{e}; asking again in {} s", cfg.slurm.poll_s);
                    view_at = Instant::now();
                }
            }
        }
        // Read incrementally: each poll reads only the lines appended since the last one.
        let finished = journal.finished_outcomes()?;
        let scan = scanner.scan(&cfg.inbox, settle, confirm);
        for name in &scan.new {
            info!(capture = %name, "capture seen");
        }
        for r in &scan.ready {
            let key = (r.name.clone(), r.version.clone());
            if let Some(&done) = finished.get(&key) {
                if !finished_before.contains(&key) && counted.insert(key) {
                    if done {
                        summary.done += 1;
                    } else {
                        summary.failed += 1;
                    }
                }
            }
        }
        let mut s = SubmitSummary::default();
        let candidates: Vec<Ready> = scan.ready.iter().filter(|r| !just_submitted.contains(&(r.name.clone(), r.version.clone()))).cloned().collect();
        let finished_set: HashSet<(String, String)> = finished.keys().cloned().collect();
        let todo = submit::select(candidates, &view, &finished_set, settings.max_submissions, &mut s);
        for name in &s.given_up {
            if let Some(r) = scan.ready.iter().find(|r| &r.name == name) {
                given_up.insert((r.name.clone(), r.version.clone()));
            }
        }
        if todo.is_empty() {
            waiting_since = None;
        } else {
            let since = *waiting_since.get_or_insert_with(Instant::now);
            if once || since.elapsed() >= batch_wait {
                match submit::submit_batch(&todo, &settings) {
                    Ok(jobs) => {
                        info!(?jobs, captures = todo.len(), "handed to Slurm");
                        just_submitted.extend(todo.iter().map(|r| (r.name.clone(), r.version.clone())));
                        waiting_since = None;
                    }
                    Err(e) => warn!("{e}; trying again at the next scan"),
                }
            }
        }
        if once {
            let open = scan
                .ready
                .iter()
                .map(|r| (r.name.clone(), r.version.clone()))
                .filter(|k| !finished.contains_key(k) && !given_up.contains(k))
                .count();
            if open == 0 && scan.pending == 0 {
                break;
            }
        }
        let until = Instant::now() + poll.max(Duration::from_millis(20));
        while !stop.load(Ordering::SeqCst) && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(50).min(until.saturating_duration_since(Instant::now())));
        }
    }
    summary.failed += given_up.len();
    info!(done = summary.done, failed = summary.failed, "station stopped (Slurm executor; queued tasks keep running)");
    Ok(summary)
}
