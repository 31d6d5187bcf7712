//! OpenCV wrappers (`swatch::cv`), checked against OpenCV's own Python binding.

use std::path::{Path, PathBuf};
use std::process::Command;

use swatch::cv::{bilateral_filter, downsample_half, from_mat, to_mat};
use swatch::image::RgbImage;

const PYTHON: &str = "/usr/bin/python3";

/// A fresh, empty scratch folder for one test (see `util::scratch`).
fn scratch(test: &str) -> PathBuf {
    crate::util::scratch(&format!("cv-{test}"))
}

/// Seeded positive random values in [0.05, 1.05) with a bright step edge (x 5x brighter for
/// `x >= width / 2`), the case a bilateral filter must preserve.
fn test_image(width: usize, height: usize, seed: u64) -> RgbImage {
    let mut state = seed;
    let mut next = || {
        // xorshift64*: deterministic, no dependency.
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        (state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32 / (1u64 << 24) as f32
    };
    let mut img = RgbImage::new(width, height);
    for y in 0..height {
        for x in 0..width {
            let edge = if x >= width / 2 { 5.0 } else { 1.0 };
            *img.get_mut(x, y) = [0.05 + next(), 0.05 + next(), 0.05 + next()].map(|v| v * edge);
        }
    }
    img
}

fn write_raw(path: &Path, img: &RgbImage) {
    let bytes: Vec<u8> = img.pixels.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).expect("write raw");
}

fn read_raw(path: &Path, width: usize, height: usize) -> RgbImage {
    let bytes = std::fs::read(path).expect("read python output");
    assert_eq!(bytes.len(), width * height * 12, "python output size");
    let floats: Vec<f32> =
        bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    RgbImage::from_pixels(
        width,
        height,
        floats.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
    )
}

/// Runs `op` (a Python expression of `img` and `cv2`) on `img` through OpenCV's Python binding
/// and returns its result, `out_w` x `out_h`.
fn python_cv(dir: &Path, img: &RgbImage, op: &str, out_w: usize, out_h: usize) -> RgbImage {
    let (input, output) = (dir.join("in.f32"), dir.join("out.f32"));
    write_raw(&input, img);
    let script = format!(
        "import sys\n\
         try:\n    import cv2, numpy as np\n\
         except ImportError as e:\n    sys.exit('MISSING: ' + str(e))\n\
         img = np.fromfile(sys.argv[1], dtype='<f4').reshape({h}, {w}, 3)\n\
         out = np.ascontiguousarray({op}, dtype='<f4')\n\
         assert out.shape == ({oh}, {ow}, 3), out.shape\n\
         out.tofile(sys.argv[2])\n",
        w = img.width,
        h = img.height,
        oh = out_h,
        ow = out_w,
    );
    let run = Command::new(PYTHON)
        .arg("-c")
        .arg(&script)
        .arg(&input)
        .arg(&output)
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run {PYTHON} ({e}): run `make setup` to install python3-opencv")
        });
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !stderr.contains("MISSING:"),
        "{PYTHON} lacks cv2/numpy ({stderr}): run `make setup` to install python3-opencv and numpy"
    );
    assert!(run.status.success(), "python OpenCV reference failed: {stderr}");
    read_raw(&output, out_w, out_h)
}

/// Max abs difference relative to the reference's largest magnitude.
fn assert_matches(got: &RgbImage, want: &RgbImage, what: &str) {
    assert_eq!((got.width, got.height), (want.width, want.height), "{what}: size");
    let scale = want.pixels.iter().flatten().fold(0.0_f32, |m, v| m.max(v.abs()));
    let diff = got
        .pixels
        .iter()
        .flatten()
        .zip(want.pixels.iter().flatten())
        .fold(0.0_f32, |m, (a, b)| m.max((a - b).abs()));
    eprintln!("{what}: max abs diff {diff:e} (scale {scale})");
    assert!(diff <= 1e-4 * scale, "{what}: max abs diff {diff} exceeds 1e-4 x {scale}");
}

#[test]
fn mat_round_trip_keeps_rgb_order() {
    let img = test_image(5, 3, 7);
    let mat = to_mat(&img).expect("to_mat");
    assert_eq!(from_mat(&mat).expect("from_mat"), img);
}

#[test]
fn bilateral_filter_matches_python_opencv() {
    let dir = scratch("bilateral");
    let img = test_image(37, 29, 0x5eed);
    for (d, sc, ss) in [(5, 0.3_f32, 2.0_f32), (9, 2.0, 4.5), (1, 0.5, 1.0)] {
        let ours = bilateral_filter(&img, d, sc, ss).expect("bilateral_filter");
        // Pass the exact f64 values swatch hands OpenCV.
        let (sc64, ss64) = (f64::from(sc), f64::from(ss));
        let op = format!(
            "cv2.bilateralFilter(img, {d}, {sc64:?}, {ss64:?}, borderType=cv2.BORDER_REFLECT_101)"
        );
        let reference = python_cv(&dir, &img, &op, img.width, img.height);
        assert_matches(&ours, &reference, &format!("bilateral d={d} sc={sc} ss={ss}"));
    }
    // It smooths noise but keeps the edge: the bright side stays bright.
    let smooth = bilateral_filter(&img, 9, 0.5, 4.0).unwrap();
    let (x_dark, x_bright) = (img.width / 2 - 1, img.width / 2);
    assert!(smooth.get(x_bright, 10)[0] > 2.0 * smooth.get(x_dark, 10)[0]);
}

#[test]
fn downsample_half_matches_python_opencv() {
    let dir = scratch("downsample");
    // Odd size (floor to 18x14, fractional area weights) and even size (exact 2x2 means).
    for (w, h) in [(37, 29), (24, 16)] {
        let img = test_image(w, h, 99 + w as u64);
        let ours = downsample_half(&img).expect("downsample_half");
        assert_eq!((ours.width, ours.height), (w / 2, h / 2));
        let op = format!("cv2.resize(img, ({}, {}), interpolation=cv2.INTER_AREA)", w / 2, h / 2);
        let reference = python_cv(&dir, &img, &op, w / 2, h / 2);
        assert_matches(&ours, &reference, &format!("downsample {w}x{h}"));
    }
    // Even size: each output pixel is the mean of its 2x2 block.
    let img = test_image(4, 2, 3);
    let half = downsample_half(&img).unwrap();
    let mean = (0..3)
        .map(|c| (img.get(0, 0)[c] + img.get(1, 0)[c] + img.get(0, 1)[c] + img.get(1, 1)[c]) / 4.0);
    for (got, want) in half.get(0, 0).iter().zip(mean) {
        assert!((got - want).abs() < 1e-6);
    }
}

#[test]
fn cv_rejects_bad_arguments() {
    use swatch::Error;
    let img = test_image(8, 8, 1);
    let usage = |r: swatch::Result<RgbImage>| matches!(r, Err(Error::Usage(_)));
    assert!(usage(bilateral_filter(&img, 0, 1.0, 1.0)), "diameter 0");
    assert!(usage(bilateral_filter(&img, -3, 1.0, 1.0)), "negative diameter");
    assert!(usage(bilateral_filter(&img, 5, f32::NAN, 1.0)), "NaN sigma_color");
    assert!(usage(bilateral_filter(&img, 5, 1.0, f32::INFINITY)), "infinite sigma_space");
    assert!(usage(bilateral_filter(&img, 5, 0.0, 1.0)), "zero sigma_color");
    assert!(usage(bilateral_filter(&RgbImage::new(0, 0), 5, 1.0, 1.0)), "empty image");
    assert!(usage(downsample_half(&RgbImage::new(0, 0))), "empty image");
    assert!(usage(downsample_half(&RgbImage::new(1, 9))), "too narrow to halve");
    let mut nan = img.clone();
    nan.get_mut(3, 2)[1] = f32::NAN;
    match bilateral_filter(&nan, 5, 1.0, 1.0) {
        Err(Error::Usage(msg)) => assert!(msg.contains("(3, 2)"), "{msg}"),
        other => panic!("NaN pixel accepted: {other:?}"),
    }
}
