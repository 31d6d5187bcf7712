//! The station on Slurm: `swatch submit` turns the inbox's complete captures into one array
//! job (`submit`), each array task runs one capture with the daemon's claims, journal and
//! staging (`task`), and `swatch watch --executor slurm` keeps doing so as captures arrive
//! (`executor`). Slurm is driven through its command-line clients (`sbatch`, `squeue`), the
//! interface every site supports; `SLURM_CONF` and `PATH` choose the cluster as for any user.
//!
//! What is in `OUTBOX/.slurm/`: `batch-<stamp>.json` manifests (the captures of one array job,
//! task i is entry i, and the settings they run with), `job-<id>.json` records (job id ->
//! manifest, written after sbatch answered), `logs/<job>_<task>.out` (one log per task, appended
//! across requeues).

pub mod cluster;
pub mod executor;
pub mod manifest;
pub mod status;
pub mod submit;
pub mod task;

use std::collections::HashMap;
use std::io::Write;
use std::process::{Command, Stdio};
use std::sync::Mutex;

use crate::error::{Error, Result};
use crate::owner::SlurmTask;
use crate::watch::claim::{TaskLiveness, TaskQueue};

/// One array task as squeue lists it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct QueuedTask {
    /// Job and task.
    pub task: SlurmTask,
    /// Slurm's state name (`PENDING`, `RUNNING`, `COMPLETING`, ...).
    pub state: String,
    /// Slurm's reason (`Priority`, `Resources`, `JobHeldUser`, `None`, ...).
    pub reason: String,
}

impl QueuedTask {
    /// Whether the task is still to run or running (not one of the end states squeue shows
    /// for `MinJobAge` after a task ends).
    pub fn is_live(&self) -> bool {
        !matches!(
            self.state.as_str(),
            "COMPLETED" | "CANCELLED" | "FAILED" | "TIMEOUT" | "NODE_FAIL" | "PREEMPTED" | "OUT_OF_MEMORY" | "BOOT_FAIL" | "DEADLINE"
        )
    }

    /// Whether the task's process may be running now.
    pub fn is_running(&self) -> bool {
        matches!(
            self.state.as_str(),
            "RUNNING" | "COMPLETING" | "CONFIGURING" | "SUSPENDED" | "STOPPED" | "SIGNALING" | "STAGE_OUT" | "RESIZING"
        )
    }
}

fn run_client(cmd: &mut Command, what: &str, stdin: Option<&str>) -> Result<std::process::Output> {
    let name = cmd.get_program().to_string_lossy().into_owned();
    cmd.stdin(if stdin.is_some() { Stdio::piped() } else { Stdio::null() }).stdout(Stdio::piped()).stderr(Stdio::piped());
    let mut child = cmd.spawn().map_err(|e| Error::Usage(format!("{what}: cannot run `{name}` ({e}); is the Slurm client installed and on PATH?")))?;
    if let (Some(text), Some(mut pipe)) = (stdin, child.stdin.take()) {
        pipe.write_all(text.as_bytes()).map_err(|e| Error::Usage(format!("{what}: writing to `{name}`: {e}")))?;
    }
    child.wait_with_output().map_err(|e| Error::Usage(format!("{what}: waiting for `{name}`: {e}")))
}

/// Submits `script` (read by sbatch from stdin) with `args`; returns the job id.
pub fn sbatch(args: &[String], script: &str) -> Result<u64> {
    let out = run_client(Command::new("sbatch").arg("--parsable").args(args), "submitting the array job", Some(script))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(Error::Usage(format!("sbatch {} failed: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim())));
    }
    // `--parsable` prints `JOBID` or `JOBID;CLUSTER`.
    let first = stdout.trim().split(';').next().unwrap_or("");
    first.parse().map_err(|_| Error::Usage(format!("sbatch answered {:?}, not a job id", stdout.trim())))
}

/// The tasks of `jobs` that squeue still lists, one squeue call for all of them. Jobs the
/// controller has forgotten are simply absent.
pub fn squeue(jobs: &[u64]) -> Result<Vec<QueuedTask>> {
    if jobs.is_empty() {
        return Ok(Vec::new());
    }
    let ids: Vec<String> = jobs.iter().map(u64::to_string).collect();
    let out = run_client(
        Command::new("squeue").args(["--noheader", "--array", "--format=%F|%K|%T|%r", "--jobs"]).arg(ids.join(",")),
        "asking squeue about swatch's jobs",
        None,
    )?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        if stderr.contains("Invalid job id") {
            return Ok(Vec::new()); // every one of them finished and was purged
        }
        return Err(Error::Usage(format!("squeue failed: {}", stderr.trim())));
    }
    Ok(parse_squeue(&String::from_utf8_lossy(&out.stdout)))
}

/// Parses `%F|%K|%T|%r` lines (array job id, task id or `N/A`, state, reason).
pub fn parse_squeue(text: &str) -> Vec<QueuedTask> {
    text.lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.trim().split('|').collect();
            if f.len() < 4 {
                return None;
            }
            let job = f[0].parse().ok()?;
            let task = f[1].parse().unwrap_or(0);
            Some(QueuedTask { task: SlurmTask { job, task }, state: f[2].to_string(), reason: f[3].to_string() })
        })
        .collect()
}

/// [`TaskQueue`] through squeue, one call per job asked about, remembered for this process.
#[derive(Debug, Default)]
pub struct Squeue {
    known: Mutex<HashMap<u64, Option<Vec<QueuedTask>>>>,
}

impl Squeue {
    /// Seeds the answer for jobs already asked about (one squeue call for many jobs).
    pub fn with(tasks: &[QueuedTask], jobs: &[u64]) -> Self {
        let mut known: HashMap<u64, Option<Vec<QueuedTask>>> = jobs.iter().map(|&j| (j, Some(Vec::new()))).collect();
        for t in tasks {
            known.entry(t.task.job).or_insert_with(|| Some(Vec::new())).get_or_insert_with(Vec::new).push(t.clone());
        }
        Self { known: Mutex::new(known) }
    }
}

impl TaskQueue for Squeue {
    fn liveness(&self, task: &SlurmTask) -> TaskLiveness {
        let Ok(mut known) = self.known.lock() else { return TaskLiveness::Unknown };
        let listed = known.entry(task.job).or_insert_with(|| squeue(&[task.job]).ok());
        match listed {
            None => TaskLiveness::Unknown,
            Some(tasks) => match tasks.iter().find(|t| t.task == *task) {
                Some(t) if t.is_running() => TaskLiveness::Running,
                _ => TaskLiveness::NotRunning,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn squeue_lines_parse_and_states_classify() {
        let tasks = parse_squeue("12|0|RUNNING|None\n12|3|PENDING|Resources\n15|N/A|COMPLETED|None\ngarbage\n");
        assert_eq!(tasks.len(), 3);
        assert_eq!(tasks[1].task, SlurmTask { job: 12, task: 3 });
        assert!(tasks[0].is_running() && tasks[0].is_live());
        assert!(!tasks[1].is_running() && tasks[1].is_live());
        assert!(!tasks[2].is_live() && tasks[2].task.task == 0);
        let q = Squeue::with(&tasks, &[12, 15, 20]);
        assert_eq!(q.liveness(&SlurmTask { job: 12, task: 0 }), TaskLiveness::Running);
        assert_eq!(q.liveness(&SlurmTask { job: 12, task: 3 }), TaskLiveness::NotRunning);
        assert_eq!(q.liveness(&SlurmTask { job: 20, task: 1 }), TaskLiveness::NotRunning);
    }
}
