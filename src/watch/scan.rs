//! When is a capture complete? `capture.toml` exists, the newest modification time of any
//! file in the folder (recursively) is older than the settle time, and the file set (names,
//! sizes, modification times) is the same as at the previous observation.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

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

impl Snapshot {
    /// Reads the folder; `None` when it vanished or a file went away while it was read.
    pub fn observe(dir: &Path) -> Option<Self> {
        use std::os::unix::fs::MetadataExt;
        let mut files = Vec::new();
        let meta = std::fs::metadata(dir).ok()?;
        let mut newest = meta.modified().ok()?;
        let mut walked = Walk { root: dir, ancestors: vec![(meta.dev(), meta.ino())], loops: Vec::new() };
        walked.walk(dir, &mut files, &mut newest)?;
        files.sort();
        let has_toml = dir.join("capture.toml").is_file();
        Some(Self { files, newest, has_toml, loops: walked.loops })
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
}

impl Walk<'_> {
    fn walk(&mut self, dir: &Path, files: &mut Vec<(String, u64, u128)>, newest: &mut SystemTime) -> Option<()> {
        use std::os::unix::fs::MetadataExt;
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
}

/// A folder of the inbox that is not a capture.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ignored {
    /// Its name (invalid UTF-8 replaced by U+FFFD).
    pub name: String,
    /// Why, for the log.
    pub why: &'static str,
}

/// Remembers the last observation of every capture folder.
#[derive(Debug, Default)]
pub struct Scanner {
    last: HashMap<String, Snapshot>,
}

impl Scanner {
    /// Scans `inbox` (its sub-folders, not hidden ones) once.
    pub fn scan(&mut self, inbox: &Path, settle: Duration, confirm: Duration) -> ScanResult {
        let now = SystemTime::now();
        let mut out = ScanResult::default();
        let mut seen = HashMap::new();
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
            let Some(snap) = Snapshot::observe(&dir) else { continue };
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
                out.ready.push(Ready { name: name.clone(), dir: dir.clone(), version: snap.version() });
            } else {
                out.pending += 1;
                let at = if settled { now + confirm } else { snap.settles_at(settle).max(now + confirm) };
                out.next_check = Some(out.next_check.map_or(at, |t: SystemTime| t.min(at)));
            }
            seen.insert(name, snap);
        }
        self.last = seen;
        out
    }
}
