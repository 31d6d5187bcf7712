//! A job's work in a child process, so that an abort, a segfault, an out-of-memory kill or a
//! hang ends that job alone. The daemon keeps the claim and the journal (`job`); the child,
//! the `swatch` binary itself run as `swatch job` (hidden), reads the capture, writes the
//! package or error.json into the outbox through its staging folder, and prints its
//! [`JobReport`] as one JSON line on stdout. Its log lines (stderr) are read by the daemon and
//! logged again under the capture's name. The child runs under an address-space limit
//! (`setrlimit(RLIMIT_AS)`, `job_memory_mb`), dies with its parent (`PR_SET_PDEATHSIG`), and
//! is killed (SIGKILL) when it runs past `job_timeout_s`.
//!
//! [`work`] is the job's work itself, run either in that child or, for a Slurm task (already a
//! process of its own, under Slurm's limits), in the calling process.

use std::io::{BufRead, BufReader, Read};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tracing::{debug, error, info, warn};

use crate::brdf::Brdf;
use crate::error::Error;
use crate::estimate::{self, EstimatorSettings, Speed};
use crate::process::{self, ProcessFailure, ProcessSettings};

/// The hidden subcommand a child runs (`swatch job ...`).
pub const JOB_SUBCOMMAND: &str = "job";

/// Environment variables naming a capture whose job misbehaves (fault injection for tests),
/// read only in builds with the `fault-injection` feature, which only the tests enable:
/// panic, abort (SIGABRT), segfault (SIGSEGV), hang, or allocate [`FAULT_ALLOC_BYTES`].
pub const FAULT_ENV: [&str; 5] = ["SWATCH_FAULT_PANIC", "SWATCH_FAULT_ABORT", "SWATCH_FAULT_SEGV", "SWATCH_FAULT_HANG", "SWATCH_FAULT_ALLOC"];

/// A folder (fault injection, like [`FAULT_ENV`]): the job of a capture whose name is a file
/// in it creates its staging folder and waits while that file exists, so a test can stop,
/// preempt or kill a job at a moment of its choosing, with a staging folder in place.
pub const FAULT_HOLD_ENV: &str = "SWATCH_FAULT_HOLD";

/// What `SWATCH_FAULT_ALLOC` asks for at once (8 GiB, reserved, not touched): refused under a
/// smaller `job_memory_mb`, granted by an overcommitting kernel without one.
pub const FAULT_ALLOC_BYTES: usize = 8 << 30;

/// What a job came to, as the child reports it to the daemon.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "outcome", rename_all = "lowercase")]
pub enum JobReport {
    /// The package is in place.
    Done {
        /// The estimate.
        brdf: Brdf,
        /// The package folder.
        package: String,
    },
    /// The capture's own fault: error.json is in place (final, journalled failed).
    Failed {
        /// The stage that failed.
        stage: String,
        /// error.json's message.
        message: String,
    },
    /// The outbox could not be written (full disk, I/O error, permissions, a name too long):
    /// nothing final, no error.json; the job is tried again later.
    Unwritten {
        /// What could not be written, and why.
        message: String,
    },
}

/// Limits of a job's child process.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct JobLimits {
    /// Wall-clock time before the child is killed.
    pub timeout: Duration,
    /// Address space of the child, MiB (RLIMIT_AS); 0: no limit.
    pub memory_mb: u64,
}

/// How the daemon starts children: the program (the running `swatch`), the process settings
/// it passes on, and the limits.
#[derive(Clone, Debug)]
pub struct ChildRunner {
    /// The `swatch` binary.
    pub program: PathBuf,
    /// The estimator's speed setting.
    pub speed: Speed,
    /// The camera response file, if any.
    pub response: Option<PathBuf>,
    /// The child's limits.
    pub limits: JobLimits,
}

/// How a child ended.
#[derive(Debug)]
pub enum ChildEnd {
    /// It printed its report and exited 0.
    Reported(JobReport),
    /// It died (a signal, or an exit without a report).
    Crashed {
        /// The signal it died of, if any.
        signal: Option<i32>,
        /// How, in words, with its last log line.
        how: String,
    },
    /// Killed at the time limit.
    TimedOut,
    /// Killed because the daemon is leaving (grace period over).
    Abandoned,
    /// It could not be started (the station's problem: tried again later).
    Unstarted(String),
}

/// The process settings of a job run with `speed` and `response`.
pub fn settings(speed: Speed, response: Option<PathBuf>) -> ProcessSettings {
    ProcessSettings { estimator: EstimatorSettings::preset(estimate::Method::Robust, speed), response, ..ProcessSettings::default() }
}

/// Processes the capture `dir` named `name` into `dest` in this process: the package or
/// error.json, or nothing when the outbox could not be written. A panic becomes error.json
/// (stage `internal`).
pub fn work(dir: &Path, dest: &Path, name: &str, settings: &ProcessSettings) -> JobReport {
    let result = catch_unwind(AssertUnwindSafe(|| {
        inject_fault(name);
        hold_while_asked(name, dest);
        process::process_capture(dir, dest, settings)
    }));
    match result {
        Ok(Ok(report)) => JobReport::Done { brdf: report.brdf, package: report.package.display().to_string() },
        Ok(Err(failure)) if failure.is_outbox_write() => JobReport::Unwritten { message: failure.error.to_string() },
        Ok(Err(failure)) => JobReport::Failed { stage: failure.stage.to_string(), message: failure.error.to_string() },
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            let _ = std::fs::remove_dir_all(crate::package::staging_dir(dest));
            let failure = ProcessFailure {
                stage: "internal",
                error: Error::Usage(format!("swatch crashed while processing this capture ({what}); please report it with the capture")),
            };
            final_failure(dest, name, &failure)
        }
    }
}

/// Writes error.json for `failure` (one the station found: a panic, a crash, a timeout):
/// [`JobReport::Failed`], or [`JobReport::Unwritten`] when error.json cannot be written.
pub fn final_failure(dest: &Path, name: &str, failure: &ProcessFailure) -> JobReport {
    match process::write_error(dest, name, failure) {
        Ok(()) => JobReport::Failed { stage: failure.stage.to_string(), message: failure.error.to_string() },
        Err(e) => JobReport::Unwritten { message: format!("writing error.json ({failure}): {e}") },
    }
}

#[cfg(feature = "fault-injection")]
fn inject_fault(name: &str) {
    let named = |k: &str| std::env::var_os(k).is_some_and(|v| v == name);
    if named(FAULT_ENV[0]) {
        panic!("fault injected by {}", FAULT_ENV[0]);
    }
    if named(FAULT_ENV[1]) {
        eprintln!("fault injected by {}: aborting", FAULT_ENV[1]);
        std::process::abort();
    }
    if named(FAULT_ENV[2]) {
        // Rust's own SIGSEGV handler (stack overflow detection) lets the first one through
        // after restoring the default action; the second one kills.
        for _ in 0..2 {
            let _ = rustix::process::kill_process(rustix::process::getpid(), rustix::process::Signal::SEGV);
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    if named(FAULT_ENV[3]) {
        loop {
            std::thread::sleep(Duration::from_secs(1));
        }
    }
    if named(FAULT_ENV[4]) {
        let v: Vec<u8> = Vec::with_capacity(FAULT_ALLOC_BYTES);
        std::hint::black_box(&v);
    }
}

#[cfg(not(feature = "fault-injection"))]
fn inject_fault(_name: &str) {}

/// [`FAULT_HOLD_ENV`]: with its staging folder in place, waits while `$SWATCH_FAULT_HOLD/<name>`
/// exists; the folder is removed when released (the package is written afresh).
#[cfg(feature = "fault-injection")]
fn hold_while_asked(name: &str, dest: &Path) {
    let Some(dir) = std::env::var_os(FAULT_HOLD_ENV) else { return };
    let flag = Path::new(&dir).join(name);
    if !flag.exists() {
        return;
    }
    let stage = crate::package::staging_dir(dest);
    let _ = std::fs::create_dir_all(&stage).and_then(|()| std::fs::write(stage.join("partial"), b"held by SWATCH_FAULT_HOLD\n"));
    eprintln!("fault injected by {FAULT_HOLD_ENV}: holding while {} exists", flag.display());
    while flag.exists() {
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = std::fs::remove_dir_all(&stage);
}

#[cfg(not(feature = "fault-injection"))]
fn hold_while_asked(_name: &str, _dest: &Path) {}

/// The arguments of `swatch job` (what [`ChildRunner::command`] passes).
#[derive(Debug, Clone, clap::Args)]
pub struct JobArgs {
    /// The capture folder.
    #[arg(long)]
    pub capture: PathBuf,
    /// The package folder (OUTBOX/<name>).
    #[arg(long)]
    pub dest: PathBuf,
    /// The capture's name.
    #[arg(long)]
    pub name: String,
    /// Estimator speed.
    #[arg(long, value_enum)]
    pub speed: Speed,
    /// Camera response file.
    #[arg(long)]
    pub response: Option<PathBuf>,
    /// Address-space limit, MiB (0: none).
    #[arg(long, default_value_t = 0)]
    pub memory_mb: u64,
    /// The daemon's process id: the child leaves when it is not its parent any more.
    #[arg(long)]
    pub parent: Option<u32>,
}

/// `swatch job`: limits set, the capture processed, the report printed; the exit status is
/// 0 whenever a report was printed, 2 when the limits could not be set.
pub fn child_main(a: &JobArgs) -> i32 {
    use rustix::process::{getppid, set_parent_process_death_signal, setrlimit, Resource, Rlimit, Signal};
    if let Some(parent) = a.parent {
        if set_parent_process_death_signal(Some(Signal::KILL)).is_err() {
            eprintln!("error: cannot ask to die with the daemon (PR_SET_PDEATHSIG)");
            return 2;
        }
        // The daemon may have died before the request above.
        if getppid().map(|p| p.as_raw_nonzero().get() as u32) != Some(parent) {
            eprintln!("error: the daemon (pid {parent}) is gone");
            return 2;
        }
    }
    if a.memory_mb > 0 {
        let bytes = a.memory_mb.saturating_mul(1 << 20);
        if let Err(e) = setrlimit(Resource::As, Rlimit { current: Some(bytes), maximum: Some(bytes) }) {
            eprintln!("error: cannot limit the job's memory to {} MiB (setrlimit RLIMIT_AS): {e}", a.memory_mb);
            return 2;
        }
    }
    let report = work(&a.capture, &a.dest, &a.name, &settings(a.speed, a.response.clone()));
    match serde_json::to_string(&report) {
        Ok(line) => {
            println!("{line}");
            0
        }
        Err(e) => {
            eprintln!("error: serialising the job's report: {e}");
            2
        }
    }
}

impl ChildRunner {
    /// The command that runs the capture `dir` named `name` into `dest`.
    fn command(&self, dir: &Path, dest: &Path, name: &str) -> Command {
        let mut c = Command::new(&self.program);
        c.arg(JOB_SUBCOMMAND).arg("--capture").arg(dir).arg("--dest").arg(dest).arg("--name").arg(name);
        c.arg("--speed").arg(format!("{:?}", self.speed).to_lowercase());
        if let Some(r) = &self.response {
            c.arg("--response").arg(r);
        }
        c.arg("--memory-mb").arg(self.limits.memory_mb.to_string()).arg("--parent").arg(std::process::id().to_string());
        // The child's log lines, read back by `forward_log`: plain text, no colours.
        c.env("NO_COLOR", "1");
        // Its own process group: a Ctrl-C on the daemon's terminal reaches the daemon only,
        // which gives running jobs the grace period.
        std::os::unix::process::CommandExt::process_group(&mut c, 0);
        c.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
        c
    }

    /// Runs one child for the capture and waits for it, at most the time limit, killing it
    /// when `abandon` is set.
    pub fn run(&self, dir: &Path, dest: &Path, name: &str, abandon: &AtomicBool) -> ChildEnd {
        let mut child = match self.command(dir, dest, name).spawn() {
            Ok(c) => c,
            Err(e) => return ChildEnd::Unstarted(format!("starting {} {JOB_SUBCOMMAND}: {e}", self.program.display())),
        };
        debug!(capture = %name, pid = child.id(), "job started in a child process");
        let (Some(out), Some(err)) = (child.stdout.take(), child.stderr.take()) else {
            let _ = child.kill();
            let _ = child.wait();
            return ChildEnd::Unstarted("the child's output pipes were not set up".into());
        };
        let stdout = std::thread::spawn(move || {
            let mut text = String::new();
            let _ = BufReader::new(out).read_to_string(&mut text);
            text
        });
        let dispatch = tracing::dispatcher::get_default(|d| d.clone());
        let (name_for_log, pid) = (name.to_string(), child.id());
        let stderr = std::thread::spawn(move || tracing::dispatcher::with_default(&dispatch, || forward_log(err, &name_for_log, pid)));
        let deadline = Instant::now() + self.limits.timeout;
        let status = loop {
            match child.try_wait() {
                Ok(Some(s)) => break Some(s),
                Ok(None) => {}
                Err(_) => break None,
            }
            let (leave, late) = (abandon.load(Ordering::SeqCst), Instant::now() >= deadline);
            if leave || late {
                let _ = child.kill();
                let _ = child.wait();
                let _ = (stdout.join(), stderr.join());
                return if leave { ChildEnd::Abandoned } else { ChildEnd::TimedOut };
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let text = stdout.join().unwrap_or_default();
        let last = stderr.join().ok().flatten();
        let said = last.map(|l| format!(" (its last line: {l})")).unwrap_or_default();
        let Some(status) = status else {
            let _ = child.kill();
            let _ = child.wait();
            return ChildEnd::Crashed { signal: None, how: format!("was lost: its status could not be read{said}") };
        };
        if status.success() {
            if let Some(report) = text.lines().rev().find_map(|l| serde_json::from_str::<JobReport>(l).ok()) {
                return ChildEnd::Reported(report);
            }
        }
        use std::os::unix::process::ExitStatusExt;
        let how = match status.signal() {
            Some(sig) => format!("was killed by {}{said}", signal_name(sig)),
            None => format!("exited with status {} without a report{said}", status.code().unwrap_or(-1)),
        };
        ChildEnd::Crashed { signal: status.signal(), how }
    }
}

/// Logs each line the child wrote on stderr again, at the level it was written at, under the
/// capture's name (a backtrace at debug level); returns the last non-empty line before any
/// backtrace (a panic's or an allocation failure's message).
fn forward_log(err: impl Read, name: &str, pid: u32) -> Option<String> {
    let mut last = None;
    let mut in_backtrace = false;
    let mut reader = BufReader::new(err);
    let mut buf = Vec::new();
    while reader.read_until(b'\n', &mut buf).is_ok_and(|n| n > 0) {
        let line = String::from_utf8_lossy(&buf).trim_end().to_string();
        buf.clear();
        if line.is_empty() {
            continue;
        }
        in_backtrace |= line == "stack backtrace:";
        if in_backtrace {
            debug!(capture = %name, child = pid, "{line}");
            continue;
        }
        let (level, rest) = line.trim_start().split_once(' ').unwrap_or(("", &line));
        match level {
            "ERROR" => error!(capture = %name, child = pid, "{}", rest.trim_start()),
            "WARN" => warn!(capture = %name, child = pid, "{}", rest.trim_start()),
            "INFO" => info!(capture = %name, child = pid, "{}", rest.trim_start()),
            "DEBUG" | "TRACE" => debug!(capture = %name, child = pid, "{}", rest.trim_start()),
            _ => warn!(capture = %name, child = pid, "{line}"),
        }
        last = Some(line);
    }
    last
}

/// Whether a child dead of `signal` was stopped from outside (an operator, a service manager
/// stopping the station) rather than crashed: SIGHUP, SIGINT, SIGTERM.
pub fn stopped_from_outside(signal: Option<i32>) -> bool {
    matches!(signal, Some(1 | 2 | 15))
}

/// `SIGABRT` for 6, and so on (the signals a job can die of); `signal N` otherwise.
pub fn signal_name(sig: i32) -> String {
    let name = match sig {
        1 => "SIGHUP",
        2 => "SIGINT",
        4 => "SIGILL",
        6 => "SIGABRT",
        7 => "SIGBUS",
        8 => "SIGFPE",
        9 => "SIGKILL",
        11 => "SIGSEGV",
        15 => "SIGTERM",
        _ => return format!("signal {sig}"),
    };
    name.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_round_trip_as_one_json_line() {
        let r = JobReport::Done { brdf: Brdf { diffuse_albedo: [0.1, 0.2, 0.3], specular_albedo: 0.04, roughness: 0.2 }, package: "out/a".into() };
        let line = serde_json::to_string(&r).unwrap();
        assert!(!line.contains('\n') && line.contains("\"outcome\":\"done\""), "{line}");
        assert_eq!(serde_json::from_str::<JobReport>(&line).unwrap(), r);
        let u: JobReport = serde_json::from_str(r#"{"outcome":"unwritten","message":"ENOSPC"}"#).unwrap();
        assert_eq!(u, JobReport::Unwritten { message: "ENOSPC".into() });
        assert_eq!(signal_name(6), "SIGABRT");
        assert_eq!(signal_name(11), "SIGSEGV");
        assert_eq!(signal_name(64), "signal 64");
    }
}
