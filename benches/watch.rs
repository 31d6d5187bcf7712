//! A burst of 50 captures through `swatch watch --once`: wall time and the daemon's peak
//! resident memory (VmHWM, read from /proc while it runs).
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
}
