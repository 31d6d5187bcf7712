//! A burst of 50 captures through `swatch watch --once`: wall time and the daemon's peak
//! resident memory (VmHWM, read from /proc while it runs); then the time to rewrite
//! outbox/index.html over those packages (the daemon does it after every job) and of
//! `swatch status`.
//!
//!     cargo bench --bench watch
//!
//! The captures are copies of tests/data/sample_capture (merged HDR, 320-ish pixels of
//! region of interest), processed with speed = "fast" by the number of cores in workers.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};


fn main() {
    let n: usize = std::env::var("SWATCH_BENCH_CAPTURES").ok().and_then(|v| v.parse().ok()).unwrap_or(50);
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-watch");
    let _ = std::fs::remove_dir_all(&root);
    let inbox = common::sample_inbox(&root, n);
    let config = root.join("station.toml");
    std::fs::write(
        &config,
        format!("inbox = {:?}\noutbox = {:?}\nsettle_ms = 100\npoll_interval_ms = 100\nspeed = \"fast\"\n", inbox.display().to_string(), root.join("outbox").display().to_string()),
    )
    .unwrap();
    // Let the burst settle before the clock starts.
    std::thread::sleep(Duration::from_millis(150));
    let t = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_swatch"))
        .args(["watch", "--once", "--config"])
        .arg(&config)
        .stderr(Stdio::null())
        .spawn()
        .expect("start swatch watch");
    let (status, peak) = common::wait_with_peak(&mut child, Duration::from_millis(20));
    let wall = t.elapsed().as_secs_f64();
    let packages = (0..n).filter(|i| root.join(format!("outbox/c{i:03}/material.json")).is_file()).count();
    let workers = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    println!(
        "watch --once: {n} captures, {workers} workers: {wall:.2} s wall ({:.0} ms/capture), {packages} packages, exit {:?}, peak RSS {:.1} MiB (VmHWM)",
        wall * 1e3 / n as f64,
        status.code(),
        peak as f64 / 1024.0
    );
    assert!(status.success() && packages == n, "not every capture became a package");

    // What the daemon pays after every job for the operator's pages: index.html + queue.json
    // over this outbox (the journal read incrementally by the daemon's one reader, the newest
    // packages' material.json read), and `swatch status`.
    let outbox = root.join("outbox");
    let journal = swatch::watch::Journal::new(&outbox);
    let mut refresh_ms: Vec<f64> = (0..10)
        .map(|_| {
            let t = Instant::now();
            swatch::report::index::refresh(&journal, &outbox, swatch::report::QueueState::now(0, 0, Vec::new(), false)).expect("index refresh");
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    refresh_ms.sort_by(f64::total_cmp);
    let t = Instant::now();
    let st = Command::new(env!("CARGO_BIN_EXE_swatch")).arg("status").arg(&outbox).output().expect("swatch status");
    let status_ms = t.elapsed().as_secs_f64() * 1e3;
    let index_kib = std::fs::metadata(outbox.join("index.html")).map(|m| m.len() as f64 / 1024.0).unwrap_or(0.0);
    println!(
        "index.html over {packages} packages: refresh median {:.1} ms (min {:.1}, max {:.1}, 10 runs), {index_kib:.0} KiB; swatch status {status_ms:.0} ms (exit {:?})",
        refresh_ms[5],
        refresh_ms[0],
        refresh_ms[9],
        st.status.code()
    );
}
