//! One job: a capture version claimed, processed into its package (or error.json) through a
//! staging folder, and journalled. Shared by the daemon's local workers and by the Slurm task
//! (`crate::slurm::task`), so both keep the same promises; the local workers run the work in a
//! child process (`child`). Also the removal of staging folders left by writers that are no
//! longer running.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

use tracing::{debug, info, warn};

use super::child::{self, ChildEnd, ChildRunner, JobReport};
use super::claim::{self, Claimed, Holder, NoScheduler, TaskQueue};
use super::journal::{Entry, Journal};
use super::scan::Ready;
use crate::error::Error;
use crate::owner::{self, Owner};
use crate::process::{ProcessFailure, ProcessSettings};

/// Folder of claims inside the outbox.
pub const CLAIMS: &str = ".claims";

/// How many times a version's child may crash or time out before the version gets error.json.
pub const CHILD_TRIES: usize = 2;

/// What a job came to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// Package written and journalled done.
    Done,
    /// error.json written and journalled failed (the capture's own fault, a crash or a
    /// timeout: not retried).
    Failed,
    /// Journalled done or failed already (by another process, or before a restart).
    AlreadyFinished,
    /// Another live process holds the claim on this capture name: try later.
    Busy,
    /// The station could not do its part (the outbox could not be written, a child could not
    /// be started): nothing final journalled, no error.json; try again later. The message says
    /// what could not be written and why.
    Unwritten(String),
    /// Given up because the daemon is leaving (grace period over): journalled claimed only,
    /// redone on restart.
    Abandoned,
}

/// Where a job's work runs.
#[derive(Debug, Clone)]
pub enum Runner {
    /// In this process (a Slurm task: a process of its own already).
    Here(Box<ProcessSettings>),
    /// In a child process per job (the daemon's local workers).
    Child(ChildRunner),
}

/// Everything a job needs besides the capture.
#[derive(Debug)]
pub struct JobContext {
    /// The outbox.
    pub outbox: PathBuf,
    /// The journal lines go to.
    pub journal: Journal,
    /// Where and how captures are processed.
    pub runner: Runner,
    /// This process.
    pub me: Owner,
    /// Set when running jobs are to be given up (their children killed).
    pub abandon: Arc<AtomicBool>,
}

impl JobContext {
    /// The claims folder.
    pub fn claims(&self) -> PathBuf {
        self.outbox.join(CLAIMS)
    }
}

/// Claims, processes and journals `job`; `queue` judges claims held by Slurm tasks.
pub fn run_job(job: &Ready, ctx: &JobContext, queue: &dyn TaskQueue) -> Outcome {
    let claim = match claim::claim(&ctx.claims(), &job.name, &job.version, &ctx.me, queue) {
        Ok(Claimed::Taken(c)) => c,
        Ok(Claimed::Busy(who)) => {
            debug!(capture = %job.name, holder = %who, "claimed by another process");
            return Outcome::Busy;
        }
        Err(e) => return Outcome::Unwritten(e.to_string()),
    };
    // Under the claim: has someone finished this version meanwhile?
    match ctx.journal.finished(&job.name, &job.version) {
        Ok(Some(e)) => {
            info!(capture = %job.name, version = %job.version, by_pid = e.pid, by_host = %e.host, "skipped: already journalled {}", e.state);
            claim.release();
            return Outcome::AlreadyFinished;
        }
        Ok(None) => {}
        Err(e) => {
            claim.release();
            return Outcome::Unwritten(e.to_string());
        }
    }
    if let Err(e) = ctx.journal.append(&Entry::new(&job.name, &job.version, "claimed")) {
        claim.release();
        return Outcome::Unwritten(e.to_string());
    }
    info!(capture = %job.name, version = %job.version, "claimed");

    let dest = ctx.outbox.join(&job.name);
    let t = Instant::now();
    let report = match &ctx.runner {
        Runner::Here(settings) => child::work(&job.dir, &dest, &job.name, settings),
        Runner::Child(runner) => match in_child(job, &dest, runner, ctx) {
            Some(r) => r,
            None => {
                claim.release();
                return Outcome::Abandoned;
            }
        },
    };
    let ms = t.elapsed().as_secs_f64() * 1e3;
    let mut entry = match report {
        JobReport::Done { brdf: b, package } => {
            info!(
                capture = %job.name,
                ms = ms.round(),
                "done: diffuse_albedo [{:.4}, {:.4}, {:.4}] specular_albedo {:.4} roughness {:.4} -> {package}",
                b.diffuse_albedo[0], b.diffuse_albedo[1], b.diffuse_albedo[2], b.specular_albedo, b.roughness,
            );
            let mut e = Entry::new(&job.name, &job.version, "done");
            // The brdf block of material.json, values only (the typed Brdf: finite, as the
            // package writer checked).
            e.brdf = serde_json::to_value(b).ok();
            e
        }
        JobReport::Failed { stage, message } => {
            warn!(capture = %job.name, ms = ms.round(), "failed at {stage}: {message}");
            let mut e = Entry::new(&job.name, &job.version, "failed");
            e.message = Some(format!("{stage}: {message}"));
            e
        }
        JobReport::Unwritten { message } => {
            claim.release();
            return Outcome::Unwritten(message);
        }
    };
    let outcome = if entry.state == "done" { Outcome::Done } else { Outcome::Failed };
    entry.ms = Some(ms);
    entry.package = Some(dest.display().to_string());
    if let Err(e) = ctx.journal.append(&entry) {
        // The package (or error.json) is in place but not journalled: the version is redone.
        claim.release();
        return Outcome::Unwritten(e.to_string());
    }
    claim.release();
    outcome
}

/// Runs `job` in a child process, once more when the first crashes or times out; after
/// [`CHILD_TRIES`] such ends, error.json (stage `crashed` or `timeout`). `None`: abandoned, or
/// the child was stopped from outside (SIGTERM, SIGINT, SIGHUP): left claimed, done again.
fn in_child(job: &Ready, dest: &Path, runner: &ChildRunner, ctx: &JobContext) -> Option<JobReport> {
    for attempt in 1..=CHILD_TRIES {
        let (stage, what) = match runner.run(&job.dir, dest, &job.name, &ctx.abandon) {
            ChildEnd::Reported(r) => return Some(r),
            ChildEnd::Unstarted(m) => return Some(JobReport::Unwritten { message: m }),
            ChildEnd::Abandoned => {
                remove_stale_staging(&ctx.outbox, &ctx.me, &NoScheduler, Some(&job.name));
                return None;
            }
            ChildEnd::Crashed { signal, how } if child::stopped_from_outside(signal) => {
                warn!(capture = %job.name, "the job's process {how}: stopped from outside, not the capture's fault; left claimed, to be done again");
                remove_stale_staging(&ctx.outbox, &ctx.me, &NoScheduler, Some(&job.name));
                return None;
            }
            ChildEnd::Crashed { how, .. } => ("crashed", format!("the job's process {how}")),
            ChildEnd::TimedOut => ("timeout", format!("the job ran longer than job_timeout_s = {} s and was killed", runner.limits.timeout.as_secs())),
        };
        // The dead child's staging folder.
        remove_stale_staging(&ctx.outbox, &ctx.me, &NoScheduler, Some(&job.name));
        if attempt < CHILD_TRIES {
            warn!(capture = %job.name, "{what}; trying once more");
            continue;
        }
        let limit = match (stage, runner.limits.memory_mb) {
            ("crashed", 0) => String::new(),
            ("crashed", mb) => format!("; its memory limit is job_memory_mb = {mb} MiB"),
            _ => "; raise job_timeout_s in station.toml if captures this large are expected".into(),
        };
        let failure = ProcessFailure {
            stage,
            error: Error::Usage(format!("{what}, {CHILD_TRIES} times{limit}; the station went on (please report it with the capture)")),
        };
        return Some(child::final_failure(dest, &job.name, &failure));
    }
    None
}

/// Removes staging and set-aside folders in `outbox` whose writer is no longer running
/// (judged by [`claim::judge`]: same host by PID, Slurm tasks through `queue`); with `only`,
/// just those of that package. Folders of live writers and of other hosts' local daemons stay.
pub fn remove_stale_staging(outbox: &Path, me: &Owner, queue: &dyn TaskQueue, only: Option<&str>) {
    let Ok(entries) = std::fs::read_dir(outbox) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if only.map(owner::name_part).is_some_and(|p| !name.starts_with(&format!(".{p}.staging-")) && !name.starts_with(&format!(".{p}.old-"))) {
            continue;
        }
        let Some(writer) = owner::staging_owner(&name, &me.host) else { continue };
        if writer == *me || claim::judge(&writer, me, queue) == Holder::Alive {
            continue;
        }
        match std::fs::remove_dir_all(e.path()) {
            Ok(()) => info!(folder = %e.path().display(), writer = %writer.tag(), "removed a staging folder of a writer no longer running"),
            Err(err) => warn!(folder = %e.path().display(), "cannot remove a stale staging folder: {err}"),
        }
    }
}

/// Removes this process's staging folders (shutdown after the grace period, a cancelled task).
pub fn remove_own_staging(outbox: &Path, me: &Owner) {
    let Ok(entries) = std::fs::read_dir(outbox) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if owner::staging_owner(&name, &me.host).as_ref() == Some(me) {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}
