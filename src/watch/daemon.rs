//! The station daemon: watches the inbox (inotify through `notify`, plus a rescan every poll
//! interval for shares without events), hands complete captures to N worker threads over a
//! bounded channel, claims each capture version with an exclusive lock so that daemons
//! sharing an inbox never process it twice, and journals every step.
//!
//! - Claim: `OUTBOX/.claims/<name>-<version>.claim`, opened and locked with
//!   `File::try_lock` (flock, exclusive, non-blocking), holding "pid host". The kernel drops
//!   the lock when its holder dies (even `kill -9`), so a dead daemon's claim is taken over
//!   by the next one to try. Under the lock the journal is read again: a version journalled
//!   done or failed is skipped.
//! - Restart: versions journalled done/failed are skipped; one journalled claimed only (the
//!   daemon died) is processed again; staging folders `.NAME.staging-PID` and
//!   `.NAME.old-PID` in the outbox whose PID is not running are removed at startup.
//! - Versions: the version is a hash of the capture's file set (names, sizes, mtimes). A
//!   capture changed after processing is a new version and is processed again; its package
//!   replaces `OUTBOX/<name>/` (an atomic rename) and the journal records the new version.
//! - Shutdown (SIGINT/SIGTERM): no new job starts; running jobs get `grace_s` to finish;
//!   then this process's staging folders are removed and the daemon returns.

use std::collections::{HashMap, HashSet};
use std::fs::TryLockError;
use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use crossbeam_channel::{bounded, unbounded, Receiver, Select, Sender, TrySendError};
use notify::{RecursiveMode, Watcher};
use serde_json::json;
use tracing::{debug, info, warn};

use super::config::StationConfig;
use super::journal::{hostname, Entry, Journal};
use super::scan::{Ready, Scanner};
use crate::error::{Error, Result};
use crate::estimate::{self, EstimatorSettings};
use crate::process::{self, ProcessFailure, ProcessSettings};

/// Environment variable naming a capture whose job panics (fault injection for tests); read only
/// in builds with the `fault-injection` feature, which only the tests enable.
pub const FAULT_PANIC_ENV: &str = "SWATCH_FAULT_PANIC";

/// Folder of claims inside the outbox.
pub const CLAIMS: &str = ".claims";

/// What one run of the daemon did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RunSummary {
    /// Packages written.
    pub done: usize,
    /// Captures that got error.json.
    pub failed: usize,
    /// Capture versions skipped as already journalled done or failed.
    pub skipped: usize,
}

/// What a worker made of a job.
#[derive(Debug)]
enum Outcome {
    Done,
    Failed,
    /// Journalled done or failed already (by another daemon, or before a restart).
    AlreadyFinished,
    /// Another live daemon holds the claim: try again later.
    Busy,
    /// Not started because the daemon is stopping.
    Abandoned,
}

struct Ctx {
    /// Captures a worker is processing now (claimed, not finished): the index's "running".
    running: std::sync::Mutex<HashSet<String>>,
    outbox: PathBuf,
    claims: PathBuf,
    journal: Journal,
    settings: ProcessSettings,
    stop: Arc<AtomicBool>,
    host: String,
}

/// Runs the daemon until `stop` is set, or with `once` until every capture complete at
/// startup is processed.
pub fn run(cfg: &StationConfig, once: bool, stop: Arc<AtomicBool>) -> Result<RunSummary> {
    run_with_progress(cfg, once, stop, &indicatif::ProgressBar::hidden())
}

/// [`run`], counting finished jobs of this run on `progress` (its length: this run's jobs
/// finished plus those outstanding).
pub fn run_with_progress(cfg: &StationConfig, once: bool, stop: Arc<AtomicBool>, progress: &indicatif::ProgressBar) -> Result<RunSummary> {
    if let Some(r) = &cfg.response {
        // Fail at start-up, not once per capture, when the configured response is unusable.
        crate::hdr::Response::load(r)?;
    }
    std::fs::create_dir_all(&cfg.inbox).map_err(|e| Error::io(&cfg.inbox, "creating the inbox", e))?;
    let claims = cfg.outbox.join(CLAIMS);
    std::fs::create_dir_all(&claims).map_err(|e| Error::io(&claims, "creating the outbox", e))?;
    remove_stale_staging(&cfg.outbox);
    let journal = Journal::new(&cfg.outbox);
    let mut finished: HashSet<(String, String)> =
        journal.read()?.into_iter().filter(|e| e.is_final()).map(|e| (e.capture, e.version)).collect();
    let settings = ProcessSettings {
        estimator: EstimatorSettings::preset(estimate::Method::Robust, cfg.speed),
        response: cfg.response.clone(),
        ..ProcessSettings::default()
    };
    let ctx = Arc::new(Ctx { running: Default::default(), outbox: cfg.outbox.clone(), claims, journal, settings, stop: stop.clone(), host: hostname() });
    info!(inbox = %cfg.inbox.display(), outbox = %cfg.outbox.display(), workers = cfg.workers, settle_ms = cfg.settle_ms, once, "station started");

    // Events only wake the loop; the scan decides.
    let (wake_tx, wake_rx) = bounded::<()>(1);
    let watcher = notify::recommended_watcher(move |_res: notify::Result<notify::Event>| {
        let _ = wake_tx.try_send(());
    })
    .and_then(|mut w| w.watch(&cfg.inbox, RecursiveMode::Recursive).map(|()| w));
    let _watcher = match watcher {
        Ok(w) => Some(w),
        Err(e) => {
            warn!("file events unavailable on {} ({e}); polling every {} ms", cfg.inbox.display(), cfg.poll_interval_ms);
            None
        }
    };

    let (job_tx, job_rx) = bounded::<Ready>(cfg.workers);
    let (res_tx, res_rx) = unbounded::<(Ready, Outcome)>();
    let dispatch = tracing::dispatcher::get_default(|d| d.clone());
    let mut handles = Vec::new();
    for i in 0..cfg.workers {
        let (rx, tx, ctx, d) = (job_rx.clone(), res_tx.clone(), ctx.clone(), dispatch.clone());
        let h = std::thread::Builder::new()
            .name(format!("swatch-worker-{i}"))
            .spawn(move || tracing::dispatcher::with_default(&d, || worker(&rx, &tx, &ctx)))
            .map_err(|e| Error::Usage(format!("starting a worker thread: {e}")))?;
        handles.push(h);
    }
    drop(res_tx);

    let settle = Duration::from_millis(cfg.settle_ms);
    let poll = Duration::from_millis(cfg.poll_interval_ms);
    let confirm = poll.min(Duration::from_millis(100));
    let mut scanner = Scanner::default();
    let mut in_flight: HashMap<String, String> = HashMap::new();
    let mut logged_skip: HashSet<(String, String)> = HashSet::new();
    // Captures another daemon holds: not offered again before this time.
    let mut busy_until: HashMap<String, Instant> = HashMap::new();
    let mut summary = RunSummary::default();
    let mut pages = Pages::default();
    loop {
        for (job, outcome) in res_rx.try_iter() {
            in_flight.remove(&job.name);
            match outcome {
                Outcome::Done => summary.done += 1,
                Outcome::Failed => summary.failed += 1,
                Outcome::AlreadyFinished => summary.skipped += 1,
                Outcome::Busy => {
                    busy_until.insert(job.name, Instant::now() + confirm);
                    continue;
                }
                Outcome::Abandoned => continue,
            }
            logged_skip.insert((job.name.clone(), job.version.clone()));
            finished.insert((job.name, job.version));
        }
        if stop.load(Ordering::SeqCst) {
            break;
        }
        let scan = scanner.scan(&cfg.inbox, settle, confirm);
        for name in &scan.new {
            info!(capture = %name, "capture seen");
        }
        let mut next = scan.next_check;
        let mut outstanding = 0;
        for ready in scan.ready {
            let key = (ready.name.clone(), ready.version.clone());
            if finished.contains(&key) {
                if logged_skip.insert(key) {
                    info!(capture = %ready.name, version = %ready.version, "skipped: already journalled done or failed");
                    summary.skipped += 1;
                }
                continue;
            }
            outstanding += 1;
            if in_flight.contains_key(&ready.name) {
                continue;
            }
            if busy_until.get(&ready.name).is_some_and(|t| *t > Instant::now()) {
                let soon = SystemTime::now() + confirm;
                next = Some(next.map_or(soon, |t| t.min(soon)));
                continue;
            }
            match job_tx.try_send(ready.clone()) {
                Ok(()) => {
                    debug!(capture = %ready.name, version = %ready.version, "queued");
                    in_flight.insert(ready.name, ready.version);
                }
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    let soon = SystemTime::now() + confirm;
                    next = Some(next.map_or(soon, |t| t.min(soon)));
                }
            }
        }
        progress.set_length((summary.done + summary.failed + outstanding) as u64);
        progress.set_position((summary.done + summary.failed) as u64);
        pages.refresh(&ctx, outstanding, scan.pending, &summary, true);
        if once && outstanding == 0 && scan.pending == 0 && in_flight.is_empty() {
            break;
        }
        // Wait for an event, a finished job, the next settle time or the poll interval,
        // looking at the stop flag every 100 ms.
        let deadline = next
            .and_then(|t| t.duration_since(SystemTime::now()).ok())
            .unwrap_or(Duration::ZERO)
            .min(poll)
            .max(Duration::from_millis(20));
        let until = Instant::now() + deadline;
        while !stop.load(Ordering::SeqCst) {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            let mut sel = Select::new();
            sel.recv(&wake_rx);
            sel.recv(&res_rx);
            if sel.ready_timeout(left.min(Duration::from_millis(100))).is_ok() {
                // Let a burst of events settle into one scan.
                std::thread::sleep(Duration::from_millis(20));
                break;
            }
        }
        while wake_rx.try_recv().is_ok() {}
    }

    // Stop: no new work; running jobs get the grace period.
    drop(job_tx);
    if stop.load(Ordering::SeqCst) {
        info!(running = in_flight.len(), grace_s = cfg.grace_s, "stopping: waiting for running jobs");
    }
    let grace_end = Instant::now() + Duration::from_secs(cfg.grace_s);
    while !in_flight.is_empty() {
        let left = grace_end.saturating_duration_since(Instant::now());
        match res_rx.recv_timeout(left) {
            Ok((job, outcome)) => {
                in_flight.remove(&job.name);
                match outcome {
                    Outcome::Done => summary.done += 1,
                    Outcome::Failed => summary.failed += 1,
                    Outcome::AlreadyFinished => summary.skipped += 1,
                    _ => {}
                }
                progress.inc(1);
                pages.refresh(&ctx, in_flight.len(), 0, &summary, true);
            }
            Err(_) => break,
        }
    }
    if in_flight.is_empty() {
        for h in handles {
            let _ = h.join();
        }
    } else {
        let names: Vec<&String> = in_flight.keys().collect();
        warn!(?names, "grace period over: leaving unfinished jobs (journalled claimed, redone on restart)");
        remove_own_staging(&cfg.outbox);
    }
    pages.refresh(&ctx, in_flight.len(), 0, &summary, false);
    progress.finish_and_clear();
    info!(done = summary.done, failed = summary.failed, skipped = summary.skipped, "station stopped");
    Ok(summary)
}

fn worker(rx: &Receiver<Ready>, tx: &Sender<(Ready, Outcome)>, ctx: &Ctx) {
    for job in rx.iter() {
        let outcome = if ctx.stop.load(Ordering::SeqCst) { Outcome::Abandoned } else { work(&job, ctx) };
        if tx.send((job, outcome)).is_err() {
            break;
        }
    }
}

fn work(job: &Ready, ctx: &Ctx) -> Outcome {
    let claim_path = ctx.claims.join(format!("{}-{}.claim", job.name, job.version));
    let mut claim = match std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&claim_path) {
        Ok(f) => f,
        Err(e) => {
            warn!(capture = %job.name, "cannot open the claim {}: {e}", claim_path.display());
            return Outcome::Busy;
        }
    };
    match claim.try_lock() {
        Ok(()) => {}
        Err(TryLockError::WouldBlock) => {
            debug!(capture = %job.name, "claimed by another daemon");
            return Outcome::Busy;
        }
        Err(TryLockError::Error(e)) => {
            warn!(capture = %job.name, "cannot lock the claim {}: {e}", claim_path.display());
            return Outcome::Busy;
        }
    }
    // Under the lock: has someone finished this version meanwhile?
    match ctx.journal.finished(&job.name, &job.version) {
        Ok(Some(e)) => {
            info!(capture = %job.name, version = %job.version, by_pid = e.pid, "skipped: already journalled {}", e.state);
            // A claim file re-created after its finisher removed it: removed again, locked.
            let _ = std::fs::remove_file(&claim_path);
            return Outcome::AlreadyFinished;
        }
        Ok(None) => {}
        Err(e) => {
            warn!(capture = %job.name, "{e}");
            return Outcome::Busy;
        }
    }
    let _ = claim.set_len(0).and_then(|()| writeln!(claim, "{} {}", std::process::id(), ctx.host));
    if let Err(e) = ctx.journal.append(&Entry::new(&job.name, &job.version, "claimed")) {
        warn!(capture = %job.name, "{e}");
        return Outcome::Busy;
    }
    info!(capture = %job.name, version = %job.version, "claimed");
    ctx.running.lock().unwrap_or_else(|p| p.into_inner()).insert(job.name.clone());

    let dest = ctx.outbox.join(&job.name);
    let t = Instant::now();
    let result = catch_unwind(AssertUnwindSafe(|| {
        // Fault injection for the tests: a job that panics must not take the daemon down.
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
            let name = dest.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let _ = std::fs::remove_dir_all(dest.with_file_name(format!(".{name}.staging-{}", std::process::id())));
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
    ctx.running.lock().unwrap_or_else(|p| p.into_inner()).remove(&job.name);
    let _ = std::fs::remove_file(&claim_path);
    drop(claim);
    outcome
}

/// `outbox/index.html` and `queue.json`, rewritten by the main loop whenever the queue state
/// or a job's outcome changed (so after every job), never by the workers.
#[derive(Default)]
struct Pages {
    last: Option<(usize, usize, Vec<String>, RunSummary, bool)>,
}

impl Pages {
    /// Rewrites the pages when anything they show changed since the last write. `outstanding`:
    /// complete captures not finished (running ones included); `arriving`: not settled yet.
    fn refresh(&mut self, ctx: &Ctx, outstanding: usize, arriving: usize, summary: &RunSummary, daemon_running: bool) {
        let running: Vec<String> = {
            let mut r: Vec<String> = ctx.running.lock().unwrap_or_else(|p| p.into_inner()).iter().cloned().collect();
            r.sort();
            r
        };
        let waiting = outstanding.saturating_sub(running.len());
        let key = (waiting, arriving, running.clone(), summary.clone(), daemon_running);
        if self.last.as_ref() == Some(&key) {
            return;
        }
        let state = crate::report::QueueState::now(waiting, arriving, running, daemon_running);
        match crate::report::index::refresh(&ctx.outbox, state) {
            Ok(()) => self.last = Some(key),
            Err(e) => warn!("writing the station index: {e}"),
        }
    }
}

/// The PID in a `.NAME.staging-PID` / `.NAME.old-PID` folder name.
fn staging_pid(name: &str) -> Option<u32> {
    if !name.starts_with('.') {
        return None;
    }
    let (_, pid) = name.rsplit_once(".staging-").or_else(|| name.rsplit_once(".old-"))?;
    pid.parse().ok()
}

fn pid_alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

/// Removes staging folders left in the outbox by processes that are no longer running.
fn remove_stale_staging(outbox: &Path) {
    if !Path::new("/proc/self").exists() {
        return; // cannot tell live processes from dead ones
    }
    let Ok(entries) = std::fs::read_dir(outbox) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(pid) = staging_pid(&name) {
            if pid != std::process::id() && !pid_alive(pid) {
                match std::fs::remove_dir_all(e.path()) {
                    Ok(()) => info!(folder = %e.path().display(), pid, "removed a staging folder of a process no longer running"),
                    Err(err) => warn!(folder = %e.path().display(), "cannot remove a stale staging folder: {err}"),
                }
            }
        }
    }
}

/// Removes this process's staging folders (shutdown after the grace period).
fn remove_own_staging(outbox: &Path) {
    let Ok(entries) = std::fs::read_dir(outbox) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if staging_pid(&name) == Some(std::process::id()) {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}
