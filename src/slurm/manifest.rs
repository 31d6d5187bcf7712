//! The files of `OUTBOX/.slurm/`: batch manifests (the captures of one array job and how they
//! are processed) and job records (which manifest a job id runs). Both are written to a
//! temporary name and renamed into place, so a reader sees them whole or not at all.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::estimate::Speed;
use crate::watch::scan::Ready;

/// Folder of swatch's Slurm files in the outbox.
pub const SLURM_DIR: &str = ".slurm";

/// Schema of a batch manifest.
pub const MANIFEST_SCHEMA: &str = "swatch.slurm-batch/1";

/// One capture version of a batch: array task `i` runs `captures[i]`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BatchEntry {
    /// Capture name (its folder name, and its package's).
    pub name: String,
    /// The version submitted (file-set hash); a capture changed since is not processed by this task.
    pub version: String,
    /// The capture folder (absolute).
    pub dir: PathBuf,
}

impl BatchEntry {
    /// As the daemon's scanner names a ready capture.
    pub fn ready(&self) -> Ready {
        Ready { name: self.name.clone(), dir: self.dir.clone(), version: self.version.clone() }
    }
}

/// A batch manifest: `OUTBOX/.slurm/batch-<stamp>.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_SCHEMA`].
    pub schema: String,
    /// The outbox (absolute).
    pub outbox: PathBuf,
    /// Estimator speed setting.
    pub speed: Speed,
    /// Camera response file for 8-bit brackets (absolute), if the station uses one.
    pub response: Option<PathBuf>,
    /// Who submitted (owner tag) and when (ms since the epoch).
    pub submitted_by: String,
    /// Milliseconds since the epoch at submission.
    pub unix_ms: u64,
    /// Array task i processes `captures[i]`.
    pub captures: Vec<BatchEntry>,
}

/// A job record: `OUTBOX/.slurm/job-<id>.json`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct JobRecord {
    /// The array job id.
    pub job: u64,
    /// The manifest's file name in `.slurm/`.
    pub manifest: String,
}

/// Writes `value` as JSON to `path` through a temporary file and a rename.
pub fn write_whole(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| Error::invalid(path, format!("serialising: {e}")))?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", crate::owner::Owner::this().tag()));
    std::fs::write(&tmp, text).map_err(|e| Error::io(&tmp, "writing", e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, "renaming into place", e)
    })
}

/// Reads a manifest, checking its schema.
pub fn read_manifest(path: &Path) -> Result<Manifest> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, "reading the batch manifest", e))?;
    let m: Manifest = serde_json::from_str(&text).map_err(|e| Error::invalid(path, format!("not a batch manifest: {e}")))?;
    if m.schema != MANIFEST_SCHEMA {
        return Err(Error::invalid(path, format!("schema {:?}, expected {MANIFEST_SCHEMA:?}", m.schema)));
    }
    Ok(m)
}

/// Every job record of `outbox` with its manifest (records whose manifest cannot be read are
/// skipped with a warning: they name no capture this run can account for).
pub fn jobs(outbox: &Path) -> Result<Vec<(JobRecord, Manifest)>> {
    let dir = outbox.join(SLURM_DIR);
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(Error::io(&dir, "listing the Slurm job records", e)),
    };
    let mut out = Vec::new();
    for e in entries.flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if !(n.starts_with("job-") && n.ends_with(".json")) {
            continue;
        }
        let rec: JobRecord = match std::fs::read_to_string(e.path()).map_err(|x| x.to_string()).and_then(|t| serde_json::from_str(&t).map_err(|x| x.to_string())) {
            Ok(r) => r,
            Err(m) => {
                tracing::warn!(file = %e.path().display(), "unreadable job record: {m}");
                continue;
            }
        };
        match read_manifest(&dir.join(&rec.manifest)) {
            Ok(m) => out.push((rec, m)),
            Err(err) => tracing::warn!("job {}: {err}", rec.job),
        }
    }
    out.sort_by_key(|(r, _)| r.job);
    Ok(out)
}
