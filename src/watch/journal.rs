//! The journal: `OUTBOX/journal.jsonl`, one JSON object per line, appended (O_APPEND, one
//! write per line) and fsynced, shared by every daemon writing to that outbox.
//!
//! `{"capture", "version", "state": "claimed"|"done"|"failed", "time" (RFC 3339 UTC),
//!   "unix_ms", "pid", "host", "package", "ms", "brdf", "message"}`

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// File name of the journal in the outbox.
pub const JOURNAL: &str = "journal.jsonl";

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
    path: PathBuf,
}

impl Journal {
    /// The journal of `outbox`.
    pub fn new(outbox: &Path) -> Self {
        Self { path: outbox.join(JOURNAL) }
    }

    /// Its path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one line and fsyncs it.
    pub fn append(&self, entry: &Entry) -> Result<()> {
        let mut line = serde_json::to_string(entry).map_err(|e| Error::invalid(&self.path, format!("serialising: {e}")))?;
        line.push('\n');
        let created = !self.path.exists();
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

    /// Every readable line (a torn last line from a crash is skipped); empty when absent.
    pub fn read(&self) -> Result<Vec<Entry>> {
        let text = match std::fs::read_to_string(&self.path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(Error::io(&self.path, "reading the journal", e)),
        };
        Ok(text.lines().filter(|l| !l.trim().is_empty()).filter_map(|l| serde_json::from_str(l).ok()).collect())
    }

    /// Whether `capture` at `version` is journalled done or failed.
    pub fn finished(&self, capture: &str, version: &str) -> Result<Option<Entry>> {
        Ok(self.read()?.into_iter().rev().find(|e| e.capture == capture && e.version == version && e.is_final()))
    }
}

/// This machine's host name (for claims and journal lines).
pub fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "localhost".into())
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
