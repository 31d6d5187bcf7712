//! The station's configuration (`config/station.toml`), read strictly: an unknown key is an
//! error that names the key and its line. Command-line flags override the file.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::capture::parse_toml;
use crate::error::{Error, Result};
use crate::estimate::Speed;

/// The default configuration path, relative to the working directory.
pub const DEFAULT_CONFIG: &str = "config/station.toml";

/// What is done with a capture folder once its package (or error.json) is written. Inputs
/// are never modified, moved or deleted (specs/capture-format.md), so the only choice is to
/// keep it where it is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnFinished {
    /// Leave the capture in the inbox untouched (the journal remembers it is done).
    #[default]
    Keep,
}

/// Where the daemon runs the captures.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Executor {
    /// Worker threads in the daemon.
    #[default]
    Local,
    /// Slurm array jobs (`crate::slurm`).
    Slurm,
}

/// How captures go to Slurm (`[slurm]` in station.toml; `swatch submit` flags).
#[derive(Clone, Debug, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmOptions {
    /// `--partition` for sbatch; `None` uses the cluster's default partition.
    pub partition: Option<String>,
    /// Tasks of one array job running at once (sbatch `--array=...%N`); `None`: no limit.
    pub max_parallel: Option<u32>,
    /// Further sbatch options, passed through as given (`["--time=00:30:00", "--mem=4G"]`).
    pub sbatch_args: Vec<String>,
    /// The daemon asks squeue about its jobs at most this often (seconds).
    pub poll_s: u64,
    /// The daemon gathers ready captures for this long into one array job (milliseconds).
    pub batch_ms: u64,
}

impl Default for SlurmOptions {
    fn default() -> Self {
        Self { partition: None, max_parallel: None, sbatch_args: Vec::new(), poll_s: 30, batch_ms: 5000 }
    }
}

/// The file as written: every key optional.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct StationFile {
    inbox: Option<PathBuf>,
    outbox: Option<PathBuf>,
    workers: Option<usize>,
    settle_ms: Option<u64>,
    poll_interval_ms: Option<u64>,
    grace_s: Option<u64>,
    on_finished: Option<OnFinished>,
    speed: Option<Speed>,
    response: Option<PathBuf>,
    executor: Option<Executor>,
    slurm: Option<SlurmOptions>,
    job_timeout_s: Option<u64>,
    job_memory_mb: Option<u64>,
}

/// The resolved station configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct StationConfig {
    /// Folder watched for capture folders.
    pub inbox: PathBuf,
    /// Folder receiving packages, error.json files, the journal and the claims.
    pub outbox: PathBuf,
    /// Captures processed at once.
    pub workers: usize,
    /// A capture is complete when no file in it changed for this long.
    pub settle_ms: u64,
    /// The inbox is rescanned at least this often, events or not (network shares).
    pub poll_interval_ms: u64,
    /// On SIGINT/SIGTERM, running jobs get this long to finish.
    pub grace_s: u64,
    /// What happens to finished captures.
    pub on_finished: OnFinished,
    /// Estimator speed setting.
    pub speed: Speed,
    /// Camera response curve (.json or .toml in calib/) for every capture's 8-bit brackets;
    /// `None` recovers one per capture from its exemplar brackets.
    pub response: Option<PathBuf>,
    /// Local worker threads or Slurm.
    pub executor: Executor,
    /// The Slurm executor's settings.
    pub slurm: SlurmOptions,
    /// A local job's child process is killed after this many seconds (stage `timeout`).
    pub job_timeout_s: u64,
    /// Address space (RLIMIT_AS) of a local job's child process, MiB; 0: no limit.
    pub job_memory_mb: u64,
}

impl Default for StationConfig {
    fn default() -> Self {
        Self {
            inbox: PathBuf::from("inbox"),
            outbox: PathBuf::from("outbox"),
            workers: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
            settle_ms: 2000,
            poll_interval_ms: 2000,
            grace_s: 30,
            on_finished: OnFinished::Keep,
            speed: Speed::Default,
            response: None,
            executor: Executor::Local,
            slurm: SlurmOptions::default(),
            job_timeout_s: 3600,
            job_memory_mb: 16384,
        }
    }
}

/// Overrides from the command line.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    /// `--inbox`.
    pub inbox: Option<PathBuf>,
    /// `--outbox`.
    pub outbox: Option<PathBuf>,
    /// `--workers`.
    pub workers: Option<usize>,
    /// `--settle-ms`.
    pub settle_ms: Option<u64>,
    /// `--poll-interval-ms`.
    pub poll_interval_ms: Option<u64>,
    /// `--grace-s`.
    pub grace_s: Option<u64>,
    /// `--executor`.
    pub executor: Option<Executor>,
}

impl StationConfig {
    /// Parses a configuration file's text (`path` for messages).
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let file: StationFile = parse_toml(text).map_err(|m| Error::invalid(path, m))?;
        let d = Self::default();
        let c = Self {
            inbox: file.inbox.unwrap_or(d.inbox),
            outbox: file.outbox.unwrap_or(d.outbox),
            workers: file.workers.unwrap_or(d.workers),
            settle_ms: file.settle_ms.unwrap_or(d.settle_ms),
            poll_interval_ms: file.poll_interval_ms.unwrap_or(d.poll_interval_ms),
            grace_s: file.grace_s.unwrap_or(d.grace_s),
            on_finished: file.on_finished.unwrap_or(d.on_finished),
            speed: file.speed.unwrap_or(d.speed),
            response: file.response,
            executor: file.executor.unwrap_or(d.executor),
            slurm: file.slurm.unwrap_or(d.slurm),
            job_timeout_s: file.job_timeout_s.unwrap_or(d.job_timeout_s),
            job_memory_mb: file.job_memory_mb.unwrap_or(d.job_memory_mb),
        };
        c.validate().map_err(|m| Error::invalid(path, m))?;
        Ok(c)
    }

    /// Loads `explicit` (an error when missing), else [`DEFAULT_CONFIG`] when it exists,
    /// else the defaults; then applies the overrides.
    pub fn load(explicit: Option<&Path>, overrides: &Overrides) -> Result<Self> {
        let mut c = match explicit {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, "reading the station configuration", e))?;
                Self::parse(&text, p)?
            }
            None => {
                let p = Path::new(DEFAULT_CONFIG);
                match std::fs::read_to_string(p) {
                    Ok(text) => Self::parse(&text, p)?,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => Self::default(),
                    Err(e) => return Err(Error::io(p, "reading the station configuration", e)),
                }
            }
        };
        if let Some(v) = &overrides.inbox {
            c.inbox = v.clone();
        }
        if let Some(v) = &overrides.outbox {
            c.outbox = v.clone();
        }
        c.workers = overrides.workers.unwrap_or(c.workers);
        c.settle_ms = overrides.settle_ms.unwrap_or(c.settle_ms);
        c.poll_interval_ms = overrides.poll_interval_ms.unwrap_or(c.poll_interval_ms);
        c.grace_s = overrides.grace_s.unwrap_or(c.grace_s);
        c.executor = overrides.executor.unwrap_or(c.executor);
        c.validate().map_err(Error::Usage)?;
        Ok(c)
    }

    fn validate(&self) -> std::result::Result<(), String> {
        if self.workers == 0 || self.workers > 256 {
            return Err(format!("workers must be in 1..=256, got {}", self.workers));
        }
        if self.poll_interval_ms == 0 {
            return Err("poll_interval_ms must be at least 1".into());
        }
        if self.slurm.max_parallel == Some(0) {
            return Err("slurm.max_parallel must be at least 1".into());
        }
        if self.job_timeout_s == 0 {
            return Err("job_timeout_s must be at least 1".into());
        }
        if self.job_memory_mb != 0 && self.job_memory_mb < 256 {
            return Err(format!("job_memory_mb must be 0 (no limit) or at least 256, got {}", self.job_memory_mb));
        }
        if self.slurm.poll_s == 0 {
            return Err("slurm.poll_s must be at least 1 (squeue is asked at most this often)".into());
        }
        Ok(())
    }
}


#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slurm_table_is_read_strictly() {
        let p = Path::new("station.toml");
        let c = StationConfig::parse("executor = \"slurm\"\n[slurm]\npartition = \"night\"\nmax_parallel = 4\nsbatch_args = [\"--time=00:30:00\"]\n", p).unwrap();
        assert_eq!(c.executor, Executor::Slurm);
        assert_eq!(c.slurm.partition.as_deref(), Some("night"));
        assert_eq!(c.slurm.max_parallel, Some(4));
        assert_eq!(c.slurm.sbatch_args, vec!["--time=00:30:00".to_string()]);
        assert_eq!(c.slurm.poll_s, 30, "unset keys keep their defaults");
        let e = StationConfig::parse("[slurm]\npartiton = \"night\"\n", p).unwrap_err().to_string();
        assert!(e.contains("partiton") && e.contains("station.toml"), "{e}");
        let e = StationConfig::parse("[slurm]\nmax_parallel = 0\n", p).unwrap_err().to_string();
        assert!(e.contains("max_parallel"), "{e}");
        assert_eq!(StationConfig::parse("", p).unwrap().executor, Executor::Local);
        let c = StationConfig::parse("job_timeout_s = 90\njob_memory_mb = 2048\n", p).unwrap();
        assert_eq!((c.job_timeout_s, c.job_memory_mb), (90, 2048));
        let d = StationConfig::parse("", p).unwrap();
        assert_eq!((d.job_timeout_s, d.job_memory_mb), (3600, 16384), "the documented defaults");
        let e = StationConfig::parse("job_timeout_s = 0\n", p).unwrap_err().to_string();
        assert!(e.contains("job_timeout_s"), "{e}");
        let e = StationConfig::parse("job_memory_mb = 10\n", p).unwrap_err().to_string();
        assert!(e.contains("job_memory_mb"), "{e}");
    }
}
