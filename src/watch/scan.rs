//! When is a capture complete? `capture.toml` exists, the newest modification time of any
//! file in the folder (recursively) is older than the settle time, and the file set (names,
//! sizes, modification times) is the same as at the previous observation.
//!
//! Growth: a capture already journalled done or failed (the caller says which) is not walked
//! again while its folders' metadata (inode, mtime, ctime of the capture folder and each
//! sub-folder) is unchanged, no file event named it ([`DirtyCaptures`]) and its last walk is
//! younger than [`FULL_WALK_EVERY`]; its previous observation and version are reused. A file
//! rewritten in place changes no folder's metadata: that is caught by the file event, or on a
//! share without events by the walk every [`FULL_WALK_EVERY`].

use std::collections::{HashMap, HashSet};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// How often a finished capture whose folders look unchanged is walked all the same.
pub const FULL_WALK_EVERY: Duration = Duration::from_secs(60);

/// One observation of a capture folder.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Snapshot {
    /// (relative path, size, mtime in ns since the epoch), sorted.
    pub files: Vec<(String, u64, u128)>,
    /// Newest modification time seen (files and folders).
    pub newest: SystemTime,
    /// Whether `capture.toml` is there.
    pub has_toml: bool,
    /// Symbolic links inside that loop (ELOOP) or lead back to a folder above them: not
    /// followed (relative paths).
    pub loops: Vec<String>,
}

/// A folder's identity and change times: (inode, mtime ns, ctime ns), all from one `stat`.
type FolderStamp = (u64, i128, i128);

fn folder_stamp(meta: &std::fs::Metadata) -> FolderStamp {
    (
        meta.ino(),
        meta.mtime() as i128 * 1_000_000_000 + meta.mtime_nsec() as i128,
        meta.ctime() as i128 * 1_000_000_000 + meta.ctime_nsec() as i128,
    )
}

impl Snapshot {
    /// Reads the folder; `None` when it vanished or a file went away while it was read.
    pub fn observe(dir: &Path) -> Option<Self> {
        Self::observe_with_folders(dir).map(|(s, _)| s)
    }

    /// [`Self::observe`], with the stamp of every folder walked (the capture folder first).
    fn observe_with_folders(dir: &Path) -> Option<(Self, Vec<(PathBuf, FolderStamp)>)> {
        let mut files = Vec::new();
        let meta = std::fs::metadata(dir).ok()?;
        let mut newest = meta.modified().ok()?;
        let mut walked = Walk {
            root: dir,
            ancestors: vec![(meta.dev(), meta.ino())],
            loops: Vec::new(),
            folders: vec![(dir.to_path_buf(), folder_stamp(&meta))],
        };
        walked.walk(dir, &mut files, &mut newest)?;
        files.sort();
        let has_toml = dir.join("capture.toml").is_file();
        Some((Self { files, newest, has_toml, loops: walked.loops }, walked.folders))
    }

    /// The version of the capture: a 64-bit FNV-1a hash of the file set, as 16 hex digits.
    pub fn version(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for &b in bytes {
                h ^= b as u64;
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        for (name, size, mtime) in &self.files {
            eat(name.as_bytes());
            eat(&[0]);
            eat(&size.to_le_bytes());
            eat(&mtime.to_le_bytes());
        }
        format!("{h:016x}")
    }

    /// When the capture will have been quiet for `settle`.
    pub fn settles_at(&self, settle: Duration) -> SystemTime {
        self.newest + settle
    }
}

/// A walk through one capture folder: the folders above the current one (device, inode), so
/// that a link back to one of them is seen as a loop instead of followed.
struct Walk<'a> {
    root: &'a Path,
    ancestors: Vec<(u64, u64)>,
    loops: Vec<String>,
    /// Every folder walked with its stamp (the capture folder first).
    folders: Vec<(PathBuf, FolderStamp)>,
}

impl Walk<'_> {
    fn walk(&mut self, dir: &Path, files: &mut Vec<(String, u64, u128)>, newest: &mut SystemTime) -> Option<()> {
        for entry in std::fs::read_dir(dir).ok()? {
            let entry = entry.ok()?;
            let path = entry.path();
            let rel = path.strip_prefix(self.root).unwrap_or(&path).to_string_lossy().into_owned();
            let meta = match std::fs::metadata(&path) {
                Ok(m) => m,
                Err(e) if e.raw_os_error() == Some(rustix::io::Errno::LOOP.raw_os_error()) => {
                    // A link that loops on itself: recorded as the link, not followed.
                    self.loops.push(rel.clone());
                    std::fs::symlink_metadata(&path).ok()?
                }
                Err(_) => return None, // vanished meanwhile
            };
            let mtime = meta.modified().ok()?;
            if mtime > *newest {
                *newest = mtime;
            }
            let id = (meta.dev(), meta.ino());
            if meta.is_dir() && self.ancestors.contains(&id) {
                self.loops.push(rel.clone());
            } else if meta.is_dir() {
                self.folders.push((path.clone(), folder_stamp(&meta)));
                self.ancestors.push(id);
                self.walk(&path, files, newest)?;
                self.ancestors.pop();
                continue;
            }
            let ns = mtime.duration_since(UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
            files.push((rel, meta.len(), ns));
        }
        Some(())
    }
}

/// A capture ready to be processed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ready {
    /// Capture name (folder name).
    pub name: String,
    /// The capture folder.
    pub dir: PathBuf,
    /// Its version (file-set hash).
    pub version: String,
}

/// The outcome of one scan of the inbox.
#[derive(Debug, Default)]
pub struct ScanResult {
    /// Complete captures (stable between two observations and settled).
    pub ready: Vec<Ready>,
    /// Captures with capture.toml that are not complete yet.
    pub pending: usize,
    /// The earliest time a rescan may find more complete (a pending capture settles, or a
    /// first observation needs confirming).
    pub next_check: Option<SystemTime>,
    /// Capture folders observed for the first time.
    pub new: Vec<String>,
    /// Folders of the inbox not taken as captures, and why.
    pub ignored: Vec<Ignored>,
    /// Captures with symbolic-link loops inside (name, the links not followed).
    pub loops: Vec<(String, Vec<String>)>,
    /// Captures whose previous observation was reused without walking them (finished, folders unchanged).
    pub reused: usize,
}

/// A folder of the inbox that is not a capture.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ignored {
    /// Its name (invalid UTF-8 replaced by U+FFFD).
    pub name: String,
    /// Why, for the log.
    pub why: &'static str,
}

/// Capture names file events touched since the last scan (filled by the file watcher's
/// callback, emptied by [`Scanner::scan_skipping`]).
#[derive(Clone, Debug, Default)]
pub struct DirtyCaptures(Arc<Mutex<(HashSet<String>, bool)>>);

impl DirtyCaptures {
    /// Notes an event on `path`, a path inside `inbox`; a path outside it (or an event
    /// without paths) marks every capture.
    pub fn note(&self, inbox: &Path, path: Option<&Path>) {
        let mut d = self.0.lock().unwrap_or_else(|p| p.into_inner());
        match path.and_then(|p| p.strip_prefix(inbox).ok()).and_then(|r| r.components().next()) {
            Some(first) => {
                d.0.insert(first.as_os_str().to_string_lossy().into_owned());
            }
            None => d.1 = true,
        }
    }

    /// The names noted and whether everything is, emptied.
    fn take(&self) -> (HashSet<String>, bool) {
        std::mem::take(&mut *self.0.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

/// What the scanner keeps of a capture besides its snapshot, to skip walking it.
#[derive(Debug)]
struct Walked {
    version: String,
    folders: Vec<(PathBuf, FolderStamp)>,
    at: Instant,
}

/// Remembers the last observation of every capture folder.
#[derive(Debug, Default)]
pub struct Scanner {
    last: HashMap<String, Snapshot>,
    walked: HashMap<String, Walked>,
    dirty: DirtyCaptures,
}

impl Scanner {
    /// The set file events note touched captures in.
    pub fn dirty(&self) -> DirtyCaptures {
        self.dirty.clone()
    }

    /// Scans `inbox` (its sub-folders, not hidden ones) once, walking every capture.
    pub fn scan(&mut self, inbox: &Path, settle: Duration, confirm: Duration) -> ScanResult {
        self.scan_skipping(inbox, settle, confirm, &|_, _| false)
    }

    /// [`Self::scan`], reusing the previous observation of captures at a version `finished`
    /// says is done or failed while their folders are unchanged (see the module's comment).
    pub fn scan_skipping(&mut self, inbox: &Path, settle: Duration, confirm: Duration, finished: &dyn Fn(&str, &str) -> bool) -> ScanResult {
        let now = SystemTime::now();
        let mut out = ScanResult::default();
        let mut seen = HashMap::new();
        let mut walked = HashMap::new();
        let (dirty, all_dirty) = self.dirty.take();
        let Ok(entries) = std::fs::read_dir(inbox) else { return out };
        let mut dirs: Vec<(String, PathBuf)> = Vec::new();
        for e in entries.flatten() {
            let path = e.path();
            if !path.is_dir() {
                continue;
            }
            match e.file_name().to_str() {
                Some(n) if n.starts_with('.') => {
                    out.ignored.push(Ignored { name: n.to_string(), why: "its name begins with a dot (hidden folders are never captures)" })
                }
                Some(n) => dirs.push((n.to_string(), path)),
                None => out.ignored.push(Ignored {
                    name: e.file_name().to_string_lossy().into_owned(),
                    why: "its name is not valid UTF-8 (package and journal names are text): rename the folder",
                }),
            }
        }
        dirs.sort();
        for (name, dir) in dirs {
            if !all_dirty && !dirty.contains(&name) {
                if let Some(w) = self.walked.remove(&name).filter(|w| self.unchanged(&name, w, finished)) {
                    if let Some(snap) = self.last.remove(&name) {
                        out.reused += 1;
                        out.ready.push(Ready { name: name.clone(), dir: dir.clone(), version: w.version.clone() });
                        walked.insert(name.clone(), w);
                        seen.insert(name, snap);
                        continue;
                    }
                }
            }
            let Some((snap, folders)) = Snapshot::observe_with_folders(&dir) else { continue };
            if !snap.loops.is_empty() {
                out.loops.push((name.clone(), snap.loops.clone()));
            }
            if !self.last.contains_key(&name) {
                out.new.push(name.clone());
            }
            if !snap.has_toml {
                seen.insert(name, snap);
                continue;
            }
            let settled = snap.settles_at(settle) <= now;
            let stable = self.last.get(&name) == Some(&snap);
            if settled && stable {
                let version = snap.version();
                out.ready.push(Ready { name: name.clone(), dir: dir.clone(), version: version.clone() });
                walked.insert(name.clone(), Walked { version, folders, at: Instant::now() });
            } else {
                out.pending += 1;
                let at = if settled { now + confirm } else { snap.settles_at(settle).max(now + confirm) };
                out.next_check = Some(out.next_check.map_or(at, |t: SystemTime| t.min(at)));
            }
            seen.insert(name, snap);
        }
        self.last = seen;
        self.walked = walked;
        out
    }

    /// Whether the capture `name` last walked as `w` can be taken as it was without walking it.
    fn unchanged(&self, name: &str, w: &Walked, finished: &dyn Fn(&str, &str) -> bool) -> bool {
        w.at.elapsed() < FULL_WALK_EVERY
            && finished(name, &w.version)
            && w.folders.iter().all(|(p, stamp)| std::fs::metadata(p).is_ok_and(|m| m.is_dir() && folder_stamp(&m) == *stamp))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        crate::test_support::scratch_dir("scan", name)
    }

    fn capture(inbox: &Path, name: &str) {
        let dir = inbox.join(name).join("exemplar");
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(inbox.join(name).join("capture.toml"), "x").unwrap();
        std::fs::write(dir.join("IMG_0001.jpg"), "jpeg").unwrap();
    }

    #[test]
    fn finished_captures_are_not_walked_until_a_folder_or_an_event_changes() {
        let inbox = tmp("skip");
        capture(&inbox, "a");
        capture(&inbox, "b");
        let (z, c) = (Duration::ZERO, Duration::ZERO);
        let mut s = Scanner::default();
        s.scan(&inbox, z, c);
        let first = s.scan(&inbox, z, c);
        assert_eq!(first.ready.len(), 2);
        let version_a = first.ready[0].version.clone();
        let done = |n: &str, v: &str| n == "a" && v == version_a;
        let again = s.scan_skipping(&inbox, z, c, &done);
        assert_eq!((again.reused, again.ready.len()), (1, 2), "a reused, b walked");
        assert_eq!(again.ready[0].version, version_a);
        // A new file in a sub-folder changes that folder's mtime: a is walked again.
        std::thread::sleep(Duration::from_millis(20));
        std::fs::write(inbox.join("a/exemplar/IMG_0002.jpg"), "more").unwrap();
        let changed = s.scan_skipping(&inbox, z, c, &done);
        assert_eq!(changed.reused, 0);
        assert!(changed.ready.iter().all(|r| r.name != "a"), "a changed: pending until seen twice the same");
        let settled = s.scan_skipping(&inbox, z, c, &done);
        let a = settled.ready.iter().find(|r| r.name == "a").expect("a ready again");
        assert_ne!(a.version, version_a);
        // A file rewritten in place changes no folder: only the event makes a walk.
        let done_now = |n: &str, _: &str| n == "a";
        s.scan_skipping(&inbox, z, c, &done_now);
        assert_eq!(s.scan_skipping(&inbox, z, c, &done_now).reused, 1);
        std::fs::write(inbox.join("a/capture.toml"), "rewritten").unwrap();
        assert_eq!(s.scan_skipping(&inbox, z, c, &done_now).reused, 1, "no folder changed, no event");
        s.dirty().note(&inbox, Some(&inbox.join("a/capture.toml")));
        let evented = s.scan_skipping(&inbox, z, c, &done_now);
        assert_eq!(evented.reused, 0);
        assert!(evented.ready.iter().all(|r| r.name != "a"), "its file set changed: pending");
        std::fs::remove_dir_all(&inbox).unwrap();
    }
}
