//! The chart stage: both detectors on synthetic charts (turned, tilted, small, busy
//! background, Passport page), on the real photographs of ../shared/data/charts, the colour
//! order score's invariance, clipped patches, the neutral-residual warning and the candidates
//! kept when refused.

use std::path::Path;

use swatch::capture::ChartSpec;
use swatch::chart::fit::{colour_order, fit_homography, Homography};
use swatch::chart::{find_chart, read_chart, ChartOutcome, ChartSettings, CornerSource, PatchReading, Reference};
use swatch::image::{Mask, RgbImage};
use swatch::synth::chart::{chart_photo, ChartShot};

fn detect(photo: &RgbImage, clipped: Option<&Mask>) -> ChartOutcome {
    find_chart(photo, clipped, &ChartSpec { detect: true, corners: None }, &ChartSettings::default(), Path::new("synthetic")).expect("chart stage")
}

fn corner_error(a: [[f32; 2]; 4], b: [[f32; 2]; 4]) -> f32 {
    a.iter().zip(&b).map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()).fold(0.0, f32::max)
}

/// Largest per-channel ratio of `gains` to those undoing `light` (green 1), minus 1.
fn cast_left(gains: [f32; 3], light: [f32; 3]) -> f32 {
    (0..3).map(|c| (gains[c] * light[c] / light[1] - 1.0).abs()).fold(0.0, f32::max)
}

// Each shot of the list: found, corners within 1.5 px of the drawn ones, the warm
// light's cast undone within 1 %.
#[test]
fn synthetic_charts_are_found_turned_tilted_small_busy_and_as_a_passport_page() {
    let light = [1.3, 1.0, 0.6];
    let shots = [
        ("upright", ChartShot { light, ..Default::default() }),
        ("turned 30 degrees", ChartShot { light, rotation_deg: 30.0, ..Default::default() }),
        ("turned 150 degrees", ChartShot { light, rotation_deg: 150.0, ..Default::default() }),
        ("tilted 45 degrees", ChartShot { light, tilt_deg: 45.0, pitch_px: 50.0, ..Default::default() }),
        ("tilted 40 and turned 20", ChartShot { light, tilt_deg: 40.0, rotation_deg: 20.0, pitch_px: 50.0, ..Default::default() }),
        ("20 px patches", ChartShot { light, pitch_px: 22.0, ..Default::default() }),
        ("busy background", ChartShot { light, busy: Some(7), rotation_deg: 10.0, ..Default::default() }),
        ("passport page", ChartShot { light, passport: true, rotation_deg: -15.0, ..Default::default() }),
    ];
    let mut failures = Vec::new();
    for (name, shot) in &shots {
        let (photo, truth) = chart_photo(shot).expect("draw");
        let out = detect(&photo, None);
        match &out.reading {
            Some(r) => {
                let (e, c) = (corner_error(r.corners, truth), cast_left(r.gains, light));
                println!("{name}: corners {e:.2} px off, cast left {:.2} %, {} candidates", c * 100.0, out.candidates.len());
                if e > 1.5 || c > 0.01 {
                    failures.push(format!("{name}: corners {e:.2} px, cast {:.2} %", c * 100.0));
                }
            }
            None => failures.push(format!("{name}: not found ({:?})", out.warnings)),
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}

// The four real photos (as shot and colour-corrected): found, corners within 2 px of the
// measured ones, the gains within 2 % of those that neutralise the grey row at the measured
// corners (the targets).
#[test]
fn real_photographs_are_found_within_two_pixels() {
    let shared = crate::need_shared!();
    let reference = Reference::classic().expect("reference");
    for name in ["classic_chair_window", "classic_chair_window_corrected", "wall_orange_tilted", "wall_grey_tilted_corrected"] {
        let dir = shared.join("data/charts").join(name);
        let img = image::open(dir.join("photo.png")).expect("photo").into_rgb8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let photo = RgbImage::from_pixels(w, h, img.pixels().map(|p| p.0.map(|v| swatch::io::srgb_decode(f32::from(v) / 255.0))).collect());
        let mut clipped = Mask::filled(w, h, false);
        img.pixels().enumerate().for_each(|(i, p)| clipped.inside[i] = p.0.contains(&255));
        let t: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).expect("truth")).expect("json");
        let truth: [[f32; 2]; 4] = std::array::from_fn(|k| std::array::from_fn(|c| t["corners"][k][c].as_f64().expect("corner") as f32));
        let out = detect(&photo, Some(&clipped));
        let r = out.reading.unwrap_or_else(|| panic!("{name}: not found: {:?}", out.warnings));
        let e = corner_error(r.corners, truth);
        let patches = swatch::chart::read_patches(&photo, Some(&clipped), truth, &reference, 0.3).expect("patches");
        let ideal: [f32; 3] = std::array::from_fn(|c| {
            let num: f32 = (18..23).map(|i| reference.patches[i].linear()[c] * patches[i].median[c]).sum();
            let den: f32 = (18..23).map(|i| patches[i].median[c].powi(2)).sum();
            num / den
        });
        let cast = (0..3).map(|c| (r.gains[c] / (ideal[c] / ideal[1]) - 1.0).abs()).fold(0.0, f32::max);
        println!("{name}: corners {e:.2} px off, grey cast {:.2} %", cast * 100.0);
        assert!(e < 2.0 && cast < 0.02, "{name}: corners {e:.2} px, cast {:.2} %", cast * 100.0);
    }
}

// Closed form: the colour-order residual is 0 for the reference seen through any 3x3 colour
// matrix (an illuminant and a camera), and large when the patches are in the wrong order.
#[test]
fn the_colour_order_score_ignores_the_illuminant_but_not_the_order() {
    let reference = Reference::classic().expect("reference");
    let m = [[0.9f32, 0.2, 0.05], [0.1, 1.1, 0.1], [0.0, 0.15, 0.5]];
    let reading = |order: &dyn Fn(usize) -> usize| -> Vec<PatchReading> {
        (0..24)
            .map(|i| {
                let r = reference.patches[order(i)].linear();
                PatchReading { median: std::array::from_fn(|c| 3.0 * (m[c][0] * r[0] + m[c][1] * r[1] + m[c][2] * r[2])), samples: 100, clipped: 0 }
            })
            .collect()
    };
    let all = |_: &PatchReading| true;
    let right = colour_order(&reading(&|i| i), &reference, all).expect("score");
    let turned = colour_order(&reading(&|i| 23 - i), &reference, all).expect("score");
    println!("right order {right:?}, turned 180 degrees {turned:?}");
    assert!(right.residual < 1e-4 && right.neutrals_in_order, "{right:?}");
    assert!(turned.residual > 0.3 && !turned.neutrals_in_order, "{turned:?}");
}

// Closed form: twelve points mapped by a known homography give it back.
#[test]
fn the_homography_fit_recovers_a_known_map() {
    let h = Homography([[40.0, 6.0, 100.0], [-3.0, 38.0, 80.0], [0.002, -0.004, 1.0]]);
    let from: Vec<[f64; 2]> = (0..12).map(|k| [f64::from(k % 6), f64::from(k / 6) * 3.0]).collect();
    let to: Vec<[f64; 2]> = from.iter().map(|p| h.apply(*p)).collect();
    let fit = fit_homography(&from, &to).expect("fit");
    for p in [[2.5, 1.5], [-0.5, 3.5], [5.5, -0.5]] {
        let (a, b) = (fit.apply(p), h.apply(p));
        assert!((a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6, "{p:?}: {a:?} vs {b:?}");
    }
    assert!(fit_homography(&from[..3], &to[..3]).is_none(), "three points do not fix a homography");
}

/// The chart found, white 9.5 left out of the gains with a warning naming it, and the gains
/// undoing `light` within 1 % from the other five neutrals.
fn assert_white_left_out(out: &ChartOutcome, light: [f32; 3]) {
    let r = out.reading.as_ref().expect("found");
    println!("gains {:?}, neutrals used {}, warnings {:?}", r.gains, r.neutrals_used, out.warnings);
    assert_eq!(r.neutrals_used, 5, "the clipped white must be left out");
    assert!(cast_left(r.gains, light) < 0.01, "gains {:?}", r.gains);
    assert!(out.warnings.iter().any(|w| w.contains("white 9.5") && w.contains("left out")), "{:?}", out.warnings);
}

// A merged exemplar whose white patch sits at the file's maximum (clipped): the white patch is
// left out of the gains, which still undo the light; a plain 8-bit reading would have set them
// from the clipped (too neutral) white.
#[test]
fn a_clipped_white_patch_does_not_set_the_gains() {
    let light = [1.4f32, 1.0, 0.7];
    let (mut photo, _) = chart_photo(&ChartShot { light, noise: 0.0, ..Default::default() }).expect("draw");
    // Exposed so white 9.5's red channel (0.896 * 1.4 * k) passes 1, then clipped there.
    let k = 1.0 / (0.75 * 1.4);
    photo.pixels.iter_mut().for_each(|p| p.iter_mut().for_each(|c| *c = (*c * k).min(1.0)));
    let out = detect(&photo, None);
    assert_white_left_out(&out, light);
}

// A neutral row that no single set of gains makes grey (neutral 5 tinted): the gains are used,
// with a warning giving the residual and the limit.
#[test]
fn a_neutral_residual_above_the_limit_is_a_warning() {
    let (photo, truth) = chart_photo(&ChartShot { noise: 0.0, ..Default::default() }).expect("draw");
    let reference = Reference::classic().expect("reference");
    let settings = ChartSettings::default();
    let clean = read_chart(&photo, None, truth, CornerSource::Given, &reference, &settings, Path::new("clean")).expect("read");
    assert!(clean.warnings.iter().all(|w| !w.contains("off grey")), "{:?}", clean.warnings);
    // Tint neutral 5 (patch 21) by 12 % in blue inside its square.
    let inv = swatch::cv::perspective_transform(truth, reference.patch_area_corners()).expect("inverse");
    let mut tinted = photo.clone();
    let (x0, y0, s) = reference.patch_square(21);
    for y in 0..photo.height {
        for x in 0..photo.width {
            let [u, v] = swatch::cv::project(&inv, x as f64 + 0.5, y as f64 + 0.5).map(|c| c as f32);
            if (x0..x0 + s).contains(&u) && (y0..y0 + s).contains(&v) {
                tinted.get_mut(x, y)[2] *= 1.12;
            }
        }
    }
    let out = read_chart(&tinted, None, truth, CornerSource::Given, &reference, &settings, Path::new("tinted")).expect("read");
    let r = out.reading.as_ref().expect("still read");
    println!("neutral residual {:.3}, warnings {:?}", r.neutral_residual, out.warnings);
    assert!(r.neutral_residual > settings.warn_neutral_residual);
    assert!(out.warnings.iter().any(|w| w.contains("off grey") && w.contains("limit 5.0 %")), "{:?}", out.warnings);
}

// Patches in the wrong places (the chart's rows shuffled): a detector still proposes the grid,
// the candidate is refused, and it keeps its corners, score and reason.
#[test]
fn a_refused_candidate_keeps_its_corners_and_reason() {
    let (photo, truth) = chart_photo(&ChartShot::default()).expect("draw");
    let reference = Reference::classic().expect("reference");
    let inv = swatch::cv::perspective_transform(truth, reference.patch_area_corners()).expect("inverse");
    // Swap patch rows 0 and 3 (neutrals on top, dark skin row at the bottom), pixel by pixel.
    let h = swatch::cv::perspective_transform(reference.patch_area_corners(), truth).expect("h");
    let mut shuffled = photo.clone();
    let pitch = reference.pitch_units;
    for y in 0..photo.height {
        for x in 0..photo.width {
            let [u, v] = swatch::cv::project(&inv, x as f64 + 0.5, y as f64 + 0.5).map(|c| c as f32);
            let row = ((v - reference.margin_units) / pitch).floor();
            if (0.0..4.0).contains(&row) && (reference.margin_units..reference.box_units[0] - reference.margin_units).contains(&u) && (row == 0.0 || row == 3.0) {
                let dv = if row == 0.0 { 3.0 * pitch } else { -3.0 * pitch };
                let [sx, sy] = swatch::cv::project(&h, f64::from(u), f64::from(v + dv));
                if sx >= 0.0 && sy >= 0.0 && (sx as usize) < photo.width && (sy as usize) < photo.height {
                    *shuffled.get_mut(x, y) = photo.get(sx as usize, sy as usize);
                }
            }
        }
    }
    let out = detect(&shuffled, None);
    println!("{:#?}", out.candidates.iter().map(|c| (&c.detector, &c.reason)).collect::<Vec<_>>());
    assert!(out.reading.is_none(), "a shuffled chart must not be accepted");
    assert!(!out.candidates.is_empty(), "the grid is still proposed");
    for c in &out.candidates {
        assert!(!c.accepted && c.reason.starts_with("refused") && c.corners.iter().flatten().all(|v| v.is_finite()), "{c:?}");
    }
    assert!(out.warnings[0].contains("none accepted"), "{:?}", out.warnings);
}

// The path-traced bracketed captures of ../shared/data/brackets_dev (JPEG brackets through an
// S-shaped camera curve, a colour cast): merged as `swatch process` merges them (aligned, the
// per-capture response), the chart's gains are within 2 % of those that neutralise the grey
// row (white 9.5 to neutral 3.5) of the *linear* truth read at the same corners. With one
// response shape per channel they were 2.6-3.8 % off (benches/chart.rs prints both).
#[test]
fn bracketed_captures_are_white_balanced_within_two_percent_of_the_linear_truth() {
    let shared = crate::need_shared!();
    let reference = Reference::classic().expect("reference");
    for name in ["brk_ellipsoid_sky", "brk_torus_esplanade", "brk_roundbox_workshop"] {
        let dir = shared.join("data/brackets_dev").join(name);
        let mut set = swatch::hdr::read_brackets(&dir.join("exemplar"), &Default::default()).expect("brackets");
        swatch::hdr::align::align(&mut set, &Default::default()).expect("align");
        let response = swatch::hdr::calibrate_response(&set).expect("response");
        let merged = swatch::hdr::merge(&set, Some(&response), &Default::default()).expect("merge");
        let out = detect(&merged.image, Some(&merged.clipped));
        let r = out.reading.unwrap_or_else(|| panic!("{name}: chart not found: {:?}", out.warnings));
        let sensor = swatch::io::read_radiance(&dir.join("truth/exemplar_sensor_per_second.exr")).expect("linear truth");
        let truth = swatch::chart::read_patches(&sensor, None, r.corners, &reference, 0.3).expect("patches");
        let ideal: [f32; 3] = std::array::from_fn(|c| {
            let num: f32 = (18..23).map(|i| reference.patches[i].linear()[c] * truth[i].median[c]).sum();
            let den: f32 = (18..23).map(|i| truth[i].median[c].powi(2)).sum();
            num / den
        });
        let cast = (0..3).map(|c| (r.gains[c] / (ideal[c] / ideal[1]) - 1.0).abs()).fold(0.0, f32::max);
        println!("{name}: gains {:.4?}, linear truth's {:.4?}: {:.2} % off", r.gains, ideal.map(|v| v / ideal[1]), cast * 100.0);
        assert!(cast < 0.02, "{name}: gains {:?} are {:.2} % off the linear truth's", r.gains, cast * 100.0);
    }
}

// Pixels clipped in every bracket (the merge's mask, not the file's maximum): the white patch
// marked so is left out of the gains, which still undo the light, and a warning names it.
#[test]
fn a_white_patch_clipped_in_every_bracket_is_left_out_of_the_gains() {
    let light = [1.4f32, 1.0, 0.7];
    let (photo, truth) = chart_photo(&ChartShot { light, noise: 0.0, ..Default::default() }).expect("draw");
    let reference = Reference::classic().expect("reference");
    // Mark white 9.5 (patch 18) clipped and spoil its values the way a clipped pixel's lower
    // bound would (too dark and too neutral): only the mask can tell.
    let inv = swatch::cv::perspective_transform(truth, reference.patch_area_corners()).expect("inverse");
    let (x0, y0, s) = reference.patch_square(18);
    let mut spoilt = photo.clone();
    let mut clipped = Mask::filled(photo.width, photo.height, false);
    for y in 0..photo.height {
        for x in 0..photo.width {
            let [u, v] = swatch::cv::project(&inv, x as f64 + 0.5, y as f64 + 0.5).map(|c| c as f32);
            if (x0 - 0.2..x0 + s + 0.2).contains(&u) && (y0 - 0.2..y0 + s + 0.2).contains(&v) {
                clipped.inside[y * photo.width + x] = true;
                *spoilt.get_mut(x, y) = [0.5; 3];
            }
        }
    }
    let out = detect(&spoilt, Some(&clipped));
    assert_white_left_out(&out, light);
}

// `[chart] corners` are the 24-patch area's corners; the old reading (the card box, 0.25 chart
// units further out on every side) cannot be told apart from a slightly generous patch area,
// so it is not: such corners are read as the patch area. The patches are still read inside
// their squares (the 30 % inset covers the 3 % difference), so an old capture.toml gets the
// same gains, within 0.5 %.
#[test]
fn corners_given_as_the_old_card_box_still_read_the_patches() {
    let light = [1.3f32, 1.0, 0.6];
    let (photo, truth) = chart_photo(&ChartShot { light, rotation_deg: 20.0, ..Default::default() }).expect("draw");
    let reference = Reference::classic().expect("reference");
    let settings = ChartSettings::default();
    let to_image = swatch::cv::perspective_transform(reference.patch_area_corners(), truth).expect("h");
    let card_box = reference.box_corners().map(|[u, v]| swatch::cv::project(&to_image, f64::from(u), f64::from(v)).map(|c| c as f32));
    let patch_area = read_chart(&photo, None, truth, CornerSource::Given, &reference, &settings, Path::new("patch area")).expect("read");
    let old = read_chart(&photo, None, card_box, CornerSource::Given, &reference, &settings, Path::new("card box")).expect("read");
    let (a, b) = (patch_area.reading.expect("patch area read"), old.reading.expect("card box read"));
    println!("gains at the patch area {:?}, at the card box {:?}", a.gains, b.gains);
    assert_eq!(b.corners, card_box, "the given corners are kept as given");
    for c in 0..3 {
        assert!((a.gains[c] / b.gains[c] - 1.0).abs() < 0.005, "gains {:?} vs {:?}", a.gains, b.gains);
    }
    assert!(cast_left(b.gains, light) < 0.01, "gains {:?}", b.gains);
}
