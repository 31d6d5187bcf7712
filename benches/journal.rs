//! The daemon's bookkeeping per job against the number of capture versions already
//! journalled (issue 9 point 6): a synthetic outbox whose journal.jsonl holds N finished
//! versions (a claimed and a done line each, as the daemon writes them), N = 10 .. 10,000.
//!
//!     cargo bench --bench journal
//!
//! Per job, as `watch::job::run_job` does it: the journal asked whether the version is
//! finished, then a `claimed` and a `done` line appended (each fsynced). Timed through the
//! index (`Journal::finished`) and, for comparison, through a full read of the journal (what
//! every job did before). Then one inbox scan over N finished capture folders, walking every
//! capture (`Scanner::scan`) against reusing the unchanged ones (`Scanner::scan_skipping`),
//! and the start-up compaction of the 2N-line journal.

use std::path::Path;
use std::time::Instant;

use swatch::watch::journal::{Entry, Journal};
use swatch::watch::scan::Scanner;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// journal.jsonl with `n` finished versions, written in one go.
fn synthetic_journal(outbox: &Path, n: usize) {
    std::fs::create_dir_all(outbox).unwrap();
    let mut text = String::new();
    for i in 0..n {
        for state in ["claimed", "done"] {
            let mut e = Entry::new(&format!("capture{i:05}"), &format!("{i:016x}"), state);
            if state == "done" {
                e.ms = Some(1234.0);
                e.package = Some(outbox.join(format!("capture{i:05}")).display().to_string());
                e.brdf = Some(serde_json::json!({"diffuse_albedo": [0.5, 0.4, 0.3], "specular_albedo": 0.04, "roughness": 0.2}));
            }
            text.push_str(&serde_json::to_string(&e).unwrap());
            text.push('\n');
        }
    }
    std::fs::write(outbox.join("journal.jsonl"), text).unwrap();
}

fn main() {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-journal");
    let _ = std::fs::remove_dir_all(&root);
    let jobs = 200;
    println!("per job ({jobs} jobs, median; full read: 50): lookup + claimed + done appended (fsynced)");
    println!("{:>7} | {:>14} {:>12} | {:>16} | {:>12} {:>12} | {:>12}", "N", "lookup index", "job index", "lookup full read", "scan walk", "scan reuse", "compaction");
    for n in [10usize, 100, 1000, 10_000] {
        let outbox = root.join(format!("outbox-{n}"));
        synthetic_journal(&outbox, n);
        let journal = Journal::new(&outbox);
        journal.finished("warm-up", "0").unwrap(); // the start-up read, once
        let (mut lookup, mut job, mut full) = (Vec::new(), Vec::new(), Vec::new());
        for j in 0..jobs {
            let (name, version) = (format!("new{j:04}"), format!("{j:016x}"));
            let t = Instant::now();
            assert!(journal.finished(&name, &version).unwrap().is_none());
            lookup.push(t.elapsed().as_secs_f64() * 1e6);
            journal.append(&Entry::new(&name, &version, "claimed")).unwrap();
            journal.append(&Entry::new(&name, &version, "done")).unwrap();
            job.push(t.elapsed().as_secs_f64() * 1e6);
        }
        // The old way, in a loop of its own (it would evict the index's caches): the whole
        // journal read for the same question.
        for j in 0..jobs.min(50) {
            let (name, version) = (format!("new{j:04}"), format!("{j:016x}"));
            let t = Instant::now();
            let old = journal.read().unwrap().into_iter().rev().find(|e| e.capture == name && e.version == version && e.is_final());
            full.push(t.elapsed().as_secs_f64() * 1e6);
            assert!(old.is_some());
        }
        // An inbox of n finished captures (capture.toml and one bracket in a sub-folder each).
        let inbox = root.join(format!("inbox-{n}"));
        for i in 0..n {
            let dir = inbox.join(format!("capture{i:05}/exemplar"));
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(inbox.join(format!("capture{i:05}/capture.toml")), "[exemplar]\n").unwrap();
            std::fs::write(dir.join("IMG_0001.jpg"), "jpeg").unwrap();
        }
        let z = std::time::Duration::ZERO;
        let mut scanner = Scanner::default();
        scanner.scan(&inbox, z, z);
        let first = scanner.scan(&inbox, z, z);
        let done: std::collections::HashSet<(String, String)> = first.ready.iter().map(|r| (r.name.clone(), r.version.clone())).collect();
        let is_done = |c: &str, v: &str| done.contains(&(c.to_string(), v.to_string()));
        let walk = median((0..5).map(|_| { let t = Instant::now(); scanner.scan(&inbox, z, z); t.elapsed().as_secs_f64() * 1e3 }).collect());
        scanner.scan_skipping(&inbox, z, z, &is_done);
        let reuse = median(
            (0..5)
                .map(|_| {
                    let t = Instant::now();
                    let r = scanner.scan_skipping(&inbox, z, z, &is_done);
                    let ms = t.elapsed().as_secs_f64() * 1e3;
                    assert_eq!(r.reused, n);
                    ms
                })
                .collect(),
        );
        synthetic_journal(&outbox, n);
        let t = Instant::now();
        let c = Journal::new(&outbox).compact().unwrap();
        let compaction = t.elapsed().as_secs_f64() * 1e3;
        assert_eq!((c.before, c.after), (2 * n, n));
        println!(
            "{n:>7} | {:>11.1} us {:>9.0} us | {:>13.0} us | {walk:>9.1} ms {reuse:>9.1} ms | {compaction:>9.1} ms",
            median(lookup),
            median(job),
            median(full)
        );
    }
}
