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

/// Longest capture name the station's own file names (claims, staging folders) carry whole.
pub const NAME_PART_MAX: usize = 120;

/// Bytes of a longer name kept in front of its hash.
const NAME_PART_KEPT: usize = 100;

/// `name` as it appears in the station's own file names: whole when at most
/// [`NAME_PART_MAX`] bytes and free of `~`; else its first 100 bytes, `~` and a 64-bit FNV-1a
/// hash of the whole name (16 hex digits). So `.NAME.staging-TAG` (a tag is at most about 110
/// bytes) and `NAME.ATTEMPT.claim` stay under NAME_MAX (255 bytes) for any folder name, and two
/// names share a part only if a shortened one's hash collides.
pub fn name_part(name: &str) -> String {
    if name.len() <= NAME_PART_MAX && !name.contains('~') {
        return name.to_string();
    }
    let mut cut = NAME_PART_KEPT.min(name.len());
    while !name.is_char_boundary(cut) {
        cut -= 1;
    }
    let hash = name.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3));
    format!("{}~{hash:016x}", &name[..cut])
}

/// The staging folder name for package `name` written by this process: `.NAME.staging-TAG`
/// (NAME: [`name_part`]).
pub fn staging_name(name: &str) -> String {
    format!(".{}.staging-{}", name_part(name), Owner::this().tag())
}

/// The name an older package is moved to while its replacement is renamed in: `.NAME.old-TAG`.
pub fn set_aside_name(name: &str) -> String {
    format!(".{}.old-{}", name_part(name), Owner::this().tag())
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

    #[test]
    fn long_names_and_tildes_are_shortened_to_a_hashed_part_that_fits_name_max() {
        assert_eq!(name_part("cap_01"), "cap_01");
        let long = "é".repeat(127); // 254 bytes, a two-byte character at the cut
        let p = name_part(&long);
        assert!(p.len() <= NAME_PART_KEPT + 17 && p.starts_with("éé"), "{p}");
        // FNV-1a of the bytes, computed the slow way.
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in long.as_bytes() {
            h ^= u64::from(*b);
            h = h.wrapping_mul(0x100_0000_01b3);
        }
        assert!(p.ends_with(&format!("~{h:016x}")), "{p}");
        assert_ne!(name_part(&format!("{long}x")), name_part(&format!("{long}y")), "names differing after the cut");
        assert_ne!(name_part("a~b"), "a~b", "a name with ~ never equals a shortened part");
        let tag = Owner { pid: u32::MAX, host: "h".repeat(64), slurm: Some(SlurmTask { job: u64::MAX, task: u64::MAX }) }.tag();
        assert!(format!(".{p}.staging-{tag}").len() <= 255);
        assert_eq!(staging_owner(&format!(".{p}.staging-{tag}"), "x").map(|o| o.pid), Some(u32::MAX));
    }
}
