//! The chart stage on real photographs and path-traced captures: for each of the four photos
//! of `../shared/data/charts` (8-bit sRGB, decoded to linear) and the three captures of
//! `../shared/data/brackets_dev` (exemplar brackets merged as `swatch process` does), whether
//! the chart was found, the corner error against the measured corners (px, largest of the four
//! and mean) and the grey cast left after the gains: the largest per-channel ratio (green = 1)
//! between the chart's gains and the gains that neutralise the grey row (white 9.5 to neutral
//! 3.5) read at the measured corners, in %. For brackets_dev also the cast against the grey
//! row of the linear truth (`truth/exemplar_sensor_per_second.exr`, the sensor before the
//! camera's curve), with the default response (one curve shape for the three channels) and
//! with one shape per channel (swatch before), and the merged grey row over the truth's,
//! patch by patch (`/ green`).
//!
//! `cargo bench --bench chart`. Skips (with a message) when ../shared is absent.

use std::path::{Path, PathBuf};

use swatch::capture::ChartSpec;
use swatch::chart::{self, ChartSettings, Reference};
use swatch::hdr::response::{CalibrateSettings, CalibrateSolver};
use swatch::image::{Mask, RgbImage};

fn shared() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    p.is_dir().then_some(p)
}

/// The 8-bit sRGB photo decoded to linear, and its pixels at 255 in any channel.
fn read_photo(path: &Path) -> (RgbImage, Mask) {
    let img = image::open(path).expect("photo").into_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let pixels = img.pixels().map(|p| p.0.map(|v| swatch::io::srgb_decode(f32::from(v) / 255.0))).collect();
    let mut clipped = Mask::filled(w, h, false);
    for (i, p) in img.pixels().enumerate() {
        clipped.inside[i] = p.0.contains(&255);
    }
    (RgbImage::from_pixels(w, h, pixels), clipped)
}

fn corners_of(v: &serde_json::Value) -> [[f32; 2]; 4] {
    std::array::from_fn(|k| std::array::from_fn(|c| v[k][c].as_f64().expect("corner") as f32))
}

/// Gains (green 1) neutralising white 9.5 .. neutral 3.5 as read at `corners`.
fn grey_row_gains(photo: &RgbImage, clipped: Option<&Mask>, corners: [[f32; 2]; 4]) -> [f32; 3] {
    let reference = Reference::classic().expect("reference");
    let patches = chart::read_patches(photo, clipped, corners, &reference, 0.3).expect("patches");
    let g: [f64; 3] = std::array::from_fn(|c| {
        let (mut num, mut den) = (0.0f64, 0.0f64);
        for (p, r) in patches[18..23].iter().zip(&reference.patches[18..23]) {
            let (m, r) = (f64::from(p.median[c]), f64::from(r.linear()[c]));
            num += r * m;
            den += m * m;
        }
        num / den
    });
    [(g[0] / g[1]) as f32, 1.0, (g[2] / g[1]) as f32]
}

fn cast_percent(gains: [f32; 3], ideal: [f32; 3]) -> f32 {
    (0..3).map(|c| (gains[c] / ideal[c] - 1.0).abs()).fold(0.0, f32::max) * 100.0
}

fn corner_error(got: [[f32; 2]; 4], want: [[f32; 2]; 4]) -> (f32, f32) {
    let d: Vec<f32> = got.iter().zip(&want).map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()).collect();
    (d.iter().cloned().fold(0.0, f32::max), d.iter().sum::<f32>() / 4.0)
}

/// Outer corners of the 24-patch area of the noiseless render `truth/exemplar_radiance.exr`:
/// the chart faces the orthographic camera, so the patch area is a rectangle; its edges are
/// where the luminance crosses halfway between the frame (reflectance 0.02) and the edge
/// patch, interpolated between pixel centres, the median over the scan lines crossing it.
fn brackets_truth_corners(dir: &Path) -> [[f32; 2]; 4] {
    let t: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).expect("truth")).expect("json");
    let p = &t["chart"]["image_placement"];
    let (cx, cy) = (p["center_colrow"][0].as_f64().unwrap() as f32, p["center_colrow"][1].as_f64().unwrap() as f32);
    let (w, h) = (p["width_px"].as_f64().unwrap() as f32, p["height_px"].as_f64().unwrap() as f32);
    let img = swatch::io::read_radiance(&dir.join("truth/exemplar_radiance.exr")).expect("truth exr");
    let (x0, x1) = ((cx - w / 2.0 + 2.0) as usize, (cx + w / 2.0 - 2.0) as usize);
    let (y0, y1) = ((cy - h / 2.0 + 2.0) as usize, (cy + h / 2.0 - 2.0) as usize);
    let lum = |x: usize, y: usize| swatch::image::luminance(img.get(x, y));
    let mut frame: Vec<f32> = (x0..x1).map(|x| lum(x, y0)).collect();
    let frame = swatch::image::median_in_place(&mut frame).unwrap();
    let (mut bx0, mut bx1, mut by0, mut by1) = (usize::MAX, 0, usize::MAX, 0);
    for y in y0..y1 {
        for x in x0..x1 {
            if lum(x, y) > 1.3 * frame {
                (bx0, bx1, by0, by1) = (bx0.min(x), bx1.max(x + 1), by0.min(y), by1.max(y + 1));
            }
        }
    }
    // Half-rise crossing along a scan line of values `v` at pixel centres `pos + 0.5`.
    let crossing = |v: &[(f32, f32)]| -> Option<f32> {
        let (inside, outside) = (v.last()?.1, frame);
        let half = (inside + outside) / 2.0;
        if inside < 1.5 * outside {
            return None;
        }
        v.windows(2).find(|w| w[0].1 < half && w[1].1 >= half).map(|w| w[0].0 + 0.5 + (half - w[0].1) / (w[1].1 - w[0].1) * (w[1].0 - w[0].0))
    };
    let median = |mut v: Vec<f32>| swatch::image::median_in_place(&mut v).unwrap();
    let rows = (by0 + 3)..(by1 - 3);
    let cols = (bx0 + 3)..(bx1 - 3);
    let left = median(rows.clone().filter_map(|y| crossing(&(bx0 - 3..bx0 + 4).map(|x| (x as f32, lum(x, y))).collect::<Vec<_>>())).collect());
    let right = median(rows.filter_map(|y| crossing(&(bx1 - 4..bx1 + 3).rev().map(|x| (x as f32, lum(x, y))).collect::<Vec<_>>()).map(|c| c + 1.0)).collect());
    let top = median(cols.clone().filter_map(|x| crossing(&(by0 - 3..by0 + 4).map(|y| (y as f32, lum(x, y))).collect::<Vec<_>>())).collect());
    let bottom = median(cols.filter_map(|x| crossing(&(by1 - 4..by1 + 3).rev().map(|y| (y as f32, lum(x, y))).collect::<Vec<_>>()).map(|c| c + 1.0)).collect());
    [[left, top], [right, top], [right, bottom], [left, bottom]]
}

fn merge_exemplar(dir: &Path, response: &CalibrateSettings) -> (RgbImage, Mask) {
    let set = swatch::hdr::read_brackets(&dir.join("exemplar"), &Default::default()).expect("brackets");
    let response = swatch::hdr::response::calibrate_response_with(&set, response).expect("response");
    let m = swatch::hdr::merge(&set, Some(&response), &Default::default()).expect("merge");
    (m.image, m.clipped)
}

struct Row {
    name: String,
    found: bool,
    err: Option<(f32, f32)>,
    cast: Option<f32>,
    extra: String,
}

fn run(name: &str, photo: &RgbImage, clipped: &Mask, truth: [[f32; 2]; 4]) -> Row {
    let spec = ChartSpec { detect: true, corners: None };
    let t = std::time::Instant::now();
    let out = chart::find_chart(photo, Some(clipped), &spec, &ChartSettings::default(), Path::new(name)).expect("chart stage");
    println!("  {name}: chart stage {:.0} ms, {} candidates", t.elapsed().as_secs_f64() * 1e3, out.candidates.len());
    let ideal = grey_row_gains(photo, Some(clipped), truth);
    let by = |d: &str| out.candidates.iter().filter(|c| c.detector.starts_with(d)).map(|c| if c.accepted { 2 } else { 1 }).max().unwrap_or(0);
    let word = |k: i32| ["none", "refused", "accepted"][k as usize];
    println!("  {name}: mcc {}, segments {}", word(by("opencv mcc")), word(by("segments")));
    let row = match &out.reading {
        Some(r) => Row {
            name: name.into(),
            found: true,
            err: Some(corner_error(r.corners, truth)),
            cast: Some(cast_percent(r.gains, ideal)),
            extra: format!("gains {:.3?} ideal {:.3?}", r.gains, ideal),
        },
        None => Row { name: name.into(), found: false, err: None, cast: None, extra: out.warnings.join(" | ") },
    };
    for (i, c) in out.candidates.iter().enumerate() {
        let d: Vec<[f32; 2]> = c.corners.iter().zip(&truth).map(|(a, b)| [a[0] - b[0], a[1] - b[1]]).collect();
        println!("  {name} candidate {i}: {} | corner err {:.2?} {d:.1?} | {}", c.detector, corner_error(c.corners, truth), c.reason);
    }
    row
}

fn main() {
    let Some(data) = shared() else {
        eprintln!("skipped: ../shared/data is not beside the checkout");
        return;
    };
    let mut rows = Vec::new();
    for name in ["classic_chair_window", "classic_chair_window_corrected", "wall_orange_tilted", "wall_grey_tilted_corrected"] {
        let dir = data.join("charts").join(name);
        let (photo, clipped) = read_photo(&dir.join("photo.png"));
        let t: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).expect("truth")).expect("json");
        rows.push(run(&format!("charts/{name}"), &photo, &clipped, corners_of(&t["corners"])));
    }
    let reference = Reference::classic().expect("reference");
    for name in ["brk_ellipsoid_sky", "brk_torus_esplanade", "brk_roundbox_workshop"] {
        let dir = data.join("brackets_dev").join(name);
        let (photo, clipped) = merge_exemplar(&dir, &CalibrateSettings::default());
        let truth = brackets_truth_corners(&dir);
        let mut row = run(&format!("brackets_dev/{name}"), &photo, &clipped, truth);
        // The gains that neutralise the grey row of the linear truth (sensor values before
        // the camera's response: no merge error), against the default response's gains and
        // those of one response shape per channel.
        let sensor = swatch::io::read_radiance(&dir.join("truth/exemplar_sensor_per_second.exr")).expect("sensor truth");
        let linear_ideal = grey_row_gains(&sensor, None, truth);
        let per_channel = CalibrateSettings { solver: CalibrateSolver::Polynomial { degree: 4, joint: false }, ..Default::default() };
        let spec = ChartSpec { detect: true, corners: None };
        let mut casts = Vec::new();
        for (label, settings) in [("one curve shape", CalibrateSettings::default()), ("a shape per channel", per_channel)] {
            let (photo, clipped) = merge_exemplar(&dir, &settings);
            let out = chart::find_chart(&photo, Some(&clipped), &spec, &ChartSettings::default(), Path::new(name)).expect("chart stage");
            let cast = out.reading.as_ref().map(|r| cast_percent(r.gains, linear_ideal));
            if let Some(r) = &out.reading {
                let truth_patches = chart::read_patches(&sensor, None, r.corners, &reference, 0.3).expect("patches");
                let ratios: Vec<String> = (chart::FIRST_NEUTRAL..24)
                    .map(|i| {
                        let q: [f32; 3] = std::array::from_fn(|c| r.patches[i].median[c] / truth_patches[i].median[c]);
                        format!("{} [{:.3}, 1, {:.3}]", reference.patches[i].name, q[0] / q[1], q[2] / q[1])
                    })
                    .collect();
                println!("  brackets_dev/{name}, {label}: gains {:.3?}, linear truth's {linear_ideal:.3?}: cast {:.2} %; merged / truth per grey patch (/ green): {}", r.gains, cast.unwrap_or(f32::NAN), ratios.join(", "));
            }
            casts.push(cast.map_or("-".to_string(), |c| format!("{c:.2} %")));
        }
        row.extra = format!("{}; vs the linear truth {} (a shape per channel: {})", row.extra, casts[0], casts[1]);
        rows.push(row);
    }
    use swatch::synth::chart::{chart_photo, ChartShot};
    let light = [1.3, 1.0, 0.6];
    let shots = [
        ("synthetic/upright", ChartShot { light, ..Default::default() }),
        ("synthetic/turned 30", ChartShot { light, rotation_deg: 30.0, ..Default::default() }),
        ("synthetic/turned 150", ChartShot { light, rotation_deg: 150.0, ..Default::default() }),
        ("synthetic/tilted 45", ChartShot { light, tilt_deg: 45.0, pitch_px: 50.0, ..Default::default() }),
        ("synthetic/tilted 45 turned 30", ChartShot { light, tilt_deg: 45.0, rotation_deg: 30.0, pitch_px: 50.0, ..Default::default() }),
        ("synthetic/20 px patches", ChartShot { light, pitch_px: 22.0, ..Default::default() }),
        ("synthetic/20 px patches tilted 30 turned 15", ChartShot { light, pitch_px: 22.0, tilt_deg: 30.0, rotation_deg: 15.0, ..Default::default() }),
        ("synthetic/busy background", ChartShot { light, busy: Some(7), rotation_deg: 10.0, ..Default::default() }),
        ("synthetic/busy background, 20 px, tilted 30", ChartShot { light, busy: Some(11), pitch_px: 22.0, tilt_deg: 30.0, ..Default::default() }),
        ("synthetic/passport page", ChartShot { light, passport: true, rotation_deg: -15.0, ..Default::default() }),
        ("synthetic/passport page tilted 40, busy", ChartShot { light, passport: true, tilt_deg: 40.0, busy: Some(3), pitch_px: 45.0, ..Default::default() }),
        ("synthetic/6000x4000, 120 px pitch", ChartShot { light, width: 6000, height: 4000, pitch_px: 120.0, rotation_deg: 12.0, ..Default::default() }),
        ("synthetic/6000x4000, 22 px pitch", ChartShot { light, width: 6000, height: 4000, pitch_px: 22.0, ..Default::default() }),
    ];
    for (name, shot) in &shots {
        let (photo, truth) = chart_photo(shot).expect("draw");
        let clipped = Mask::filled(photo.width, photo.height, false);
        let mut row = run(name, &photo, &clipped, truth);
        let ideal = [light[1] / light[0], 1.0, light[1] / light[2]];
        row.cast = row.found.then(|| cast_percent(chart::find_chart(&photo, None, &ChartSpec { detect: true, corners: None }, &ChartSettings::default(), Path::new(name)).unwrap().gains(), ideal));
        row.extra = format!("cast vs the light drawn; {}", row.extra);
        rows.push(row);
    }
    println!("{:<44} {:>5} {:>16} {:>9}", "photo", "found", "corner px max/mean", "grey cast");
    for r in &rows {
        let e = r.err.map_or("-".to_string(), |(m, a)| format!("{m:.2} / {a:.2}"));
        let c = r.cast.map_or("-".to_string(), |c| format!("{c:.2} %"));
        println!("{:<44} {:>5} {:>16} {:>9}   {}", r.name, if r.found { "yes" } else { "no" }, e, c, r.extra);
    }
    let found = rows.iter().filter(|r| r.found).count();
    println!("found {found} of {}", rows.len());
}

