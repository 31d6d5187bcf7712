//! Claims on capture versions, safe across hosts sharing an outbox over NFS.
//!
//! A claim is a file `OUTBOX/.claims/<name>.<attempt>.claim` created with O_EXCL
//! (`create_new`; atomic on NFSv3 and later, unlike `flock`, which is not trusted across
//! hosts), holding the writer's tag (`crate::owner`), the time and the version worked on. It is
//! per capture *name*, whatever the version: two versions of one capture never race on
//! `OUTBOX/<name>/`. `<name>` is `owner::name_part` (long names and names with `~` shortened to
//! fit NAME_MAX). Claims of older outboxes (`<name>-<version>.<attempt>.claim`) are removed by
//! [`remove_dead`] once their holder is dead. The holder also keeps an
//! `flock` on it, which tells a process on the *same* host whether the holder still runs. A
//! claim whose holder is dead is taken over by creating the next attempt, again with O_EXCL,
//! so of two processes that both judge attempt N dead exactly one gets N+1. Whether a holder
//! is dead:
//! - same host: its `flock` can be taken (the kernel dropped it with the process);
//! - a Slurm task: this process is the same array task run again (Slurm runs one instance of
//!   a task at a time), or the scheduler no longer lists that task as running ([`TaskQueue`]);
//! - otherwise (a local daemon on another host): it is taken as alive.
//!
//! The holder journals `done`/`failed` before it removes its claim, and every new holder reads
//! the journal after taking the claim, so a version finished meanwhile is not redone.

use std::fs::{File, TryLockError};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::owner::{Owner, SlurmTask};

/// What the scheduler says about a Slurm task that holds a claim or wrote a staging folder.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TaskLiveness {
    /// Running (or starting, completing, suspended): it may still write.
    Running,
    /// Not running: finished, cancelled, requeued and waiting, or unknown to the scheduler.
    NotRunning,
    /// The scheduler could not be asked.
    Unknown,
}

/// Asks the scheduler whether Slurm tasks are running.
pub trait TaskQueue {
    /// The state of `task`.
    fn liveness(&self, task: &SlurmTask) -> TaskLiveness;
}

/// No scheduler: a Slurm task's liveness is unknown (its claims are left alone).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoScheduler;

impl TaskQueue for NoScheduler {
    fn liveness(&self, _task: &SlurmTask) -> TaskLiveness {
        TaskLiveness::Unknown
    }
}

/// Whether a writer of the outbox may still be writing.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Holder {
    /// It may: leave its claim or staging folder alone.
    Alive,
    /// It cannot be: its claim may be taken over, its staging folder removed.
    Dead,
}

/// Judges `other` from this process (`me`) without its lock file: same host by PID, a Slurm
/// task through the scheduler, anything else alive.
pub fn judge(other: &Owner, me: &Owner, queue: &dyn TaskQueue) -> Holder {
    if other.slurm.is_some() && other.slurm == me.slurm && other.pid != me.pid {
        return Holder::Dead; // an earlier run of this very task
    }
    if other.host == me.host && Path::new("/proc/self").exists() {
        // A zombie (killed, not reaped yet: a job's child whose daemon died) writes no more.
        let state = std::fs::read_to_string(format!("/proc/{}/stat", other.pid))
            .ok()
            .and_then(|s| s.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().next().map(str::to_string)));
        return match state.as_deref() {
            None | Some("Z" | "X") => Holder::Dead,
            Some(_) => Holder::Alive,
        };
    }
    match &other.slurm {
        Some(t) => match queue.liveness(t) {
            TaskLiveness::NotRunning => Holder::Dead,
            TaskLiveness::Running | TaskLiveness::Unknown => Holder::Alive,
        },
        None => Holder::Alive,
    }
}

/// A claim held by this process; [`Claim::release`] removes it.
#[derive(Debug)]
pub struct Claim {
    path: PathBuf,
    _file: File,
}

impl Claim {
    /// The claim file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Removes the claim (after the journal line that ends the work on it).
    pub fn release(self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The result of trying to claim a capture version.
#[derive(Debug)]
pub enum Claimed {
    /// This process holds the claim.
    Taken(Claim),
    /// A live process holds it (its tag, for the log).
    Busy(String),
}

/// Attempt numbers of the claims on `prefix` (`<name>.`) in `dir`, ascending.
fn attempts(dir: &Path, prefix: &str) -> Result<Vec<u64>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, "listing the claims", e))?;
    let mut out: Vec<u64> = entries
        .flatten()
        .filter_map(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n.strip_prefix(prefix)?.strip_suffix(".claim")?.parse().ok()
        })
        .collect();
    out.sort_unstable();
    Ok(out)
}

/// How old an unreadable claim must be before it counts as abandoned between its creation and
/// its first write.
const UNWRITTEN_CLAIM_S: u64 = 60;

fn holder_of(path: &Path, me: &Owner, queue: &dyn TaskQueue) -> (Holder, String) {
    let Ok(mut f) = std::fs::OpenOptions::new().read(true).write(true).open(path) else {
        return (Holder::Dead, "gone".into()); // removed by its finisher meanwhile
    };
    let mut text = String::new();
    let _ = f.read_to_string(&mut text);
    let owner = text.split_whitespace().next().and_then(|t| Owner::parse_tag(t, &me.host));
    let desc = owner.as_ref().map(Owner::tag).unwrap_or_else(|| "an unwritten claim".into());
    let same_host = owner.as_ref().is_none_or(|o| o.host == me.host);
    if same_host {
        // The flock answers for a holder on this host; an unwritten claim of another host's
        // process shows up as lockable too, so the age decides for those.
        match f.try_lock() {
            Err(TryLockError::WouldBlock) => return (Holder::Alive, desc),
            Ok(()) if owner.is_some() => return (Holder::Dead, desc),
            _ => {}
        }
    }
    match owner {
        Some(o) => (judge(&o, me, queue), desc),
        None => {
            let old = std::fs::metadata(path)
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok())
                .is_some_and(|age| age.as_secs() > UNWRITTEN_CLAIM_S);
            (if old { Holder::Dead } else { Holder::Alive }, desc)
        }
    }
}

/// Claims the capture `name` (to work on `version`) in the claims folder `dir` for `me`.
pub fn claim(dir: &Path, name: &str, version: &str, me: &Owner, queue: &dyn TaskQueue) -> Result<Claimed> {
    let prefix = format!("{}.", crate::owner::name_part(name));
    for _ in 0..16 {
        let existing = attempts(dir, &prefix)?;
        let next = match existing.last() {
            None => 0,
            Some(&n) => match holder_of(&dir.join(format!("{prefix}{n}.claim")), me, queue) {
                (Holder::Alive, who) => return Ok(Claimed::Busy(who)),
                (Holder::Dead, _) => n + 1,
            },
        };
        let path = dir.join(format!("{prefix}{next}.claim"));
        match std::fs::OpenOptions::new().read(true).write(true).create_new(true).open(&path) {
            Ok(mut f) => {
                let _ = f.try_lock();
                let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
                if let Err(e) = writeln!(f, "{} {} {version}", me.tag(), now.as_millis()).and_then(|()| f.sync_data()) {
                    // An unwritten claim would read as a live holder's for a minute.
                    let _ = std::fs::remove_file(&path);
                    return Err(Error::io(&path, "writing the claim", e));
                }
                for n in existing {
                    let _ = std::fs::remove_file(dir.join(format!("{prefix}{n}.claim")));
                }
                return Ok(Claimed::Taken(Claim { path, _file: f }));
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue, // someone was faster: look again
            Err(e) => return Err(Error::io(&path, "creating the claim", e)),
        }
    }
    Ok(Claimed::Busy("contended".into()))
}

/// Removes the claims in `dir` whose holder is dead (at start-up: claims of processes killed
/// meanwhile, and of older outboxes, whose names no holder looks for any more); returns how
/// many.
pub fn remove_dead(dir: &Path, me: &Owner, queue: &dyn TaskQueue) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    let mut removed = 0;
    for e in entries.flatten() {
        let path = e.path();
        if path.extension().is_some_and(|x| x == "claim") && holder_of(&path, me, queue).0 == Holder::Dead && std::fs::remove_file(&path).is_ok() {
            removed += 1;
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Fixed(TaskLiveness);
    impl TaskQueue for Fixed {
        fn liveness(&self, _t: &SlurmTask) -> TaskLiveness {
            self.0
        }
    }

    fn tmp(name: &str) -> PathBuf {
        crate::test_support::scratch_dir("claim", name)
    }

    #[test]
    fn one_holder_at_a_time_and_dead_holders_are_taken_over() {
        let dir = tmp("basic");
        let me = Owner::this();
        let Claimed::Taken(c) = claim(&dir, "cap", "v1", &me, &NoScheduler).unwrap() else { panic!("first claim") };
        // The same process asking again (another worker thread): the flock is held, so busy.
        assert!(matches!(claim(&dir, "cap", "v1", &me, &NoScheduler).unwrap(), Claimed::Busy(_)));
        // Another version of the same capture waits too: one name, one holder.
        assert!(matches!(claim(&dir, "cap", "v2", &me, &NoScheduler).unwrap(), Claimed::Busy(_)));
        // Another capture is independent.
        assert!(matches!(claim(&dir, "cap2", "v1", &me, &NoScheduler).unwrap(), Claimed::Taken(_)));
        assert!(std::fs::read_to_string(c.path()).unwrap().trim_end().ends_with(" v1"), "the version is in the claim");
        c.release();
        // A claim left by a dead process of this host: taken over as attempt 1.
        std::fs::write(dir.join("cap.0.claim"), "999999999@nohost-here 0\n").unwrap();
        let other = Owner { host: "nohost-here".into(), ..me.clone() };
        assert_eq!(judge(&Owner { pid: 999_999_999, ..other.clone() }, &other, &NoScheduler), Holder::Dead);
        // From this host's point of view a claim of another host without Slurm stays alive.
        assert!(matches!(claim(&dir, "cap", "v1", &me, &NoScheduler).unwrap(), Claimed::Busy(_)));
        let Claimed::Taken(c) = claim(&dir, "cap", "v1", &other, &NoScheduler).unwrap() else { panic!("takeover") };
        assert!(c.path().ends_with("cap.1.claim"));
        assert!(!dir.join("cap.0.claim").exists(), "the dead attempt is cleared");
        drop(c);
        // An old outbox's claim of a dead process is swept; a live one (ours, flocked) stays.
        let Claimed::Taken(live) = claim(&dir, "cap3", "v", &me, &NoScheduler).unwrap() else { panic!("cap3") };
        std::fs::write(dir.join("old-0123456789abcdef.0.claim"), "4000000000 0\n").unwrap();
        assert_eq!(remove_dead(&dir, &me, &NoScheduler), 1 + 1, "the old claim and cap2's, dropped unreleased");
        assert!(live.path().exists() && !dir.join("old-0123456789abcdef.0.claim").exists());
        // A name too long for a claim file whole gets a shortened one.
        let long = "n".repeat(250);
        let Claimed::Taken(l) = claim(&dir, &long, "v", &me, &NoScheduler).unwrap() else { panic!("long name") };
        assert!(l.path().file_name().unwrap().len() < 255);
    }

    #[test]
    fn slurm_holders_are_judged_by_the_scheduler_and_by_task_identity() {
        let dir = tmp("slurm");
        let me = Owner { pid: 1, host: "node-a".into(), slurm: Some(SlurmTask { job: 7, task: 3 }) };
        std::fs::write(dir.join("cap.4.claim"), "555@node-b@slurm8_1 0\n").unwrap();
        assert!(matches!(claim(&dir, "cap", "v", &me, &Fixed(TaskLiveness::Running)).unwrap(), Claimed::Busy(_)));
        assert!(matches!(claim(&dir, "cap", "v", &me, &Fixed(TaskLiveness::Unknown)).unwrap(), Claimed::Busy(_)));
        let Claimed::Taken(c) = claim(&dir, "cap", "v", &me, &Fixed(TaskLiveness::NotRunning)).unwrap() else { panic!() };
        assert!(c.path().ends_with("cap.5.claim"));
        drop(c);
        // The same array task run again (requeued) on another node takes its own claim over.
        let rerun = Owner { pid: 2, host: "node-c".into(), slurm: me.slurm.clone() };
        assert_eq!(judge(&me, &rerun, &Fixed(TaskLiveness::Running)), Holder::Dead);
    }
}
