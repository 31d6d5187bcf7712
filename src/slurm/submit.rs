//! `swatch submit`: the inbox's complete captures (the daemon's completeness rules) that are
//! neither journalled done/failed nor queued in one of swatch's live jobs go to Slurm as one
//! array job, one task per capture version, at most [`MAX_ARRAY_TASKS`] tasks a job.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::Duration;

use tracing::{info, warn};

use super::manifest::{self, BatchEntry, JobRecord, Manifest, MANIFEST_SCHEMA, SLURM_DIR};
use super::{sbatch, squeue, QueuedTask, Squeue};
use crate::error::{Error, Result};
use crate::estimate::Speed;
use crate::owner::Owner;
use crate::watch::config::SlurmOptions;
use crate::watch::job;
use crate::watch::journal::Journal;
use crate::watch::scan::{Ready, Scanner};

/// Tasks in one array job (Slurm's default `MaxArraySize` is 1001: indices 0..=1000).
pub const MAX_ARRAY_TASKS: usize = 1000;

/// How the submitted captures are processed.
#[derive(Clone, Debug)]
pub struct BatchSettings {
    /// The outbox.
    pub outbox: PathBuf,
    /// Estimator speed setting.
    pub speed: Speed,
    /// Camera response file for 8-bit brackets.
    pub response: Option<PathBuf>,
    /// Partition, throttle, sbatch options.
    pub slurm: SlurmOptions,
    /// The swatch binary the tasks run (the same path on every node: a shared install).
    pub swatch_bin: PathBuf,
    /// A capture version submitted this many times without being journalled done or failed
    /// (its tasks cancelled, timed out or lost each time) is not submitted again.
    pub max_submissions: usize,
}

/// What swatch's jobs in the queue hold, from the job records and one squeue call.
#[derive(Debug, Default)]
pub struct QueueView {
    /// Capture versions whose task is pending or running, with that task.
    pub queued: HashMap<(String, String), QueuedTask>,
    /// How many array tasks were ever submitted for each capture version.
    pub submissions: HashMap<(String, String), usize>,
    /// Every recorded job id.
    pub jobs: Vec<u64>,
    /// What squeue listed for them.
    pub tasks: Vec<QueuedTask>,
}

impl QueueView {
    /// Reads the job records of `outbox` and asks squeue about their jobs.
    pub fn read(outbox: &Path) -> Result<Self> {
        let records = manifest::jobs(outbox)?;
        let jobs: Vec<u64> = records.iter().map(|(r, _)| r.job).collect();
        let tasks = squeue(&jobs)?;
        let mut view = Self { jobs, tasks, ..Self::default() };
        let by_job: HashMap<u64, &Manifest> = records.iter().map(|(r, m)| (r.job, m)).collect();
        for (_, m) in &records {
            for c in &m.captures {
                *view.submissions.entry((c.name.clone(), c.version.clone())).or_default() += 1;
            }
        }
        for t in &view.tasks {
            let entry = by_job.get(&t.task.job).and_then(|m| m.captures.get(t.task.task as usize));
            if let (Some(c), true) = (entry, t.is_live()) {
                view.queued.insert((c.name.clone(), c.version.clone()), t.clone());
            }
        }
        Ok(view)
    }

    /// Liveness of the tasks listed, for judging claims and staging folders.
    pub fn liveness(&self) -> Squeue {
        Squeue::with(&self.tasks, &self.jobs)
    }
}

/// Quotes `s` for a POSIX shell.
fn sh_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

fn absolute(p: &Path) -> Result<PathBuf> {
    std::path::absolute(p).map_err(|e| Error::io(p, "making the path absolute", e))
}

/// Submits `captures` as array jobs of at most [`MAX_ARRAY_TASKS`] tasks; returns the job ids.
pub fn submit_batch(captures: &[Ready], settings: &BatchSettings) -> Result<Vec<u64>> {
    let outbox = absolute(&settings.outbox)?;
    let dir = outbox.join(SLURM_DIR);
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).map_err(|e| Error::io(&logs, "creating the Slurm log folder", e))?;
    let cwd = std::env::current_dir().map_err(|e| Error::io(".", "reading the working directory", e))?;
    let me = Owner::this();
    let mut ids = Vec::new();
    for (i, chunk) in captures.chunks(MAX_ARRAY_TASKS).enumerate() {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default().as_millis() as u64;
        let name = format!("batch-{now}-{i}-{}.json", me.tag());
        let path = dir.join(&name);
        let entries = chunk
            .iter()
            .map(|r| Ok(BatchEntry { name: r.name.clone(), version: r.version.clone(), dir: absolute(&r.dir)? }))
            .collect::<Result<Vec<_>>>()?;
        let m = Manifest {
            schema: MANIFEST_SCHEMA.into(),
            outbox: outbox.clone(),
            speed: settings.speed,
            response: settings.response.as_deref().map(absolute).transpose()?,
            submitted_by: me.tag(),
            unix_ms: now,
            captures: entries,
        };
        manifest::write_whole(&path, &m)?;
        let mut array = format!("--array=0-{}", chunk.len() - 1);
        if let Some(n) = settings.slurm.max_parallel {
            array.push_str(&format!("%{n}"));
        }
        let mut args = vec![
            "--job-name=swatch".to_string(),
            array,
            format!("--output={}/%A_%a.out", logs.display()),
            "--open-mode=append".into(),
            "--requeue".into(),
            format!("--chdir={}", cwd.display()),
        ];
        if let Some(p) = &settings.slurm.partition {
            args.push(format!("--partition={p}"));
        }
        args.extend(settings.slurm.sbatch_args.iter().cloned());
        let script = format!(
            "#!/bin/sh\n# swatch: one capture of {name} per array task\nexec {} slurm-task --manifest {}\n",
            sh_quote(&settings.swatch_bin.to_string_lossy()),
            sh_quote(&path.to_string_lossy())
        );
        let job = match sbatch(&args, &script) {
            Ok(j) => j,
            Err(e) => {
                let _ = std::fs::remove_file(&path);
                return Err(e);
            }
        };
        let record = dir.join(format!("job-{job}.json"));
        manifest::write_whole(&record, &JobRecord { job, manifest: name })
            .map_err(|e| Error::Usage(format!("job {job} was submitted, but its record could not be written ({e}); it runs all the same")))?;
        info!(job, tasks = chunk.len(), "submitted an array job");
        ids.push(job);
    }
    Ok(ids)
}

/// What one `swatch submit` did.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct SubmitSummary {
    /// Job ids submitted.
    pub jobs: Vec<u64>,
    /// Capture versions submitted.
    pub submitted: usize,
    /// Complete captures already journalled done or failed.
    pub finished: usize,
    /// Complete captures already queued or running in a live job.
    pub queued: usize,
    /// Capture folders with capture.toml that are not complete yet.
    pub not_complete: usize,
    /// Capture versions submitted `max_submissions` times already and not finished.
    pub given_up: Vec<String>,
}

/// The inbox's complete captures, by the daemon's rules: settled for `settle` and unchanged
/// between two looks `confirm` apart.
pub fn complete_captures(inbox: &Path, settle: Duration, confirm: Duration) -> (Vec<Ready>, usize) {
    let mut scanner = Scanner::default();
    scanner.scan(inbox, settle, confirm);
    std::thread::sleep(confirm);
    let scan = scanner.scan(inbox, settle, confirm);
    (scan.ready, scan.pending)
}

/// Splits `ready` into what to submit now, counting the rest into `summary`.
pub fn select(ready: Vec<Ready>, view: &QueueView, finished: &HashSet<(String, String)>, max_submissions: usize, summary: &mut SubmitSummary) -> Vec<Ready> {
    let mut out = Vec::new();
    for r in ready {
        let key = (r.name.clone(), r.version.clone());
        if finished.contains(&key) {
            summary.finished += 1;
        } else if view.queued.contains_key(&key) {
            summary.queued += 1;
        } else if view.submissions.get(&key).copied().unwrap_or(0) >= max_submissions {
            warn!(capture = %r.name, version = %r.version, "submitted {max_submissions} times without finishing: not submitted again (see its task logs)");
            summary.given_up.push(r.name);
        } else {
            out.push(r);
        }
    }
    out
}

/// `swatch submit`: one pass over the inbox.
pub fn submit(inbox: &Path, settle: Duration, settings: &BatchSettings) -> Result<SubmitSummary> {
    if !inbox.is_dir() {
        return Err(Error::invalid(inbox, "the inbox is not a folder"));
    }
    let claims = settings.outbox.join(job::CLAIMS);
    std::fs::create_dir_all(&claims).map_err(|e| Error::io(&claims, "creating the outbox", e))?;
    // The queue first, then the journal: a task not listed any more has journalled its end
    // before this read, so it is not taken for lost.
    let view = QueueView::read(&settings.outbox)?;
    job::remove_stale_staging(&settings.outbox, &Owner::this(), &view.liveness(), None);
    let finished = Journal::new(&settings.outbox).finished_versions()?;
    let (ready, pending) = complete_captures(inbox, settle, Duration::from_millis(100));
    let mut summary = SubmitSummary { not_complete: pending, ..SubmitSummary::default() };
    let todo = select(ready, &view, &finished, settings.max_submissions, &mut summary);
    summary.submitted = todo.len();
    if !todo.is_empty() {
        summary.jobs = submit_batch(&todo, settings)?;
    }
    Ok(summary)
}
