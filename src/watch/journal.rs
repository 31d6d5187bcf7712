//! The journal: `OUTBOX/journal.jsonl`, one JSON object per line, appended (O_APPEND, one
//! write per line) and fsynced, shared by every local daemon writing to that outbox; Slurm
//! tasks append to one file per host, `OUTBOX/journal.d/<host>.jsonl`, because O_APPEND is
//! not atomic between NFS clients. Reading merges them all in time order.
//!
//! `{"capture", "version", "state": "claimed"|"done"|"failed", "time" (RFC 3339 UTC),
//!   "unix_ms", "pid", "host", "slurm" (JOB_TASK), "package", "ms", "brdf", "message"}`

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::owner::{hostname, SlurmTask};

/// File name of the journal in the outbox.
pub const JOURNAL: &str = "journal.jsonl";

/// Folder of the per-host journal files in the outbox.
pub const JOURNAL_SHARDS: &str = "journal.d";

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
        self.state == "done" || self.state == "failed"
    }
}

/// The journal of one outbox.
#[derive(Debug, Clone)]
pub struct Journal {
    /// `journal.jsonl`.
    main: PathBuf,
    /// Where this process appends: `journal.jsonl`, or its host's file in `journal.d/`.
    path: PathBuf,
}

impl Journal {
    /// The journal of `outbox`, appended to `journal.jsonl`.
    pub fn new(outbox: &Path) -> Self {
        Self { main: outbox.join(JOURNAL), path: outbox.join(JOURNAL) }
    }

    /// The journal of `outbox`, appended to this host's `journal.d/<host>.jsonl`.
    pub fn per_host(outbox: &Path) -> Self {
        Self { main: outbox.join(JOURNAL), path: outbox.join(JOURNAL_SHARDS).join(format!("{}.jsonl", hostname())) }
    }

    /// The file this journal appends to.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether any journal file exists.
    pub fn exists(&self) -> bool {
        self.main.is_file() || self.shards().is_ok_and(|s| !s.is_empty())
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
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.path)
            .map_err(|e| Error::io(&self.path, "opening the journal", e))?;
        f.write_all(line.as_bytes()).map_err(|e| Error::io(&self.path, "appending to the journal", e))?;
        f.sync_data().map_err(|e| Error::io(&self.path, "syncing the journal", e))?;
        if created {
            // The new journal's directory entry is durable too.
            if let Some(dir) = self.path.parent().filter(|p| !p.as_os_str().is_empty()) {
                let _ = std::fs::File::open(dir).and_then(|d| d.sync_all());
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

    /// Whether `capture` at `version` is journalled done or failed.
    pub fn finished(&self, capture: &str, version: &str) -> Result<Option<Entry>> {
        Ok(self.read()?.into_iter().rev().find(|e| e.capture == capture && e.version == version && e.is_final()))
    }
}

fn read_lines(path: &Path) -> Result<Vec<Entry>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(Error::io(path, "reading the journal", e)),
    };
    Ok(text.lines().filter(|l| !l.trim().is_empty()).filter_map(|l| serde_json::from_str(l).ok()).collect())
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
