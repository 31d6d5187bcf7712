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

use crate::util::{assert_oiiotool_stats, oiiotool, scratch};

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
    // OpenImageIO reads every EXR the station writes, with R, G, B and our values.
    for f in ["sphere.exr", "exemplar_hdr.exr", "probe_hdr.exr"] {
        let path = pkg.join(f);
        let text = oiiotool(&["--info", "-v", "--stats", path.to_str().expect("utf-8")]);
        assert!(text.contains("3 channel") && text.contains("channel list: R, G, B"), "{f}: {text}");
        assert_oiiotool_stats(&text, &io::read_radiance(&path).expect("read back"));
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
    // Every candidate is kept, with its corners and why; the one used is among the accepted.
    let candidates = m["chart_candidates"].as_array().expect("chart_candidates");
    assert!(candidates.iter().any(|c| c["accepted"] == true && c["detector"] == m["chart"]["source"]["detector"]), "{candidates:?}");
    assert!(candidates.iter().all(|c| c["corners"].as_array().is_some_and(|a| a.len() == 4) && c["reason"].is_string()), "{candidates:?}");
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

// Without a calib/ response the curve is recovered from this capture's own brackets (mostly
// one backdrop, a chart and an object: few distinct radiances). Measured with the default
// polynomial response: rho_d 0.0083, rho_s 0.0014, m 1.5 %, neutral residual 0.025 (OpenCV's
// CalibrateDebevec gave rho_d 0.037, rho_s 0.021, m 54 %, residual 0.14). Bounds as for the
// calibrated case.
#[test]
fn a_bracketed_capture_with_a_per_capture_response_is_processed() {
    let root = scratch("process-per-capture");
    let (_, truth, pkg) = process_synthetic(&root, "ceramic", &[]);
    let m = check_package(&pkg, "ceramic", &truth);
    check_white_balance(&m, &truth, 0.06);
    let e = check_recovered("per-capture response", &m, &truth);
    assert!(e[0] < 0.015 && e[1] < 0.01 && e[2] < 0.3, "BRDF not recovered within margins: {e:?}");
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


/// A small bracketed capture (320x200, three exemplar and four probe brackets, 128x64 probe)
/// for the bad-input tests.
fn small_capture(dir: &Path) {
    let pano = swatch::cv::resize_area(&bundled_panorama(), 128, 64).expect("resize");
    let mut cap = capture_under(pano);
    cap.width = 320;
    cap.height = 200;
    cap.exemplar_brackets = 3;
    cap.probe_brackets = 4;
    write_capture(dir, &cap).expect("write capture");
}

/// Every file under `dir` with its bytes, sorted (to prove the inbox is left untouched).
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("read dir").flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.clone(), std::fs::read(&p).expect("read")));
            }
        }
    }
    out.sort();
    out
}

fn jpeg_codes(path: &Path) -> (usize, usize, Vec<u8>) {
    let img = image::open(path).expect("decode JPEG").to_rgb8();
    (img.width() as usize, img.height() as usize, img.into_raw())
}

fn shot_exif() -> Vec<u8> {
    swatch::synth::camera::exif_for(&swatch::synth::camera::Shot { t: (1, 100), n: 8.0, iso: 100 }).expect("exif")
}

#[test]
fn bad_captures_get_an_error_json_naming_the_problem_and_nothing_else() {
    use swatch::synth::camera::write_jpeg;
    let root = scratch("process-bad");
    let base = root.join("base");
    small_capture(&base);
    type Breakage = fn(&Path);
    let cases: Vec<(&str, Breakage, &str, &[&str])> = vec![
        ("truncated_jpeg", |d| {
            let p = d.join("exemplar/IMG_0002.jpg");
            let bytes = std::fs::read(&p).expect("read");
            std::fs::write(&p, &bytes[..bytes.len() / 2]).expect("write");
        }, "IMG_0002.jpg", &["truncated"]),
        ("different_sizes", |d| {
            let (_, _, codes) = jpeg_codes(&d.join("exemplar/IMG_0003.jpg"));
            write_jpeg(&d.join("exemplar/IMG_0003.jpg"), 100, 80, &codes[..100 * 80 * 3], Some(shot_exif()), 90).expect("jpeg");
        }, "IMG_0003.jpg", &["same size"]),
        ("single_bracket", |d| {
            std::fs::remove_file(d.join("exemplar/IMG_0002.jpg")).expect("rm");
            std::fs::remove_file(d.join("exemplar/IMG_0003.jpg")).expect("rm");
        }, "IMG_0001.jpg", &["only one bracket"]),
        ("all_clipped", |d| {
            for i in 1..=3 {
                let p = d.join(format!("exemplar/IMG_000{i}.jpg"));
                let (w, h, _) = jpeg_codes(&p);
                write_jpeg(&p, w, h, &vec![255u8; w * h * 3], Some(shot_exif()), 90).expect("jpeg");
            }
        }, "IMG_0001.jpg", &["clipped", "shorter exposure"]),
        ("missing_exif", |d| {
            let p = d.join("exemplar/IMG_0002.jpg");
            let (w, h, codes) = jpeg_codes(&p);
            write_jpeg(&p, w, h, &codes, None, 90).expect("jpeg");
        }, "IMG_0002.jpg", &["[exposures]"]),
        ("missing_probe", |d| std::fs::remove_dir_all(d.join("probe")).expect("rm"), "missing_probe", &["no probe"]),
        ("toml_typo", |d| {
            let p = d.join("capture.toml");
            let text = std::fs::read_to_string(&p).expect("read").replace("kind = ", "kidn = ");
            std::fs::write(&p, text).expect("write");
        }, "capture.toml", &["kidn", "line"]),
    ];
    let outbox = root.join("outbox");
    for (name, breakage, file, words) in cases {
        let dir = root.join("inbox").join(name);
        copy_dir(&base, &dir);
        breakage(&dir);
        let before = snapshot(&dir);
        let o = process(&dir, &outbox);
        assert!(!o.status.success(), "{name}: a broken capture must fail");
        let pkg = outbox.join(name);
        let files: Vec<String> =
            std::fs::read_dir(&pkg).expect("package folder").flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
        assert_eq!(files, ["error.json"], "{name}: only error.json, got {files:?}");
        let e = json(&pkg.join("error.json"));
        let msg = e["message"].as_str().expect("message");
        println!("{name}: [{}] {msg}", e["stage"]);
        assert_eq!(e["schema"], "swatch.error/1");
        // The keys main wrote before error.json had a typed record.
        same_keys(&json(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/e7e4339/process_read_error.json")), &e, name);
        assert!(msg.contains(file), "{name}: message does not name {file}: {msg}");
        for w in words {
            assert!(msg.contains(w), "{name}: message lacks {w:?}: {msg}");
        }
        assert!(String::from_utf8_lossy(&o.stderr).contains("error.json"), "{name}: stderr should point at error.json");
        assert_eq!(snapshot(&dir), before, "{name}: the capture folder was modified");
        nothing_staged(&outbox);
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read").flatten() {
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if src.is_dir() {
            copy_dir(&src, &dst);
        } else {
            std::fs::copy(&src, &dst).expect("copy");
        }
    }
}

/// Regenerates the bundled bracketed capture `tests/data/bracketed_capture` (what `make demo`
/// processes): `cargo test --release --test tests process::regenerate_bundled_bracketed_capture -- --ignored`.
#[test]
#[ignore]
fn regenerate_bundled_bracketed_capture() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bracketed_capture");
    write_capture(&dir, &capture_under(bundled_panorama())).expect("write capture");
}

#[test]
fn the_bundled_bracketed_capture_processes() {
    let root = scratch("process-bundled");
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bracketed_capture");
    let truth: Value = json(&src.join("truth.json"));
    let outbox = root.join("outbox");
    let o = process(&src, &outbox);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = json(&outbox.join("bracketed_capture/material.json"));
    assert_eq!(m["white_balance"]["source"], "chart");
    let (est, t) = (&m["brdf"]["diffuse_albedo"], &truth["brdf"]["diffuse_albedo"]);
    for c in 0..3 {
        let (a, b) = (est[c].as_f64().expect("num"), t[c].as_f64().expect("num"));
        assert!((a - b).abs() < 0.06, "rho_d channel {c}: {a} vs truth {b}");
    }
}

/// Largest relative deviation of `resp` from the synthetic camera's true curve over codes
/// `lo..=hi`, each channel scaled to agree at code 128 (the scale response recovery leaves free).
fn response_deviation(resp: &swatch::hdr::Response, truth: &swatch::hdr::Response, lo: usize, hi: usize) -> f32 {
    (0..3)
        .map(|c| {
            let k = resp.values()[128][c] / truth.values()[128][c];
            (lo..=hi).map(|z| (resp.values()[z][c] / (k * truth.values()[z][c]) - 1.0).abs()).fold(0.0, f32::max)
        })
        .fold(0.0, f32::max)
}

// A capture that is mostly backdrop is the hard case for response recovery. Measured on the
// bundled capture's exemplar brackets, worst deviation over codes 30..248 and channels:
// swatch's default (polynomial, degree 4, one shape for R, G and B) 0.013 (0.050 with a shape
// per channel), the weighted free-form solve 0.30, OpenCV's CalibrateDebevec 0.91. Bounds: 0.08 for the default, and at least 3x better than OpenCV.
#[test]
fn the_polynomial_response_recovers_the_camera_curve_where_opencv_does_not() {
    use swatch::hdr::response::{calibrate_response_with, CalibrateSettings};
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bracketed_capture/exemplar");
    let set = swatch::hdr::read_brackets(&dir, &Default::default()).expect("brackets");
    let truth = swatch::synth::camera::Camera::default().true_response();
    let ours = response_deviation(&calibrate_response_with(&set, &CalibrateSettings::default()).expect("default"), &truth, 30, 248);
    let opencv = response_deviation(&calibrate_response_with(&set, &CalibrateSettings::opencv()).expect("opencv"), &truth, 30, 248);
    println!("worst deviation from the true curve, codes 30..248: swatch {ours:.3}, OpenCV {opencv:.3}");
    assert!(ours < 0.08, "default response {ours} off the true curve");
    assert!(ours * 3.0 < opencv, "default response {ours} not clearly better than OpenCV's {opencv}");
}

#[test]
fn mesostructure_is_synthesised_only_when_the_capture_asks_for_it() {
    let root = scratch("process-meso");
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bracketed_capture");
    let dir = root.join("inbox/textured");
    copy_dir(&src, &dir);
    // Master tile: 64x64 around the highlight (brightest masked pixel of the darkest bracket).
    let (w, _, codes) = jpeg_codes(&dir.join("exemplar/IMG_0001.jpg"));
    let mask = io::read_mask(&dir.join("mask.png")).expect("mask");
    let brightest = (0..mask.inside.len())
        .filter(|&i| mask.inside[i])
        .max_by_key(|&i| codes[3 * i] as u32 + codes[3 * i + 1] as u32 + codes[3 * i + 2] as u32)
        .expect("masked pixels");
    let (x, y) = ((brightest % w).saturating_sub(32), (brightest / w).saturating_sub(32));
    let toml = std::fs::read_to_string(dir.join("capture.toml")).expect("toml")
        + &format!("\n[mesostructure]\nmaster_tile = [{x}, {y}, 64, 64]\nexemplar = \"leather_pebble\"\n");
    std::fs::write(dir.join("capture.toml"), toml).expect("write toml");
    let outbox = root.join("outbox");
    let o = process(&dir, &outbox);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let pkg = outbox.join("textured");
    for f in ["normal.exr", "normal.png", "specular_occlusion.exr", "mesostructure_preview.png"] {
        assert!(pkg.join(f).is_file(), "package lacks {f}");
    }
    let m = json(&pkg.join("material.json"));
    let meso = &m["mesostructure"];
    println!("mesostructure: {meso}");
    assert_eq!(meso["exemplar"], "leather_pebble");
    assert!(meso["quality"]["rerender_error"].as_f64().is_some_and(f64::is_finite));
    // The orientation measured and what was done with it (issue 12 point 2).
    let orientation = &meso["quality"]["orientation"];
    assert!(orientation["measured_deg"].as_f64().is_some_and(|a| (-90.0..90.0).contains(&a)), "{orientation}");
    assert!(orientation["exemplar_rotated_by_deg"].as_f64().is_some() && orientation["exemplar_anisotropy"].as_f64().is_some());
    // Both roughnesses, and which exports use which (issue 12 point 5).
    let top_m = m["brdf"]["roughness"].as_f64().expect("roughness");
    assert!(meso["brdf"]["roughness_apparent"].as_f64().is_some_and(|a| (a - top_m).abs() < 1e-6), "{}", meso["brdf"]);
    assert!(meso["brdf"]["roughness_microfacet"].as_f64().is_some_and(|m| (0.005..=0.3).contains(&m)));
    assert!(meso["brdf"]["used_by"].as_str().is_some());
    assert!(m["timings_ms"]["mesostructure"].as_f64().is_some());
    // The exemplar photo is a smooth ellipsoid: a pebbled-leather exemplar does not fit it, and
    // the package must say so rather than pass silently.
    let warnings = m["diagnostics"]["warnings"].as_array().expect("warnings");
    assert!(warnings.iter().any(|w| w.as_str().is_some_and(|s| s.starts_with("mesostructure:"))), "no mesostructure warning: {warnings:?}");
    // See issue 12: the prefix once came twice.
    assert!(!warnings.iter().any(|w| w.as_str().is_some_and(|s| s.starts_with("mesostructure: mesostructure:"))), "{warnings:?}");
    for f in ["master_normal.exr", "master_normal.png", "master_specular_occlusion.exr"] {
        assert!(pkg.join(f).is_file(), "package lacks {f}");
    }
    for f in ["normal.exr", "specular_occlusion.exr"] {
        let path = pkg.join(f);
        let text = oiiotool(&["--info", "-v", "--stats", path.to_str().expect("utf-8")]);
        assert_oiiotool_stats(&text, &io::read_radiance(&path).expect("read back"));
    }
    // Normals in normal.exr are unit length.
    let n = io::read_radiance(&pkg.join("normal.exr")).expect("normal.exr");
    assert!(n.pixels.iter().all(|p| ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 1.0).abs() < 1e-3 && p[2] > 0.0));

    // Without [mesostructure]: no maps, and material.json says why.
    let plain = root.join("inbox/plain");
    copy_dir(&src, &plain);
    assert!(process(&plain, &outbox).status.success());
    let pkg = outbox.join("plain");
    assert!(!pkg.join("normal.exr").exists() && !pkg.join("specular_occlusion.exr").exists());
    assert!(json(&pkg.join("material.json"))["mesostructure"]["skipped"].as_str().is_some());

    // An exemplar name not in the library is an error naming it.
    let bad = root.join("inbox/unknown_exemplar");
    copy_dir(&dir, &bad);
    let text = std::fs::read_to_string(bad.join("capture.toml")).expect("toml").replace("leather_pebble", "velvet_dream");
    std::fs::write(bad.join("capture.toml"), text).expect("toml");
    assert!(!process(&bad, &outbox).status.success());
    let e = json(&outbox.join("unknown_exemplar/error.json"));
    assert!(e["message"].as_str().is_some_and(|s| s.contains("velvet_dream")), "{e}");

    // The typed records (issue 10 point 6): material.json reads back into MaterialRecord and
    // is written again byte for byte; its keys are those main wrote before the record
    // (tests/fixtures/e7e4339), the estimator block apart; error.json has the same keys too.
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/e7e4339");
    let path = outbox.join("textured/material.json");
    let record = swatch::material::MaterialRecord::read(&path).expect("typed record");
    let text = std::fs::read_to_string(&path).expect("material.json");
    assert_eq!(serde_json::to_string_pretty(&record).expect("serialise") + "\n", text, "material.json is not the record's serialisation");
    assert!(record.material(&path).expect("material").maps.is_some(), "the record's material has no maps");
    same_keys(&json(&fixtures.join("process_textured_material.json")), &json(&path), "textured material.json");
    same_keys(&json(&fixtures.join("process_mesostructure_error.json")), &e, "error.json");
    let record = swatch::package::ErrorRecord::read(&outbox.join("unknown_exemplar/error.json")).expect("typed error record");
    assert_eq!((record.stage.as_str(), record.capture.as_str()), ("mesostructure", "unknown_exemplar"));
}

/// Keys added to material.json after the fixtures were written (listed in
/// tests/fixtures/e7e4339/README.md).
pub const KEYS_ADDED_SINCE_FIXTURES: [&str; 1] = [".model_terms.surface"];

/// Every key path of `old` (array elements as `[]`) is in `new` and the other way round, the
/// `estimator` block apart (issue 10 point 6 changed only that one) and the keys added on
/// purpose since ([`KEYS_ADDED_SINCE_FIXTURES`]).
pub fn same_keys(old: &Value, new: &Value, what: &str) {
    fn paths(v: &Value, prefix: String, out: &mut std::collections::BTreeSet<String>) {
        match v {
            Value::Object(m) => m.iter().for_each(|(k, x)| paths(x, format!("{prefix}.{k}"), out)),
            Value::Array(a) => a.iter().for_each(|x| paths(x, format!("{prefix}[]"), out)),
            _ => {
                out.insert(prefix);
            }
        }
    }
    let keys = |v: &Value| {
        let mut out = std::collections::BTreeSet::new();
        paths(v, String::new(), &mut out);
        out.retain(|k| !k.starts_with(".estimator") && !KEYS_ADDED_SINCE_FIXTURES.contains(&k.as_str()));
        out
    };
    let (a, b) = (keys(old), keys(new));
    let gone: Vec<&String> = a.difference(&b).collect();
    let added: Vec<&String> = b.difference(&a).collect();
    assert!(
        gone.is_empty() && added.is_empty(),
        "{what}: keys differ from those written at e7e4339 (tests/fixtures/e7e4339): gone {gone:?}, added {added:?}; \
         a key added on purpose goes into README's description of the package and the fixture's README"
    );
}

#[test]
fn no_chart_is_a_warning_and_given_corners_skip_detection() {
    let root = scratch("process-chart");
    let outbox = root.join("outbox");
    // A capture without a chart but detection asked for: gains 1, source "none", a warning.
    let pano = swatch::cv::resize_area(&bundled_panorama(), 128, 64).expect("resize");
    let mut cap = capture_under(pano);
    (cap.width, cap.height, cap.exemplar_brackets, cap.probe_brackets, cap.chart) = (320, 200, 3, 4, false);
    let dir = root.join("inbox/no_chart");
    write_capture(&dir, &cap).expect("write");
    let toml = std::fs::read_to_string(dir.join("capture.toml")).expect("toml").replace("detect = false", "detect = true");
    std::fs::write(dir.join("capture.toml"), toml).expect("toml");
    let o = process(&dir, &outbox);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = json(&outbox.join("no_chart/material.json"));
    assert_eq!(m["white_balance"]["source"], "none");
    assert_eq!(m["white_balance"]["gains"], serde_json::json!([1.0, 1.0, 1.0]));
    let warnings = m["diagnostics"]["warnings"].to_string();
    assert!(warnings.contains("no ColorChecker found") && warnings.contains("[chart] corners"), "{warnings}");

    // Corners given (starting at the wrong corner): no detection, the chart's own orientation
    // is found from its colours, and the photographer is told.
    cap.chart = true;
    let dir = root.join("inbox/given_corners");
    let truth = write_capture(&dir, &cap).expect("write");
    let c = truth.chart_corners.expect("chart drawn");
    let rotated = [c[2], c[3], c[0], c[1]];
    let corners: Vec<String> = rotated.iter().map(|[x, y]| format!("[{x:.1}, {y:.1}]")).collect();
    let toml = std::fs::read_to_string(dir.join("capture.toml"))
        .expect("toml")
        .replace("detect = true", &format!("detect = true\ncorners = [{}]", corners.join(", ")));
    std::fs::write(dir.join("capture.toml"), toml).expect("toml");
    let o = process(&dir, &outbox);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = json(&outbox.join("given_corners/material.json"));
    assert_eq!(m["white_balance"]["source"], "chart");
    assert_eq!(m["chart"]["source"]["by"], "given");
    let first = &m["chart"]["corners"][0];
    assert!((first[0].as_f64().expect("x") as f32 - c[0][0]).abs() < 1.0, "orientation not recovered: {}", m["chart"]["corners"]);
    assert!(m["diagnostics"]["warnings"].to_string().contains("dark-skin"), "{}", m["diagnostics"]["warnings"]);
    assert!(m["chart"]["neutral_residual"].as_f64().expect("residual") < 0.08);
}

// Merged HDR inputs (exemplar.exr in scene radiance) and a chrome-ball probe.exr photographed
// by forward mapping the panorama (4x4 samples per ball pixel, ball reflectance 0.9): chart
// found in the merged photo, ball unwrapped per conventions.md, material recovered. Measured:
// rho_d 0.003, rho_s 0.001, m 29 % (the ball and its unwrapping blur the sun, so the lobe
// looks broader); bounds 2-10x those, m at 0.4.
#[test]
fn merged_inputs_with_a_mirror_ball_probe_are_processed() {
    use glam::Vec3;
    let root = scratch("process-mirrorball");
    let cap = capture_under(bundled_panorama());
    let scene = swatch::synth::capture::render_scene(&cap).expect("render");
    let dir = root.join("inbox/chrome_ball");
    std::fs::create_dir_all(&dir).expect("mkdir");
    io::write_exr(&dir.join("exemplar.exr"), &scene.radiance).expect("exemplar.exr");
    io::write_mask_png(&dir.join("mask.png"), &scene.mask).expect("mask");
    let (probe, _) = swatch::probe::Probe::from_equirect(cap.panorama.clone(), cap.yaw_deg, Path::new("pano")).expect("probe");
    let (size, r, k, ss) = (400usize, 190.0f32, 0.9f32, 4usize);
    let c = size as f32 / 2.0;
    let mut ball = RgbImage::new(size, size);
    for row in 0..size {
        for col in 0..size {
            let mut acc = [0.0f32; 3];
            for s in 0..ss * ss {
                let x = (col as f32 + ((s % ss) as f32 + 0.5) / ss as f32 - c) / r;
                let y = -(row as f32 + ((s / ss) as f32 + 0.5) / ss as f32 - c) / r;
                if x * x + y * y < 1.0 {
                    let n = Vec3::new(x, y, (1.0 - x * x - y * y).sqrt());
                    let d = Vec3::NEG_Z - 2.0 * Vec3::NEG_Z.dot(n) * n;
                    let l = probe.radiance(d);
                    (0..3).for_each(|i| acc[i] += k * l[i] / (ss * ss) as f32);
                }
            }
            *ball.get_mut(col, row) = acc;
        }
    }
    io::write_exr(&dir.join("probe.exr"), &ball).expect("probe.exr");
    std::fs::write(
        dir.join("capture.toml"),
        format!("[exemplar]\nroi = \"mask.png\"\n\n[probe]\nkind = \"mirrorball\"\ncircle = [{c}, {c}, {r}]\nball_reflectance = {k}\n"),
    )
    .expect("capture.toml");
    let outbox = root.join("outbox");
    let o = process(&dir, &outbox);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let pkg = outbox.join("chrome_ball");
    let m = json(&pkg.join("material.json"));
    assert_eq!(m["white_balance"]["source"], "chart", "{}", m["diagnostics"]["warnings"]);
    let pano = io::read_radiance(&pkg.join("probe_hdr.exr")).expect("probe_hdr.exr");
    assert_eq!((pano.width, pano.height), (512, 256), "probe_hdr.exr is the unwrapped equirect");
    let truth = SyntheticTruth {
        brdf: cap.brdf,
        cast: [1.0; 3],
        chart_corners: scene.chart_corners,
        exemplar_exposures: Vec::new(),
        probe_exposures: Vec::new(),
    };
    let e = check_recovered("merged exemplar, mirror-ball probe", &m, &truth);
    assert!(e[0] < 0.03 && e[1] < 0.015 && e[2] < 0.4, "BRDF not recovered within margins: {e:?}");
}

// The detector's box may start at any corner: a chart photographed upside down (the whole
// photo turned 180 degrees) is still read in the reference order, dark skin first, and gives
// the same gains as the upright one.
#[test]
fn an_upside_down_chart_is_read_in_reference_order() {
    use swatch::capture::ChartSpec;
    use swatch::chart::{find_chart, ChartSettings};
    let mut cap = capture_under(swatch::cv::resize_area(&bundled_panorama(), 128, 64).expect("resize"));
    (cap.width, cap.height) = (480, 300);
    let scene = swatch::synth::capture::render_scene(&cap).expect("render");
    let (w, h) = (scene.radiance.width, scene.radiance.height);
    let mut turned = scene.radiance.clone();
    for (i, p) in turned.pixels.iter_mut().enumerate() {
        *p = scene.radiance.pixels[w * h - 1 - i];
    }
    let spec = ChartSpec { detect: true, corners: None };
    let settings = ChartSettings::default();
    let upright = find_chart(&scene.radiance, None, &spec, &settings, Path::new("upright")).expect("chart");
    let flipped = find_chart(&turned, None, &spec, &settings, Path::new("turned")).expect("chart");
    let (a, b) = (upright.reading.expect("upright chart found"), flipped.reading.expect("turned chart found"));
    let dark_skin = scene.chart_corners.expect("drawn")[0];
    let turned_dark_skin = [w as f32 - dark_skin[0], h as f32 - dark_skin[1]];
    println!("upright corner 0 {:?} (drawn {dark_skin:?}); turned corner 0 {:?} (expected {turned_dark_skin:?})", a.corners[0], b.corners[0]);
    for (got, want) in [(a.corners[0], dark_skin), (b.corners[0], turned_dark_skin)] {
        assert!((got[0] - want[0]).abs() < 6.0 && (got[1] - want[1]).abs() < 6.0, "corner 0 at {got:?}, dark skin at {want:?}");
    }
    for c in [0, 2] {
        assert!((a.gains[c] / b.gains[c] - 1.0).abs() < 0.02, "gains differ: {:?} vs {:?}", a.gains, b.gains);
    }
}

#[test]
fn a_frontal_window_is_used_inside_the_roi_and_refused_outside_it() {
    let root = scratch("process-frontal");
    let base = root.join("base");
    small_capture(&base);
    let mask = io::read_mask(&base.join("mask.png")).expect("mask");
    let (bx, by, bw, bh) = mask.bounding_box().expect("object");
    let outbox = root.join("outbox");
    for (name, window, ok) in [
        ("frontal_inside", [bx + bw / 2 - 8, by + bh / 2 - 8, 16, 16], true),
        ("frontal_outside", [mask.width - 20, 2, 16, 16], false),
    ] {
        let dir = root.join("inbox").join(name);
        copy_dir(&base, &dir);
        let toml = std::fs::read_to_string(dir.join("capture.toml"))
            .expect("toml")
            .replace("roi = \"mask.png\"", &format!("roi = \"mask.png\"\nfrontal = {window:?}"));
        std::fs::write(dir.join("capture.toml"), toml).expect("toml");
        let o = process(&dir, &outbox);
        assert_eq!(o.status.success(), ok, "{name}: {}", String::from_utf8_lossy(&o.stderr));
        if ok {
            let m = json(&outbox.join(name).join("material.json"));
            assert_eq!(m["diagnostics"]["diffuse_init_strategy"], "frontal");
        } else {
            let e = json(&outbox.join(name).join("error.json"));
            let msg = e["message"].as_str().expect("message");
            assert!(msg.contains("capture.toml") && msg.contains("frontal"), "{msg}");
        }
    }
}

// Closed form: under a uniform grey sky every front-facing patch has radiance albedo * L, so
// a cast c applied to the photo must come back as gains c_g / c (green 1), and the chart
// (all 24 patches) must fit the reference almost exactly.
#[test]
fn chart_gains_undo_a_known_cast_exactly_under_a_uniform_sky() {
    use swatch::chart::{read_chart, ChartSettings, CornerSource};
    let sky = RgbImage::from_pixels(128, 64, vec![[2.0; 3]; 128 * 64]);
    let mut cap = SyntheticCapture::new(truth_brdf(), sky, 0.0);
    (cap.width, cap.height) = (480, 300);
    let scene = swatch::synth::capture::render_scene(&cap).expect("render");
    let cast = [1.3f32, 1.0, 0.7];
    let mut photo = scene.radiance.clone();
    photo.pixels.iter_mut().for_each(|p| (0..3).for_each(|c| p[c] *= cast[c]));
    let corners = scene.chart_corners.expect("drawn");
    let reference = Reference::classic().expect("reference");
    let out = read_chart(&photo, None, corners, CornerSource::Given, &reference, &ChartSettings::default(), Path::new("sky"))
        .expect("read");
    let r = out.reading.expect("chart read");
    println!("gains {:?}, fit error {:.4}, neutral residual {:.4}", r.gains, r.fit_error, r.neutral_residual);
    for c in 0..3 {
        let want = cast[1] / cast[c];
        assert!((r.gains[c] / want - 1.0).abs() < 0.005, "gain {c}: {} vs {want}", r.gains[c]);
    }
    assert!(r.fit_error < 0.02 && r.neutral_residual < 0.005, "fit {} residual {}", r.fit_error, r.neutral_residual);
}

#[test]
fn the_perspective_transform_maps_corners_exactly() {
    let from = [[0.0f32, 0.0], [16.75, 0.0], [16.75, 11.25], [0.0, 11.25]];
    let to = [[100.0f32, 50.0], [300.0, 60.0], [290.0, 200.0], [110.0, 190.0]];
    let h = swatch::cv::perspective_transform(from, to).expect("homography");
    let map = |[x, y]: [f32; 2]| swatch::cv::project(&h, x.into(), y.into());
    for (f, t) in from.iter().zip(&to) {
        let p = map(*f);
        assert!((p[0] - f64::from(t[0])).abs() < 1e-6 && (p[1] - f64::from(t[1])).abs() < 1e-6, "{f:?} -> {p:?}, want {t:?}");
    }
    // A projective map keeps straight lines straight: the image of the box centre is where the
    // image diagonals cross.
    let c = map([16.75 / 2.0, 11.25 / 2.0]);
    let cross = |a: [f32; 2], b: [f32; 2], p: [f64; 2]| {
        (f64::from(b[0] - a[0])) * (p[1] - f64::from(a[1])) - (f64::from(b[1] - a[1])) * (p[0] - f64::from(a[0]))
    };
    assert!(cross(to[0], to[2], c).abs() < 1e-6 * 200.0 * 150.0 && cross(to[1], to[3], c).abs() < 1e-6 * 200.0 * 150.0);
    assert!(swatch::cv::perspective_transform(from, [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]).is_err(), "collinear corners must be refused");
}

#[test]
fn a_probe_that_cannot_share_the_exemplars_response_is_flagged() {
    let root = scratch("process-units");
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bracketed_capture");
    let dir = root.join("inbox/merged_exemplar_bracketed_probe");
    copy_dir(&src, &dir);
    // Replace the exemplar brackets by a merged exemplar.exr (as if merged elsewhere).
    std::fs::remove_dir_all(dir.join("exemplar")).expect("rm");
    let scene = swatch::synth::capture::render_scene(&capture_under(bundled_panorama())).expect("render");
    io::write_exr(&dir.join("exemplar.exr"), &scene.radiance).expect("exemplar.exr");
    let outbox = root.join("outbox");
    let o = process(&dir, &outbox);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = json(&outbox.join("merged_exemplar_bracketed_probe/material.json"));
    let w = m["diagnostics"]["warnings"].to_string();
    assert!(w.contains("may not be in the same units") && w.contains("--response"), "{w}");
}

// A highlight clipped in every exemplar bracket (the darkest bracket gives the brightest pixel
// twice full scale; 1912 pixels of the region): those pixels carry no radiance and are left out
// of the estimate with a warning (pitfalls note), instead of being fitted as if their lower
// bounds were radiance. Measured: rho_d 0.0185, rho_s 0.0037, m 54 % off when left out; fitting
// the lower bounds gave rho_d 0.0228, rho_s 0.0053, m 26 %. Neither is good, the warning says
// to reshoot; the bounds are the measurement with room.
#[test]
fn a_highlight_clipped_in_every_bracket_is_left_out_and_reported() {
    let root = scratch("process-clipped");
    let mut cap = capture_under(bundled_panorama());
    cap.exemplar_headroom = 2.0;
    let dir = root.join("inbox/blown_highlight");
    let truth = write_capture(&dir, &cap).expect("write");
    let outbox = root.join("outbox");
    let o = process(&dir, &outbox);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = json(&outbox.join("blown_highlight/material.json"));
    let w = m["diagnostics"]["warnings"].to_string();
    println!("warnings: {w}");
    assert!(w.contains("left out of the estimate"), "{w}");
    let e = check_recovered("highlight clipped in every bracket", &m, &truth);
    // Without the highlight's core m rests on its shoulders: within a factor of two (measured
    // 0.0914 for 0.05 with the triangle surface, 1.83x), and inside the 90 % interval, whose
    // width the warnings already name.
    assert!(e[0] < 0.03 && e[1] < 0.01 && e[2] < 1.0, "BRDF too far off: {e:?}");
    let (lo, hi) = (m["uncertainty"]["roughness"]["low"].as_f64().unwrap(), m["uncertainty"]["roughness"]["high"].as_f64().unwrap());
    let t = truth.brdf.roughness as f64;
    assert!(lo <= t && t <= hi, "true m {t} outside the interval {lo}..{hi}");
}
