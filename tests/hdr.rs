//! The HDR merge stage (`swatch::hdr`) on synthetic brackets of a scene with known linear
//! radiance: smooth coloured gradients over five decades, a few bright spots (one brighter
//! than even the darkest bracket can hold), shot through a known camera (Poisson shot noise
//! and read noise on an 8000 e- sensor, a gamma-1/2.2 tone curve with a toe and a shoulder,
//! 8-bit quantisation, JPEG quality 90 with EXIF written by the `exif` crate).
//!
//! Checked: `debevec` mode reproduces OpenCV's own `MergeDebevec` (run through the Rust
//! binding on the same decoded codes and response); the default `robust` mode is within 3%
//! (median relative error) of the true radiance and clearly better than OpenCV; exposure
//! normalisation, alignment, 16-bit TIFF, response files, and a clear error naming the file
//! for each kind of bad input.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use swatch::hdr::align::{align, AlignSettings};
use swatch::hdr::brackets::{read_bracket_files, read_brackets, BracketSet, Codes, Exposure};
use swatch::hdr::merge::{debevec_weight, merge, MergeMode, MergeSettings};
use swatch::hdr::response::{calibrate_response, calibrate_response_with, CalibrateSettings, Response};
use swatch::hdr::Bracket;
use swatch::image::RgbImage;
use swatch::synth::camera::{self, Camera, Shot};
use swatch::synth::SplitMix64;

use crate::util::scratch;

const W: usize = 256;
const H: usize = 192;

/// The synthetic camera (`swatch::synth::camera`, defaults: 8000 e- full well, 3 e- read
/// noise, 128 sensor exposure per unit radiance and relative exposure, gamma-1/2.2 tone curve
/// with toe 0.002 and shoulder 1.5, no cast).
fn camera() -> Camera {
    Camera::default()
}

/// Sensor exposure (fraction of full well) per unit radiance per unit relative exposure.
const K: f64 = 128.0;

fn tone(e: f64) -> f64 {
    camera().tone(e)
}

fn true_response() -> Response {
    camera().true_response()
}

/// A scene: linear radiance at pixel position `(x, y)`, `[r, g, b]`.
type Scene = fn(f64, f64) -> [f64; 3];

/// The same scene with a soft-edged 24 px checker over it: the structure alignment needs
/// (median threshold bitmaps of a smooth gradient cannot tell vertical shifts apart).
fn textured(x: f64, y: f64) -> [f64; 3] {
    let tau = std::f64::consts::TAU;
    let checker = (3.0 * (tau * x / 24.0).sin() * (tau * y / 24.0).sin()).tanh();
    radiance(x, y).map(|v| v * (1.0 + 0.3 * checker))
}

/// Linear radiance of the synthetic scene at pixel position `(x, y)`, `[r, g, b]`.
fn radiance(x: f64, y: f64) -> [f64; 3] {
    let (u, v) = (x / W as f64, y / H as f64);
    // 0.01 .. 500 left to right, gentle ripples and a vertical colour blend.
    let base = 10f64.powf(-2.0 + 4.7 * u) * (1.0 + 0.25 * (7.0 * v + 3.0 * u).sin());
    let warm = [1.0, 0.75, 0.45];
    let cool = [0.35, 0.7, 1.0];
    let mut c: [f64; 3] = std::array::from_fn(|k| base * (warm[k] * (1.0 - v) + cool[k] * v));
    // Bright spots: two the darkest bracket holds, one it cannot (clipped everywhere).
    for (sx, sy, r, level) in [(40.0, 40.0, 5.0, 900.0), (110.0, 150.0, 4.0, 1200.0), (200.0, 60.0, 6.0, 30000.0)] {
        let d2 = (x - sx) * (x - sx) + (y - sy) * (y - sy);
        if d2 < r * r {
            let tint = [1.0, 0.9, 0.8];
            for k in 0..3 {
                c[k] = level * tint[k];
            }
        }
    }
    c
}

/// The true radiance image of the smooth scene.
fn truth() -> RgbImage {
    truth_of(radiance)
}

/// The true radiance image of `scene`.
fn truth_of(scene: Scene) -> RgbImage {
    let px = (0..W * H).map(|i| scene((i % W) as f64 + 0.5, (i / W) as f64 + 0.5).map(|v| v as f32)).collect();
    RgbImage::from_pixels(W, H, px)
}

/// Five brackets two stops apart at f/8; the third at ISO 400 and a quarter of the time (the
/// same relative exposure as 16/4000 s at ISO 100).
fn default_shots() -> Vec<Shot> {
    vec![
        Shot { t: (1, 4000), n: 8.0, iso: 100 },
        Shot { t: (4, 4000), n: 8.0, iso: 100 },
        Shot { t: (4, 4000), n: 8.0, iso: 400 },
        Shot { t: (64, 4000), n: 8.0, iso: 100 },
        Shot { t: (256, 4000), n: 8.0, iso: 100 },
    ]
}

/// 8-bit codes of one bracket of the smooth scene shot with relative exposure `rel`.
fn render_codes(rel: f64, shift: (f64, f64), seed: u64) -> Vec<u8> {
    render_scene(radiance, rel, shift, seed)
}

/// 8-bit codes of one bracket of `scene` shot with relative exposure `rel`, the scene moved by
/// `shift` pixels (the bracket shows at `(x, y)` what the scene has at `(x - dx, y - dy)`).
fn render_scene(scene: Scene, rel: f64, shift: (f64, f64), seed: u64) -> Vec<u8> {
    let mut rng = SplitMix64(seed);
    let cam = camera();
    let mut out = Vec::with_capacity(W * H * 3);
    for y in 0..H {
        for x in 0..W {
            let l = scene(x as f64 + 0.5 - shift.0, y as f64 + 0.5 - shift.1);
            for (c, v) in l.into_iter().enumerate() {
                out.push(cam.code(v, c, rel, &mut rng));
            }
        }
    }
    out
}

fn exif_for(shot: &Shot) -> Vec<u8> {
    camera::exif_for(shot).expect("encode EXIF")
}

/// Writes 8-bit RGB `codes` as a quality-90 JPEG, with `exif` when given.
fn write_jpeg(path: &Path, w: usize, h: usize, codes: &[u8], exif: Option<Vec<u8>>) {
    camera::write_jpeg(path, w, h, codes, exif, 90).expect("write JPEG");
}

/// Renders `shots` of the smooth scene as JPEG brackets with EXIF into `dir`.
fn write_brackets(dir: &Path, shots: &[Shot], shifts: &[(f64, f64)], seed: u64) -> Vec<PathBuf> {
    write_scene(dir, radiance, shots, shifts, seed)
}

/// Renders `shots` of `scene` as JPEG brackets with EXIF into `dir`; bracket `i` sees the
/// scene moved by `shifts[i]` when given. Returns the file paths.
fn write_scene(dir: &Path, scene: Scene, shots: &[Shot], shifts: &[(f64, f64)], seed: u64) -> Vec<PathBuf> {
    shots
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let path = dir.join(format!("IMG_{:04}.jpg", i + 1));
            let shift = shifts.get(i).copied().unwrap_or((0.0, 0.0));
            let codes = render_scene(scene, s.relative(), shift, seed + i as u64);
            write_jpeg(&path, W, H, &codes, Some(exif_for(s)));
            path
        })
        .collect()
}

/// Pixels whose true radiance the darkest bracket does not clip (with a margin), and not
/// within two pixels of a bright spot's rim (JPEG ringing and 4:2:0 chroma smear there).
fn evaluation_mask(set: &BracketSet) -> Vec<bool> {
    let t0 = set.relative_exposures()[0];
    let spots = [(40.0, 40.0, 5.0), (110.0, 150.0, 4.0), (200.0, 60.0, 6.0)];
    (0..W * H)
        .map(|i| {
            let (x, y) = ((i % W) as f64 + 0.5, (i / W) as f64 + 0.5);
            let l = radiance(x, y);
            let near_rim = spots.iter().any(|&(sx, sy, r): &(f64, f64, f64)| {
                let d = ((x - sx).powi(2) + (y - sy).powi(2)).sqrt();
                (d - r).abs() < 3.0
            });
            !near_rim && l.iter().all(|&v| tone(v * t0 * K) < 0.9)
        })
        .collect()
}

/// Median relative error of `est` against `truth` over `valid` pixels and all channels, after
/// the one scale per channel that the response leaves free (median ratio).
fn median_rel_error(est: &RgbImage, truth: &RgbImage, valid: &[bool]) -> f64 {
    let mut errors = Vec::new();
    for c in 0..3 {
        let mut ratios: Vec<f64> = (0..est.pixels.len())
            .filter(|&i| valid[i])
            .map(|i| est.pixels[i][c] as f64 / truth.pixels[i][c] as f64)
            .collect();
        ratios.sort_by(f64::total_cmp);
        let s = ratios[ratios.len() / 2];
        errors.extend(ratios.iter().map(|r| (r / s - 1.0).abs()));
    }
    errors.sort_by(f64::total_cmp);
    errors[errors.len() / 2]
}

/// OpenCV's MergeDebevec on `set`'s codes and times with `response`.
fn opencv_merge(set: &BracketSet, response: &Response) -> RgbImage {
    let images: Vec<&[u8]> = set.brackets().iter().map(|b| b.codes_u8().expect("8-bit")).collect();
    let times: Vec<f32> = set.relative_exposures().iter().map(|&t| t as f32).collect();
    swatch::cv::merge_debevec(&images, W, H, &times, response.values()).expect("OpenCV MergeDebevec")
}

fn no_overrides() -> BTreeMap<String, f64> {
    BTreeMap::new()
}

fn read_scene(name: &str, seed: u64) -> (PathBuf, BracketSet) {
    let dir = scratch(name);
    write_brackets(&dir, &default_shots(), &[], seed);
    let set = read_brackets(&dir, &no_overrides()).expect("read brackets");
    (dir, set)
}

/// Expects an `InvalidInput` error naming `file` and containing `words`.
fn expect_error(r: swatch::Result<impl std::fmt::Debug>, file: &str, words: &str) {
    match r {
        Ok(v) => panic!("expected an error naming {file} about {words:?}, got {v:?}"),
        Err(e) => {
            let msg = e.to_string();
            eprintln!("error, as a photographer sees it: {msg}");
            assert!(msg.contains(file), "error should name {file}: {msg}");
            assert!(msg.contains(words), "error should say {words:?}: {msg}");
        }
    }
}

#[test]
fn exif_exposure_is_normalised_to_iso_100_at_f1() {
    let (_dir, set) = read_scene("hdr-exif", 1);
    let shots = default_shots();
    let rel = set.relative_exposures();
    assert_eq!(set.brackets().len(), 5);
    // Darkest first; the ISO 400 bracket lands at the 16/4000 s ISO 100 exposure.
    let mut expected: Vec<f64> = shots.iter().map(Shot::relative).collect();
    expected.sort_by(f64::total_cmp);
    for (r, e) in rel.iter().zip(&expected) {
        assert!((r / e - 1.0).abs() < 1e-9, "relative exposure {r} vs {e}");
    }
    let iso400 = set.brackets().iter().find(|b| b.exposure.iso == Some(400.0)).expect("ISO 400 bracket");
    assert!((iso400.exposure.seconds - 0.001).abs() < 1e-12);
    assert_eq!(iso400.exposure.f_number, Some(8.0));
    assert!((iso400.exposure.relative() - 0.004 / 64.0).abs() < 1e-12);
}

#[test]
fn sets_shot_at_different_settings_merge_to_the_same_units() {
    let response = true_response();
    // The same sensor exposures reached two ways: f/8 ISO 100, and f/4 ISO 200 at 1/8 the time.
    let a = default_shots();
    let b: Vec<Shot> = a.iter().map(|s| Shot { t: (s.t.0, s.t.1 * 8), n: 4.0, iso: s.iso * 2 }).collect();
    let merged: Vec<RgbImage> = [("hdr-units-a", a), ("hdr-units-b", b)]
        .into_iter()
        .map(|(name, shots)| {
            let dir = scratch(name);
            write_brackets(&dir, &shots, &[], 11);
            let set = read_brackets(&dir, &no_overrides()).expect("read");
            merge(&set, Some(&response), &MergeSettings::default()).expect("merge").image
        })
        .collect();
    let mut ratios: Vec<f64> = merged[0].pixels.iter().zip(&merged[1].pixels).map(|(p, q)| (p[1] / q[1]) as f64).collect();
    ratios.sort_by(f64::total_cmp);
    let median = ratios[ratios.len() / 2];
    eprintln!("f/8 ISO 100 vs f/4 ISO 200 merged radiance ratio: median {median:.6}");
    // Same noise seeds, same sensor exposures: identical codes, so identical radiance.
    assert!((median - 1.0).abs() < 1e-6, "units differ: median ratio {median}");
}

#[test]
fn debevec_weights_are_opencvs_triangle() {
    // OpenCV's triangleWeights: 1 (not 0) at both ends, opencv/opencv issue 24966.
    assert_eq!(debevec_weight(0), 1.0);
    assert_eq!(debevec_weight(255), 1.0);
    assert_eq!(debevec_weight(127), 128.0);
    assert_eq!(debevec_weight(128), 128.0);
    assert_eq!(debevec_weight(200), 56.0);
}

#[test]
fn debevec_mode_matches_opencv_merge_debevec() {
    let (_dir, set) = read_scene("hdr-debevec", 2);
    let response = calibrate_response(&set).expect("calibrate");
    let ours = merge(&set, Some(&response), &MergeSettings::mode(MergeMode::Debevec)).expect("merge");
    let reference = opencv_merge(&set, &response);
    // Well exposed: some bracket has every channel in [10, 245].
    let well: Vec<bool> = (0..W * H)
        .map(|i| {
            set.brackets().iter().any(|b| {
                let c = b.codes_u8().expect("8-bit");
                (0..3).all(|k| (10..=245).contains(&c[3 * i + k]))
            })
        })
        .collect();
    let (mut worst_well, mut worst_all, mut n_well) = (0f64, 0f64, 0usize);
    for (i, (p, q)) in ours.image.pixels.iter().zip(&reference.pixels).enumerate() {
        for k in 0..3 {
            let d = ((p[k] - q[k]).abs() / q[k].abs().max(1e-30)) as f64;
            worst_all = worst_all.max(d);
            if well[i] {
                worst_well = worst_well.max(d);
            }
        }
        n_well += usize::from(well[i]);
    }
    eprintln!(
        "debevec mode vs OpenCV MergeDebevec: max relative difference {worst_well:.2e} on {n_well} well-exposed pixels, {worst_all:.2e} on all {}",
        W * H
    );
    assert!(n_well > W * H * 9 / 10);
    assert!(worst_well <= 1e-3, "debevec mode differs from OpenCV by {worst_well} on well-exposed pixels");
}

/// A response recovered once from a good calibration set (nine exposures one stop apart,
/// OpenCV's default CalibrateDebevec) and kept in calib/, as the pitfalls note recommends.
fn calib_response(dir: &Path) -> Response {
    let cal_dir = dir.join("calibration");
    std::fs::create_dir_all(&cal_dir).expect("mkdir");
    let shots: Vec<Shot> = (0..9).map(|i| Shot { t: (1 << i, 4000), n: 8.0, iso: 100 }).collect();
    write_brackets(&cal_dir, &shots, &[], 500);
    let cal = read_brackets(&cal_dir, &no_overrides()).expect("read calibration set");
    let path = dir.join("calib-response.json");
    calibrate_response(&cal).expect("calibrate").save(&path).expect("save");
    Response::load(&path).expect("load")
}

#[test]
fn robust_mode_is_within_3_percent_of_truth_and_beats_opencv() {
    let (dir, set) = read_scene("hdr-accuracy", 3);
    let truth = truth();
    let valid = evaluation_mask(&set);
    let per_capture = calibrate_response(&set).expect("calibrate");
    let per_capture_opencv = calibrate_response_with(&set, &CalibrateSettings::opencv()).expect("calibrate");
    let calib = calib_response(&dir);
    let known = true_response();
    let mut errs = BTreeMap::new();
    for (rname, response) in
        [("per-capture", &per_capture), ("OpenCV per-capture", &per_capture_opencv), ("calib/", &calib), ("true", &known)]
    {
        let robust = merge(&set, Some(response), &MergeSettings::default()).expect("robust");
        let debevec = merge(&set, Some(response), &MergeSettings::mode(MergeMode::Debevec)).expect("debevec");
        let opencv = opencv_merge(&set, response);
        let e = (
            median_rel_error(&robust.image, &truth, &valid),
            median_rel_error(&debevec.image, &truth, &valid),
            median_rel_error(&opencv, &truth, &valid),
        );
        eprintln!(
            "{rname} response: median relative error vs truth over {} pixels: swatch robust {:.2}%, swatch debevec {:.2}%, OpenCV MergeDebevec {:.2}%",
            valid.iter().filter(|&&v| v).count(),
            100.0 * e.0,
            100.0 * e.1,
            100.0 * e.2
        );
        errs.insert(rname, e);
    }
    // OpenCV's own pipeline (CalibrateDebevec on the capture, then MergeDebevec) against the
    // default swatch path (response from calib/, robust merge).
    let (opencv_pipeline, swatch_default) = (errs["OpenCV per-capture"].2, errs["calib/"].0);
    eprintln!(
        "OpenCV pipeline {:.2}% vs swatch default {:.2}%",
        100.0 * opencv_pipeline,
        100.0 * swatch_default
    );
    for (rname, (robust, _, opencv)) in &errs {
        assert!(*robust <= 0.03, "{rname} response: robust median error {robust} above 3%");
        assert!(robust < opencv, "{rname} response: robust ({robust}) not better than OpenCV ({opencv})");
    }
    // With a response that is not itself the largest error, clearly better: under 70% of
    // OpenCV's error given the very same response. (With a per-capture response both
    // inherit its few-percent wiggles; see the printed numbers.)
    for rname in ["calib/", "true"] {
        let (robust, _, opencv) = errs[rname];
        assert!(robust <= 0.7 * opencv, "{rname} response: robust ({robust}) not clearly better than OpenCV ({opencv})");
    }
    assert!(swatch_default <= 0.6 * opencv_pipeline);
}

#[test]
fn pixels_clipped_in_every_bracket_are_flagged_not_invented() {
    let (_dir, set) = read_scene("hdr-clipped", 4);
    let response = true_response();
    let merged = merge(&set, Some(&response), &MergeSettings::default()).expect("merge");
    let darkest = &set.brackets()[0];
    let codes = darkest.codes_u8().expect("8-bit");
    let t0 = darkest.exposure.relative() as f32;
    // Saturated (some channel at 250 or more) in the darkest bracket, hence in all.
    let expected = codes.chunks_exact(3).filter(|p| p.iter().any(|&z| z >= 250)).count();
    eprintln!("clipped in every bracket: {} pixels; warnings: {:?}", merged.clipped_pixels, merged.warnings);
    // The 30000 spot (radius 6 px) and nothing else.
    assert!((100..=140).contains(&merged.clipped_pixels), "clipped count {}", merged.clipped_pixels);
    assert_eq!(merged.clipped_pixels, expected);
    assert_eq!(merged.clipped.count(), expected);
    assert!(merged.warnings.iter().any(|w| w.contains("saturated in every bracket")));
    let truth = truth();
    for i in (0..W * H).filter(|&i| merged.clipped.inside[i]) {
        let p = merged.image.pixels[i];
        for k in 0..3 {
            // The darkest bracket's own estimate: a lower bound, not an invented value.
            let est = response.value(codes[3 * i + k])[k] / t0;
            assert_eq!(p[k], est, "pixel {i} channel {k}");
            assert!(p[k] / K as f32 <= truth.pixels[i][k] * 1.01, "clipped value above the truth");
        }
    }
    // The two spots the darkest bracket holds are recovered, not flagged, although JPEG dims
    // the smaller one below the saturation code in the brightest bracket (246 there).
    let spot = |x: usize, y: usize| merged.image.get(x, y)[0] / K as f32;
    for (x, y, level) in [(40usize, 40usize, 900f32), (110, 150, 1200.0)] {
        assert!(!merged.clipped.inside[y * W + x]);
        assert!((spot(x, y) / level - 1.0).abs() < 0.1, "spot at ({x}, {y}): {} vs {level}", spot(x, y));
    }
}

/// A tiny in-memory bracket from RGB triples.
fn tiny_bracket(name: &str, pixels: &[[u8; 3]], seconds: f64) -> Bracket {
    Bracket {
        path: PathBuf::from(name),
        width: pixels.len(),
        height: 1,
        codes: Codes::Eight(pixels.iter().flatten().copied().collect()),
        exposure: Exposure::seconds(seconds),
        offset: (0, 0),
    }
}

#[test]
fn a_bracket_saturated_in_any_channel_is_dropped_for_all_channels() {
    // LuminanceHDR issue 210 / pull request 263: one weight decision per pixel and bracket.
    let response = true_response();
    let long = tiny_bracket("long.jpg", &[[255, 120, 90], [120, 120, 90]], 0.04);
    let short = tiny_bracket("short.jpg", &[[200, 40, 30], [40, 40, 30]], 0.01);
    let set = BracketSet::new(vec![long, short]).expect("set");
    let merged = merge(&set, Some(&response), &MergeSettings::default()).expect("merge");
    let p = merged.image.pixels[0];
    // Pixel 0: red clipped in the long bracket, so green and blue come from the short one alone.
    for (k, z) in [(0, 200u8), (1, 40), (2, 30)] {
        let alone = response.value(z)[k] / 0.01;
        assert!((p[k] / alone - 1.0).abs() < 1e-6, "channel {k}: {} vs short-only {alone}", p[k]);
    }
    // Pixel 1: both brackets used, so it is not the short bracket alone.
    let q = merged.image.pixels[1];
    let short_alone = response.value(40)[1] / 0.01;
    assert!((q[1] / short_alone - 1.0).abs() > 1e-4);
    assert_eq!(merged.clipped_pixels, 0);
}

#[test]
fn merge_is_the_same_on_one_thread() {
    let (_dir, set) = read_scene("hdr-threads", 5);
    let response = true_response();
    let many = merge(&set, Some(&response), &MergeSettings::default()).expect("merge");
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let one = pool.install(|| merge(&set, Some(&response), &MergeSettings::default()).expect("merge"));
    assert_eq!(many, one);
}

#[test]
fn alignment_recovers_a_hand_held_shift() {
    let dir = scratch("hdr-align");
    let shift = (3.0, -2.0);
    let shots = default_shots();
    // Bracket 4 (the second brightest) sees the scene moved 3 px right and 2 px up.
    write_scene(&dir, textured, &shots, &[(0.0, 0.0), (0.0, 0.0), (0.0, 0.0), shift], 6);
    let mut set = read_brackets(&dir, &no_overrides()).expect("read");
    let response = true_response();
    let unaligned = merge(&set, Some(&response), &MergeSettings::default()).expect("merge");
    let offsets = align(&mut set, &AlignSettings::default()).expect("align");
    eprintln!("AlignMTB offsets, darkest first: {offsets:?}");
    let moved = set.brackets().iter().position(|b| b.path.ends_with("IMG_0004.jpg")).expect("IMG_0004");
    for (i, &o) in offsets.iter().enumerate() {
        let expected = if i == moved { (-3, 2) } else { (0, 0) };
        assert_eq!(o, expected, "bracket {i} ({})", set.brackets()[i].name());
    }
    let aligned = merge(&set, Some(&response), &MergeSettings::default()).expect("merge");
    // The debevec mode reads through the same offsets.
    let debevec = merge(&set, Some(&response), &MergeSettings::mode(MergeMode::Debevec)).expect("debevec");
    assert!(debevec.image.pixels.iter().flatten().all(|v| v.is_finite() && *v > 0.0));
    // Away from the borders the shifted bracket left uncovered.
    let truth = truth_of(textured);
    let valid: Vec<bool> = evaluation_mask(&set)
        .iter()
        .enumerate()
        .map(|(i, &v)| v && (8..W - 8).contains(&(i % W)) && (8..H - 8).contains(&(i / W)))
        .collect();
    let (ea, eu) = (median_rel_error(&aligned.image, &truth, &valid), median_rel_error(&unaligned.image, &truth, &valid));
    eprintln!("median relative error: aligned {:.2}%, unaligned {:.2}%", 100.0 * ea, 100.0 * eu);
    assert!(ea < 0.03 && ea < eu, "aligned {ea} vs unaligned {eu}");
}

#[test]
fn sixteen_bit_tiffs_are_linear_and_take_exposures_from_overrides() {
    let dir = scratch("hdr-tiff16");
    let rels: Vec<f64> = default_shots().iter().map(Shot::relative).collect();
    let mut overrides = BTreeMap::new();
    let mut rng = SplitMix64(77);
    let cam = camera();
    for (i, &rel) in rels.iter().enumerate() {
        let name = format!("raw_{i}.tif");
        let mut codes = Vec::with_capacity(W * H * 3);
        for y in 0..H {
            for x in 0..W {
                for v in radiance(x as f64 + 0.5, y as f64 + 0.5) {
                    let e = (rng.poisson(v * rel * K * cam.full_well) + cam.read_noise * rng.normal()) / cam.full_well;
                    codes.push((e * 65535.0).round().clamp(0.0, 65535.0) as u16);
                }
            }
        }
        let img = image::ImageBuffer::<image::Rgb<u16>, _>::from_raw(W as u32, H as u32, codes).expect("buffer");
        img.save(dir.join(&name)).expect("write TIFF");
        // Overrides are seconds; with no FNumber or ISO recorded they are the relative exposure.
        overrides.insert(name, rel);
    }
    match read_brackets(&dir, &no_overrides()) {
        Err(e) => assert!(e.to_string().contains("[exposures]"), "{e}"),
        Ok(_) => panic!("TIFFs without EXIF and without overrides must be refused"),
    }
    let set = read_brackets(&dir, &overrides).expect("read with overrides");
    let merged = merge(&set, None, &MergeSettings::default()).expect("robust merge of 16-bit");
    let valid = evaluation_mask(&set);
    let truth = truth();
    let err = median_rel_error(&merged.image, &truth, &valid);
    // Linear 16-bit: the absolute scale is known too (radiance * K).
    let mut ratios: Vec<f64> = (0..W * H)
        .filter(|&i| valid[i])
        .map(|i| merged.image.pixels[i][1] as f64 / (truth.pixels[i][1] as f64 * K))
        .collect();
    ratios.sort_by(f64::total_cmp);
    let g = ratios[ratios.len() / 2];
    eprintln!("16-bit linear TIFF merge: median relative error {:.3}%, median scale {g:.5} (1 expected)", 100.0 * err);
    // Photon noise of an 8000 e- sensor bounds the error; the scale is unbiased.
    assert!(err < 0.025);
    assert!((g - 1.0).abs() < 0.005);
    expect_error(calibrate_response(&set), "raw_0.tif", "16-bit");
    expect_error(merge(&set, None, &MergeSettings::mode(MergeMode::Debevec)), "raw_0.tif", "robust");
}

#[test]
fn png_brackets_without_exif_need_exposures_from_capture_toml() {
    let dir = scratch("hdr-png");
    let mut overrides = BTreeMap::new();
    for (i, s) in default_shots().iter().take(3).enumerate() {
        let name = format!("shot{i}.png");
        let codes = render_codes(s.relative(), (0.0, 0.0), 40 + i as u64);
        image::RgbImage::from_raw(W as u32, H as u32, codes).expect("buffer").save(dir.join(&name)).expect("write PNG");
        overrides.insert(name, s.relative());
    }
    expect_error(read_brackets(&dir, &no_overrides()), "shot0.png", "no EXIF");
    let set = read_brackets(&dir, &overrides).expect("read with overrides");
    let merged = merge(&set, Some(&true_response()), &MergeSettings::default()).expect("merge");
    assert!(merged.image.pixels.iter().flatten().all(|v| v.is_finite() && *v > 0.0));
}

#[test]
fn bad_brackets_are_clear_errors_naming_the_file() {
    // Truncated JPEG: the decoder alone would fill the missing part with grey.
    let dir = scratch("hdr-truncated");
    let files = write_brackets(&dir, &default_shots()[..3], &[], 7);
    let bytes = std::fs::read(&files[1]).expect("read");
    std::fs::write(&files[1], &bytes[..bytes.len() / 2]).expect("truncate");
    expect_error(read_brackets(&dir, &no_overrides()), "IMG_0002.jpg", "truncated JPEG");

    // Brackets of different sizes.
    let dir = scratch("hdr-sizes");
    write_brackets(&dir, &default_shots()[..2], &[], 8);
    let small = vec![128u8; 100 * 80 * 3];
    write_jpeg(&dir.join("IMG_0003.jpg"), 100, 80, &small, Some(exif_for(&default_shots()[2])));
    expect_error(read_brackets(&dir, &no_overrides()), "IMG_0003.jpg", "same size");

    // A single bracket.
    let dir = scratch("hdr-single");
    write_brackets(&dir, &default_shots()[..1], &[], 9);
    expect_error(read_brackets(&dir, &no_overrides()), "IMG_0001.jpg", "only one bracket");

    // Every bracket clipped: a white wall shot far too long.
    let dir = scratch("hdr-allclipped");
    let white = vec![255u8; W * H * 3];
    for (i, s) in default_shots().iter().take(3).enumerate() {
        write_jpeg(&dir.join(format!("IMG_{:04}.jpg", i + 1)), W, H, &white, Some(exif_for(s)));
    }
    expect_error(read_brackets(&dir, &no_overrides()), "IMG_0001.jpg", "every bracket is clipped");

    // No EXIF and no [exposures] entry.
    let dir = scratch("hdr-noexif");
    for i in 0..2 {
        write_jpeg(&dir.join(format!("IMG_{:04}.jpg", i + 1)), W, H, &render_codes(1e-4, (0.0, 0.0), 10), None);
    }
    expect_error(read_brackets(&dir, &no_overrides()), "IMG_0001.jpg", "[exposures]");

    // Some brackets record an f-number, others do not: units cannot be matched.
    let dir = scratch("hdr-mixed-exif");
    write_brackets(&dir, &default_shots()[..2], &[], 12);
    write_jpeg(&dir.join("IMG_0003.jpg"), W, H, &render_codes(1e-4, (0.0, 0.0), 13), None);
    let overrides = BTreeMap::from([("IMG_0003.jpg".to_string(), 0.01)]);
    expect_error(read_brackets(&dir, &overrides), "IMG_0003.jpg", "FNumber");

    // A folder with nothing to merge.
    let dir = scratch("hdr-empty");
    expect_error(read_brackets(&dir, &no_overrides()), "hdr-empty", "no brackets");
}

/// Just don't panic: damaged files give an error naming them.
#[test]
fn damaged_files_are_errors_not_panics() {
    let dir = scratch("hdr-damaged");
    let good = write_brackets(&dir, &default_shots()[..1], &[], 14);
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("empty.jpg", Vec::new()),
        ("garbage.jpg", b"this is not an image at all".to_vec()),
        ("header_only.png", b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR".to_vec()),
        ("cut.tif", b"II*\0\x08\0\0\0\x01\0".to_vec()),
        ("jpeg_head.jpg", std::fs::read(&good[0]).expect("read")[..600].to_vec()),
    ];
    for (name, bytes) in cases {
        let p = dir.join(name);
        std::fs::write(&p, &bytes).expect("write");
        expect_error(read_bracket_files(&[good[0].clone(), p], &no_overrides()), name, "");
    }
}

#[test]
fn response_files_round_trip_and_bad_ones_are_refused() {
    let (dir, set) = read_scene("hdr-response", 15);
    let response = calibrate_response(&set).expect("calibrate");
    assert_eq!(response.values().len(), 256);
    // Monotone where the codes carry information.
    for c in 0..3 {
        for z in 20..235 {
            assert!(response.values()[z + 1][c] > response.values()[z][c], "channel {c} code {z}");
        }
    }
    for ext in ["json", "toml"] {
        let p = dir.join(format!("response.{ext}"));
        response.save(&p).expect("save");
        let back = Response::load(&p).expect("load");
        assert_eq!(back.values(), response.values(), "{ext} round trip");
        assert_eq!(back.source(), response.source());
    }
    let bad = dir.join("bad.json");
    std::fs::write(&bad, r#"{"schema": "swatch.response/1", "source": "x", "linear": [[1, 1, 1]]}"#).expect("write");
    expect_error(Response::load(&bad), "bad.json", "256 entries");
    let neg = dir.join("neg.toml");
    let mut text = response.to_toml();
    text = text.replacen("schema = \"swatch.response/1\"", "schema = \"swatch.response/2\"", 1);
    std::fs::write(&neg, text).expect("write");
    expect_error(Response::load(&neg), "neg.toml", "schema");
    expect_error(response.save(&dir.join("response.txt")), "response.txt", ".json or .toml");
}


#[test]
fn swatch_merge_writes_an_exr_and_names_a_bad_bracket() {
    let dir = scratch("hdr-cli");
    let brackets = dir.join("exemplar");
    std::fs::create_dir_all(&brackets).expect("mkdir");
    let files = write_brackets(&brackets, &default_shots(), &[], 16);
    let (out, saved) = (dir.join("exemplar.exr"), dir.join("response.toml"));
    let run = |args: &[&Path]| std::process::Command::new(env!("CARGO_BIN_EXE_swatch")).args(args).output().expect("run swatch");
    let o = run(&[Path::new("merge"), &brackets, Path::new("--out"), &out, Path::new("--save-response"), &saved]);
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{stderr}");
    assert!(stdout.contains("merged 5 brackets 256x192") && stdout.contains("pixels clipped"), "{stdout}");
    assert!(stderr.contains("saturated in every bracket"), "the clipped spot is reported: {stderr}");
    let hdr = swatch::io::read_radiance(&out).expect("read merged EXR");
    assert_eq!((hdr.width, hdr.height), (W, H));
    assert!(hdr.pixels.iter().flatten().all(|v| v.is_finite() && *v > 0.0));
    // The saved response is reused for the next capture from this camera.
    let o = run(&[Path::new("merge"), &brackets, Path::new("--out"), &out, Path::new("--response"), &saved, Path::new("--mode"), Path::new("debevec")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&files[2]).expect("read");
    std::fs::write(&files[2], &bytes[..bytes.len() - 100]).expect("truncate");
    let o = run(&[Path::new("merge"), &brackets, Path::new("--out"), &out]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(stderr.contains("IMG_0003.jpg") && stderr.contains("truncated JPEG"), "{stderr}");
}

#[test]
fn brackets_of_one_exposure_are_an_error_naming_the_files() {
    // Same EXIF on three different frames.
    let dir = scratch("hdr-same-exposure");
    let shot = default_shots()[1];
    for (i, rel) in [0.25, 1.0, 4.0].iter().enumerate() {
        let codes = render_codes(shot.relative() * rel, (0.0, 0.0), 60 + i as u64);
        write_jpeg(&dir.join(format!("IMG_{:04}.jpg", i + 1)), W, H, &codes, Some(exif_for(&shot)));
    }
    let err = read_brackets(&dir, &no_overrides()).expect_err("same exposure").to_string();
    assert!(err.contains("these brackets all have the same exposure"), "{err}");
    assert!(["IMG_0001.jpg", "IMG_0002.jpg", "IMG_0003.jpg"].iter().all(|f| err.contains(f)), "{err}");

    // One photo copied under three different EXIF times.
    let dir = scratch("hdr-same-pixels");
    let codes = render_codes(shot.relative(), (0.0, 0.0), 70);
    for (i, s) in default_shots().iter().take(3).enumerate() {
        write_jpeg(&dir.join(format!("IMG_{:04}.jpg", i + 1)), W, H, &codes, Some(exif_for(s)));
    }
    let err = read_brackets(&dir, &no_overrides()).expect_err("same pixels").to_string();
    assert!(err.contains("identical pixels") && err.contains("IMG_0001.jpg") && err.contains("IMG_0003.jpg"), "{err}");
}

#[test]
fn exposure_ratios_that_disagree_with_brightness_are_a_warning() {
    // Shot two stops apart, as the EXIF says: no warning.
    let shots = [Shot { t: (1, 500), n: 8.0, iso: 100 }, Shot { t: (4, 500), n: 8.0, iso: 100 }];
    let dir = scratch("hdr-ratio-right");
    write_brackets(&dir, &shots, &[], 80);
    let set = read_brackets(&dir, &no_overrides()).expect("read");
    assert!(set.warnings().iter().all(|w| !w.contains("as bright as")), "{:?}", set.warnings());

    // Shot two stops apart, the EXIF of the second claiming six: 16x off.
    let dir = scratch("hdr-ratio-wrong");
    for (i, (s, claimed)) in shots.iter().zip([shots[0], Shot { t: (64, 500), n: 8.0, iso: 100 }]).enumerate() {
        let codes = render_codes(s.relative(), (0.0, 0.0), 90 + i as u64);
        write_jpeg(&dir.join(format!("IMG_{:04}.jpg", i + 1)), W, H, &codes, Some(exif_for(&claimed)));
    }
    let set = read_brackets(&dir, &no_overrides()).expect("still mergeable");
    let warning = set.warnings().iter().find(|w| w.contains("as bright as")).unwrap_or_else(|| panic!("no ratio warning: {:?}", set.warnings()));
    assert!(warning.contains("IMG_0001.jpg") && warning.contains("IMG_0002.jpg") && warning.contains("64.00x"), "{warning}");
}

#[test]
fn absurd_exposure_overrides_are_an_error_naming_the_key() {
    let dir = scratch("hdr-absurd");
    let mut overrides = BTreeMap::new();
    for (i, s) in default_shots().iter().take(2).enumerate() {
        let name = format!("shot{i}.png");
        let codes = render_codes(s.relative(), (0.0, 0.0), 100 + i as u64);
        image::RgbImage::from_raw(W as u32, H as u32, codes).expect("buffer").save(dir.join(&name)).expect("write PNG");
        overrides.insert(name, if i == 0 { 1e308 } else { s.relative() });
    }
    expect_error(read_brackets(&dir, &overrides), "shot0.png", "[exposures] \"shot0.png\" = 1e308");

    // The same value in capture.toml is refused when the file is loaded.
    let toml = dir.join("capture.toml");
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture/capture.toml")).expect("sample capture.toml");
    std::fs::write(&toml, format!("{text}\n[exposures]\n\"shot0.png\" = 1e308\n")).expect("write capture.toml");
    let err = swatch::capture::CaptureSpec::load(&toml).expect_err("absurd exposure").to_string();
    assert!(err.contains("[exposures] \"shot0.png\" = 1e308") && err.contains("capture.toml"), "{err}");
}

// A grey ramp over three decades shot through the camera's S-shaped curve with a colour cast
// [1.3, 1, 0.7], three brackets two stops apart (the brackets_dev set-up). The per-capture
// response is one curve for the three channels (code 128 maps to 1 in each), so the merged
// colour ratios R/G and B/G are the cast's (the closed-form reference), within 1.5 % in every
// column exposed within codes 40..235 in some bracket (column medians of a 40 000 e- sensor:
// noise averaged down to a few tenths of a percent). Fitted
// one shape per channel, each curve bends its own way in the shoulder (printed, not asserted).
#[test]
fn the_response_has_one_shape_for_all_channels_so_a_grey_keeps_the_cast() {
    use swatch::hdr::response::CalibrateSolver;
    let cast = [1.3, 1.0, 0.7];
    let cam = Camera { cast, full_well: 40_000.0, ..camera() };
    let (w, h) = (384usize, 128usize);
    let grey = |x: usize| 10f64.powf(-3.0 + 3.0 * (x as f64 + 0.5) / w as f64) / K;
    let times = [0.25, 1.0, 4.0];
    let brackets: Vec<Bracket> = times
        .iter()
        .enumerate()
        .map(|(k, &t)| {
            let mut rng = SplitMix64(90 + k as u64);
            let codes = (0..w * h).flat_map(|i| (0..3).map(move |c| (i, c))).map(|(i, c)| cam.code(grey(i % w), c, t, &mut rng)).collect();
            Bracket { path: PathBuf::from(format!("ramp_{k}.png")), width: w, height: h, codes: Codes::Eight(codes), exposure: Exposure::seconds(t), offset: (0, 0) }
        })
        .collect();
    let set = BracketSet::new(brackets).expect("set");
    // Worst column-median ratio R/G or B/G against the cast's, relative.
    let worst_off_cast = |settings: &CalibrateSettings| -> f32 {
        let response = calibrate_response_with(&set, settings).expect("response");
        let merged = merge(&set, Some(&response), &MergeSettings::default()).expect("merge");
        let mut worst = 0.0f32;
        for x in 0..w {
            let lit = set.brackets().iter().any(|b| b.codes_u8().is_some_and(|c| (0..3).all(|j| (40..=235).contains(&c[x * 3 + j]))));
            if !lit {
                continue;
            }
            for (c, want) in [(0, cast[0] / cast[1]), (2, cast[2] / cast[1])] {
                let mut col: Vec<f32> = (0..h).map(|y| merged.image.get(x, y)).map(|p| p[c] / p[1]).collect();
                let m = swatch::image::median_in_place(&mut col).expect("column");
                worst = worst.max((m / want as f32 - 1.0).abs());
            }
        }
        worst
    };
    let joint = worst_off_cast(&CalibrateSettings::default());
    let per_channel = CalibrateSettings { solver: CalibrateSolver::Polynomial { degree: 4, joint: false }, ..Default::default() };
    let separate = worst_off_cast(&per_channel);
    println!("merged grey ramp, worst colour ratio off the cast: one curve {:.2} %, a shape per channel {:.2} %", joint * 100.0, separate * 100.0);
    let response = calibrate_response(&set).expect("response");
    assert!(response.values().iter().all(|v| v[0] == v[1] && v[1] == v[2]), "the default response must be one curve for the three channels");
    assert!(joint < 0.015, "the merged grey ramp is {:.2} % off the cast", joint * 100.0);
}
