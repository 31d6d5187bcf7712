//! What the station has done and is doing, gathered from the outbox: the journal (one row per
//! capture, its latest line), each package's `material.json` or `error.json`, and the queue
//! state the daemon leaves in `outbox/queue.json`. `outbox/index.html` ([`super::index`]) and
//! `swatch status` ([`StationSummary::text`]) show this one summary.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::material::MaterialHead;
use crate::package::{ErrorRecord, ERROR_FILE};
use crate::watch::journal::{Entry, Journal, JournalView};

/// File name of the queue state in the outbox.
pub const QUEUE_FILE: &str = "queue.json";

/// Schema identifier of queue.json.
pub const QUEUE_SCHEMA: &str = "swatch.queue/1";

/// What a running daemon knows that the journal does not: captures waiting for a worker and
/// captures still arriving. Written by the daemon as `outbox/queue.json` with the index.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct QueueState {
    /// Always [`QUEUE_SCHEMA`].
    pub schema: String,
    /// Complete captures not yet started.
    pub waiting: usize,
    /// Capture folders with capture.toml that are still changing (not settled).
    pub arriving: usize,
    /// Captures a worker of this daemon is processing now.
    pub running: Vec<String>,
    /// Whether the daemon is running (false in its last write, when it stops).
    pub daemon_running: bool,
    /// The daemon's process id and host.
    pub pid: u32,
    /// Host of the daemon.
    pub host: String,
    /// When this state was written, RFC 3339 UTC.
    pub time: String,
}

impl QueueState {
    /// The state of this process now.
    pub fn now(waiting: usize, arriving: usize, mut running: Vec<String>, daemon_running: bool) -> Self {
        running.sort();
        let stamp = Entry::new("", "", "");
        Self { schema: QUEUE_SCHEMA.into(), waiting, arriving, running, daemon_running, pid: stamp.pid, host: stamp.host, time: stamp.time }
    }

    /// Reads `outbox/queue.json`; `None` when there is none (no daemon wrote one yet).
    pub fn read(outbox: &Path) -> Result<Option<Self>> {
        let path = outbox.join(QUEUE_FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(Error::io(&path, "reading the queue state", e)),
        };
        serde_json::from_str(&text).map(Some).map_err(|e| Error::invalid(&path, format!("not a queue state ({QUEUE_SCHEMA}): {e}")))
    }

    /// Writes `outbox/queue.json` atomically.
    pub fn write(&self, outbox: &Path) -> Result<()> {
        let path = outbox.join(QUEUE_FILE);
        let text = serde_json::to_string_pretty(self).map_err(|e| Error::invalid(&path, format!("serialising: {e}")))?;
        super::write_text_atomically(&path, &(text + "\n"))
    }
}

/// A capture's row state: its latest journal line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowState {
    /// A package was written.
    Done,
    /// error.json was written.
    Failed,
    /// Claimed, not finished (running, or its daemon died: redone on restart).
    Running,
}

impl RowState {
    /// The word shown.
    pub fn word(self) -> &'static str {
        match self {
            RowState::Done => "done",
            RowState::Failed => "failed",
            RowState::Running => "running",
        }
    }
}

/// The values of a package's material.json shown on the contact sheet.
#[derive(Clone, Debug, PartialEq)]
pub struct MaterialValues {
    /// `brdf.model`.
    pub model: String,
    /// rho_d, linear RGB.
    pub diffuse_albedo: [f32; 3],
    /// rho_s.
    pub specular_albedo: f32,
    /// m.
    pub roughness: f32,
    /// `diagnostics.warnings`.
    pub warnings: Vec<String>,
}

impl MaterialValues {
    /// Reads them from a material.json ([`MaterialHead`]; the error names the file and the key).
    pub fn read(path: &Path) -> Result<Self> {
        let head = MaterialHead::read(path)?;
        let b = &head.brdf;
        let number = |key: &str, x: f32| Some(x).filter(|v| v.is_finite()).ok_or_else(|| Error::invalid(path, format!("{key} is not a finite number")));
        Ok(Self {
            model: if b.model.is_empty() { "unknown".into() } else { b.model.clone() },
            diffuse_albedo: [
                number("brdf.diffuse_albedo.0", b.diffuse_albedo[0])?,
                number("brdf.diffuse_albedo.1", b.diffuse_albedo[1])?,
                number("brdf.diffuse_albedo.2", b.diffuse_albedo[2])?,
            ],
            specular_albedo: number("brdf.specular_albedo", b.specular_albedo)?,
            roughness: number("brdf.roughness", b.roughness)?,
            warnings: head.warnings().to_vec(),
        })
    }
}

/// Why a capture failed, from its error.json (or the journal when that is gone).
#[derive(Clone, Debug, PartialEq)]
pub struct Failure {
    /// The stage that failed.
    pub stage: String,
    /// The message (names the file and the problem).
    pub message: String,
    /// What the operator should do.
    pub advice: String,
}

impl Failure {
    fn new(stage: &str, message: &str) -> Self {
        Self { stage: stage.into(), message: message.into(), advice: advice(stage).into() }
    }
}

/// What to do about a failure at `stage`.
pub fn advice(stage: &str) -> &'static str {
    match stage {
        "internal" => "swatch itself failed on this capture: report it with the capture folder; the station goes on with the others",
        "read" => "fix or replace the file the message names in the capture folder in the inbox (or capture.toml); any change makes a new version, which the station processes again",
        "merge" => "check the brackets the message names (exposure times, EXIF or [exposures] in capture.toml, all frames of one scene); reshoot if needed, then copy the capture again",
        "chart" => "check the [chart] section of capture.toml or the chart in the photo; or remove [chart] to process without white balance",
        "mesostructure" => "check [mesostructure] in capture.toml (master_tile inside the photo, exemplar named in calib/mesostructure/manifest.toml)",
        "write" => "the outbox could not be written: check its free space and permissions; the capture is processed again after a restart",
        _ => "do what the message says in the capture folder in the inbox; any change makes a new version, which the station processes again",
    }
}

/// One capture on the contact sheet.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// Capture name (its outbox folder).
    pub capture: String,
    /// Version of the latest line.
    pub version: String,
    /// State of the latest line.
    pub state: RowState,
    /// When that line was written, RFC 3339 UTC.
    pub time: String,
    /// Milliseconds since the epoch of that line (sort key).
    pub unix_ms: u64,
    /// Processing time of the finished job.
    pub ms: Option<f64>,
    /// The package's values (done, or a running capture that has an older package).
    pub material: Option<std::result::Result<MaterialValues, String>>,
    /// The failure (failed).
    pub failure: Option<Failure>,
    /// Whether `<capture>/preview.png` exists.
    pub has_preview: bool,
    /// Whether `<capture>/report.html` exists.
    pub has_report: bool,
}

/// The station as the outbox shows it.
#[derive(Clone, Debug, PartialEq)]
pub struct StationSummary {
    /// The outbox.
    pub outbox: PathBuf,
    /// One row per capture, newest first.
    pub rows: Vec<Row>,
    /// Capture versions journalled done.
    pub done: usize,
    /// Capture versions journalled failed.
    pub failed: usize,
    /// Capture versions journalled claimed and not finished.
    pub claimed: usize,
    /// The daemon's queue state, when one was written.
    pub queue: Option<QueueState>,
    /// Captures older than the rows kept (not listed; `swatch status --last N` lists them).
    pub older: usize,
}

impl StationSummary {
    /// Gathers the summary of `outbox` from `entries` (its journal) and its folders; `queue`
    /// is the daemon's state (read from queue.json when `None`).
    pub fn from_entries(outbox: &Path, entries: &[Entry], queue: Option<QueueState>) -> Result<Self> {
        Self::from_view(outbox, JournalView::of_entries(entries), queue, None)
    }

    /// The summary of `view` (the journal as [`Journal::view`] reads it), with at most
    /// `max_rows` rows, the newest (only their packages are read); `queue` as for
    /// [`Self::from_entries`].
    pub fn from_view(outbox: &Path, view: JournalView, queue: Option<QueueState>, max_rows: Option<usize>) -> Result<Self> {
        let mut latest = view.latest;
        latest.sort_by(|a, b| b.unix_ms.cmp(&a.unix_ms).then_with(|| a.capture.cmp(&b.capture)));
        let kept = max_rows.unwrap_or(latest.len()).min(latest.len());
        let older = latest.len() - kept;
        let rows: Vec<Row> = latest[..kept].iter().map(|e| row(outbox, e)).collect();
        let queue = match queue {
            Some(q) => Some(q),
            None => QueueState::read(outbox)?,
        };
        Ok(Self { outbox: outbox.to_path_buf(), rows, done: view.done, failed: view.failed, claimed: view.claimed, queue, older })
    }

    /// Reads the journal and folders of `outbox` (an error when it has no journal).
    pub fn gather(outbox: &Path) -> Result<Self> {
        let journal = Journal::new(outbox);
        if !journal.path().is_file() {
            return Err(Error::invalid(journal.path(), "no journal here: is this the outbox of a `swatch watch` station?"));
        }
        Self::from_entries(outbox, &journal.read()?, None)
    }

    /// The queue line: waiting, running, done, failed (and where the waiting count comes from).
    pub fn queue_line(&self) -> String {
        let running: Vec<&str> = match &self.queue {
            Some(q) if q.daemon_running => q.running.iter().map(String::as_str).collect(),
            _ => self.rows.iter().filter(|r| r.state == RowState::Running).map(|r| r.capture.as_str()).collect(),
        };
        let (waiting, source) = match &self.queue {
            Some(q) if q.daemon_running => (
                format!("{}", q.waiting),
                format!("daemon pid {} on {}, {}{}", q.pid, q.host, q.time, if q.arriving > 0 { format!(", {} still arriving", q.arriving) } else { String::new() }),
            ),
            Some(q) => ("?".into(), format!("no daemon running: the last one (pid {} on {}) stopped at {}", q.pid, q.host, q.time)),
            None => ("?".into(), "no daemon has written a queue state here".into()),
        };
        format!(
            "waiting {waiting}, running {}{}, done {}, failed {} ({source})",
            running.len(),
            if running.is_empty() { String::new() } else { format!(" [{}]", running.join(", ")) },
            self.done,
            self.failed
        )
    }

    /// The summary as text for a terminal (`swatch status`), at most `last` rows.
    pub fn text(&self, last: usize) -> String {
        let mut out = format!("station: {}\n", self.queue_line());
        let shown = self.rows.len().min(last);
        out.push_str(&format!("captures, newest first ({shown} of {}):\n", self.rows.len() + self.older));
        let width = self.rows.iter().take(shown).map(|r| r.capture.chars().count()).max().unwrap_or(7).max(7);
        out.push_str(&format!(
            "  {:<width$}  {:<7}  {:<20}  {:>8}  {:<22}  {:>7}  {:>7}  warnings\n",
            "capture", "state", "time", "took", "rho_d", "rho_s", "m"
        ));
        for r in &self.rows[..shown] {
            let took = r.ms.map(super::duration_ms).unwrap_or_default();
            let values = match &r.material {
                Some(Ok(m)) => format!(
                    "{:<22}  {:>7.4}  {:>7.4}  {}",
                    format!("[{:.3}, {:.3}, {:.3}]", m.diffuse_albedo[0], m.diffuse_albedo[1], m.diffuse_albedo[2]),
                    m.specular_albedo,
                    m.roughness,
                    m.warnings.len()
                ),
                Some(Err(e)) => format!("material.json unreadable: {e}"),
                None => String::new(),
            };
            let line = format!("  {:<width$}  {:<7}  {:<20}  {:>8}  {values}", r.capture, r.state.word(), r.time, took);
            out.push_str(line.trim_end());
            out.push('\n');
            if let Some(f) = &r.failure {
                out.push_str(&format!("      failed at {}: {}\n      what to do: {}\n", f.stage, f.message, f.advice));
            }
        }
        out
    }
}

fn row(outbox: &Path, e: &Entry) -> Row {
    let dir = outbox.join(&e.capture);
    let state = match e.state.as_str() {
        "done" => RowState::Done,
        "failed" => RowState::Failed,
        _ => RowState::Running,
    };
    let material_path = dir.join("material.json");
    let material = (state != RowState::Failed && material_path.is_file())
        .then(|| MaterialValues::read(&material_path).map_err(|err| err.to_string()))
        .or_else(|| (state == RowState::Done).then(|| Err(format!("{}: the package is gone", material_path.display()))));
    let failure = (state == RowState::Failed).then(|| {
        let from_file = ErrorRecord::read(&dir.join(ERROR_FILE)).ok().map(|r| Failure::new(&r.stage, &r.message));
        from_file.unwrap_or_else(|| {
            // error.json gone or unreadable: the journal's message is "stage: message".
            let m = e.message.clone().unwrap_or_else(|| "no message journalled".into());
            match m.split_once(": ") {
                Some((stage, rest)) if !stage.contains(' ') => Failure::new(stage, rest),
                _ => Failure::new("unknown", &m),
            }
        })
    });
    Row {
        capture: e.capture.clone(),
        version: e.version.clone(),
        state,
        time: e.time.clone(),
        unix_ms: e.unix_ms,
        ms: e.ms,
        has_preview: state != RowState::Failed && dir.join("preview.png").is_file(),
        has_report: state != RowState::Failed && dir.join(super::package::REPORT_FILE).is_file(),
        material,
        failure,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(capture: &str, version: &str, state: &str, unix_ms: u64) -> Entry {
        let mut e = Entry::new(capture, version, state);
        e.unix_ms = unix_ms;
        e.time = format!("t{unix_ms}");
        e
    }

    fn scratch(name: &str) -> PathBuf {
        crate::test_support::scratch_dir("station", name)
    }

    #[test]
    fn the_index_keeps_the_newest_rows_and_counts_the_older_ones() {
        let outbox = scratch("older");
        let entries: Vec<Entry> = (0..5).map(|i| entry(&format!("c{i}"), "v", "done", 10 + i as u64)).collect();
        let s = StationSummary::from_view(&outbox, JournalView::of_entries(&entries), None, Some(2)).unwrap();
        assert_eq!(s.rows.iter().map(|r| r.capture.as_str()).collect::<Vec<_>>(), ["c4", "c3"]);
        assert_eq!((s.older, s.done), (3, 5));
        assert!(crate::report::index::html(&s).contains("and 3 older capture(s)"));
        assert!(s.text(10).contains("(2 of 5)"));
    }

    #[test]
    fn rows_are_the_latest_line_per_capture_newest_first() {
        let outbox = scratch("rows");
        std::fs::create_dir_all(outbox.join("a")).unwrap();
        std::fs::write(
            outbox.join("a/material.json"),
            r#"{"brdf": {"model": "m", "diffuse_albedo": [0.5, 0.25, 0.125], "specular_albedo": 0.04, "roughness": 0.06},
                "diagnostics": {"warnings": ["w <1>", "w2"]}}"#,
        )
        .unwrap();
        std::fs::create_dir_all(outbox.join("b")).unwrap();
        ErrorRecord::new("b", "merge", "b/IMG_1.jpg: truncated".into(), Some("b/IMG_1.jpg".into())).write(&outbox.join("b")).unwrap();
        let mut done = entry("a", "v1", "done", 30);
        done.ms = Some(1500.0);
        let mut failed = entry("b", "v1", "failed", 20);
        // Not error.json's message: the row must show the file's.
        failed.message = Some("merge: as journalled".into());
        let entries = vec![
            entry("a", "v0", "claimed", 1),
            entry("a", "v0", "done", 2),
            entry("b", "v1", "claimed", 10),
            failed,
            entry("a", "v1", "claimed", 25),
            done,
            entry("c", "v1", "claimed", 40),
        ];
        let s = StationSummary::from_entries(&outbox, &entries, None).unwrap();
        let names: Vec<&str> = s.rows.iter().map(|r| r.capture.as_str()).collect();
        assert_eq!(names, ["c", "a", "b"]);
        assert_eq!((s.done, s.failed, s.claimed), (2, 1, 1));
        assert_eq!(s.rows[0].state, RowState::Running);
        let a = &s.rows[1];
        assert_eq!((a.version.as_str(), a.ms), ("v1", Some(1500.0)));
        let m = a.material.as_ref().unwrap().as_ref().unwrap();
        assert_eq!((m.diffuse_albedo, m.specular_albedo, m.roughness, m.warnings.len()), ([0.5, 0.25, 0.125], 0.04, 0.06, 2));
        let f = s.rows[2].failure.as_ref().unwrap();
        assert_eq!((f.stage.as_str(), f.message.as_str()), ("merge", "b/IMG_1.jpg: truncated"));
        assert_eq!(f.advice, advice("merge"));
        // No daemon state: waiting unknown, running from the journal.
        assert!(s.queue_line().starts_with("waiting ?, running 1 [c], done 2, failed 1"), "{}", s.queue_line());
        let text = s.text(10);
        assert!(text.contains("0.0400") && text.contains("0.0600") && text.contains("what to do: "), "{text}");
        assert_eq!(s.text(1).lines().filter(|l| l.starts_with("  c ")).count(), 1);
        assert!(!s.text(1).contains("  a "), "--last 1 shows one row");

        // A running daemon's state wins; the page escapes the warning and links by name.
        QueueState::now(3, 1, vec!["c".into()], true).write(&outbox).unwrap();
        let s = StationSummary::from_entries(&outbox, &entries, None).unwrap();
        assert!(s.queue_line().starts_with("waiting 3, running 1 [c], done 2, failed 1"), "{}", s.queue_line());
        let html = crate::report::index::html(&s);
        assert!(html.contains("<li>w &lt;1&gt;</li>") && !html.contains("w <1>"));
        assert!(html.contains("data-key=\"waiting\">3<") && html.contains("data-key=\"roughness\">0.0600<"));
        assert!(html.contains("href=\"b/error.json\"") && html.contains("1 capture folder(s) still arriving"));
        let _ = std::fs::remove_dir_all(&outbox);
    }

    #[test]
    fn a_broken_material_or_queue_file_is_named() {
        let outbox = scratch("broken");
        std::fs::create_dir_all(outbox.join("a")).unwrap();
        std::fs::write(outbox.join("a/material.json"), r#"{"brdf": {"diffuse_albedo": [0.5, 0.5], "specular_albedo": 0.04, "roughness": 0.06}}"#).unwrap();
        let s = StationSummary::from_entries(&outbox, &[entry("a", "v", "done", 1)], None).unwrap();
        let err = s.rows[0].material.clone().unwrap().unwrap_err();
        assert!(err.contains("material.json") && err.contains("brdf.diffuse_albedo") && err.contains("length 2"), "{err}");
        std::fs::write(outbox.join(QUEUE_FILE), "{").unwrap();
        let e = StationSummary::from_entries(&outbox, &[], None).unwrap_err().to_string();
        assert!(e.contains(QUEUE_FILE), "{e}");
        let _ = std::fs::remove_dir_all(&outbox);
    }
}
