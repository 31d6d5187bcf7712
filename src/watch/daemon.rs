//! The station daemon: watches the inbox (inotify through `notify`, plus a rescan every poll
//! interval for shares without events), hands complete captures to N worker threads over a
//! bounded channel, claims each capture version with an exclusive lock so that daemons
//! sharing an inbox never process it twice, and journals every step.
//!
//! - Claim: `OUTBOX/.claims/<name>.<attempt>.claim`, created with O_EXCL and flocked
//!   (`claim`), one per capture name whatever its version: a dead holder's claim is taken over
//!   by the next one to try. Under the claim the journal is read again: a version journalled
//!   done or failed is skipped.
//! - Isolation: each job's work runs in a child process (`child`) under `job_timeout_s` and
//!   `job_memory_mb`; a child that dies or hangs ends that job alone, and a version whose
//!   child crashed or timed out twice gets error.json (stage `crashed` or `timeout`).
//! - Transient errors: when the outbox cannot be written (full disk, I/O error, permissions,
//!   a name too long), nothing final is journalled and no error.json is written; the job is
//!   tried again after 1, 2, 4, ... s (at most [`RETRY_MAX`]), logged each time. With `--once`
//!   a capture is given up after [`ONCE_TRIES`] tries and the run ends with what could not
//!   be written ([`RunSummary::unwritten`]).
//! - Names: folders of the inbox whose name begins with a dot or is not UTF-8, and captures
//!   named like the station's own files ([`RESERVED_NAMES`]), are not processed; each is
//!   logged once (no error.json: it would take the station's file's place).
//! - Restart: versions journalled done/failed are skipped; one journalled claimed only (the
//!   daemon died) is processed again; staging folders `.NAME.staging-TAG` and
//!   `.NAME.old-TAG` (`crate::owner`) whose writer is not running are removed at startup.
//! - Executor: with `executor = "slurm"` the ready captures go to Slurm array jobs instead of
//!   local workers (`crate::slurm::executor`); the rules above hold for both.
//! - Versions: the version is a hash of the capture's file set (names, sizes, mtimes). A
//!   capture changed after processing is a new version and is processed again; its package
//!   replaces `OUTBOX/<name>/` (an atomic rename) and the journal records the new version.
//! - Shutdown (SIGINT/SIGTERM): no new job starts; running jobs get `grace_s` to finish;
//!   then this process's staging folders are removed and the daemon returns.

use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use crossbeam_channel::{bounded, unbounded, Receiver, Select, Sender, TrySendError};
use notify::{RecursiveMode, Watcher};
use tracing::{debug, info, warn};

use super::child::{ChildRunner, JobLimits};
use super::claim::{self, NoScheduler};
use super::config::{Executor, StationConfig};
use super::job::{self, JobContext, Outcome, Runner, CLAIMS};
use super::journal::{Journal, JOURNAL, JOURNAL_SHARDS};
use super::scan::{Ready, Scanner};
use crate::error::{Error, Result};
use crate::owner::Owner;

/// What one run of the daemon did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RunSummary {
    /// Packages written.
    pub done: usize,
    /// Captures that got error.json.
    pub failed: usize,
    /// Capture versions skipped as already journalled done or failed.
    pub skipped: usize,
    /// `--once`: captures given up because the outbox could not be written (`name: why`).
    pub unwritten: Vec<String>,
    /// Capture folders not processed for their name (`name: why`).
    pub refused: Vec<String>,
}

/// Names the station's own files and folders have in the outbox (besides dot names, which no
/// capture has): a capture of one of these names is refused, so it can neither replace nor
/// move them.
pub const RESERVED_NAMES: [&str; 4] = [JOURNAL, JOURNAL_SHARDS, crate::report::index::INDEX_FILE, crate::report::station::QUEUE_FILE];

/// Longest wait between two tries of a capture whose outbox write failed.
pub const RETRY_MAX: Duration = Duration::from_secs(300);

/// `--once`: tries of a capture whose outbox write fails before the run gives up on it.
pub const ONCE_TRIES: u32 = 3;

/// The wait before try `tries + 1` of a capture whose outbox write failed `tries` times:
/// 1 s doubled each time, at most [`RETRY_MAX`].
pub fn retry_delay(tries: u32) -> Duration {
    Duration::from_secs(1u64 << tries.saturating_sub(1).min(16)).min(RETRY_MAX)
}

/// What a worker made of a job: its outcome, or `None` when it was not started because the
/// daemon is stopping.
type Worked = Option<Outcome>;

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
    if cfg.executor == Executor::Slurm {
        return crate::slurm::executor::run(cfg, once, stop);
    }
    let me = Owner::this();
    job::remove_stale_staging(&cfg.outbox, &me, &NoScheduler, None);
    let swept = claim::remove_dead(&claims, &me, &NoScheduler);
    if swept > 0 {
        info!(claims = swept, "removed claims of processes no longer running");
    }
    let journal = Journal::new(&cfg.outbox);
    compact_journal(&journal);
    let mut finished: HashSet<(String, String)> = journal.finished_versions()?;
    // The children are this very program run as `swatch job`.
    let program = std::env::current_exe().map_err(|e| Error::Usage(format!("finding the swatch executable to run jobs with: {e}")))?;
    let runner = ChildRunner {
        program,
        speed: cfg.speed,
        response: cfg.response.clone(),
        limits: JobLimits { timeout: Duration::from_secs(cfg.job_timeout_s), memory_mb: cfg.job_memory_mb },
    };
    let abandon = Arc::new(AtomicBool::new(false));
    let ctx = Arc::new(JobContext { outbox: cfg.outbox.clone(), journal, runner: Runner::Child(runner), me: me.clone(), abandon: abandon.clone() });
    // Captures a worker is processing now: the index's "running".
    let running: Running = Arc::default();
    info!(
        inbox = %cfg.inbox.display(), outbox = %cfg.outbox.display(), workers = cfg.workers, settle_ms = cfg.settle_ms,
        job_timeout_s = cfg.job_timeout_s, job_memory_mb = cfg.job_memory_mb, once, "station started"
    );

    // Events wake the loop and name the captures the scan must walk again; the scan decides.
    let mut scanner = Scanner::default();
    let (dirty, events_inbox) = (scanner.dirty(), cfg.inbox.clone());
    let (wake_tx, wake_rx) = bounded::<()>(1);
    let watcher = notify::recommended_watcher(move |res: notify::Result<notify::Event>| {
        match &res {
            Ok(ev) if !ev.paths.is_empty() => ev.paths.iter().for_each(|p| dirty.note(&events_inbox, Some(p))),
            _ => dirty.note(&events_inbox, None),
        }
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
    let (res_tx, res_rx) = unbounded::<(Ready, Worked)>();
    let dispatch = tracing::dispatcher::get_default(|d| d.clone());
    let mut handles = Vec::new();
    for i in 0..cfg.workers {
        let (rx, tx, ctx, d, stop, running) = (job_rx.clone(), res_tx.clone(), ctx.clone(), dispatch.clone(), stop.clone(), running.clone());
        let h = std::thread::Builder::new()
            .name(format!("swatch-worker-{i}"))
            .spawn(move || tracing::dispatcher::with_default(&d, || worker(&rx, &tx, &ctx, &stop, &running)))
            .map_err(|e| Error::Usage(format!("starting a worker thread: {e}")))?;
        handles.push(h);
    }
    drop(res_tx);

    let settle = Duration::from_millis(cfg.settle_ms);
    let poll = Duration::from_millis(cfg.poll_interval_ms);
    let confirm = poll.min(Duration::from_millis(100));
    let mut in_flight: HashMap<String, String> = HashMap::new();
    let mut logged_skip: HashSet<(String, String)> = HashSet::new();
    // Captures another daemon holds, or whose outbox write failed: not offered again before
    // this time.
    let mut busy_until: HashMap<String, Instant> = HashMap::new();
    // Tries of a version whose outbox write failed.
    let mut unwritten: HashMap<(String, String), u32> = HashMap::new();
    // What was logged once: ignored folders, refused names, symlink loops.
    let mut told: HashSet<String> = HashSet::new();
    let mut summary = RunSummary::default();
    let mut pages = Pages::default();
    loop {
        for (job, outcome) in res_rx.try_iter() {
            in_flight.remove(&job.name);
            match outcome {
                Some(Outcome::Done) => summary.done += 1,
                Some(Outcome::Failed) => summary.failed += 1,
                Some(Outcome::AlreadyFinished) => summary.skipped += 1,
                Some(Outcome::Busy) => {
                    busy_until.insert(job.name, Instant::now() + confirm);
                    continue;
                }
                Some(Outcome::Unwritten(why)) => {
                    let tries = unwritten.entry((job.name.clone(), job.version.clone())).or_insert(0);
                    *tries += 1;
                    if once && *tries >= ONCE_TRIES {
                        warn!(capture = %job.name, tries = *tries, "giving up for this run: {why}");
                        summary.unwritten.push(format!("{}: {why}", job.name));
                    } else {
                        let wait = retry_delay(*tries);
                        warn!(capture = %job.name, tries = *tries, retry_in_s = wait.as_secs(), "the outbox could not be written, trying again: {why}");
                        busy_until.insert(job.name, Instant::now() + wait);
                        continue;
                    }
                }
                Some(Outcome::Abandoned) | None => continue,
            }
            logged_skip.insert((job.name.clone(), job.version.clone()));
            finished.insert((job.name, job.version));
        }
        if stop.load(Ordering::SeqCst) {
            break;
        }
        let scan = scanner.scan_skipping(&cfg.inbox, settle, confirm, &|n, v| finished.contains(&(n.to_string(), v.to_string())));
        for name in &scan.new {
            info!(capture = %name, "capture seen");
        }
        for ig in &scan.ignored {
            if told.insert(format!("ignored {}", ig.name)) {
                info!(folder = %ig.name, "not a capture: {}", ig.why);
                if !ig.name.starts_with('.') {
                    summary.refused.push(format!("{}: {}", ig.name, ig.why));
                }
            }
        }
        for (name, links) in &scan.loops {
            for l in links {
                if told.insert(format!("loop {name}/{l}")) {
                    warn!(capture = %name, link = %l, "symbolic link loop inside the capture: not followed");
                }
            }
        }
        let mut next = scan.next_check;
        let mut outstanding = 0;
        for ready in scan.ready {
            let key = (ready.name.clone(), ready.version.clone());
            if RESERVED_NAMES.contains(&ready.name.as_str()) {
                if told.insert(format!("reserved {}", ready.name)) {
                    let why = format!("the outbox keeps the station's own {} under this name: rename the capture folder", ready.name);
                    warn!(capture = %ready.name, "not processed: {why}");
                    summary.refused.push(format!("{}: {why}", ready.name));
                }
                continue;
            }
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
            if let Some(until) = busy_until.get(&ready.name).filter(|t| **t > Instant::now()) {
                let soon = SystemTime::now() + until.saturating_duration_since(Instant::now());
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
        pages.refresh(&cfg.outbox, &running, outstanding, scan.pending, &summary, true);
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
                    Some(Outcome::Done) => summary.done += 1,
                    Some(Outcome::Failed) => summary.failed += 1,
                    Some(Outcome::AlreadyFinished) => summary.skipped += 1,
                    Some(Outcome::Unwritten(why)) => warn!(capture = %job.name, "left unfinished (the outbox could not be written): {why}"),
                    _ => {}
                }
                progress.inc(1);
                pages.refresh(&cfg.outbox, &running, in_flight.len(), 0, &summary, true);
            }
            Err(_) => break,
        }
    }
    if !in_flight.is_empty() {
        let names: Vec<&String> = in_flight.keys().collect();
        warn!(?names, "grace period over: killing the unfinished jobs (journalled claimed, redone on restart)");
        // The workers kill their children, remove the children's staging folders and return.
        abandon.store(true, Ordering::SeqCst);
        job::remove_own_staging(&cfg.outbox, &me);
    }
    for h in handles {
        let _ = h.join();
    }
    pages.refresh(&cfg.outbox, &running, in_flight.len(), 0, &summary, false);
    progress.finish_and_clear();
    info!(done = summary.done, failed = summary.failed, skipped = summary.skipped, "station stopped");
    Ok(summary)
}

/// Compacts the journal at start-up when that halves it or better (`Journal::worth_compacting`);
/// a failure is logged and the station goes on with the journal as it is.
fn compact_journal(journal: &Journal) {
    match journal.worth_compacting().and_then(|worth| if worth { journal.compact().map(Some) } else { Ok(None) }) {
        Ok(Some(c)) => info!(before = c.before, after = c.after, "journal compacted"),
        Ok(None) => {}
        Err(e) => warn!("compacting the journal: {e}"),
    }
}

/// Names of the captures the workers are processing now.
type Running = Arc<std::sync::Mutex<HashSet<String>>>;

/// `outbox/index.html` and `queue.json`, rewritten by the main loop whenever the queue state
/// or a job's outcome changed (so after every job), never by the workers.
#[derive(Default)]
struct Pages {
    last: Option<(usize, usize, Vec<String>, RunSummary, bool)>,
    /// The journal as the pages read it (incrementally, between refreshes).
    journal: Option<Journal>,
}

impl Pages {
    /// Rewrites the pages when anything they show changed since the last write. `outstanding`:
    /// complete captures not finished (running ones included); `arriving`: not settled yet.
    fn refresh(&mut self, outbox: &std::path::Path, running: &Running, outstanding: usize, arriving: usize, summary: &RunSummary, daemon_running: bool) {
        let running: Vec<String> = {
            let mut r: Vec<String> = running.lock().unwrap_or_else(|p| p.into_inner()).iter().cloned().collect();
            r.sort();
            r
        };
        let waiting = outstanding.saturating_sub(running.len());
        let key = (waiting, arriving, running.clone(), summary.clone(), daemon_running);
        if self.last.as_ref() == Some(&key) {
            return;
        }
        let state = crate::report::QueueState::now(waiting, arriving, running, daemon_running);
        // Written or not, not tried again before what it shows changes (a full outbox would
        // otherwise get a try and a log line every turn of the loop).
        let journal = self.journal.get_or_insert_with(|| Journal::new(outbox));
        if let Err(e) = crate::report::index::refresh(journal, outbox, state) {
            warn!("writing the station index: {e}");
        }
        self.last = Some(key);
    }
}

fn worker(rx: &Receiver<Ready>, tx: &Sender<(Ready, Worked)>, ctx: &JobContext, stop: &AtomicBool, running: &Running) {
    for job in rx.iter() {
        let outcome = if stop.load(Ordering::SeqCst) {
            None
        } else {
            running.lock().unwrap_or_else(|p| p.into_inner()).insert(job.name.clone());
            let outcome = job::run_job(&job, ctx, &NoScheduler);
            running.lock().unwrap_or_else(|p| p.into_inner()).remove(&job.name);
            Some(outcome)
        };
        if tx.send((job, outcome)).is_err() {
            break;
        }
    }
}

