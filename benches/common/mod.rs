//! What the benchmarks share: a child's peak resident memory, polled from /proc, the
//! `WxH` size argument and an inbox of sample-capture copies. Each bench includes this module and uses a part of it.
#![allow(dead_code)]

use std::process::{Child, ExitStatus};
use std::time::Duration;

/// Peak resident set size (VmHWM) of process `pid`, KiB; None once it is gone or off Linux.
pub fn vm_hwm_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines().find_map(|l| l.strip_prefix("VmHWM:")).and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// Waits for `child`, polling its peak RSS every `poll`; returns its status and the peak, KiB.
pub fn wait_with_peak(child: &mut Child, poll: Duration) -> (ExitStatus, u64) {
    let pid = child.id();
    let mut peak = 0u64;
    loop {
        if let Some(k) = vm_hwm_kib(pid) {
            peak = peak.max(k);
        }
        if let Some(s) = child.try_wait().expect("wait for the child") {
            return (s, peak);
        }
        std::thread::sleep(poll);
    }
}

/// The image size given as a `WxH` argument (`6000x4000`), or `default` when none is.
pub fn size_arg(default: (usize, usize)) -> (usize, usize) {
    std::env::args()
        .skip(1)
        .find_map(|a| a.split_once('x').and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?))))
        .unwrap_or(default)
}

/// `root/inbox` holding `n` copies of tests/data/sample_capture named `c000`, `c001`, ...
pub fn sample_inbox(root: &std::path::Path, n: usize) -> std::path::PathBuf {
    let sample = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture");
    let inbox = root.join("inbox");
    for i in 0..n {
        let dir = inbox.join(format!("c{i:03}"));
        std::fs::create_dir_all(&dir).unwrap();
        for f in ["exemplar.exr", "probe.exr", "mask.png", "capture.toml"] {
            std::fs::copy(sample.join(f), dir.join(f)).unwrap();
        }
    }
    inbox
}
