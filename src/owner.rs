//! Who is writing: the host, the process and, inside a Slurm job, the array task. One place
//! for the tag that staging folders and claims carry (`PID@HOST` or `PID@HOST@slurmJOB_TASK`),
//! so a process on any host of a shared outbox can tell whose leftovers it is looking at.

/// A Slurm array task (or plain job, task 0) as seen from its environment.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SlurmTask {
    /// `SLURM_ARRAY_JOB_ID` (or `SLURM_JOB_ID` outside an array).
    pub job: u64,
    /// `SLURM_ARRAY_TASK_ID` (0 outside an array).
    pub task: u64,
}

impl SlurmTask {
    /// The task this process runs in, from `SLURM_ARRAY_JOB_ID`/`SLURM_ARRAY_TASK_ID`
    /// (or `SLURM_JOB_ID`); `None` outside Slurm.
    pub fn from_env() -> Option<Self> {
        let num = |k: &str| std::env::var(k).ok().and_then(|v| v.trim().parse::<u64>().ok());
        match (num("SLURM_ARRAY_JOB_ID"), num("SLURM_ARRAY_TASK_ID")) {
            (Some(job), Some(task)) => Some(Self { job, task }),
            _ => num("SLURM_JOB_ID").map(|job| Self { job, task: 0 }),
        }
    }

    /// `JOB_TASK`, as squeue prints it.
    pub fn id(&self) -> String {
        format!("{}_{}", self.job, self.task)
    }

    /// Parses `JOB_TASK`.
    pub fn parse(s: &str) -> Option<Self> {
        let (j, t) = s.split_once('_')?;
        Some(Self { job: j.parse().ok()?, task: t.parse().ok()? })
    }
}

/// A writer of the outbox.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Owner {
    /// Process id.
    pub pid: u32,
    /// Host name.
    pub host: String,
    /// The Slurm task, when the process runs inside one.
    pub slurm: Option<SlurmTask>,
}

impl Owner {
    /// This process.
    pub fn this() -> Self {
        Self { pid: std::process::id(), host: hostname(), slurm: SlurmTask::from_env() }
    }

    /// `PID@HOST` or `PID@HOST@slurmJOB_TASK` (host names hold no `@`).
    pub fn tag(&self) -> String {
        match &self.slurm {
            Some(t) => format!("{}@{}@slurm{}", self.pid, self.host, t.id()),
            None => format!("{}@{}", self.pid, self.host),
        }
    }

    /// Parses a tag; a bare `PID` (staging names before host and job were added) is a process
    /// of `local_host`.
    pub fn parse_tag(tag: &str, local_host: &str) -> Option<Self> {
        let mut parts = tag.split('@');
        let pid = parts.next()?.parse().ok()?;
        let host = parts.next().map(str::to_string).unwrap_or_else(|| local_host.to_string());
        let slurm = match parts.next() {
            Some(s) => Some(SlurmTask::parse(s.strip_prefix("slurm")?)?),
            None => None,
        };
        if parts.next().is_some() || host.is_empty() {
            return None;
        }
        Some(Self { pid, host, slurm })
    }
}

/// This machine's host name (for claims, staging names and journal lines).
pub fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "localhost".into())
}

/// The staging folder name for package `name` written by this process: `.NAME.staging-TAG`.
pub fn staging_name(name: &str) -> String {
    format!(".{name}.staging-{}", Owner::this().tag())
}

/// The name an older package is moved to while its replacement is renamed in: `.NAME.old-TAG`.
pub fn set_aside_name(name: &str) -> String {
    format!(".{name}.old-{}", Owner::this().tag())
}

/// The writer of a `.NAME.staging-TAG` / `.NAME.old-TAG` folder.
pub fn staging_owner(folder: &str, local_host: &str) -> Option<Owner> {
    if !folder.starts_with('.') {
        return None;
    }
    let (_, tag) = folder.rsplit_once(".staging-").or_else(|| folder.rsplit_once(".old-"))?;
    Owner::parse_tag(tag, local_host)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_round_trip_and_old_names_are_local() {
        let o = Owner { pid: 42, host: "node-7.cluster".into(), slurm: Some(SlurmTask { job: 1234, task: 5 }) };
        assert_eq!(o.tag(), "42@node-7.cluster@slurm1234_5");
        assert_eq!(Owner::parse_tag(&o.tag(), "x"), Some(o.clone()));
        let local = Owner { pid: 9, host: "ws".into(), slurm: None };
        assert_eq!(Owner::parse_tag(&local.tag(), "x"), Some(local));
        assert_eq!(staging_owner(".cap-1.a.staging-77", "here"), Some(Owner { pid: 77, host: "here".into(), slurm: None }));
        assert_eq!(staging_owner(".cap.old-42@node-7.cluster@slurm1234_5", "x"), Some(o));
        assert_eq!(staging_owner("cap.staging-1", "x"), None);
        assert_eq!(staging_owner(".cap.staging-1@h@slurm12", "x"), None);
        assert_eq!(staging_owner(".cap.staging-x@h", "x"), None);
    }
}
