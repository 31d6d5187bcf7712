//! One job: a capture version claimed, processed into its package (or error.json) through a
//! staging folder, and journalled. Shared by the daemon's local workers and by the Slurm task
//! (`crate::slurm::task`), so both keep the same promises. Also the removal of staging folders
//! left by writers that are no longer running.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::json;
use tracing::{debug, info, warn};

use super::claim::{self, Claimed, Holder, TaskQueue};
use super::journal::{Entry, Journal};
use super::scan::Ready;
use crate::error::Error;
use crate::owner::{self, Owner};
use crate::process::{self, ProcessFailure, ProcessSettings};

/// Environment variable naming a capture whose job panics (fault injection for tests); read only
/// in builds with the `fault-injection` feature, which only the tests enable.
pub const FAULT_PANIC_ENV: &str = "SWATCH_FAULT_PANIC";

/// Folder of claims inside the outbox.
pub const CLAIMS: &str = ".claims";

/// What a job came to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Package written and journalled done.
    Done,
    /// error.json written and journalled failed (the capture's own fault: not retried).
    Failed,
    /// Journalled done or failed already (by another process, or before a restart).
    AlreadyFinished,
    /// Another live process holds the claim, or the outbox could not be written: try later.
    Busy,
}

/// Everything a job needs besides the capture.
#[derive(Debug)]
pub struct JobContext {
    /// The outbox.
    pub outbox: PathBuf,
    /// The journal lines go to.
    pub journal: Journal,
    /// How captures are processed.
    pub settings: ProcessSettings,
    /// This process.
    pub me: Owner,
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
        Err(e) => {
            warn!(capture = %job.name, "{e}");
            return Outcome::Busy;
        }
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
            warn!(capture = %job.name, "{e}");
            claim.release();
            return Outcome::Busy;
        }
    }
    if let Err(e) = ctx.journal.append(&Entry::new(&job.name, &job.version, "claimed")) {
        warn!(capture = %job.name, "{e}");
        claim.release();
        return Outcome::Busy;
    }
    info!(capture = %job.name, version = %job.version, "claimed");

    let dest = ctx.outbox.join(&job.name);
    let t = Instant::now();
    let result = catch_unwind(AssertUnwindSafe(|| {
        // Fault injection for the tests: a job that panics must not take its process down.
        #[cfg(feature = "fault-injection")]
        if std::env::var_os(FAULT_PANIC_ENV).is_some_and(|v| v == job.name.as_str()) {
            panic!("fault injected by {FAULT_PANIC_ENV}");
        }
        process::process_capture(&job.dir, &dest, &ctx.settings)
    }));
    let ms = t.elapsed().as_secs_f64() * 1e3;
    let mut entry;
    let outcome = match result {
        Ok(Ok(report)) => {
            let b = &report.brdf;
            info!(
                capture = %job.name,
                ms = ms.round(),
                "done: diffuse_albedo [{:.4}, {:.4}, {:.4}] specular_albedo {:.4} roughness {:.4} -> {}",
                b.diffuse_albedo[0], b.diffuse_albedo[1], b.diffuse_albedo[2], b.specular_albedo, b.roughness,
                report.package.display()
            );
            entry = Entry::new(&job.name, &job.version, "done");
            entry.brdf = Some(json!({
                "diffuse_albedo": b.diffuse_albedo,
                "specular_albedo": b.specular_albedo,
                "roughness": b.roughness,
            }));
            Outcome::Done
        }
        Ok(Err(failure)) => {
            warn!(capture = %job.name, ms = ms.round(), "failed at {}: {}", failure.stage, failure.error);
            entry = Entry::new(&job.name, &job.version, "failed");
            entry.message = Some(failure.to_string());
            Outcome::Failed
        }
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            let failure = ProcessFailure {
                stage: "internal",
                error: Error::Usage(format!("swatch crashed while processing this capture ({what}); please report it with the capture")),
            };
            let _ = std::fs::remove_dir_all(crate::package::staging_dir(&dest));
            if let Err(e) = process::write_error(&dest, &job.name, &failure) {
                warn!(capture = %job.name, "writing error.json: {e}");
            }
            warn!(capture = %job.name, ms = ms.round(), "failed: {failure}");
            entry = Entry::new(&job.name, &job.version, "failed");
            entry.message = Some(failure.to_string());
            Outcome::Failed
        }
    };
    entry.ms = Some(ms);
    entry.package = Some(dest.display().to_string());
    if let Err(e) = ctx.journal.append(&entry) {
        warn!(capture = %job.name, "{e}");
    }
    claim.release();
    outcome
}

/// Removes staging and set-aside folders in `outbox` whose writer is no longer running
/// (judged by [`claim::judge`]: same host by PID, Slurm tasks through `queue`); with `only`,
/// just those of that package. Folders of live writers and of other hosts' local daemons stay.
pub fn remove_stale_staging(outbox: &Path, me: &Owner, queue: &dyn TaskQueue, only: Option<&str>) {
    let Ok(entries) = std::fs::read_dir(outbox) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if only.is_some_and(|p| !name.starts_with(&format!(".{p}.staging-")) && !name.starts_with(&format!(".{p}.old-"))) {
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
