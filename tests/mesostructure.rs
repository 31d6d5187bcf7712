//! Mesostructure exemplar library: Frankot-Chellappa integration, horizon occlusion, the green
//! convention check, the shipped exemplars and their manifest, and bad-file errors. The ignored
//! tests survey the source maps and regenerate `calib/mesostructure/` from `../shared`.

use std::f64::consts::TAU;

use glam::Vec3;
use swatch::mesostructure::exemplar::{
    read_normal_map, write_occlusion_png, GreenCheck, ManifestEntry, MANIFEST,
};
use swatch::mesostructure::{
    curl_ratio, default_calib_dir, derive_occlusion, feature_scale_px, frankot_chellappa,
    horizon_occlusion, load, read_manifest, Green, Manifest, OcclusionParams, CURL_CUTOFF,
};

use crate::need_shared;
use crate::util::scratch;

/// A periodic sum of sinusoids on a `w` x `h` grid: heights (pixels) and the analytic normals
/// (OpenGL convention: n ~ (-dh/dcol, +dh/drow, 1)).
fn sinusoids(w: usize, h: usize) -> (Vec<f64>, Vec<Vec3>) {
    let (wf, hf) = (w as f64, h as f64);
    let mut heights = Vec::with_capacity(w * h);
    let mut normals = Vec::with_capacity(w * h);
    for r in 0..h {
        for c in 0..w {
            let (x, y) = (c as f64, r as f64);
            let a1 = TAU * 2.0 * x / wf + 0.3;
            let a2 = TAU * 3.0 * y / hf;
            let a3 = TAU * (x / wf + 2.0 * y / hf) + 1.1;
            let a4 = TAU * (5.0 * x / wf - 4.0 * y / hf);
            heights.push(2.0 * a1.sin() + 1.5 * a2.cos() + 1.0 * a3.sin() + 0.3 * a4.cos());
            let dx = 2.0 * TAU * 2.0 / wf * a1.cos() + 1.0 * TAU / wf * a3.cos()
                - 0.3 * TAU * 5.0 / wf * a4.sin();
            let dy = -1.5 * TAU * 3.0 / hf * a2.sin() + 1.0 * TAU * 2.0 / hf * a3.cos()
                + 0.3 * TAU * 4.0 / hf * a4.sin();
            normals.push(Vec3::new(-dx as f32, dy as f32, 1.0).normalize());
        }
    }
    (heights, normals)
}

#[test]
fn frankot_chellappa_recovers_periodic_sinusoids() {
    // Non-square, so a swapped axis or transposed spectrum would show.
    let (w, h) = (64, 48);
    let (reference, normals) = sinusoids(w, h);
    let got = frankot_chellappa(w, h, &normals).unwrap();
    let mean_ref = reference.iter().sum::<f64>() / reference.len() as f64;
    let mean_got = got.iter().map(|&v| f64::from(v)).sum::<f64>() / got.len() as f64;
    let max_err = reference
        .iter()
        .zip(&got)
        .map(|(r, g)| ((r - mean_ref) - (f64::from(*g) - mean_got)).abs())
        .fold(0.0, f64::max);
    // Heights span about +-4.8 px; f32 normals limit the recovery to ~1e-6 px.
    assert!(max_err < 1e-4, "max height error {max_err} px");
    assert!(mean_got.abs() < 1e-5, "result is not zero-mean: {mean_got}");
}

#[test]
fn frankot_chellappa_rejects_bad_grids() {
    assert!(frankot_chellappa(4, 4, &[Vec3::Z; 15]).is_err());
    assert!(frankot_chellappa(0, 4, &[]).is_err());
}

#[test]
fn curl_ratio_tells_the_green_convention() {
    let (w, h) = (64, 48);
    let (_, normals) = sinusoids(w, h);
    for cutoff in [CURL_CUTOFF, 0.5] {
        let right = curl_ratio(w, h, &normals, true, cutoff).unwrap();
        let wrong = curl_ratio(w, h, &normals, false, cutoff).unwrap();
        assert!(right < 1e-4, "integrable field has curl ratio {right} below {cutoff}");
        assert!((wrong - 2f64.sqrt()).abs() < 1e-3, "flipped field: curl ratio {wrong} below {cutoff}");
    }
}

#[test]
fn occlusion_is_one_when_flat_and_lower_in_a_pit() {
    let (w, h) = (48, 40);
    let params = OcclusionParams { radius_px: 12.0, directions: 16 };
    let (_, flat) = derive_occlusion(w, h, &vec![Vec3::Z; w * h], params).unwrap();
    assert!(flat.iter().all(|&o| (o - 1.0).abs() < 1e-3), "flat map is occluded");

    // A Gaussian pit, 4 px deep, sigma 3 px, at (24, 20); the rim is sampled 10 px away on flat
    // ground. Once from the heights directly, once from its analytic normals via integration.
    let (cx, cy, depth, sigma) = (24.0f32, 20.0f32, 4.0f32, 3.0f32);
    let mut heights = vec![0.0f32; w * h];
    let mut normals = vec![Vec3::Z; w * h];
    for r in 0..h {
        for c in 0..w {
            let (dx, dy) = (c as f32 - cx, r as f32 - cy);
            let g = (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp();
            heights[r * w + c] = -depth * g;
            // dh/dcol = depth g dx / sigma^2, dh/drow = depth g dy / sigma^2
            let (hx, hy) = (depth * g * dx / (sigma * sigma), depth * g * dy / (sigma * sigma));
            normals[r * w + c] = Vec3::new(-hx, hy, 1.0).normalize();
        }
    }
    let centre = cy as usize * w + cx as usize;
    let rim = cy as usize * w + cx as usize + 10;
    let direct = horizon_occlusion(w, h, &heights, params).unwrap();
    let (_, integrated) = derive_occlusion(w, h, &normals, params).unwrap();
    for (what, occ) in [("heights", &direct), ("normals", &integrated)] {
        assert!(occ.iter().all(|o| (0.0..=1.0).contains(o)), "{what}: occlusion out of [0, 1]");
        assert!(
            occ[centre] < occ[rim] - 0.1,
            "{what}: pit centre {} is not darker than the rim {}",
            occ[centre],
            occ[rim]
        );
        assert!(occ[rim] > 0.95, "{what}: rim on flat ground is occluded: {}", occ[rim]);
    }
}

#[test]
fn occlusion_rejects_bad_parameters() {
    let flat = vec![0.0f32; 16];
    assert!(horizon_occlusion(4, 4, &flat, OcclusionParams { radius_px: 0.5, directions: 8 }).is_err());
    assert!(horizon_occlusion(4, 4, &flat, OcclusionParams { radius_px: 4.0, directions: 0 }).is_err());
    let mut nan = flat.clone();
    nan[3] = f32::NAN;
    assert!(horizon_occlusion(4, 4, &nan, OcclusionParams::default()).is_err());
}

#[test]
fn shipped_exemplars_load_and_match_the_manifest() {
    let dir = default_calib_dir();
    let manifest = read_manifest(&dir).unwrap();
    assert!((4..=6).contains(&manifest.exemplar.len()), "library should ship 4-6 exemplars");
    for entry in &manifest.exemplar {
        let ex = load(&dir, &entry.name).unwrap();
        assert_eq!(ex.name, entry.name);
        assert_eq!((ex.width, ex.height), (entry.width, entry.height), "{}", entry.name);
        assert_eq!(ex.normals.len(), ex.width * ex.height);
        assert_eq!(ex.occlusion.len(), ex.width * ex.height);
        for n in &ex.normals {
            assert!((n.length() - 1.0).abs() < 1e-4 && n.z > 0.0, "{}: normal {n}", entry.name);
        }
        assert!(ex.occlusion.iter().all(|o| (0.0..=1.0).contains(o)), "{}", entry.name);
        let mean_occ = ex.occlusion.iter().sum::<f32>() / ex.occlusion.len() as f32;
        assert!(mean_occ > 0.3 && mean_occ < 1.0, "{}: mean occlusion {mean_occ}", entry.name);
        // The recorded convention is the integrable one, and decisively so.
        let up = curl_ratio(ex.width, ex.height, &ex.normals, true, CURL_CUTOFF).unwrap();
        let down = curl_ratio(ex.width, ex.height, &ex.normals, false, CURL_CUTOFF).unwrap();
        assert!(up < 0.5 * down, "{}: loaded normals are not integrable ({up} vs {down})", entry.name);
        let (recorded, other) = match entry.green {
            Green::Up => (entry.green_check.curl_ratio_green_up, entry.green_check.curl_ratio_green_down),
            Green::Down => (entry.green_check.curl_ratio_green_down, entry.green_check.curl_ratio_green_up),
        };
        assert!((recorded - up).abs() < 1e-3 && (other - down).abs() < 1e-3, "{}: green_check", entry.name);
        let scale = feature_scale_px(ex.width, ex.height, &ex.normals).unwrap();
        assert!(
            (scale - entry.feature_scale_px).abs() < 0.01 * entry.feature_scale_px,
            "{}: feature scale {scale} px, manifest {}",
            entry.name,
            entry.feature_scale_px
        );
        let min_occ = ex.occlusion.iter().copied().fold(1.0f32, f32::min);
        assert!((mean_occ - entry.occlusion_mean).abs() < 1e-3, "{}: mean occlusion {mean_occ}", entry.name);
        assert!((min_occ - entry.occlusion_min).abs() < 1e-3, "{}: min occlusion {min_occ}", entry.name);
        assert!(!entry.source.is_empty() && entry.licence == "CC0-1.0");
    }
}

/// Copies the shipped library into a scratch folder, for breaking.
fn scratch_library(name: &str) -> (std::path::PathBuf, Manifest) {
    let dir = scratch(name);
    let src = default_calib_dir();
    for f in std::fs::read_dir(&src).unwrap() {
        let f = f.unwrap();
        std::fs::copy(f.path(), dir.join(f.file_name())).unwrap();
    }
    let manifest = read_manifest(&dir).unwrap();
    (dir, manifest)
}

#[test]
fn corrupt_or_missing_exemplar_files_are_named() {
    let (dir, manifest) = scratch_library("meso-corrupt");
    let a = &manifest.exemplar[0];
    let b = &manifest.exemplar[1];

    // Truncated normal map.
    let np = dir.join(&a.normal_map);
    let bytes = std::fs::read(&np).unwrap();
    std::fs::write(&np, &bytes[..bytes.len() / 3]).unwrap();
    let err = load(&dir, &a.name).unwrap_err().to_string();
    assert!(err.contains(&a.normal_map), "error does not name the file: {err}");

    // Missing occlusion map.
    std::fs::remove_file(dir.join(&b.occlusion_map)).unwrap();
    let err = load(&dir, &b.name).unwrap_err().to_string();
    assert!(err.contains(&b.occlusion_map), "error does not name the file: {err}");

    // Occlusion map of the wrong size.
    if let Some(c) = manifest.exemplar.get(2) {
        write_occlusion_png(&dir.join(&c.occlusion_map), 8, 8, &[1.0; 64]).unwrap();
        let err = load(&dir, &c.name).unwrap_err().to_string();
        assert!(err.contains(&c.occlusion_map) && err.contains("8x8"), "{err}");
    }

    // Garbage in place of a normal map, and a non-normal image.
    std::fs::write(&np, b"not an image at all").unwrap();
    let err = load(&dir, &a.name).unwrap_err().to_string();
    assert!(err.contains(&a.normal_map), "{err}");
    write_occlusion_png(&np, a.width, a.height, &vec![0.0; a.width * a.height]).unwrap();
    let err = read_normal_map(&np, Green::Up).unwrap_err().to_string();
    assert!(err.contains(&a.normal_map) && err.contains("normal"), "{err}");

    // Unknown name, then a broken manifest.
    let err = load(&dir, "no-such-exemplar").unwrap_err().to_string();
    assert!(err.contains(MANIFEST) && err.contains("no-such-exemplar"), "{err}");
    std::fs::write(dir.join(MANIFEST), "[[exemplar]]\nname = 3\n").unwrap();
    let err = load(&dir, &a.name).unwrap_err().to_string();
    assert!(err.contains(MANIFEST), "{err}");
    std::fs::remove_file(dir.join(MANIFEST)).unwrap();
    let err = load(&dir, &a.name).unwrap_err().to_string();
    assert!(err.contains(MANIFEST), "{err}");
}

/// The shipped selection: (library name, source file in `../shared/data/normals`, description).
const SHIPPED: &[(&str, &str, &str)] = &[
    ("leather_grain", "0018.webp", "leather-like: irregular pebbled grain cells, fine-to-medium, shallow"),
    ("leather_pebble", "0027.webp", "leather-like: rounded domed cells (pebbled or ball leather), medium"),
    ("fabric_ribbed", "0004.webp", "fabric-like: horizontal fibrous ribs, fine"),
    ("fabric_crumpled", "0014.webp", "fabric- or paper-like: soft crumpled folds, coarse and shallow"),
    ("fine_grain", "0019.webp", "fine vertical grain lines (wood or brushed finish), fine"),
    ("cobble", "0026.webp", "coarse, deep rounded cobbles with crevices (stone): strongest occlusion"),
];

/// Occlusion horizon radius for a map of feature scale `scale` px: twice the scale, 8..32 px.
fn radius_for(scale: f32) -> f32 {
    (2.0 * scale).round().clamp(8.0, 32.0)
}

fn round3(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// Prints the green-convention check and feature scale of every source map and writes a
/// contact sheet (`survey.png`, 6 columns of 128 px thumbnails) to pick the shipped ones.
#[test]
#[ignore = "survey of ../shared/data/normals, for choosing the library"]
fn survey_source_normal_maps() {
    let shared = need_shared!();
    let src = shared.join("data/normals");
    let mut names: Vec<_> = std::fs::read_dir(&src)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.ends_with(".webp"))
        .collect();
    names.sort();
    let (cols, thumb) = (6usize, 128usize);
    let rows = names.len().div_ceil(cols);
    let mut sheet = image::RgbImage::new((cols * thumb) as u32, (rows * thumb) as u32);
    let scratch_dir = scratch("meso-survey");
    for (k, n) in names.iter().enumerate() {
        let path = src.join(n);
        let (w, h, normals) = match read_normal_map(&path, Green::Up) {
            Ok(v) => v,
            Err(e) => {
                println!("{n}: {e}");
                continue;
            }
        };
        let up = curl_ratio(w, h, &normals, true, CURL_CUTOFF).unwrap();
        let down = curl_ratio(w, h, &normals, false, CURL_CUTOFF).unwrap();
        let fine: Vec<String> = [0.05, 0.25, 0.5]
            .iter()
            .map(|&f| {
                let u = curl_ratio(w, h, &normals, true, f).unwrap();
                let d = curl_ratio(w, h, &normals, false, f).unwrap();
                format!("@{f}: {u:.2}/{d:.2}")
            })
            .collect();
        let raw = image::open(&path).unwrap().to_rgb32f();
        let min_len = raw
            .pixels()
            .map(|p| Vec3::new(2.0 * p.0[0] - 1.0, 2.0 * p.0[1] - 1.0, 2.0 * p.0[2] - 1.0).length())
            .fold(f32::MAX, f32::min);
        println!("{n}: {}", fine.join(" "));
        let scale = feature_scale_px(w, h, &normals).unwrap();
        let hgt = frankot_chellappa(w, h, &normals).unwrap();
        let (lo, hi) = hgt.iter().fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let min_z = normals.iter().map(|n| n.z).fold(1.0f32, f32::min);
        println!(
            "{n}: {w}x{h} curl +y {up:.3} -y {down:.3} -> {} scale {scale:.1} px height {:.1} px min z {min_z:.2} min len {min_len:.2}",
            if up < down { "+y" } else { "-y" },
            hi - lo
        );
        let img = image::open(&path).unwrap().to_rgb8();
        let crop = image::imageops::crop_imm(&img, 0, 0, 256, 256).to_image();
        crop.save(scratch_dir.join(n.replace(".webp", "_crop.png"))).unwrap();
        let small = image::imageops::thumbnail(&img, thumb as u32, thumb as u32);
        image::imageops::replace(&mut sheet, &small, ((k % cols) * thumb) as i64, ((k / cols) * thumb) as i64);
    }
    let out = scratch_dir.join("survey.png");
    sheet.save(&out).unwrap();
    println!("contact sheet: {}", out.display());
}

/// Regenerates `calib/mesostructure/` from `../shared/data/normals`: copies each chosen source
/// WebP unchanged, decides its green convention by the curl check, derives the occlusion
/// (Frankot-Chellappa height, horizon occlusion) and writes `manifest.toml`.
#[test]
#[ignore = "regenerates the shipped exemplar library from ../shared"]
fn regenerate_shipped_exemplars() {
    let shared = need_shared!();
    let src = shared.join("data/normals");
    let dir = default_calib_dir();
    std::fs::create_dir_all(&dir).unwrap();
    let mut exemplar = Vec::new();
    for &(name, file, description) in SHIPPED {
        let from = src.join(file);
        let normal_map = format!("{name}_normal.webp");
        let occlusion_map = format!("{name}_occlusion.png");
        // The sources are read-only: write a fresh, writable copy.
        let _ = std::fs::remove_file(dir.join(&normal_map));
        std::fs::write(dir.join(&normal_map), std::fs::read(&from).unwrap()).unwrap();
        let (w, h, raw) = read_normal_map(&from, Green::Up).unwrap();
        let up = curl_ratio(w, h, &raw, true, CURL_CUTOFF).unwrap();
        let down = curl_ratio(w, h, &raw, false, CURL_CUTOFF).unwrap();
        assert!(up.min(down) < 0.5 * up.max(down), "{file}: curl check is not decisive ({up}, {down})");
        let green = if up < down { Green::Up } else { Green::Down };
        let (_, _, normals) = read_normal_map(&from, green).unwrap();
        let scale = feature_scale_px(w, h, &normals).unwrap();
        let params = OcclusionParams { radius_px: radius_for(scale), directions: 16 };
        let (_, occ) = derive_occlusion(w, h, &normals, params).unwrap();
        write_occlusion_png(&dir.join(&occlusion_map), w, h, &occ).unwrap();
        let stored: Vec<f32> = occ.iter().map(|v| (v * 255.0).round() / 255.0).collect();
        let occlusion_mean = stored.iter().sum::<f32>() / stored.len() as f32;
        let occlusion_min = stored.iter().copied().fold(1.0f32, f32::min);
        println!(
            "{name} <- {file}: green {green:?} (curl +y {up:.3}, -y {down:.3}), scale {scale:.2} px, \
             occlusion mean {occlusion_mean:.3} min {occlusion_min:.3}"
        );
        exemplar.push(ManifestEntry {
            name: name.into(),
            description: description.into(),
            normal_map,
            occlusion_map,
            source: format!(
                "npm @pmndrs/assets 1.7.0, normals/{file} (base64-decoded, copied unchanged), \
                 credited to github.com/emmelleppi/normal-maps"
            ),
            licence: "CC0-1.0".into(),
            green,
            green_check: GreenCheck { curl_ratio_green_up: round3(up), curl_ratio_green_down: round3(down) },
            width: w,
            height: h,
            feature_scale_px: (scale * 100.0).round() / 100.0,
            occlusion_radius_px: params.radius_px,
            occlusion_directions: params.directions,
            occlusion_mean: (occlusion_mean * 1000.0).round() / 1000.0,
            occlusion_min: (occlusion_min * 1000.0).round() / 1000.0,
            occlusion_method: format!(
                "Frankot-Chellappa height (periodic FFT, pixels of the map, slopes -n.x/n.z and \
                 +n.y/n.z with n.z floored at 0.05), then horizon occlusion: mean over {} azimuths \
                 of cos^2 of the highest horizon elevation within {} px (1 = open, flat = 1), \
                 stored as 8-bit linear grey",
                params.directions, params.radius_px
            ),
        });
    }
    let manifest = Manifest { exemplar };
    let header = "\
# Mesostructure exemplar library (paper section 4): tangent-space normal maps and the specular
# occlusion (specular-albedo scale in [0, 1]) derived from them. Loaded by
# swatch::mesostructure::load; regenerated (from ../shared/data/normals) by
#   cargo test --release --test tests mesostructure::regenerate_shipped_exemplars -- --ignored
# which copies each source WebP unchanged and writes the occlusion PNGs and this file.
#
# green: the source does not state its convention. Each map's curl ratio
# (swatch::mesostructure::curl_ratio: in the Fourier domain, at wavelengths of 20 px and longer,
# sqrt(sum |wx Q - wy P|^2 / sum (|wx Q|^2 + |wy P|^2)) for slope spectra P, Q; 0 = integrable,
# 1.41 = green read with the wrong sign; lossy WebP leaves a floor of 0.3-0.55) was computed with
# green read as +y and as -y (green_check); the integrable reading is recorded, and the
# generator refuses a map where the two are not at least a factor 2 apart. The loader returns normals with +y up the image (OpenGL) either way.
# The check fixes green relative to red (+x = right is assumed); a bump/dent inversion of the
# whole map cannot be seen by it.
# feature_scale_px: 1 / (slope-power-weighted mean spatial frequency), pixels.
# Occlusion: see occlusion_method; the horizon radius is twice the feature scale, 8..32 px.
# Heights are in pixels of the map, as the slopes of the normals imply: shallow maps
# (leather_grain, fabric_crumpled) give occlusion close to 1, deep ones (cobble) much less.
# occlusion_mean, occlusion_min: of the stored 8-bit map.

";
    let text = format!("{header}{}", toml::to_string(&manifest).unwrap());
    std::fs::write(dir.join(MANIFEST), text).unwrap();
}
