//! The journal: `OUTBOX/journal.jsonl`, one JSON object per line, appended (O_APPEND, one
//! write per line) and fsynced, shared by every local daemon writing to that outbox; Slurm
//! tasks append to one file per host, `OUTBOX/journal.d/<host>.jsonl`, because O_APPEND is
//! not atomic between NFS clients. Reading merges them all in time order.
//!
//! `{"capture", "version", "state": "claimed"|"done"|"failed", "time" (RFC 3339 UTC),
//!   "unix_ms", "pid", "host", "slurm" (JOB_TASK), "package", "ms", "brdf", "message"}`
//!
//! Growth: a [`Journal`] keeps an index of the finished versions, brought up to date by
//! reading each file only from where it last stopped (so asking whether a version is finished
//! costs the lines appended since, not the whole journal). `journal.jsonl` is compacted
//! ([`Journal::compact`]) at the daemon's start and whenever it has doubled since: rewritten
//! with one line per version (every done/failed line, the last claimed line of a version not
//! finished) to a temporary file, fsynced and renamed over it, under an exclusive `flock` on
//! `OUTBOX/.journal.lock` that every append to `journal.jsonl` holds shared, so no line
//! appended meanwhile is lost. The per-host files of Slurm tasks are never compacted (their
//! writers are on other hosts, where `flock` is not trusted).

use std::collections::{HashMap, HashSet};
use std::io::{Read, Seek, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::owner::{hostname, Owner, SlurmTask};

/// File name of the journal in the outbox.
pub const JOURNAL: &str = "journal.jsonl";

/// Folder of the per-host journal files in the outbox.
pub const JOURNAL_SHARDS: &str = "journal.d";

/// The lock file appends to `journal.jsonl` hold shared and its compaction exclusive.
pub const JOURNAL_LOCK: &str = ".journal.lock";

/// Prefix of the temporary file a compaction writes before renaming it over the journal.
const COMPACT_TEMP: &str = ".journal.compact-";

/// `journal.jsonl` is compacted again while running once it has this many lines more than
/// after the last compaction, and at least as many more as it then had.
const COMPACT_MIN_GROWTH: usize = 1024;

/// A journal line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// Capture name.
    pub capture: String,
    /// Capture version (file-set hash).
    pub version: String,
    /// `claimed`, `done` or `failed`.
    pub state: String,
    /// Wall-clock time, RFC 3339 UTC.
    pub time: String,
    /// Milliseconds since the epoch.
    pub unix_ms: u64,
    /// Process that wrote the line.
    pub pid: u32,
    /// Host that wrote the line.
    pub host: String,
    /// The Slurm array task that wrote the line (`JOB_TASK`), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slurm: Option<String>,
    /// The package folder (done) or the folder holding error.json (failed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub package: Option<String>,
    /// Processing time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ms: Option<f64>,
    /// BRDF summary (done).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub brdf: Option<serde_json::Value>,
    /// The failure (failed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
}

impl Entry {
    /// A line for `capture` at `version` in `state`, stamped now.
    pub fn new(capture: &str, version: &str, state: &str) -> Self {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        Self {
            capture: capture.into(),
            version: version.into(),
            state: state.into(),
            time: rfc3339(now.as_secs()),
            unix_ms: now.as_millis() as u64,
            pid: std::process::id(),
            host: hostname(),
            slurm: SlurmTask::from_env().map(|t| t.id()),
            package: None,
            ms: None,
            brdf: None,
            message: None,
        }
    }

    /// Whether this line ends the work on its version.
    pub fn is_final(&self) -> bool {
        is_final_state(&self.state)
    }
}

/// Whether `state` ends the work on a version.
fn is_final_state(state: &str) -> bool {
    state == "done" || state == "failed"
}

/// The journal as the station's pages show it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JournalView {
    /// The latest line (by time) of each capture, in no particular order.
    pub latest: Vec<Entry>,
    /// Versions whose last word is done.
    pub done: usize,
    /// Versions whose last word is failed.
    pub failed: usize,
    /// Versions claimed and not finished.
    pub claimed: usize,
}

impl JournalView {
    fn from_parts<'a>(latest: Vec<Entry>, states: impl Iterator<Item = &'a str>) -> Self {
        let mut v = Self { latest, ..Self::default() };
        for st in states {
            match st {
                "done" => v.done += 1,
                "failed" => v.failed += 1,
                "claimed" => v.claimed += 1,
                _ => {}
            }
        }
        v
    }

    /// The view of `entries` (every line, in time order), by the rules [`Journal::view`] reads
    /// the files with.
    pub fn of_entries(entries: &[Entry]) -> Self {
        let mut index = Index::default();
        for e in entries {
            index.note(e.clone());
        }
        index.view()
    }
}

/// What one compaction did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Compaction {
    /// Lines of `journal.jsonl` before.
    pub before: usize,
    /// Lines after (equal to `before` when nothing could be dropped and the file was left as it was).
    pub after: usize,
}

/// Where reading one journal file stopped.
#[derive(Debug, Default)]
struct FileCursor {
    /// (device, inode, birth time in ns where the file system keeps one) of the file read:
    /// another one at that path (a compaction) is read again from its start.
    id: (u64, u64, u128),
    /// Bytes consumed: up to the end of the last whole line.
    offset: u64,
    /// Whole lines consumed.
    lines: usize,
}

/// The finished versions of every journal file, read incrementally.
#[derive(Debug, Default)]
struct Index {
    /// The last done/failed line of each (capture, version).
    finished: HashMap<(String, String), Entry>,
    /// The latest line (by time) of each capture, for the station's pages.
    latest: HashMap<String, Entry>,
    /// The state of each (capture, version): its last line, a final one never replaced by a
    /// claim.
    states: HashMap<(String, String), String>,
    cursors: HashMap<PathBuf, FileCursor>,
    /// Lines of `journal.jsonl` after its last compaction (or when first read).
    main_baseline: Option<usize>,
}

impl Index {
    /// Takes in one journal line: the latest line of its capture (by time), the state of its
    /// version (a final one never replaced by a claim), and the version's last final line.
    fn note(&mut self, e: Entry) {
        let key = (e.capture.clone(), e.version.clone());
        if self.states.get(&key).is_none_or(|st| e.is_final() || !is_final_state(st)) {
            self.states.insert(key.clone(), e.state.clone());
        }
        if self.latest.get(&e.capture).is_none_or(|l| e.unix_ms >= l.unix_ms) {
            self.latest.insert(e.capture.clone(), e.clone());
        }
        if e.is_final() {
            self.finished.insert(key, e);
        }
    }

    fn view(&self) -> JournalView {
        JournalView::from_parts(self.latest.values().cloned().collect(), self.states.values().map(String::as_str))
    }
}

/// The journal of one outbox.
#[derive(Debug, Clone)]
pub struct Journal {
    /// `journal.jsonl`.
    main: PathBuf,
    /// Where this process appends: `journal.jsonl`, or its host's file in `journal.d/`.
    path: PathBuf,
    /// Shared by the clones (the daemon's worker threads).
    index: Arc<Mutex<Index>>,
}

impl Journal {
    /// The journal of `outbox`, appended to `journal.jsonl`.
    pub fn new(outbox: &Path) -> Self {
        Self { main: outbox.join(JOURNAL), path: outbox.join(JOURNAL), index: Arc::default() }
    }

    /// The journal of `outbox`, appended to this host's `journal.d/<host>.jsonl`.
    pub fn per_host(outbox: &Path) -> Self {
        Self {
            main: outbox.join(JOURNAL),
            path: outbox.join(JOURNAL_SHARDS).join(format!("{}.jsonl", hostname())),
            index: Arc::default(),
        }
    }

    /// The file this journal appends to.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether any journal file exists.
    pub fn exists(&self) -> bool {
        self.main.is_file() || self.shards().is_ok_and(|s| !s.is_empty())
    }

    fn outbox(&self) -> &Path {
        self.main.parent().unwrap_or(Path::new("."))
    }

    fn shards(&self) -> Result<Vec<PathBuf>> {
        let dir = self.main.with_file_name(JOURNAL_SHARDS);
        let entries = match std::fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(Error::io(&dir, "listing the per-host journals", e)),
        };
        let mut out: Vec<PathBuf> =
            entries.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "jsonl")).collect();
        out.sort();
        Ok(out)
    }

    /// The lock that orders appends to `journal.jsonl` with its compaction.
    fn lock_file(&self) -> Result<std::fs::File> {
        let path = self.outbox().join(JOURNAL_LOCK);
        std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| Error::io(&path, "opening the journal's lock", e))
    }

    /// Appends one line and fsyncs it.
    pub fn append(&self, entry: &Entry) -> Result<()> {
        let mut line = serde_json::to_string(entry).map_err(|e| Error::invalid(&self.path, format!("serialising: {e}")))?;
        line.push('\n');
        let created = !self.path.exists();
        if created {
            if let Some(dir) = self.path.parent().filter(|p| !p.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, "creating the journal folder", e))?;
            }
        }
        // journal.jsonl may be compacted (renamed over) by another daemon: append to the file
        // that is there while holding the lock shared, so the compaction waits for this line.
        let lock = if self.path == self.main {
            let l = self.lock_file()?;
            l.lock_shared().map_err(|e| Error::io(self.outbox().join(JOURNAL_LOCK), "locking the journal", e))?;
            Some(l)
        } else {
            None
        };
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.path)
            .map_err(|e| Error::io(&self.path, "opening the journal", e))?;
        f.write_all(line.as_bytes()).map_err(|e| Error::io(&self.path, "appending to the journal", e))?;
        f.sync_data().map_err(|e| Error::io(&self.path, "syncing the journal", e))?;
        drop(f);
        drop(lock);
        if created {
            // The new journal's directory entry is durable too.
            if let Some(dir) = self.path.parent().filter(|p| !p.as_os_str().is_empty()) {
                let _ = std::fs::File::open(dir).and_then(|d| d.sync_all());
            }
        }
        // The line is written: a compaction that fails is logged, not reported as this append's failure.
        if self.path == self.main && entry.is_final() && self.grown_since_compaction().unwrap_or(false) {
            match self.compact() {
                Ok(c) => tracing::info!(before = c.before, after = c.after, "journal compacted"),
                Err(e) => tracing::warn!("compacting the journal: {e}"),
            }
        }
        Ok(())
    }

    /// Every readable line of `journal.jsonl` and the per-host files, in time order (a torn
    /// last line from a crash is skipped); empty when absent.
    pub fn read(&self) -> Result<Vec<Entry>> {
        let mut out = read_lines(&self.main)?;
        for shard in self.shards()? {
            out.extend(read_lines(&shard)?);
        }
        out.sort_by_key(|e| e.unix_ms); // stable: one file's order is kept for equal times
        Ok(out)
    }

    /// Whether `capture` at `version` is journalled done or failed: its last such line. Reads
    /// only what was appended since the last question.
    pub fn finished(&self, capture: &str, version: &str) -> Result<Option<Entry>> {
        let mut index = self.index.lock().unwrap_or_else(|p| p.into_inner());
        self.catch_up(&mut index)?;
        Ok(index.finished.get(&(capture.to_string(), version.to_string())).cloned())
    }

    /// What the station's pages show: the latest line of each capture and the versions done,
    /// failed and only claimed, read incrementally as [`Self::finished`] (the work of a call
    /// grows with what was appended since the last, not with the journal).
    pub fn view(&self) -> Result<JournalView> {
        let mut index = self.index.lock().unwrap_or_else(|p| p.into_inner());
        self.catch_up(&mut index)?;
        Ok(index.view())
    }

    /// Every (capture, version) journalled done or failed, and whether it was done, read
    /// incrementally as [`Self::finished`].
    pub fn finished_outcomes(&self) -> Result<HashMap<(String, String), bool>> {
        let mut index = self.index.lock().unwrap_or_else(|p| p.into_inner());
        self.catch_up(&mut index)?;
        Ok(index.finished.iter().map(|(k, e)| (k.clone(), e.state == "done")).collect())
    }

    /// Every (capture, version) journalled done or failed, read incrementally as [`Self::finished`].
    pub fn finished_versions(&self) -> Result<HashSet<(String, String)>> {
        let mut index = self.index.lock().unwrap_or_else(|p| p.into_inner());
        self.catch_up(&mut index)?;
        Ok(index.finished.keys().cloned().collect())
    }

    /// Reads every journal file from where the index stopped to its last whole line.
    fn catch_up(&self, index: &mut Index) -> Result<()> {
        let lines = catch_up_file(index, &self.main)?;
        if index.main_baseline.is_none() {
            index.main_baseline = Some(lines);
        }
        for shard in self.shards()? {
            catch_up_file(index, &shard)?;
        }
        Ok(())
    }

    fn grown_since_compaction(&self) -> Result<bool> {
        let mut index = self.index.lock().unwrap_or_else(|p| p.into_inner());
        let lines = catch_up_file(&mut index, &self.main)?;
        let base = *index.main_baseline.get_or_insert(lines);
        Ok(lines >= base + base.max(COMPACT_MIN_GROWTH))
    }

    /// Whether compacting `journal.jsonl` would drop at least as many lines as it keeps (the
    /// daemon's start-up rule: a journal of claimed + done pairs is compacted once).
    pub fn worth_compacting(&self) -> Result<bool> {
        let lines = raw_lines(&self.main)?;
        let kept = kept_lines(&lines).len();
        Ok(lines.len() - kept >= kept.max(1))
    }

    /// Rewrites `journal.jsonl` with one line per version (every done/failed line, and the
    /// last claimed line of each version not finished; lines that are not journal entries
    /// are dropped), atomically: a temporary file in the outbox, fsynced, renamed over the
    /// journal, the outbox fsynced; under the exclusive journal lock, so appends by other
    /// daemons wait and none is lost. Leaves the file as it is when nothing would be dropped.
    pub fn compact(&self) -> Result<Compaction> {
        let outbox = self.outbox().to_path_buf();
        let lock_path = outbox.join(JOURNAL_LOCK);
        let lock = self.lock_file()?;
        lock.lock().map_err(|e| Error::io(&lock_path, "locking the journal", e))?;
        // Under the lock no other compaction runs: any temporary file is a dead one's.
        if let Ok(entries) = std::fs::read_dir(&outbox) {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with(COMPACT_TEMP) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        let lines = raw_lines(&self.main)?;
        let kept = kept_lines(&lines);
        let done = Compaction { before: lines.len(), after: kept.len() };
        if kept.len() < lines.len() {
            let temp = outbox.join(format!("{COMPACT_TEMP}{}", Owner::this().tag()));
            let write = || -> std::io::Result<()> {
                let mut f = std::fs::File::create(&temp)?;
                let mut text = String::with_capacity(kept.iter().map(|l| l.len() + 1).sum());
                for l in &kept {
                    text.push_str(l);
                    text.push('\n');
                }
                f.write_all(text.as_bytes())?;
                f.sync_all()
            };
            if let Err(e) = write() {
                let _ = std::fs::remove_file(&temp);
                return Err(Error::io(&temp, "writing the compacted journal", e));
            }
            if let Err(e) = std::fs::rename(&temp, &self.main) {
                let _ = std::fs::remove_file(&temp);
                return Err(Error::io(&self.main, "replacing the journal by its compaction", e));
            }
            std::fs::File::open(&outbox)
                .and_then(|d| d.sync_all())
                .map_err(|e| Error::io(&outbox, "syncing the outbox after compacting the journal", e))?;
        }
        drop(lock);
        let mut index = self.index.lock().unwrap_or_else(|p| p.into_inner());
        let lines = catch_up_file(&mut index, &self.main)?;
        index.main_baseline = Some(lines);
        Ok(done)
    }
}

/// Reads `path` from the index's cursor to its last whole line into the index; the number of
/// whole lines of the file consumed so far.
fn catch_up_file(index: &mut Index, path: &Path) -> Result<usize> {
    let mut f = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            index.cursors.remove(path);
            return Ok(0);
        }
        Err(e) => return Err(Error::io(path, "reading the journal", e)),
    };
    let meta = f.metadata().map_err(|e| Error::io(path, "reading the journal", e))?;
    let born = meta.created().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok()).map_or(0, |d| d.as_nanos());
    let id = (meta.dev(), meta.ino(), born);
    let cursor = index.cursors.entry(path.to_path_buf()).or_default();
    if cursor.id != id || meta.len() < cursor.offset {
        // A new file at that path (compacted) or a shorter one: read it from its start. The
        // index only grows, and every finished line survives a compaction.
        *cursor = FileCursor { id, offset: 0, lines: 0 };
    }
    if meta.len() == cursor.offset {
        return Ok(cursor.lines);
    }
    f.seek(std::io::SeekFrom::Start(cursor.offset)).map_err(|e| Error::io(path, "reading the journal", e))?;
    let mut bytes = Vec::with_capacity((meta.len() - cursor.offset) as usize);
    f.read_to_end(&mut bytes).map_err(|e| Error::io(path, "reading the journal", e))?;
    // Only whole lines: a line being appended now is read next time.
    let whole = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    cursor.offset += whole as u64;
    let text = String::from_utf8_lossy(&bytes[..whole]);
    cursor.lines += text.lines().count();
    let lines = cursor.lines;
    for line in text.lines() {
        if let Some((_, e)) = parse_line(line) {
            index.note(e);
        }
    }
    Ok(lines)
}

/// One journal line parsed: the JSON text and its entry. A line glued to the torn remains of
/// one a crash cut short (`{"capture":"a","ver{"capture":"b",...}`) yields the whole one.
fn parse_line(line: &str) -> Option<(&str, Entry)> {
    let line = line.trim();
    if line.is_empty() {
        return None;
    }
    if let Ok(e) = serde_json::from_str(line) {
        return Some((line, e));
    }
    let start = line.rfind("{\"capture\"").filter(|&i| i > 0)?;
    let tail = &line[start..];
    serde_json::from_str(tail).ok().map(|e| (tail, e))
}

/// The lines of a journal file (empty when absent).
fn raw_lines(path: &Path) -> Result<Vec<String>> {
    let bytes = match std::fs::read(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(Error::io(path, "reading the journal", e)),
    };
    Ok(String::from_utf8_lossy(&bytes).lines().filter(|l| !l.trim().is_empty()).map(str::to_string).collect())
}

/// The lines a compaction keeps, in their order: every done/failed line, and the last claimed
/// line of each version with no done/failed line.
fn kept_lines(lines: &[String]) -> Vec<&str> {
    let parsed: Vec<Option<(&str, Entry)>> = lines.iter().map(|l| parse_line(l)).collect();
    let finished: HashSet<(&str, &str)> =
        parsed.iter().flatten().filter(|(_, e)| e.is_final()).map(|(_, e)| (e.capture.as_str(), e.version.as_str())).collect();
    let mut last_claim: HashMap<(&str, &str), usize> = HashMap::new();
    for (i, (_, e)) in parsed.iter().enumerate().filter_map(|(i, p)| p.as_ref().map(|p| (i, p))) {
        if !e.is_final() {
            last_claim.insert((e.capture.as_str(), e.version.as_str()), i);
        }
    }
    parsed
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let (text, e) = p.as_ref()?;
            let key = (e.capture.as_str(), e.version.as_str());
            let keep = e.is_final() || (!finished.contains(&key) && last_claim.get(&key) == Some(&i));
            keep.then_some(*text)
        })
        .collect()
}

fn read_lines(path: &Path) -> Result<Vec<Entry>> {
    Ok(raw_lines(path)?.iter().filter_map(|l| parse_line(l).map(|(_, e)| e)).collect())
}

/// Seconds since the epoch as `YYYY-MM-DDTHH:MM:SSZ` (proleptic Gregorian, UTC).
pub fn rfc3339(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Days since 1970-01-01 to a civil date (Howard Hinnant's algorithm, public domain).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + if m <= 2 { 1 } else { 0 };
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem / 60 % 60, rem % 60)
}

/// A summary of the journal for `swatch status`.
pub fn summary(entries: &[Entry], last_n: usize) -> String {
    use std::collections::BTreeMap;
    let mut out = String::new();
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    // Final state of each (capture, version).
    let mut latest: BTreeMap<(&str, &str), &Entry> = BTreeMap::new();
    for e in entries {
        *counts.entry(e.state.as_str()).or_default() += 1;
        let slot = latest.entry((e.capture.as_str(), e.version.as_str())).or_insert(e);
        if e.is_final() || !slot.is_final() {
            *slot = e;
        }
    }
    let mut versions: BTreeMap<&str, usize> = BTreeMap::new();
    for ((_, _), e) in &latest {
        *versions.entry(e.state.as_str()).or_default() += 1;
    }
    out.push_str(&format!("journal: {} lines, {} capture versions\n", entries.len(), latest.len()));
    for state in ["done", "failed", "claimed"] {
        out.push_str(&format!(
            "{state}: {} (lines: {})\n",
            versions.get(state).copied().unwrap_or(0),
            counts.get(state).copied().unwrap_or(0)
        ));
    }
    let unfinished: Vec<&&Entry> = latest.values().filter(|e| !e.is_final()).collect();
    out.push_str(&format!("claimed but not finished: {}\n", unfinished.len()));
    for e in unfinished {
        out.push_str(&format!("  {} {} claimed {} by pid {} on {}\n", e.capture, e.version, e.time, e.pid, e.host));
    }
    let start = entries.len().saturating_sub(last_n);
    out.push_str(&format!("last {} entries:\n", entries.len() - start));
    for e in &entries[start..] {
        let detail = match e.state.as_str() {
            "done" => e.ms.map(|m| format!(" ({m:.0} ms)")).unwrap_or_default(),
            "failed" => e.message.as_ref().map(|m| format!(": {m}")).unwrap_or_default(),
            _ => String::new(),
        };
        out.push_str(&format!("  {} {:<7} {} {}{}\n", e.time, e.state, e.capture, e.version, detail));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        crate::test_support::scratch_dir("journal", name)
    }

    fn line(capture: &str, version: &str, state: &str) -> Entry {
        Entry::new(capture, version, state)
    }

    /// The pages' incremental view equals the view of a full read, after appends and after a
    /// compaction (which re-reads the new file from its start).
    #[test]
    fn the_incremental_view_equals_the_view_of_a_full_read() {
        let outbox = tmp("view");
        let j = Journal::new(&outbox);
        let sorted = |mut v: JournalView| {
            v.latest.sort_by(|a, b| a.capture.cmp(&b.capture));
            v
        };
        let check = |j: &Journal| {
            let full = sorted(JournalView::of_entries(&j.read().unwrap()));
            assert_eq!(sorted(j.view().unwrap()), full);
            full
        };
        for (c, v, st) in [("a", "1", "claimed"), ("a", "1", "done"), ("b", "1", "claimed")] {
            j.append(&line(c, v, st)).unwrap();
        }
        let first = check(&j);
        assert_eq!((first.done, first.failed, first.claimed, first.latest.len()), (1, 0, 1, 2));
        for (c, v, st) in [("b", "1", "failed"), ("a", "2", "claimed"), ("a", "2", "claimed"), ("c", "1", "claimed"), ("c", "1", "done")] {
            j.append(&line(c, v, st)).unwrap();
        }
        let second = check(&j);
        assert_eq!((second.done, second.failed, second.claimed, second.latest.len()), (2, 1, 1, 3));
        assert_eq!(second.latest.iter().find(|e| e.capture == "a").map(|e| (e.version.as_str(), e.state.as_str())), Some(("2", "claimed")));
        j.compact().unwrap();
        assert_eq!(check(&j), second);
    }

    #[test]
    fn compaction_keeps_every_finished_version_and_the_last_claim_of_unfinished_ones() {
        let outbox = tmp("compact");
        let j = Journal::new(&outbox);
        for (c, v, s) in [
            ("a", "1", "claimed"),
            ("a", "1", "done"),
            ("a", "2", "claimed"),
            ("a", "2", "claimed"),
            ("a", "2", "failed"),
            ("b", "1", "claimed"),
            ("b", "1", "claimed"),
            ("c", "9", "claimed"),
            ("c", "9", "done"),
            ("c", "9", "done"),
        ] {
            j.append(&line(c, v, s)).unwrap();
        }
        // A crash's torn line, then a whole line glued to it by the next append.
        let mut f = std::fs::OpenOptions::new().append(true).open(outbox.join(JOURNAL)).unwrap();
        f.write_all(b"{\"capture\":\"d\",\"vers").unwrap();
        f.write_all(format!("{}\n", serde_json::to_string(&line("d", "1", "done")).unwrap()).as_bytes()).unwrap();
        drop(f);
        let before = j.read().unwrap();
        // 5 lines to drop, 6 to keep: not worth it at start-up (less than half), done on request.
        assert!(!j.worth_compacting().unwrap());
        let c = j.compact().unwrap();
        assert_eq!(c, Compaction { before: 11, after: 6 });
        let after = j.read().unwrap();
        let states: Vec<(&str, &str, &str)> = after.iter().map(|e| (e.capture.as_str(), e.version.as_str(), e.state.as_str())).collect();
        assert_eq!(
            states,
            [("a", "1", "done"), ("a", "2", "failed"), ("b", "1", "claimed"), ("c", "9", "done"), ("c", "9", "done"), ("d", "1", "done")]
        );
        // Every finished line is kept verbatim.
        let finals = |es: &[Entry]| es.iter().filter(|e| e.is_final()).cloned().collect::<Vec<_>>();
        assert_eq!(finals(&before), finals(&after));
        assert!(!j.worth_compacting().unwrap());
        assert_eq!(j.compact().unwrap(), Compaction { before: 6, after: 6 });
        assert!(std::fs::read_dir(&outbox).unwrap().flatten().all(|e| !e.file_name().to_string_lossy().starts_with(COMPACT_TEMP)));
        std::fs::remove_dir_all(&outbox).unwrap();
    }

    #[test]
    fn the_index_reads_only_new_lines_and_follows_a_compaction_by_another_process() {
        let outbox = tmp("index");
        let reader = Journal::new(&outbox);
        let writer = Journal::new(&outbox);
        assert_eq!(reader.finished("a", "1").unwrap(), None);
        writer.append(&line("a", "1", "claimed")).unwrap();
        assert_eq!(reader.finished("a", "1").unwrap(), None);
        writer.append(&line("a", "1", "done")).unwrap();
        assert_eq!(reader.finished("a", "1").unwrap().map(|e| e.state), Some("done".into()));
        // A half-written line is not consumed: once whole, it is read.
        let mut f = std::fs::OpenOptions::new().append(true).open(outbox.join(JOURNAL)).unwrap();
        let text = serde_json::to_string(&line("b", "1", "failed")).unwrap();
        f.write_all(&text.as_bytes()[..10]).unwrap();
        assert_eq!(reader.finished("b", "1").unwrap(), None);
        f.write_all(format!("{}\n", &text[10..]).as_bytes()).unwrap();
        assert!(reader.finished("b", "1").unwrap().is_some());
        // Another journal object (another daemon) compacts; this one's cursor is on the old
        // file and must read the new one from its start.
        for i in 0..5 {
            writer.append(&line("c", &i.to_string(), "claimed")).unwrap();
        }
        writer.compact().unwrap();
        writer.append(&line("c", "4", "done")).unwrap();
        assert!(reader.finished("c", "4").unwrap().is_some());
        assert!(reader.finished("a", "1").unwrap().is_some());
        // Per-host files are read too.
        let task = Journal::per_host(&outbox);
        task.append(&line("s", "1", "done")).unwrap();
        assert!(reader.finished_versions().unwrap().contains(&("s".to_string(), "1".to_string())));
        std::fs::remove_dir_all(&outbox).unwrap();
    }

    #[test]
    fn no_line_appended_while_another_daemon_compacts_is_lost() {
        let outbox = tmp("race");
        let writers: Vec<_> = (0..3)
            .map(|w| {
                let j = Journal::new(&outbox);
                std::thread::spawn(move || {
                    for i in 0..150 {
                        j.append(&line(&format!("w{w}"), &i.to_string(), "claimed")).unwrap();
                        j.append(&line(&format!("w{w}"), &i.to_string(), "done")).unwrap();
                    }
                })
            })
            .collect();
        let compactor = Journal::new(&outbox);
        let mut compactions = 0;
        while writers.iter().any(|w| !w.is_finished()) {
            if compactor.compact().unwrap().after > 0 {
                compactions += 1;
            }
        }
        writers.into_iter().for_each(|w| w.join().unwrap());
        assert!(compactions > 0);
        let done: HashSet<(String, String)> =
            Journal::new(&outbox).read().unwrap().into_iter().filter(|e| e.is_final()).map(|e| (e.capture, e.version)).collect();
        assert_eq!(done.len(), 450, "every done line survives the compactions");
        std::fs::remove_dir_all(&outbox).unwrap();
    }
}
