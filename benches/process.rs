//! `swatch process` end to end on a capture of five 24-megapixel (6000x4000) JPEG exemplar
//! brackets with EXIF plus six 512x256 probe brackets, written by `swatch::synth::capture`
//! (the scene rendered at 750x500 and upsampled, to keep the set-up short; the timed run does
//! not know that). Runs the release binary as a child process, as a capture station would,
//! and prints wall time, the per-stage `timings_ms` of material.json and the child's peak
//! resident memory (`VmHWM` from /proc/<pid>/status, polled every 10 ms).
//!
//! `cargo bench --bench process [-- WIDTHxHEIGHT]`. Target on the 2-core reference machine:
//! under 6 s and under 2 GB.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use swatch::brdf::Brdf;
use swatch::synth::capture::{write_capture, SyntheticCapture};


fn main() {
    let (w, h) = common::size_arg((6000, 4000));
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-process");
    let cap_dir = root.join("inbox/bench_capture");
    let outbox = root.join("outbox");
    let pano = swatch::io::read_radiance(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture/probe.exr"))
        .expect("bundled probe");
    let yaw = swatch::probe::yaw_placing_brightest_at(&pano, 150.0);
    let brdf = Brdf { diffuse_albedo: [0.5, 0.1, 0.1], specular_albedo: 0.04, roughness: 0.05 };
    let mut cap = SyntheticCapture::new(brdf, pano, yaw);
    cap.width = w;
    cap.height = h;
    cap.render_scale = (w / 750).max(1);
    let t = Instant::now();
    // Reuse a capture of the same size from an earlier run (set-up takes a minute).
    let stamp = cap_dir.join("bench-size.txt");
    let want = format!("{w}x{h} {:?}", cap.brdf);
    if std::fs::read_to_string(&stamp).ok().as_deref() != Some(want.as_str()) {
        write_capture(&cap_dir, &cap).expect("write capture");
        std::fs::write(&stamp, &want).expect("stamp");
    }
    let bytes: u64 = std::fs::read_dir(cap_dir.join("exemplar")).expect("dir").flatten().map(|e| e.metadata().map(|m| m.len()).unwrap_or(0)).sum();
    println!("set-up: {w}x{h}, {} exemplar + {} probe JPEG brackets ({:.0} MB of exemplar JPEG) written in {:.1} s", cap.exemplar_brackets, cap.probe_brackets, bytes as f64 / 1e6, t.elapsed().as_secs_f64());

    for run in 0..2 {
        let _ = std::fs::remove_dir_all(&outbox);
        let t = Instant::now();
        let mut child = Command::new(env!("CARGO_BIN_EXE_swatch"))
            .args(["process", cap_dir.to_str().expect("utf-8"), "--out", outbox.to_str().expect("utf-8")])
            .spawn()
            .expect("run swatch");
        let (status, peak) = common::wait_with_peak(&mut child, Duration::from_millis(10));
        let wall = t.elapsed().as_secs_f64();
        assert!(status.success(), "swatch process failed");
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(outbox.join("bench_capture/material.json")).expect("material.json")).expect("json");
        let stages: Vec<String> = m["timings_ms"]
            .as_object()
            .expect("timings")
            .iter()
            .map(|(k, v)| format!("{k} {:.0}", v.as_f64().unwrap_or(0.0)))
            .collect();
        println!("run {run}: wall {wall:.2} s, peak RSS {:.0} MiB; stages (ms): {}", peak as f64 / 1024.0, stages.join(", "));
        let b = &m["brdf"];
        println!("        brdf {} {} {}, white balance {}", b["diffuse_albedo"], b["specular_albedo"], b["roughness"], m["white_balance"]["gains"]);
    }
}
