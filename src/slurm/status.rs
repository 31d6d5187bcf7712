//! The Slurm part of `swatch status`: the capture versions of swatch's jobs that squeue lists
//! as queued or running, beside what the journal says of them. Kept apart from the journal
//! summary (`crate::watch::journal::summary`), which it follows under its own heading.

use std::path::Path;

use super::submit::QueueView;
use crate::watch::journal::Entry;

/// The section `swatch status` prints after the journal summary.
pub fn slurm_status(outbox: &Path, entries: &[Entry]) -> String {
    let mut out = String::from("--- slurm ---\n");
    let view = match QueueView::read(outbox) {
        Ok(v) => v,
        Err(e) => {
            out.push_str(&format!("squeue could not be asked: {e}\n"));
            return out;
        }
    };
    let running = view.queued.values().filter(|t| t.is_running()).count();
    out.push_str(&format!(
        "jobs recorded: {}; capture versions queued: {}, running: {}\n",
        view.jobs.len(),
        view.queued.len() - running,
        running
    ));
    let mut rows: Vec<_> = view.queued.iter().collect();
    rows.sort_by_key(|r| (r.1.task.job, r.1.task.task));
    for ((name, version), t) in rows {
        let last = entries.iter().rev().find(|e| &e.capture == name && &e.version == version);
        let journal = match last {
            Some(e) => format!("journal: {} {} on {}", e.state, e.time, e.host),
            None => "journal: not started".into(),
        };
        out.push_str(&format!("  {name} {version} {} {} ({}) {journal}\n", t.task.id(), t.state, t.reason));
    }
    out
}
