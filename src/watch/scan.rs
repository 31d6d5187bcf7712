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
}

impl Snapshot {
    /// Reads the folder; `None` when it vanished or a file went away while it was read.
    pub fn observe(dir: &Path) -> Option<Self> {
        let mut files = Vec::new();
        let mut newest = std::fs::metadata(dir).ok()?.modified().ok()?;
        walk(dir, dir, &mut files, &mut newest)?;
        files.sort();
        let has_toml = dir.join("capture.toml").is_file();
        Some(Self { files, newest, has_toml })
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

fn walk(root: &Path, dir: &Path, files: &mut Vec<(String, u64, u128)>, newest: &mut SystemTime) -> Option<()> {
    for entry in std::fs::read_dir(dir).ok()? {
        let entry = entry.ok()?;
        let path = entry.path();
        let meta = std::fs::metadata(&path).ok()?;
        let mtime = meta.modified().ok()?;
        if mtime > *newest {
            *newest = mtime;
        }
        if meta.is_dir() {
            walk(root, &path, files, newest)?;
        } else {
            let rel = path.strip_prefix(root).unwrap_or(&path).to_string_lossy().into_owned();
            let ns = mtime.duration_since(UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
            files.push((rel, meta.len(), ns));
        }
    }
    Some(())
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
        let mut dirs: Vec<PathBuf> = entries
            .flatten()
            .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        dirs.sort();
        for dir in dirs {
            let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let Some(snap) = Snapshot::observe(&dir) else { continue };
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
