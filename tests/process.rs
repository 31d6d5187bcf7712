//! `swatch process` end to end on synthetic bracketed captures made by `swatch::synth::capture`
//! (an object and a ColorChecker under a probe, a camera with a colour cast, tone curve, noise
//! and JPEG brackets with EXIF): chart found, cast undone, BRDF recovered, package whole; and
//! each kind of bad capture gives a clear error.json with nothing half-written.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;
use swatch::brdf::Brdf;
use swatch::chart::{self, Reference};
use swatch::image::RgbImage;
use swatch::io;
use swatch::synth::capture::{write_capture, SyntheticCapture, SyntheticTruth};

use crate::util::scratch;

fn swatch(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_swatch")).args(args).output().expect("run swatch")
}

fn bundled_panorama() -> RgbImage {
    io::read_radiance(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture/probe.exr")).expect("bundled probe")
}

fn truth_brdf() -> Brdf {
    Brdf { diffuse_albedo: [0.5, 0.1, 0.1], specular_albedo: 0.04, roughness: 0.05 }
}

/// A synthetic capture under `panorama` with its brightest light behind the photographer's
/// right shoulder (camera azimuth 150 degrees).
fn capture_under(panorama: RgbImage) -> SyntheticCapture {
    let yaw = swatch::probe::yaw_placing_brightest_at(&panorama, 150.0);
    SyntheticCapture::new(truth_brdf(), panorama, yaw)
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).expect("valid JSON")
}

fn nothing_staged(outbox: &Path) {
    for e in std::fs::read_dir(outbox).expect("outbox").flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        assert!(!n.starts_with('.'), "left in the outbox: {n}");
    }
}

/// Runs `swatch process` on `capture` into `outbox`.
#[allow(dead_code)]
fn process(capture: &Path, outbox: &Path) -> Output {
    swatch(&["process", capture.to_str().expect("utf-8"), "--out", outbox.to_str().expect("utf-8")])
}

fn check_recovered(label: &str, m: &Value, truth: &SyntheticTruth) -> [f32; 3] {
    let b = &m["brdf"];
    let rd: Vec<f32> = b["diffuse_albedo"].as_array().expect("rd").iter().map(|v| v.as_f64().expect("num") as f32).collect();
    let rs = b["specular_albedo"].as_f64().expect("rs") as f32;
    let r = b["roughness"].as_f64().expect("m") as f32;
    let t = &truth.brdf;
    let e_d = (0..3).map(|c| (rd[c] - t.diffuse_albedo[c]).abs()).fold(0.0, f32::max);
    let e_s = (rs - t.specular_albedo).abs();
    let e_m = (r - t.roughness).abs() / t.roughness;
    println!("{label}: rho_d {rd:?} rho_s {rs:.4} m {r:.4}  (errors: rho_d {e_d:.4}, rho_s {e_s:.4}, m {:.1}%)", 100.0 * e_m);
    [e_d, e_s, e_m]
}

/// Writes a synthetic capture under the bundled probe into `root/inbox/<name>` and processes
/// it (with `extra` arguments); returns the truth and the package folder.
fn process_synthetic(root: &Path, name: &str, extra: &[&str]) -> (SyntheticCapture, SyntheticTruth, PathBuf) {
    let cap_dir = root.join("inbox").join(name);
    let cap = capture_under(bundled_panorama());
    let truth = write_capture(&cap_dir, &cap).expect("write capture");
    let outbox = root.join("outbox");
    let mut args = vec!["process", cap_dir.to_str().expect("utf-8"), "--out", outbox.to_str().expect("utf-8")];
    args.extend_from_slice(extra);
    let o = swatch(&args);
    assert!(o.status.success(), "process failed: {}", String::from_utf8_lossy(&o.stderr));
    println!("{}", String::from_utf8_lossy(&o.stdout));
    nothing_staged(&outbox);
    (cap, truth, outbox.join(name))
}

/// Checks what every package of a synthetic capture must show: all files, the schema, the
/// stage timings, the chart found where it was drawn and white balance from it.
fn check_package(pkg: &Path, name: &str, truth: &SyntheticTruth) -> Value {
    for f in ["material.json", "preview.png", "sphere.exr", "exemplar_hdr.exr", "probe_hdr.exr"] {
        assert!(pkg.join(f).is_file(), "package lacks {f}");
    }
    let m = json(&pkg.join("material.json"));
    assert_eq!(m["schema"], "swatch.material/1");
    assert_eq!(m["capture"], name);
    for stage in ["merge", "chart", "denoise", "estimate", "probe", "total"] {
        assert!(m["timings_ms"][stage].as_f64().is_some(), "timings_ms lacks {stage}");
    }
    assert_eq!(m["white_balance"]["source"], "chart", "warnings: {}", m["diagnostics"]["warnings"]);
    let corners = m["chart"]["corners"].as_array().expect("corners");
    let drawn = truth.chart_corners.expect("chart drawn");
    for (c, d) in corners.iter().zip(drawn) {
        let (x, y) = (c[0].as_f64().expect("x") as f32, c[1].as_f64().expect("y") as f32);
        assert!((x - d[0]).abs() < 8.0 && (y - d[1]).abs() < 8.0, "chart corner ({x}, {y}) far from the drawn {d:?}");
    }
    m
}

/// The gains undo the cast: gain ratios against the cast-only expectation (the probe's colour
/// is in the gains too, the chart being lit by it), and the neutral patches come out neutral.
fn check_white_balance(m: &Value, truth: &SyntheticTruth, max_neutral_residual: f64) {
    let gains: Vec<f64> = m["white_balance"]["gains"].as_array().expect("gains").iter().map(|v| v.as_f64().expect("num")).collect();
    let cast_only = [truth.cast[1] / truth.cast[0], 1.0, truth.cast[1] / truth.cast[2]];
    let residual = m["chart"]["neutral_residual"].as_f64().expect("residual");
    println!("gains {gains:?} (cast alone would give {cast_only:?}), neutral residual {residual:.4}");
    assert!(gains[0] < 1.0 && gains[2] > 1.0, "a warm cast needs red down, blue up: {gains:?}");
    assert!(residual < max_neutral_residual, "neutral patches not neutral after white balance: {residual}");
}

// With a calibrated camera response (the synthetic camera's own curve, as a station's calib/
// would hold) the whole pipeline is nearly exact. Measured: rho_d 0.0076, rho_s 0.0000, m 1.5 %,
// neutral residual 0.033 (JPEG and noise). Bounds: the estimator's own margins on clean renders
// (tests/estimate.rs: rho_d 0.015, rho_s 0.01) and 30 % on m.
#[test]
fn a_bracketed_capture_with_a_calibrated_response_recovers_the_brdf() {
    let root = scratch("process-calibrated");
    let cap = capture_under(bundled_panorama());
    let response = root.join("camera_response.json");
    cap.camera.true_response().save(&response).expect("save response");
    let (_, truth, pkg) = process_synthetic(&root, "leather_bag", &["--response", response.to_str().expect("utf-8")]);
    let m = check_package(&pkg, "leather_bag", &truth);
    check_white_balance(&m, &truth, 0.06);
    let e = check_recovered("calibrated response", &m, &truth);
    assert!(e[0] < 0.015 && e[1] < 0.01 && e[2] < 0.3, "BRDF not recovered within margins: {e:?}");
}

// Without a calib/ response the curve is recovered from this capture's own brackets, which
// (mostly one backdrop, a chart and an object) constrain it poorly: measured rho_d 0.037,
// rho_s 0.021, m 54 % off, neutral residual 0.14 (Debevec-Malik shape error in the toe and
// around code 180 in red). Bounds are those measurements with some room; the README says to
// calibrate the camera once.
#[test]
fn a_bracketed_capture_with_a_per_capture_response_is_processed() {
    let root = scratch("process-per-capture");
    let (_, truth, pkg) = process_synthetic(&root, "ceramic", &[]);
    let m = check_package(&pkg, "ceramic", &truth);
    check_white_balance(&m, &truth, 0.25);
    let e = check_recovered("per-capture response", &m, &truth);
    assert!(e[0] < 0.06 && e[1] < 0.04 && e[2] < 0.75, "BRDF too far off: {e:?}");
}

#[test]
fn white_balance_keeps_clipped_pixels_white() {
    let mut img = RgbImage::from_pixels(2, 1, vec![[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]);
    let mut clipped = swatch::image::Mask::filled(2, 1, false);
    clipped.inside[1] = true;
    chart::apply_white_balance(&mut img, [0.5, 1.0, 2.0], Some(&clipped));
    assert_eq!(img.pixels[0], [0.5, 1.0, 2.0]);
    assert_eq!(img.pixels[1], [2.0, 2.0, 2.0], "a clipped pixel must stay neutral (not magenta)");
}

#[test]
fn the_chart_reference_is_24_patches_with_neutrals_last() {
    let r = Reference::classic().expect("calib/colorchecker.toml");
    assert_eq!(r.patches.len(), 24);
    assert!(r.source.contains("X-Rite"));
    for p in &r.patches[chart::FIRST_NEUTRAL..] {
        let l = p.linear();
        assert!((l[0] - l[2]).abs() < 0.01, "{} is not neutral: {l:?}", p.name);
    }
    // Box geometry: the last patch ends one margin before the box edge.
    let (x0, y0, s) = r.patch_square(23);
    assert!((x0 + s + r.margin_units - r.box_units[0]).abs() < 1e-4 && (y0 + s + r.margin_units - r.box_units[1]).abs() < 1e-4);
}

