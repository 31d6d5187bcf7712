//! A one-node Slurm cluster on this machine for the tests and the benchmark: munged,
//! slurmctld and slurmd on localhost with a generated `slurm.conf`, munge key and state in a
//! temporary folder, free ports. Needs Debian's `slurm-wlm` and `munge` and root (slurmd
//! starts job steps as their user). Every daemon started is stopped when the value is dropped,
//! also when a test fails.
//!
//! Besides the jobs' partition it has a higher `PriorityTier` partition on the same node whose
//! jobs preempt them (`preempt/partition_prio`, `PreemptMode=REQUEUE`; `CANCEL` in a third,
//! scavenger partition of the jobs' tier), records every job end with its state
//! (`jobcomp/filetxt`: `TIMEOUT`, `PREEMPTED`, `NODE_FAIL`, ... even for a
//! requeued job, which squeue shows as pending again), and can lose its node the way a power
//! cut does ([`LocalCluster::kill_node`]).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};

const MUNGED: &str = "/usr/sbin/munged";
const SLURMCTLD: &str = "/usr/sbin/slurmctld";
const SLURMD: &str = "/usr/sbin/slurmd";

/// A running one-node cluster.
#[derive(Debug)]
pub struct LocalCluster {
    dir: PathBuf,
    conf: PathBuf,
    /// The node's name (this host's name).
    pub node: String,
    /// The partition jobs go to.
    pub partition: String,
    /// A partition on the same node with a higher `PriorityTier`: its jobs preempt those of
    /// [`Self::partition`] (requeued) and [`Self::scavenger`] (cancelled).
    pub urgent: String,
    /// A partition of [`Self::partition`]'s tier whose jobs are cancelled when preempted
    /// (`PreemptMode=CANCEL`), not requeued.
    pub scavenger: String,
}

/// What the generated `slurm.conf` sets that a test may want other than the default.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Settings {
    /// CPUs of the node.
    pub cpus: usize,
    /// `SlurmdTimeout` in seconds: how long the node may not answer slurmctld's pings (sent
    /// every third of it) before it is set DOWN and its jobs end `NODE_FAIL` (and are requeued).
    pub slurmd_timeout_s: u32,
}

impl Settings {
    /// `cpus` CPUs, `SlurmdTimeout=30` (the default of the tests and the benchmark: slurmd on
    /// a loaded machine never goes that long without answering a ping).
    pub fn cpus(cpus: usize) -> Self {
        Self { cpus, slurmd_timeout_s: 30 }
    }
}

/// Why no cluster can be started here, or `None` when one can.
pub fn unavailable() -> Option<String> {
    for bin in [MUNGED, SLURMCTLD, SLURMD] {
        if !Path::new(bin).exists() {
            return Some(format!("{bin} is missing (apt-get install slurm-wlm munge; scripts/setup.sh does)"));
        }
    }
    if Command::new("sbatch").arg("--version").output().is_err() {
        return Some("sbatch is not on PATH (Debian slurm-client)".into());
    }
    let uid = Command::new("id").arg("-u").output().ok().map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    if uid.as_deref() != Some("0") {
        return Some("a local Slurm node needs root (slurmd runs job steps as their user)".into());
    }
    None
}

fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").map_err(|e| Error::Usage(format!("finding a free port: {e}")))?;
    l.local_addr().map(|a| a.port()).map_err(|e| Error::Usage(format!("finding a free port: {e}")))
}

fn run(cmd: &mut Command, what: &str) -> Result<()> {
    let out = cmd.output().map_err(|e| Error::Usage(format!("{what}: {e}")))?;
    if !out.status.success() {
        return Err(Error::Usage(format!("{what} failed: {}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))));
    }
    Ok(())
}

impl LocalCluster {
    /// Starts munged, slurmctld and slurmd with `cpus` CPUs on one node under `dir` (a path
    /// short enough for a socket name), and waits until the node is idle.
    pub fn start(dir: &Path, cpus: usize) -> Result<Self> {
        Self::start_with(dir, Settings::cpus(cpus))
    }

    /// [`Self::start`] with `settings`.
    pub fn start_with(dir: &Path, settings: Settings) -> Result<Self> {
        let Settings { cpus, slurmd_timeout_s } = settings;
        let _ = std::fs::remove_dir_all(dir);
        for sub in ["state", "spool"] {
            std::fs::create_dir_all(dir.join(sub)).map_err(|e| Error::io(dir, "creating the cluster folder", e))?;
        }
        let node = crate::owner::hostname();
        // A fresh munge key, readable by root only (munged refuses others).
        let key = dir.join("munge.key");
        let mut bytes = vec![0u8; 1024];
        let mut rng = crate::synth::SplitMix64(std::process::id() as u64 ^ 0x5eed);
        for b in bytes.iter_mut() {
            *b = rng.next_u64() as u8;
        }
        std::fs::write(&key, &bytes).map_err(|e| Error::io(&key, "writing the munge key", e))?;
        run(Command::new("chmod").arg("600").arg(&key), "chmod of the munge key")?;
        let sock = dir.join("munge.sock");
        let (ctld_port, d_port) = (free_port()?, free_port()?);
        let d = dir.display();
        let conf = format!(
            "ClusterName=swatchtest\nSlurmctldHost={node}(127.0.0.1)\nSlurmUser=root\nSlurmdUser=root\n\
             SlurmctldPort={ctld_port}\nSlurmdPort={d_port}\nAuthType=auth/munge\nCredType=cred/munge\nAuthInfo=socket={sock}\n\
             StateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\nSlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/slurmctld.log\nSlurmdLogFile={d}/slurmd.log\nProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
             SelectType=select/cons_tres\nSelectTypeParameters=CR_CPU\nSchedulerType=sched/backfill\n\
             JobCompType=jobcomp/filetxt\nJobCompLoc={d}/jobcomp.log\n\
             AccountingStorageType=accounting_storage/none\nJobAcctGatherType=jobacct_gather/none\nMpiDefault=none\n\
             ReturnToService=2\nMinJobAge=60\nSlurmdTimeout={slurmd_timeout_s}\nKillWait=5\nJobRequeue=1\n\
             PreemptType=preempt/partition_prio\nPreemptMode=REQUEUE\n\
             NodeName={node} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN\n\
             PartitionName=swatch Nodes={node} Default=YES MaxTime=INFINITE State=UP PriorityTier=1\n\
             PartitionName=scavenger Nodes={node} MaxTime=INFINITE State=UP PriorityTier=1 PreemptMode=CANCEL\n\
             PartitionName=urgent Nodes={node} MaxTime=INFINITE State=UP PriorityTier=2\n",
            sock = sock.display()
        );
        let conf_path = dir.join("slurm.conf");
        std::fs::write(&conf_path, conf).map_err(|e| Error::io(&conf_path, "writing slurm.conf", e))?;
        let cluster = Self { dir: dir.to_path_buf(), conf: conf_path.clone(), node: node.clone(), partition: "swatch".into(), urgent: "urgent".into(), scavenger: "scavenger".into() };
        // From here on Drop stops whatever was started.
        run(
            Command::new(MUNGED)
                .arg("--force")
                .arg(format!("--key-file={}", key.display()))
                .arg(format!("--socket={}", sock.display()))
                .arg(format!("--pid-file={}/munged.pid", d))
                .arg(format!("--log-file={}/munged.log", d))
                .arg(format!("--seed-file={}/munged.seed", d)),
            "starting munged",
        )?;
        run(Command::new(SLURMCTLD).arg("-f").arg(&conf_path).arg("-i"), "starting slurmctld")?;
        cluster.start_slurmd()?;
        cluster.wait_for_node(&["idle"], Duration::from_secs(60))?;
        Ok(cluster)
    }

    /// Starts the node's slurmd (at the start, and again after [`Self::kill_node`]).
    pub fn start_slurmd(&self) -> Result<()> {
        run(Command::new(SLURMD).arg("-f").arg(&self.conf).arg("-N").arg(&self.node), "starting slurmd")
    }

    /// The node's state as sinfo prints it (`idle`, `mixed`, `allocated`, `down*`, ...; one
    /// line a partition, the same state in each).
    pub fn node_state(&self) -> String {
        let out = self.client("sinfo", &["-h", "-N", "-p", &self.partition, "-o", "%T"]).unwrap_or_default();
        out.lines().next().unwrap_or("").trim().to_string()
    }

    /// Waits until the node's state is one of `states` (asking sinfo every 200 ms for two
    /// seconds, then once a second).
    pub fn wait_for_node(&self, states: &[&str], timeout: Duration) -> Result<String> {
        let t = Instant::now();
        loop {
            let state = self.node_state();
            if states.contains(&state.as_str()) {
                return Ok(state);
            }
            if t.elapsed() > timeout {
                return Err(Error::Usage(format!(
                    "the local Slurm node was not {} within {} s (sinfo: {state:?}); logs in {}",
                    states.join(" or "),
                    timeout.as_secs(),
                    self.dir.display()
                )));
            }
            std::thread::sleep(Duration::from_millis(if t.elapsed() < Duration::from_secs(2) { 200 } else { 1000 }));
        }
    }

    /// The states Slurm recorded at the ends of array task `job_task` (`JOB_TASK`) or of plain
    /// job `job_task`, oldest first (`jobcomp.log`: one line a run, a requeued run included).
    pub fn ended_states(&self, job_task: &str) -> Vec<String> {
        ended_states_in(&std::fs::read_to_string(self.dir.join("jobcomp.log")).unwrap_or_default(), job_task)
    }

    /// Loses the node as a power cut would: SIGKILL to slurmd, then to the slurmstepd of every
    /// job step of this cluster and to the steps' processes (found by their `SLURM_CONF`), so
    /// nobody tells slurmctld anything; returns the processes killed besides slurmd. Start it
    /// again with [`Self::start_slurmd`].
    pub fn kill_node(&self) -> Result<Vec<u32>> {
        let slurmd = pid_in(&self.dir.join("slurmd.pid")).ok_or_else(|| Error::Usage(format!("no slurmd.pid in {}", self.dir.display())))?;
        let conf = format!("SLURM_CONF={}", self.conf.display());
        let mut steps = Vec::new();
        let mut stepds = Vec::new();
        for e in std::fs::read_dir("/proc").map_err(|e| Error::io("/proc", "listing processes", e))?.flatten() {
            let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else { continue };
            let environ = std::fs::read(format!("/proc/{pid}/environ")).unwrap_or_default();
            if !environ.split(|&b| b == 0).any(|v| v == conf.as_bytes()) || environ.split(|&b| b == 0).all(|v| !v.starts_with(b"SLURM_JOB_ID=")) {
                continue;
            }
            steps.push(pid);
            let parent = std::fs::read_to_string(format!("/proc/{pid}/stat"))
                .ok()
                .and_then(|s| s.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().nth(1).and_then(|p| p.parse::<u32>().ok())));
            if let Some(ppid) = parent {
                if std::fs::read_to_string(format!("/proc/{ppid}/comm")).is_ok_and(|c| c.trim() == "slurmstepd") && !stepds.contains(&ppid) {
                    stepds.push(ppid);
                }
            }
        }
        let kill = |pid: u32| run(Command::new("kill").arg("-KILL").arg(pid.to_string()), "kill -KILL");
        kill(slurmd)?;
        for &pid in stepds.iter().chain(&steps) {
            let _ = kill(pid); // a step may have ended meanwhile
        }
        Ok(stepds.into_iter().chain(steps).collect())
    }

    /// The `slurm.conf` clients must be given (`SLURM_CONF`).
    pub fn conf(&self) -> &Path {
        &self.conf
    }

    /// A command for a Slurm client (or swatch) talking to this cluster.
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// Runs a Slurm client against this cluster; its stdout.
    pub fn client(&self, program: &str, args: &[&str]) -> Result<String> {
        let out = self.command(program).args(args).output().map_err(|e| Error::Usage(format!("{program}: {e}")))?;
        if !out.status.success() {
            return Err(Error::Usage(format!("{program} {} failed: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim())));
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }

    /// The last lines of the daemons' logs (for failure messages).
    pub fn log_tail(&self) -> String {
        let mut s = String::new();
        for log in ["slurmctld.log", "slurmd.log"] {
            let text = std::fs::read_to_string(self.dir.join(log)).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            s.push_str(&format!("--- {log}\n{}\n", lines[lines.len().saturating_sub(15)..].join("\n")));
        }
        s
    }
}

/// The `JobState`s of `job_task` (`JOB_TASK` of an array task, or a plain job id) in the lines
/// of a `jobcomp/filetxt` log (`JobId=N ... JobState=S ... [ArrayJobId=J ArrayTaskId=T] ...`).
fn ended_states_in(log: &str, job_task: &str) -> Vec<String> {
    log.lines()
        .filter_map(|line| {
            let field = |k: &str| line.split_whitespace().find_map(|f| f.strip_prefix(k).and_then(|v| v.strip_prefix('=')));
            let id = match (field("ArrayJobId"), field("ArrayTaskId")) {
                (Some(j), Some(t)) => format!("{j}_{t}"),
                _ => field("JobId")?.to_string(),
            };
            (id == job_task).then(|| field("JobState").unwrap_or("").to_string())
        })
        .collect()
}

fn pid_in(path: &Path) -> Option<u32> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

impl Drop for LocalCluster {
    fn drop(&mut self) {
        // Jobs first (their steps outlive slurmd), then slurmd, the controller, munge.
        for p in [&self.partition, &self.scavenger, &self.urgent] {
            let _ = self.command("scancel").args(["--quiet", "--partition", p]).status();
        }
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(10)
            && self.client("squeue", &["-h", "-o", "%i"]).is_ok_and(|s| !s.trim().is_empty())
        {
            std::thread::sleep(Duration::from_millis(200));
        }
        for name in ["slurmd", "slurmctld", "munged"] {
            let Some(pid) = pid_in(&self.dir.join(format!("{name}.pid"))) else { continue };
            let _ = Command::new("kill").arg("-TERM").arg(pid.to_string()).status();
            let t = Instant::now();
            while Path::new(&format!("/proc/{pid}/status")).exists()
                && !std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default().contains("State:\tZ")
                && t.elapsed() < Duration::from_secs(10)
            {
                std::thread::sleep(Duration::from_millis(50));
            }
            if t.elapsed() >= Duration::from_secs(10) {
                let _ = Command::new("kill").arg("-KILL").arg(pid.to_string()).status();
            }
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn job_ends_are_read_per_array_task_and_per_job() {
        // Lines as jobcomp/filetxt of 22.05 writes them (shortened): array task 1_0 is job 2,
        // 1_1 job 1 (the array's own record goes to its last task).
        let log = "JobId=2 UserId=root(0) GroupId=root(0) Name=swatch JobState=PREEMPTED Partition=swatch TimeLimit=10 ArrayJobId=1 ArrayTaskId=0 DerivedExitCode=0:0 ExitCode=0:0\n\
                   JobId=3 UserId=root(0) GroupId=root(0) Name=wrap JobState=COMPLETED Partition=urgent TimeLimit=UNLIMITED DerivedExitCode=0:0 ExitCode=0:0\n\
                   JobId=1 UserId=root(0) GroupId=root(0) Name=swatch JobState=TIMEOUT Partition=swatch TimeLimit=1 ArrayJobId=1 ArrayTaskId=1 DerivedExitCode=0:0 ExitCode=0:0\n\
                   JobId=2 UserId=root(0) GroupId=root(0) Name=swatch JobState=COMPLETED Partition=swatch TimeLimit=10 ArrayJobId=1 ArrayTaskId=0 DerivedExitCode=0:0 ExitCode=0:0\n";
        assert_eq!(ended_states_in(log, "1_0"), ["PREEMPTED", "COMPLETED"]);
        assert_eq!(ended_states_in(log, "1_1"), ["TIMEOUT"]);
        assert_eq!(ended_states_in(log, "3"), ["COMPLETED"]);
        // An array task's raw job id is not its name; unknown ids have no ends.
        assert!(ended_states_in(log, "2").is_empty() && ended_states_in(log, "1").is_empty() && ended_states_in(log, "9_0").is_empty());
    }
}
