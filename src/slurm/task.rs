//! One array task (`swatch slurm-task --manifest M`, written into the job script by
//! `submit`): entry `SLURM_ARRAY_TASK_ID` of the manifest, processed by the daemon's job
//! (`crate::watch::job`: claim, journal, staging and rename) into the shared outbox, the
//! journal lines going to this host's `journal.d/<host>.jsonl`.
//!
//! Exit status: 0 done, already finished, left to a live claim holder, or the capture changed
//! since it was submitted (the next submit takes the new version); 1 the capture failed for
//! its own reasons (error.json, journalled failed; Slurm does not retry a failed task); 2 the
//! task could not work (manifest, outbox); 143 stopped by SIGTERM (scancel, time limit,
//! preemption), its staging folder removed, the capture journalled claimed only and redone
//! by the requeued task or the next submit.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tracing::{info, warn};

use super::manifest::read_manifest;
use super::Squeue;
use crate::error::{Error, Result};
use crate::owner::{Owner, SlurmTask};
use crate::watch::job::{self, JobContext, Outcome, Runner};
use crate::watch::journal::Journal;
use crate::watch::scan::Snapshot;

/// Exit status of a task stopped by a signal (128 + SIGTERM).
pub const STOPPED_EXIT: i32 = 143;

/// Runs the task this process is; returns its exit status.
pub fn run(manifest_path: &Path, stop: Arc<AtomicBool>) -> Result<i32> {
    let me = Owner::this();
    let Some(task) = me.slurm.clone().or_else(SlurmTask::from_env) else {
        return Err(Error::Usage("swatch slurm-task runs inside a Slurm array task (SLURM_ARRAY_TASK_ID is not set)".into()));
    };
    let m = read_manifest(manifest_path)?;
    let Some(entry) = m.captures.get(task.task as usize) else {
        return Err(Error::invalid(manifest_path, format!("has {} captures, no entry for array task {}", m.captures.len(), task.task)));
    };
    let restarts = std::env::var("SLURM_RESTART_COUNT").unwrap_or_else(|_| "0".into());
    info!(capture = %entry.name, version = %entry.version, task = %task.id(), host = %me.host, restarts = %restarts, "task started");
    match Snapshot::observe(&entry.dir).map(|s| s.version()) {
        Some(v) if v == entry.version => {}
        now => {
            info!(capture = %entry.name, submitted = %entry.version, now = ?now, "the capture changed or vanished since it was submitted: left to the next submit");
            return Ok(0);
        }
    }
    let queue = Squeue::default();
    job::remove_stale_staging(&m.outbox, &me, &queue, Some(&entry.name));
    // The task is a process of its own under Slurm's limits: the work runs here.
    let ctx = JobContext {
        outbox: m.outbox.clone(),
        journal: Journal::per_host(&m.outbox),
        runner: Runner::Here(Box::new(crate::watch::child::settings(m.speed, m.response.clone()))),
        me: me.clone(),
        abandon: Arc::new(AtomicBool::new(false)),
    };
    let ready = entry.ready();
    let dispatch = tracing::dispatcher::get_default(|d| d.clone());
    let worker = std::thread::Builder::new()
        .name("swatch-task".into())
        .spawn(move || tracing::dispatcher::with_default(&dispatch, || job::run_job(&ready, &ctx, &queue)))
        .map_err(|e| Error::Usage(format!("starting the task's worker thread: {e}")))?;
    while !worker.is_finished() {
        if stop.load(Ordering::SeqCst) {
            // Slurm's SIGTERM (scancel, time limit, preemption, requeue): SIGKILL follows after
            // KillWait, so leave now without a staging folder; the claim's holder is judged dead
            // once this task is no longer running.
            job::remove_own_staging(&m.outbox, &me);
            warn!(capture = %entry.name, "stopped by a signal: staging removed, the capture is redone by the requeued task or the next submit");
            return Ok(STOPPED_EXIT);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let outcome = worker.join().map_err(|_| Error::Usage("the task's worker thread panicked".into()))?;
    info!(capture = %entry.name, outcome = ?outcome, "task finished");
    Ok(match outcome {
        Outcome::Done | Outcome::AlreadyFinished | Outcome::Busy | Outcome::Abandoned => 0,
        Outcome::Failed => 1,
        Outcome::Unwritten(why) => {
            warn!(capture = %entry.name, "the outbox could not be written: {why}");
            2
        }
    })
}
