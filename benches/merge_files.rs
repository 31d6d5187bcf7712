//! `swatch merge` file to file against OpenCV's pipeline (Python: `imread` x3 +
//! `CalibrateDebevec` + `MergeDebevec` + `imwrite` of a float EXR), on the same three 6000x4000
//! JPEG brackets, in one run. The brackets are shot by `swatch::synth::camera` (photon and read
//! noise, the camera's tone curve, EXIF) from a textured scene, two stops apart, and kept in
//! `CARGO_TARGET_TMPDIR` for later runs.
//!
//! `cargo bench --bench merge_files [-- WIDTHxHEIGHT]`. Both run as child processes, alternately,
//! three times each; prints each wall time, the best and median of each, their ratio (OpenCV /
//! swatch), each child's peak resident memory (`VmHWM` polled every 5 ms) and output size.
//! Needs /usr/bin/python3 with cv2 (python3-opencv); without it only swatch is timed.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use swatch::image::RgbImage;
use swatch::synth::camera::{Camera, Shot};

const PYTHON: &str = "/usr/bin/python3";

const OPENCV_PIPELINE: &str = "import sys, glob, cv2, numpy as np\n\
files = sorted(glob.glob(sys.argv[1] + '/*.jpg'))\n\
times = np.array([float(t) for t in sys.argv[3].split(',')], dtype=np.float32)\n\
imgs = [cv2.imread(f) for f in files]\n\
response = cv2.createCalibrateDebevec().process(imgs, times)\n\
hdr = cv2.createMergeDebevec().process(imgs, times, response)\n\
assert cv2.imwrite(sys.argv[2], hdr)\n";


/// Runs `cmd`, returning wall seconds and peak RSS in MiB; panics with its stderr on failure.
fn run(cmd: &mut Command) -> (f64, f64) {
    let t = Instant::now();
    let mut child = cmd.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped()).spawn().expect("spawn");
    let (status, peak) = common::wait_with_peak(&mut child, Duration::from_millis(5));
    let wall = t.elapsed().as_secs_f64();
    if !status.success() {
        let mut err = String::new();
        use std::io::Read as _;
        child.stderr.take().map(|mut e| e.read_to_string(&mut err));
        panic!("{cmd:?} failed: {err}");
    }
    (wall, peak as f64 / 1024.0)
}

/// Textured linear radiance: a left-to-right ramp over 0.02 .. 60, fine ripples and a per-pixel
/// pattern (a photo's detail), colour varying down the frame.
fn scene(w: usize, h: usize) -> RgbImage {
    let mut img = RgbImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
            let detail = 1.0 + 0.2 * ((x * 7 + y * 13) % 17) as f32 / 17.0 + 0.25 * (40.0 * v + 31.0 * u).sin();
            let base = 10f32.powf(-1.7 + 3.5 * u) * detail;
            *img.get_mut(x, y) = [base * (1.0 - 0.4 * v), base * 0.8, base * (0.6 + 0.4 * v)];
        }
    }
    img
}

fn stats(v: &mut [f64]) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[0], v[v.len() / 2])
}

fn main() {
    let (w, h) = common::size_arg((6000, 4000));
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-merge-files");
    let brackets = root.join(format!("brackets-{w}x{h}"));
    let camera = Camera::default();
    // Relative exposures (f/8, ISO 100) two stops apart; sensitivity 128 puts 1/256 s .. 1/16 s
    // across the scene's range.
    let shots = [Shot { t: (1, 256), n: 8.0, iso: 100 }, Shot { t: (1, 64), n: 8.0, iso: 100 }, Shot { t: (1, 16), n: 8.0, iso: 100 }];
    let t = Instant::now();
    let stamp = brackets.join("bench-size.txt");
    if std::fs::read_to_string(&stamp).ok().as_deref() != Some(&format!("{w}x{h} {shots:?}")) {
        let _ = std::fs::remove_dir_all(&brackets);
        camera.write_brackets(&brackets, &scene(w, h), &shots, 1).expect("write brackets");
        std::fs::write(&stamp, format!("{w}x{h} {shots:?}")).expect("stamp");
    }
    let bytes: u64 = std::fs::read_dir(&brackets).expect("dir").flatten().map(|e| e.metadata().map(|m| m.len()).unwrap_or(0)).sum();
    println!("set-up: three {w}x{h} JPEG brackets ({:.1} MB) ready in {:.1} s", bytes as f64 / 1e6, t.elapsed().as_secs_f64());
    // OpenCV gets the exposure times themselves (its unit; swatch reads them from EXIF).
    let times: Vec<String> = shots.iter().map(|s| format!("{}", s.t.0 as f64 / s.t.1 as f64)).collect();
    let times = times.join(",");
    let have_opencv = Command::new(PYTHON).args(["-c", "import cv2, numpy"]).output().is_ok_and(|o| o.status.success());
    if !have_opencv {
        println!("OpenCV: {PYTHON} has no cv2 (python3-opencv): timing swatch alone");
    }
    let (ours, theirs) = (root.join("swatch.exr"), root.join("opencv.exr"));
    let (mut sw, mut cv, mut sw_mem, mut cv_mem) = (Vec::new(), Vec::new(), 0f64, 0f64);
    for i in 0..3 {
        let (t, m) = run(Command::new(env!("CARGO_BIN_EXE_swatch")).arg("merge").arg(&brackets).arg("--out").arg(&ours));
        println!("run {i}: swatch merge {t:.2} s, {m:.0} MiB");
        sw.push(t);
        sw_mem = sw_mem.max(m);
        if have_opencv {
            let (t, m) = run(Command::new(PYTHON).args(["-c", OPENCV_PIPELINE]).arg(&brackets).arg(&theirs).arg(&times));
            println!("run {i}: OpenCV pipeline {t:.2} s, {m:.0} MiB");
            cv.push(t);
            cv_mem = cv_mem.max(m);
        }
    }
    let size = |p: &Path| std::fs::metadata(p).map(|m| m.len() as f64 / 1e6).unwrap_or(f64::NAN);
    let (sw_best, sw_median) = stats(&mut sw);
    println!("swatch merge: best {sw_best:.2} s, median {sw_median:.2} s, peak {sw_mem:.0} MiB, EXR {:.0} MB", size(&ours));
    if have_opencv {
        let (cv_best, cv_median) = stats(&mut cv);
        println!("OpenCV:       best {cv_best:.2} s, median {cv_median:.2} s, peak {cv_mem:.0} MiB, EXR {:.0} MB", size(&theirs));
        println!(
            "ratio OpenCV / swatch: {:.1}x on medians ({:.1}x on bests); peak memory {:.2}x OpenCV's",
            cv_median / sw_median,
            cv_best / sw_best,
            sw_mem / cv_mem
        );
    }
}
