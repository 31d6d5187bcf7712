//! Throughput: captures per hour through a one-node Slurm on this machine (`swatch submit`,
//! one array task per capture) against the local daemon (`swatch watch --once`), with 1 and 2
//! CPUs each, and the per-capture cost that the README's N-node model uses.
//!
//!     cargo bench --bench slurm                 # 40 captures a run
//!     SWATCH_BENCH_CAPTURES=100 cargo bench --bench slurm
//!
//! The captures are copies of tests/data/sample_capture (merged HDR) at speed = "fast", as in
//! benches/watch.rs. Slurm's CPUs are the node's `CPUs=` (one task per CPU); the local
//! daemon's are its `--workers`. Needs root, slurm-wlm and munge (scripts/setup.sh).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use swatch::slurm::cluster::{self, LocalCluster};
use swatch::watch::Journal;

fn station(root: &Path, inbox: &Path, outbox: &Path) -> PathBuf {
    let config = root.join("station.toml");
    std::fs::write(
        &config,
        format!("inbox = {:?}\noutbox = {:?}\nsettle_ms = 100\npoll_interval_ms = 100\nspeed = \"fast\"\n", inbox.display().to_string(), outbox.display().to_string()),
    )
    .unwrap();
    config
}

/// Journalled done versions and the mean processing time of one (ms, from the journal).
fn done(outbox: &Path) -> (usize, f64) {
    let e: Vec<_> = Journal::new(outbox).read().unwrap().into_iter().filter(|e| e.state == "done").collect();
    let ms = e.iter().filter_map(|e| e.ms).sum::<f64>() / e.len().max(1) as f64;
    (e.len(), ms)
}

fn local(root: &Path, n: usize, workers: usize) -> (f64, f64) {
    let _ = std::fs::remove_dir_all(root);
    let inbox = common::sample_inbox(root, n);
    let outbox = root.join("outbox");
    let config = station(root, &inbox, &outbox);
    std::thread::sleep(Duration::from_millis(150));
    let t = Instant::now();
    let status = Command::new(env!("CARGO_BIN_EXE_swatch"))
        .args(["watch", "--once", "--workers", &workers.to_string(), "--config"])
        .arg(&config)
        .stderr(Stdio::null())
        .status()
        .expect("swatch watch");
    let wall = t.elapsed().as_secs_f64();
    let (d, ms) = done(&outbox);
    assert!(status.success() && d == n, "local: {d} of {n} done");
    (wall, ms)
}

fn slurm(root: &Path, n: usize, cpus: usize) -> (f64, f64) {
    let _ = std::fs::remove_dir_all(root);
    let inbox = common::sample_inbox(root, n);
    let outbox = root.join("outbox");
    let config = station(root, &inbox, &outbox);
    let cl = LocalCluster::start(&std::env::temp_dir().join(format!("swatch-slurm-bench-{}", std::process::id())), cpus).expect("local Slurm");
    std::thread::sleep(Duration::from_millis(150));
    let t = Instant::now();
    let o = cl.command(env!("CARGO_BIN_EXE_swatch")).args(["submit", "--config"]).arg(&config).output().unwrap();
    assert!(o.status.success(), "submit: {}", String::from_utf8_lossy(&o.stderr));
    // The journal is a file: polling it costs slurmctld nothing.
    while done(&outbox).0 < n {
        assert!(t.elapsed() < Duration::from_secs(3600), "Slurm run did not finish");
        std::thread::sleep(Duration::from_millis(50));
    }
    let wall = t.elapsed().as_secs_f64();
    (wall, done(&outbox).1)
}

fn main() {
    if let Some(why) = cluster::unavailable() {
        eprintln!("skipped: {why}");
        return;
    }
    let n: usize = std::env::var("SWATCH_BENCH_CAPTURES").ok().and_then(|v| v.parse().ok()).unwrap_or(40);
    let cores = std::thread::available_parallelism().map(|c| c.get()).unwrap_or(1);
    let base = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-slurm");
    println!("{n} captures (sample_capture copies, speed fast), {cores} cores");
    for cpus in [1, 2].into_iter().filter(|&c| c <= cores) {
        let (lw, lms) = local(&base.join(format!("local{cpus}")), n, cpus);
        let (sw, sms) = slurm(&base.join(format!("slurm{cpus}")), n, cpus);
        println!(
            "{cpus} CPU: local watch {lw:.1} s ({:.0} captures/h, {lms:.0} ms processing each) | Slurm {sw:.1} s ({:.0} captures/h, {sms:.0} ms processing each); \
             per capture {:.2} CPU-s local, {:.2} CPU-s Slurm ({:.2} s overhead per task)",
            n as f64 * 3600.0 / lw,
            n as f64 * 3600.0 / sw,
            lw * cpus as f64 / n as f64,
            sw * cpus as f64 / n as f64,
            (sw - lw) * cpus as f64 / n as f64
        );
    }
}
