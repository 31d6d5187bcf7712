//! HDR merge speed and memory: three 24-megapixel (6000x4000) 8-bit brackets, generated in
//! memory (a synthetic camera: gradient scene with bright spots, shot noise, a gamma tone
//! curve with toe and shoulder), merged by OpenCV's `MergeDebevec` (Rust binding, through
//! `swatch::cv`) and by both swatch modes with the same response.
//!
//! `cargo bench --bench hdr [-- WIDTHxHEIGHT]`. Prints wall-clock times (best and median of
//! the runs), the peak resident memory of each phase (`VmHWM` from /proc/self/status, reset
//! between phases through /proc/self/clear_refs where the kernel allows it), agreement of
//! swatch's debevec mode with OpenCV, and the error of each against the known radiance on a
//! sample of pixels.

mod common;

use std::path::PathBuf;
use std::time::Instant;

use rayon::prelude::*;
use swatch::hdr::brackets::{Bracket, BracketSet, Codes, Exposure};
use swatch::hdr::merge::{merge, MergeMode, MergeSettings};
use swatch::hdr::response::Response;
use swatch::image::RgbImage;

/// Sensor exposure (fraction of full scale) per unit radiance per unit relative exposure.
const K: f64 = 1.0;
/// Photo-electrons at full scale.
const FULL_WELL: f64 = 8000.0;
/// Relative exposures of the three brackets, two stops apart.
const EXPOSURES: [f64; 3] = [1.0 / 64.0, 1.0 / 16.0, 1.0 / 4.0];

fn tone(e: f64) -> f64 {
    let (g, toe, shoulder) = (1.0 / 2.2, 0.002f64, 1.5);
    let e = e.clamp(0.0, 1.0);
    let v0 = ((e + toe).powf(g) - toe.powf(g)) / ((1.0 + toe).powf(g) - toe.powf(g));
    v0 * (1.0 + shoulder) / (v0 + shoulder)
}

fn tone_inverse(v: f64) -> f64 {
    let (g, toe, shoulder) = (1.0 / 2.2, 0.002f64, 1.5);
    let v0 = shoulder * v / (1.0 + shoulder - v);
    (v0 * ((1.0 + toe).powf(g) - toe.powf(g)) + toe.powf(g)).powf(2.2) - toe
}

/// Radiance at pixel `(x, y)` of a `w` x `h` frame: 0.02 .. 60 left to right, ripples, a
/// colour blend, and bright spots (every 500 px) that clip the darkest bracket.
fn radiance(x: usize, y: usize, w: usize, h: usize) -> [f32; 3] {
    let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
    let base = 10f32.powf(-1.7 + 3.5 * u) * (1.0 + 0.25 * (7.0 * v + 3.0 * u).sin());
    let (sx, sy) = (x % 500, y % 500);
    if (sx as i32 - 250).pow(2) + (sy as i32 - 250).pow(2) < 64 {
        return [300.0, 280.0, 250.0];
    }
    [base * (1.0 - 0.5 * v), base * 0.8, base * (0.5 + 0.5 * v)]
}

/// A cheap standard-normal-ish deviate from a hash (sum of four uniforms, rescaled).
#[inline]
fn noise(mut h: u64) -> f32 {
    h = h.wrapping_add(0x9E37_79B9_7F4A_7C15);
    h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^= h >> 31;
    let s: u32 = (0..4).map(|i| ((h >> (16 * i)) & 0xFFFF) as u32).sum();
    (s as f32 / 65535.0 - 2.0) * 1.732
}

/// The three brackets' codes, row-parallel.
fn brackets(w: usize, h: usize) -> Vec<Vec<u8>> {
    // Sensor exposure (0..1, 1/65535 steps) to code.
    let lut: Vec<u8> = (0..=65535u32).map(|i| (tone(i as f64 / 65535.0) * 255.0).round() as u8).collect();
    EXPOSURES
        .iter()
        .enumerate()
        .map(|(b, &rel)| {
            let mut codes = vec![0u8; w * h * 3];
            codes.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
                for x in 0..w {
                    let l = radiance(x, y, w, h);
                    for c in 0..3 {
                        let e = l[c] as f64 * rel * K;
                        let sigma = (e / FULL_WELL).sqrt() + 3.0 / FULL_WELL;
                        let i = ((y * w + x) * 3 + c) as u64 ^ ((b as u64) << 58);
                        let en = (e + sigma * noise(i) as f64).clamp(0.0, 1.0);
                        row[3 * x + c] = lut[(en * 65535.0).round() as usize];
                    }
                }
            });
            codes
        })
        .collect()
}

fn true_response() -> Response {
    let mut v: Vec<[f32; 3]> = (0..256).map(|z| [tone_inverse(z as f64 / 255.0).max(0.0) as f32; 3]).collect();
    v[0] = v[1].map(|x| x / 2.0);
    Response::from_linear(v, "synthetic camera").expect("valid response")
}

/// Peak resident memory so far, MiB (`VmHWM`).
fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Resets `VmHWM` to the current RSS; false when the kernel refuses.
fn reset_peak() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// Runs `f` `runs` times; returns (best, median) seconds and the last result.
fn time<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, f64, T) {
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..runs {
        drop(last.take());
        let t = Instant::now();
        last = Some(f());
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    (times[0], times[times.len() / 2], last.expect("at least one run"))
}

/// Median relative error against the known radiance on every 101st pixel (not clipped in
/// the darkest bracket), after one scale per channel.
fn error_vs_truth(img: &RgbImage) -> f64 {
    let (w, h) = (img.width, img.height);
    let mut errs = Vec::new();
    let samples: Vec<usize> = (0..w * h)
        .step_by(101)
        .filter(|&i| radiance(i % w, i / w, w, h).iter().all(|&l| tone(l as f64 * EXPOSURES[0] * K) < 0.9))
        .collect();
    for c in 0..3 {
        let mut r: Vec<f64> =
            samples.iter().map(|&i| img.pixels[i][c] as f64 / radiance(i % w, i / w, w, h)[c] as f64).collect();
        r.sort_by(f64::total_cmp);
        let s = r[r.len() / 2];
        errs.extend(r.iter().map(|x| (x / s - 1.0).abs()));
    }
    errs.sort_by(f64::total_cmp);
    errs[errs.len() / 2]
}

fn main() {
    let (w, h) = common::size_arg((6000, 4000));
    println!("HDR merge benchmark: 3 brackets {w}x{h} ({:.1} MP), {} rayon threads", (w * h) as f64 / 1e6, rayon::current_num_threads());
    let t = Instant::now();
    let codes = brackets(w, h);
    let set = BracketSet::new(
        codes
            .into_iter()
            .zip(EXPOSURES)
            .enumerate()
            .map(|(i, (c, rel))| Bracket {
                path: PathBuf::from(format!("synthetic-{i}")),
                width: w,
                height: h,
                codes: Codes::Eight(c),
                exposure: Exposure::seconds(rel),
                offset: (0, 0),
            })
            .collect(),
    )
    .expect("bracket set");
    let response = true_response();
    println!("generated in {:.2} s; peak RSS so far {:.0} MiB (brackets: {:.0} MiB)", t.elapsed().as_secs_f64(), peak_rss_mib(), (3 * w * h * 3) as f64 / 1048576.0);
    let resets = reset_peak();
    if !resets {
        println!("(kernel refused /proc/self/clear_refs: peaks below are cumulative)");
    }

    println!("\n{:<28} {:>9} {:>9} {:>14} {:>12}", "merge", "best s", "median s", "peak RSS MiB", "err vs truth");
    // OpenCV first; only every 7th pixel of its result is kept for the agreement check, so
    // each phase's peak is its own (plus the brackets).
    let images: Vec<&[u8]> = set.brackets().iter().filter_map(Bracket::codes_u8).collect();
    let times: Vec<f32> = set.relative_exposures().iter().map(|&t| t as f32).collect();
    let (cv_best, cv_median, opencv) =
        time(2, || swatch::cv::merge_debevec(&images, w, h, &times, response.values()).expect("OpenCV MergeDebevec"));
    let peak = peak_rss_mib();
    println!("{:<28} {cv_best:>9.3} {cv_median:>9.3} {peak:>14.0} {:>11.2}%", "OpenCV MergeDebevec", 100.0 * error_vs_truth(&opencv));
    let sample: Vec<[f32; 3]> = opencv.pixels.iter().step_by(7).copied().collect();
    drop(opencv);
    let mut speedups = Vec::new();
    for (label, mode, runs) in [("swatch robust (default)", MergeMode::Robust, 5), ("swatch debevec", MergeMode::Debevec, 5)] {
        reset_peak();
        let (best, median, merged) = time(runs, || merge(&set, Some(&response), &MergeSettings::mode(mode)).expect("merge"));
        let peak = peak_rss_mib();
        let err = error_vs_truth(&merged.image);
        println!("{label:<28} {best:>9.3} {median:>9.3} {peak:>14.0} {:>11.2}%", 100.0 * err);
        speedups.push(format!("{label} {:.1}x", cv_best / best));
        if mode == MergeMode::Debevec {
            let mut worst = 0f32;
            for (p, q) in merged.image.pixels.iter().step_by(7).zip(&sample) {
                for k in 0..3 {
                    worst = worst.max((p[k] - q[k]).abs() / q[k].abs().max(1e-30));
                }
            }
            println!("  swatch debevec vs OpenCV MergeDebevec: max relative difference {worst:.2e} (every 7th pixel)");
        }
    }
    println!("(OpenCV's time includes copying its result out of the Mat; peaks include the {:.0} MiB of brackets)", (3 * w * h * 3) as f64 / 1048576.0);
    println!("speed-up over OpenCV MergeDebevec (best times): {}", speedups.join(", "));
}
