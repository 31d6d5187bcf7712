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
fn mirrored_integration_recovers_a_height_field_that_does_not_tile() {
    // A tilted plane plus an off-centre bump: not periodic (opposite edges differ by 0.15 * 64 px).
    let (w, h) = (64usize, 48usize);
    let height_at = |c: f32, r: f32| 0.15 * c - 0.05 * r + 3.0 * (-((c - 20.0).powi(2) + (r - 30.0).powi(2)) / 50.0).exp();
    let mut truth = Vec::with_capacity(w * h);
    let mut normals = Vec::with_capacity(w * h);
    for r in 0..h {
        for c in 0..w {
            let (cf, rf) = (c as f32, r as f32);
            truth.push(height_at(cf, rf));
            let e = 1e-2;
            let hx = (height_at(cf + e, rf) - height_at(cf - e, rf)) / (2.0 * e);
            let hy = (height_at(cf, rf + e) - height_at(cf, rf - e)) / (2.0 * e);
            normals.push(Vec3::new(-hx, hy, 1.0).normalize());
        }
    }
    let mean = truth.iter().sum::<f32>() / truth.len() as f32;
    let got = swatch::mesostructure::frankot_chellappa_mirrored(w, h, &normals).unwrap();
    let rms = |a: &[f32]| (a.iter().zip(&truth).map(|(g, t)| (g - (t - mean)).powi(2)).sum::<f32>() / a.len() as f32).sqrt();
    let periodic = frankot_chellappa(w, h, &normals).unwrap();
    let (e_mirror, e_periodic) = (rms(&got), rms(&periodic));
    eprintln!("height RMS error: mirrored {e_mirror:.3} px, periodic {e_periodic:.3} px (range {:.1} px)", 0.15 * 64.0);
    // Exact up to the discretisation of the kinks at the mirrors; the periodic solution cannot
    // hold the ramp at all.
    assert!(e_mirror < 0.15, "mirrored integration off by {e_mirror} px");
    assert!(e_periodic > 5.0 * e_mirror, "periodic {e_periodic} vs mirrored {e_mirror}");
}

#[test]
fn occlusion_never_reads_across_the_map_edge() {
    // A tall ridge hugging the right edge: a periodic horizon search from the left edge sees
    // it round the wrap; the shipped (clamped) derivation must not.
    let (w, h) = (48usize, 32usize);
    let params = OcclusionParams { radius_px: 8.0, directions: 16 };
    let ridge = |c: usize| if c >= w - 3 { 6.0f32 } else { 0.0 };
    let heights: Vec<f32> = (0..w * h).map(|i| ridge(i % w)).collect();
    let periodic = horizon_occlusion(w, h, &heights, params).unwrap();
    let clamped = swatch::mesostructure::horizon_occlusion_with(w, h, &heights, params, swatch::mesostructure::Edges::Clamped).unwrap();
    let left_edge = |o: &[f32]| (0..h).map(|r| o[r * w]).fold(1.0f32, f32::min);
    eprintln!("left-edge occlusion: periodic {:.3}, clamped {:.3}", left_edge(&periodic), left_edge(&clamped));
    assert!(left_edge(&periodic) < 0.9, "the test cannot tell: periodic search sees no ridge");
    assert!(left_edge(&clamped) > 0.999, "clamped search read across the edge: {}", left_edge(&clamped));
    // Through the shipped derivation, from normals: left-edge occlusion is the same with and
    // without the ridge at the right edge.
    let bump = |c: usize| 8.0 * (-((c as f32 - (w as f32 - 2.0)).powi(2)) / 2.0).exp();
    let normals: Vec<Vec3> = (0..w * h)
        .map(|i| {
            let c = i % w;
            let hx = (bump(c + 1) - bump(c.saturating_sub(1))) / 2.0;
            Vec3::new(-hx, 0.0, 1.0).normalize()
        })
        .collect();
    let (_, with) = derive_occlusion(w, h, &normals, params).unwrap();
    let (_, without) = derive_occlusion(w, h, &vec![Vec3::Z; w * h], params).unwrap();
    for r in 0..h {
        for c in 0..4 {
            assert!((with[r * w + c] - without[r * w + c]).abs() < 1e-3, "({c}, {r}): {} vs {}", with[r * w + c], without[r * w + c]);
        }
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
                "Frankot-Chellappa height of the mirrored map (the maps do not tile: FFT on the \
                 2w x 2h even reflection, cut back; pixels of the map, slopes -n.x/n.z and +n.y/n.z \
                 with n.z floored at 0.05), then horizon occlusion clamped at the map's edges: mean \
                 over {} azimuths of cos^2 of the highest horizon elevation within {} px (1 = open, \
                 flat = 1), stored as 8-bit linear grey",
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

// ---------------------------------------------------------------------------------------------
// Synthesis (paper section 4): source tile, master tile, larger tileable texture, package files.

mod synthesis {
    use std::path::Path;

    use glam::Vec3;
    use swatch::brdf::Brdf;
    use swatch::image::RgbImage;
    use swatch::mesostructure::source::{render_flat, render_flat_source, tangent_frame, to_world, ShadingTable};
    use swatch::mesostructure::stats::{angle_deg, mean_normal, slope, slope_tv_distance, SlopeHistogram};
    use swatch::mesostructure::tiling::{synthesize_tileable, TilingSettings};
    use swatch::mesostructure::{
        crop_master_tile, default_calib_dir, load, synthesize, write_mesostructure, MesoExemplar, Mesostructure,
        Neighbourhood, Search, SynthesisSettings,
    };
    use swatch::probe::{load_probe, ProbeLayout};
    use swatch::render::Integrator;

    use crate::util::scratch;

    /// The bundled probe with its sun behind the photographer's right shoulder (azimuth 165 deg),
    /// so a front-facing patch shows the highlight.
    fn integrator() -> Integrator {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture/probe.exr");
        let (raw, _) = load_probe(&path, ProbeLayout::Equirect { yaw_deg: 0.0 }).unwrap();
        let yaw = swatch::probe::yaw_placing_brightest_at(&raw.image, 165.0);
        Integrator::new(&load_probe(&path, ProbeLayout::Equirect { yaw_deg: yaw }).unwrap().0)
    }

    /// Leather-like dielectric with a visible highlight.
    const BRDF: Brdf = Brdf { diffuse_albedo: [0.30, 0.12, 0.08], specular_albedo: 0.05, roughness: 0.08 };

    fn exemplar(name: &str) -> MesoExemplar {
        load(&default_calib_dir(), name).unwrap()
    }

    /// The "photo": that patch rendered under the probe, with shot noise (2000 photons at the
    /// median pixel, seeded) as a camera adds.
    fn photo(integ: &Integrator, normals: &[Vec3], occ: &[f32], w: usize, h: usize) -> RgbImage {
        let mut img = render_flat(integ, &BRDF, w, h, normals, occ).unwrap();
        let mask = swatch::image::Mask::filled(w, h, true);
        swatch::synth::add_shot_noise(&mut img, &mask, 2000.0, 7);
        img
    }

    /// Relative RMS of the compressed images, as SynthesisQuality::rerender_error defines it.
    fn rel_rms_log(x: &RgbImage, r: &RgbImage) -> f64 {
        let mut l: Vec<f32> = r.pixels.iter().map(|&p| swatch::image::luminance(p)).collect();
        l.sort_by(f32::total_cmp);
        let s = l[l.len() / 2];
        let c = |img: &RgbImage| -> Vec<f64> {
            img.pixels.iter().flatten().map(|&v| f64::from((v.max(0.0) / s).ln_1p())).collect()
        };
        let (a, b) = (c(x), c(r));
        let mut mean = [0.0f64; 3];
        for (i, v) in b.iter().enumerate() {
            mean[i % 3] += v / (b.len() / 3) as f64;
        }
        let num: f64 = a.iter().zip(&b).map(|(p, q)| (p - q).powi(2)).sum();
        let den: f64 = b.iter().enumerate().map(|(i, q)| (q - mean[i % 3]).powi(2)).sum();
        (num / den).sqrt()
    }

    /// Slopes (n.x / n.z, n.y / n.z) of unit normals.
    fn slopes(n: &[Vec3]) -> Vec<(f32, f32)> {
        n.iter().map(|v| (v.x / v.z.max(0.05), v.y / v.z.max(0.05))).collect()
    }

    fn rms_slope(n: &[Vec3]) -> f32 {
        (slopes(n).iter().map(|(a, b)| a * a + b * b).sum::<f32>() / n.len() as f32).sqrt()
    }

    /// Total-variation distance (0 = same, 1 = disjoint) between the 2 x 16-bin histograms of
    /// the x and y slopes over [-1, 1] (outliers in the end bins), averaged over x and y.
    fn slope_histogram_distance(a: &[Vec3], b: &[Vec3]) -> f32 {
        let hist = |n: &[Vec3], axis: usize| -> Vec<f32> {
            let mut h = vec![0.0f32; 16];
            for s in slopes(n) {
                let v = if axis == 0 { s.0 } else { s.1 };
                let bin = (((v + 1.0) / 2.0 * 16.0).floor() as i64).clamp(0, 15) as usize;
                h[bin] += 1.0 / n.len() as f32;
            }
            h
        };
        (0..2).map(|axis| {
            let (ha, hb) = (hist(a, axis), hist(b, axis));
            0.5 * ha.iter().zip(&hb).map(|(p, q)| (p - q).abs()).sum::<f32>()
        }).sum::<f32>() / 2.0
    }

    fn check_finite(m: &Mesostructure) {
        for n in m.tile_normals.iter().chain(&m.large.normals) {
            assert!(n.is_finite() && (n.length() - 1.0).abs() < 1e-3 && n.z > 0.0, "bad normal {n}");
        }
        for o in m.tile_occlusion.iter().chain(&m.large.occlusion) {
            assert!((0.0..=1.0).contains(o), "occlusion {o}");
        }
    }

    #[test]
    fn tangent_frame_is_the_camera_frame_on_a_front_facing_patch() {
        // N = +z: tangent space is the camera frame (+x right, +y up, +z out).
        let (t, b, n) = tangent_frame(Vec3::Z);
        assert!((t - Vec3::X).length() < 1e-6 && (b - Vec3::Y).length() < 1e-6 && n == Vec3::Z);
        let tilted = Vec3::new(0.3, -0.2, 0.9).normalize();
        assert!((to_world(tilted, Vec3::Z) - tilted).length() < 1e-6);
        // Elsewhere on the upper front of a sphere: orthonormal, right-handed, B points up
        // the image, and the unperturbed tangent normal gives the base normal back.
        for base in [Vec3::new(0.5, 0.0, 0.866), Vec3::new(-0.3, 0.6, 0.74), Vec3::new(0.2, -0.7, 0.68)] {
            let base = base.normalize();
            let (t, b, n) = tangent_frame(base);
            assert!(t.dot(n).abs() < 1e-6 && b.dot(n).abs() < 1e-6 && t.dot(b).abs() < 1e-6);
            assert!((t.length() - 1.0).abs() < 1e-5 && (b.length() - 1.0).abs() < 1e-5);
            assert!(t.cross(b).dot(n) > 0.999, "frame is not right-handed at {base}");
            // T is the camera +x projected onto the tangent plane (in the plane of X and N).
            assert!(t.dot(Vec3::X.cross(n)).abs() < 1e-6 && t.x > 0.0 && b.y > 0.0, "T {t} B {b} at {base}");
            assert!((to_world(Vec3::Z, base) - base).length() < 1e-6);
            // A bump facing right (+x tangent) tilts the world normal towards T.
            let w = to_world(Vec3::new(0.4, 0.0, 0.9).normalize(), base);
            assert!(w.dot(t) > 0.3 && (w.length() - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn shading_table_matches_direct_shading() {
        // The synthesis shades through a table over (n.x, n.y); against the direct integration
        // on the normals of a real exemplar it must agree to a few per cent of the radiance.
        let integ = integrator();
        let ex = exemplar("leather_grain");
        let table = ShadingTable::for_normals(&integ, BRDF.roughness, &ex.normals);
        let (n, o) = ex.window(100, 200, 48, 48).unwrap();
        let exact = render_flat(&integ, &BRDF, 48, 48, &n, &o).unwrap();
        let tab = table.render(&BRDF, 48, 48, &n, &o).unwrap();
        let e = rel_rms_log(&tab, &exact);
        let peak = exact.pixels.iter().map(|p| swatch::image::luminance(*p)).fold(0.0f32, f32::max);
        let worst = exact.pixels.iter().zip(&tab.pixels)
            .map(|(a, b)| (swatch::image::luminance(*a) - swatch::image::luminance(*b)).abs() / peak)
            .fold(0.0f32, f32::max);
        eprintln!("shading table {}^2 over +-{:.2}: relative RMS (log space) {e:.4}, worst {worst:.4} of the peak", table.size, table.extent);
        assert!(e < 0.02, "table vs direct shading: {e}");
        assert!(worst < 0.05, "table vs direct shading, worst pixel {worst} of the peak");
        // Bad input is an error, not a panic.
        assert!(table.render(&BRDF, 4, 4, &n[..3], &o[..3]).is_err());
    }

    #[test]
    fn flat_source_keeps_what_shaded_each_pixel_and_never_wraps() {
        let integ = integrator();
        let ex = exemplar("leather_pebble");
        let table = ShadingTable::for_normals(&integ, BRDF.roughness, &ex.normals);
        let src = render_flat_source(&table, &BRDF, &ex, 32).unwrap();
        assert_eq!(src.size(), 32);
        let (x0, y0) = src.origin;
        assert_eq!((x0, y0), (240, 240), "the centred window");
        for j in 0..32 {
            for i in 0..32 {
                let k = j * 32 + i;
                // Tangent space = camera frame on the flat source: the exemplar's own normal.
                assert_eq!(src.normals[k], ex.normal_at((x0 + i) as i64, (y0 + j) as i64));
                assert_eq!(src.occlusion[k], ex.occlusion_at((x0 + i) as i64, (y0 + j) as i64));
                let direct = table.shade(&BRDF, src.normals[k], src.occlusion[k]);
                assert!(src.appearance.pixels[k].iter().zip(direct).all(|(a, b)| (a - b).abs() <= 1e-5 * b.abs()));
            }
        }
        // A source larger than the exemplar is cut to it, not wrapped round its edge.
        assert_eq!(render_flat_source(&table, &BRDF, &ex, 4096).unwrap().size(), 512);
        // Windows that cross the (non-periodic) edge are errors; lookups clamp.
        let err = ex.window(500, 0, 16, 16).unwrap_err().to_string();
        assert!(err.contains("not inside") && err.contains("leather_pebble"), "{err}");
        assert!(ex.window(-1, 0, 16, 16).is_err());
        assert_eq!(ex.normal_at(-3, 5), ex.normal_at(0, 5));
        assert_eq!(ex.normal_at(600, 5), ex.normal_at(511, 5));
    }

    #[test]
    fn resampling_never_reads_across_the_edge() {
        // Left half +x-facing, right half -x-facing: a periodic lookup would blend the two at
        // the outer columns; a clamped one keeps them pure.
        let (w, h) = (16usize, 8usize);
        let a = Vec3::new(0.3, 0.0, 1.0).normalize();
        let b = Vec3::new(-0.3, 0.0, 1.0).normalize();
        let normals: Vec<Vec3> = (0..w * h).map(|i| if i % w < w / 2 { a } else { b }).collect();
        let occlusion: Vec<f32> = (0..w * h).map(|i| if i % w < w / 2 { 1.0 } else { 0.5 }).collect();
        let ex = MesoExemplar { name: "halves".into(), width: w, height: h, normals, occlusion };
        for scale in [0.75f32, 1.0, 1.5, 2.5] {
            let r = ex.resampled(scale).unwrap();
            assert_eq!((r.width, r.height), ((w as f32 * scale).round() as usize, (h as f32 * scale).round() as usize));
            for row in 0..r.height {
                assert!((r.normal_at(0, row as i64) - a).length() < 1e-6, "scale {scale}: left edge blended");
                assert!((r.normal_at(r.width as i64 - 1, row as i64) - b).length() < 1e-6, "scale {scale}: right edge blended");
                assert!((r.occlusion_at(0, row as i64) - 1.0).abs() < 1e-6);
                assert!((r.occlusion_at(r.width as i64 - 1, row as i64) - 0.5).abs() < 1e-6);
            }
            assert!(r.normals.iter().all(|n| (n.length() - 1.0).abs() < 1e-5));
        }
        // Resampling a real map keeps its slopes' distribution.
        let leather = exemplar("leather_grain");
        let up = leather.resampled(1.5).unwrap();
        let tv = slope_tv_distance(&leather.normals, &up.normals);
        eprintln!("leather_grain resampled by 1.5: slope histogram TV {tv:.3} from the original");
        assert!(tv < 0.1, "resampling changed the slopes: TV {tv}");
        assert!(ex.resampled(0.0).is_err() && ex.resampled(f32::NAN).is_err() && ex.resampled(0.1).is_err());
    }

    #[test]
    fn slope_statistics_match_closed_forms() {
        let flat = vec![Vec3::Z; 100];
        assert_eq!(swatch::mesostructure::stats::rms_slope(&flat), 0.0);
        // Slope (0.5, -0.25) everywhere: RMS sqrt(0.3125), mean normal that normal, one bin.
        let n = Vec3::new(0.5, -0.25, 1.0).normalize();
        let tilted = vec![n; 100];
        let (sx, sy) = slope(n);
        assert!((sx - 0.5).abs() < 1e-6 && (sy + 0.25).abs() < 1e-6);
        assert!((swatch::mesostructure::stats::rms_slope(&tilted) - 0.3125f32.sqrt()).abs() < 1e-5);
        assert!(angle_deg(mean_normal(&tilted), n) < 1e-3);
        assert!((angle_deg(n, Vec3::Z) - 0.3125f32.sqrt().atan().to_degrees()).abs() < 1e-3);
        let h = SlopeHistogram::of(&tilted);
        // sx 0.5 -> column 12, sy -0.25 -> row 6 of 16 over [-1, 1].
        assert!((h.p[6 * 16 + 12] - 1.0).abs() < 1e-12);
        assert_eq!(h.tv_distance(&h), 0.0);
        assert!((h.tv_distance(&SlopeHistogram::of(&flat)) - 1.0).abs() < 1e-12, "disjoint histograms");
        // Half and half: TV 0.5 from either pure one.
        let mixed: Vec<Vec3> = (0..100).map(|i| if i % 2 == 0 { n } else { Vec3::Z }).collect();
        assert!((slope_tv_distance(&mixed, &flat) - 0.5).abs() < 1e-9);
        // Edge statistic: a smooth field of normals has no heavy tail of neighbour jumps; a
        // patchwork of 16 px blocks copied from it at unrelated offsets does.
        let field = |x: i64, y: i64| Vec3::new((x as f32 * 0.2).sin() * 0.3, (y as f32 * 0.15).cos() * 0.3, 1.0).normalize();
        let smooth: Vec<Vec3> = (0..64 * 64).map(|i| field(i % 64, i / 64)).collect();
        let patchwork: Vec<Vec3> = (0..64 * 64)
            .map(|i| {
                let (x, y) = (i % 64, i / 64);
                let b = (x / 16) * 4 + y / 16;
                field(x + 11 * b, y + 7 * b)
            })
            .collect();
        let (e0, e1) = (swatch::mesostructure::stats::edge_statistic(64, 64, &smooth), swatch::mesostructure::stats::edge_statistic(64, 64, &patchwork));
        eprintln!("edge statistic: smooth {e0:.2}, patchwork {e1:.2}");
        assert!(e1 > 2.0 * e0, "edge statistic smooth {e0}, seamed {e1}");
    }

    #[test]
    fn synthesis_rerenders_the_master_tile_and_keeps_its_slopes() {
        let integ = integrator();
        let ex = exemplar("leather_pebble");
        let (w, h) = (128, 128);
        let (tn, to) = ex.window(300, 300, w, h).unwrap();
        let tile = photo(&integ, &tn, &to, w, h);
        let m = synthesize(&tile, &BRDF, &integ, &ex, &SynthesisSettings::default()).unwrap();
        check_finite(&m);
        assert_eq!(m.neighbourhood_px, 15, "leather_pebble (13 px features) is not fine: 15x15");
        let q = &m.quality;
        // Baselines: a flat surface, and the synthesised normals shuffled (same distribution,
        // no structure: what matching the slope statistics alone would give).
        let mut order: Vec<usize> = (0..w * h).collect();
        let mut rng = swatch::synth::SplitMix64(3);
        for i in (1..order.len()).rev() {
            order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        let shuffled: Vec<Vec3> = order.iter().map(|&i| m.tile_normals[i]).collect();
        let shuffled_occ: Vec<f32> = order.iter().map(|&i| m.tile_occlusion[i]).collect();
        let table = ShadingTable::for_normals(&integ, BRDF.roughness, &ex.normals);
        let rerender = table.render(&BRDF, w, h, &m.tile_normals, &m.tile_occlusion).unwrap();
        let random = table.render(&BRDF, w, h, &shuffled, &shuffled_occ).unwrap();
        let truth_render = table.render(&BRDF, w, h, &tn, &to).unwrap();
        let e = rel_rms_log(&rerender, &tile);
        let e_random = rel_rms_log(&random, &tile);
        let e_noise = rel_rms_log(&truth_render, &tile);
        let rms_truth = rms_slope(&tn);
        let rms_synth = rms_slope(&m.tile_normals);
        let tv = slope_histogram_distance(&tn, &m.tile_normals);
        let tilt_tile = angle_deg(mean_normal(&m.tile_normals), mean_normal(&tn));
        let tilt_texture = angle_deg(mean_normal(&m.large.normals), mean_normal(&tn));
        eprintln!(
            "mean normal: tile {tilt_tile:.2} deg from the truth's, texture {tilt_texture:.2} deg from the truth's; resampled by {:.3}; \
             texture-vs-tile slope TV {:.3}; edges tile {:.2} texture {:.2} exemplar {:.2}",
            q.scale.factor, q.texture_tv_distance, q.edges.tile, q.edges.texture, q.edges.exemplar
        );
        // Copied tangent-space normals of a flat source: no tilt (the sphere crop tilted them by
        // the highlight's angle); the tileable texture keeps the tile's slope distribution.
        assert!(tilt_tile < 2.0, "tile mean normal {tilt_tile} deg off");
        assert!(tilt_texture < 2.0, "texture mean normal {tilt_texture} deg off the truth's");
        // The photo is the exemplar at 1:1: the measured scale says so.
        assert!((q.scale.factor - 1.0).abs() < 0.15, "resampled by {}", q.scale.factor);
        assert!(f64::from(q.texture_tv_distance) < 0.15, "texture vs tile TV {}", q.texture_tv_distance);
        // No seams: the edge statistic of the tile and the texture is the exemplar's, within 25 %.
        assert!(q.edges.tile < 1.25 * q.edges.exemplar && q.edges.texture < 1.25 * q.edges.exemplar, "{:?}", q.edges);
        eprintln!(
            "re-render error {e:.3} (reported {:.3}), flat {:.3}, shuffled normals {e_random:.3}, truth + noise {e_noise:.3}; \
             match error {:.3}; RMS slope truth {rms_truth:.3} synth {rms_synth:.3}; slope histogram TV {tv:.3}; \
             scale ratio {:.2}; warnings {:?}",
            q.rerender_error, q.flat_baseline_error, q.match_error, q.scale_ratio, m.warnings
        );
        assert!((f64::from(q.rerender_error) - e).abs() < 1e-3, "reported re-render error {} vs {e}", q.rerender_error);
        // The synthesis explains the photo: well under half the error of a flat surface and of
        // unstructured normals with the same distribution (both ~1), though above the noise
        // floor of the true normals (the source sphere cannot hold every 15x15 patch exactly).
        assert!(e < 0.5 * f64::from(q.flat_baseline_error), "re-render {e} vs flat {}", q.flat_baseline_error);
        assert!(e < 0.5 * e_random, "re-render {e} vs shuffled {e_random}");
        // Slope statistics of the truth: RMS slope within 15 %, histograms within TV 0.15.
        assert!((rms_synth / rms_truth - 1.0).abs() < 0.15, "RMS slope {rms_synth} vs {rms_truth}");
        assert!(tv < 0.15, "slope histogram distance {tv}");
        assert!(m.warnings.is_empty(), "matched exemplar warned: {:?}", m.warnings);
        // leather_pebble is isotropic: its orientation is measured, it is not rotated.
        let o = &q.orientation;
        eprintln!("orientation: measured {:.1} deg, exemplar anisotropy {:.3}, photo {:.3}", o.measured_deg, o.exemplar_anisotropy, o.photo_anisotropy);
        assert!(o.measured_deg.is_finite() && o.exemplar_anisotropy < swatch::mesostructure::orientation::ANISOTROPY_MIN, "{o:?}");
        assert_eq!(o.rotation_deg, 0.0);
    }

    #[test]
    fn rotated_maps_turn_the_height_field_and_its_normals_together() {
        // h(x, y) = a sin(k x) (x right, y up) has normals normalize(-a k cos(k x), 0, 1); the map
        // turned by phi is h(R(-phi) p), whose normal at p is R(phi) applied to the gradient there.
        let (w, h, a, k) = (200usize, 160usize, 4.0f32, std::f32::consts::TAU / 40.0);
        let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
        let normal_of = |x: f32| Vec3::new(-a * k * (k * x).cos(), 0.0, 1.0).normalize();
        let normals: Vec<Vec3> = (0..w * h).map(|i| normal_of((i % w) as f32 - cx)).collect();
        let occlusion: Vec<f32> = (0..w * h).map(|i| 0.5 + 0.5 * (k * ((i % w) as f32 - cx)).sin()).collect();
        let ex = MesoExemplar { name: "ramp".into(), width: w, height: h, normals, occlusion };
        // Unturned it is the plain window.
        let (n0, o0) = ex.rotated_window((99.5, 79.5), 32, 24, 0.0).unwrap();
        let (n1, o1) = ex.window(84, 68, 32, 24).unwrap();
        assert!(n0.iter().zip(&n1).all(|(a, b)| (*a - *b).length() < 1e-6));
        assert!(o0.iter().zip(&o1).all(|(a, b)| (a - b).abs() < 1e-6));
        for phi in [30.0f32, -50.0, 90.0] {
            let (ww, wh) = (64usize, 48usize);
            let (n, o) = ex.rotated_window((cx, cy), ww, wh, phi).unwrap();
            let (sin, cos) = phi.to_radians().sin_cos();
            let mut worst = 0.0f32;
            for j in 0..wh {
                for i in 0..ww {
                    let (u, v) = (i as f32 - (ww as f32 - 1.0) / 2.0, (wh as f32 - 1.0) / 2.0 - j as f32);
                    let x = u * cos + v * sin; // the x of R(-phi) (u, v)
                    let g = normal_of(x);
                    let want = Vec3::new(g.x * cos - g.y * sin, g.x * sin + g.y * cos, g.z);
                    worst = worst.max(angle_deg(n[j * ww + i], want));
                    assert!((o[j * ww + i] - (0.5 + 0.5 * (k * x).sin())).abs() < 0.01);
                }
            }
            eprintln!("turned by {phi} deg: worst normal {worst:.3} deg from the closed form");
            assert!(worst < 0.5, "turned by {phi}: {worst} deg");
        }
        // The whole map turned: the largest square inside it, and nothing read across an edge.
        let r = ex.rotated(45.0).unwrap();
        assert_eq!(r.width, ((h as f32 - 1.0) / std::f32::consts::SQRT_2).floor() as usize + 1);
        assert_eq!(ex.rotated(0.0).unwrap().width, h);
        let err = ex.rotated_window((10.0, 80.0), 32, 32, 30.0).unwrap_err().to_string();
        assert!(err.contains("not inside") && err.contains("ramp"), "{err}");
        assert!(ex.rotated(f32::NAN).is_err());
    }

    #[test]
    fn anisotropy_of_stripes_and_of_a_grid() {
        use swatch::mesostructure::orientation::anisotropy;
        let n = 96usize;
        for alpha in [0.0f32, 30.0, -60.0] {
            let (s, c) = alpha.to_radians().sin_cos();
            // Stripes varying along (cos, sin) (y up): all gradients along alpha.
            let v: Vec<f32> = (0..n * n)
                .map(|i| {
                    let (x, y) = ((i % n) as f32, -((i / n) as f32));
                    (0.4 * (x * c + y * s)).sin()
                })
                .collect();
            let a = anisotropy(n, n, &v).unwrap();
            let (modulus, dir) = ((a[0] * a[0] + a[1] * a[1]).sqrt(), 0.5 * a[1].atan2(a[0]).to_degrees());
            eprintln!("stripes at {alpha}: anisotropy {modulus:.3} at {dir:.2} deg");
            assert!(modulus > 0.97 && (dir - alpha).abs() < 1.0, "{modulus} at {dir} for {alpha}");
        }
        let grid: Vec<f32> = (0..n * n).map(|i| (0.4 * (i % n) as f32).sin() + (0.4 * (i / n) as f32).sin()).collect();
        let a = anisotropy(n, n, &grid).unwrap();
        assert!((a[0] * a[0] + a[1] * a[1]).sqrt() < 0.05, "grid {a:?}");
        assert!(anisotropy(4, 4, &[0.0; 16]).is_err() && anisotropy(8, 8, &[1.0; 64]).is_err());
    }

    #[test]
    fn an_anisotropic_exemplar_is_turned_to_the_photo() {
        // fabric_ribbed photographed turned 30 deg counter-clockwise: the synthesis must measure
        // the angle, rotate the exemplar (normals with it), and get closer slopes than unturned.
        let integ = integrator();
        let ex = exemplar("fabric_ribbed");
        let (w, h) = (128, 128);
        let (tn, to) = ex.rotated_window((255.5, 255.5), w, h, 30.0).unwrap();
        let tile = photo(&integ, &tn, &to, w, h);
        let settings = SynthesisSettings { large_size: 128, joint_brdf: false, ..SynthesisSettings::default() };
        let m = synthesize(&tile, &BRDF, &integ, &ex, &settings).unwrap();
        check_finite(&m);
        let fixed = synthesize(&tile, &BRDF, &integ, &ex, &SynthesisSettings { orient: false, ..settings.clone() }).unwrap();
        let o = &m.quality.orientation;
        let tv = |n: &[Vec3]| slope_tv_distance(n, &tn);
        eprintln!(
            "true 30 deg: measured {:.1} (exemplar anisotropy {:.3}, photo {:.3}, lighting {:.3}); TV tile {:.3} vs {:.3} unturned, \
             texture {:.3} vs {:.3}; re-render {:.3} vs {:.3}; warnings {:?}",
            o.measured_deg, o.exemplar_anisotropy, o.photo_anisotropy, o.lighting_anisotropy, tv(&m.tile_normals),
            tv(&fixed.tile_normals), tv(&m.large.normals), tv(&fixed.large.normals), m.quality.rerender_error,
            fixed.quality.rerender_error, m.warnings
        );
        assert!((o.rotation_deg - 30.0).abs() < 5.0, "rotated by {} for 30", o.rotation_deg);
        assert!(tv(&m.tile_normals) < tv(&fixed.tile_normals) && tv(&m.large.normals) < tv(&fixed.large.normals));
        assert!(m.quality.rerender_error < fixed.quality.rerender_error);
        let warning = m.warnings.iter().find(|w| w.contains("rotated by")).expect("a rotation warning");
        assert!(warning.contains("fabric_ribbed") && warning.contains(&format!("{:.1}", o.rotation_deg)), "{warning}");
        assert!(!fixed.warnings.iter().any(|w| w.contains("rotated by")) && fixed.quality.orientation.measured_deg.is_nan());
    }

    #[test]
    fn the_photo_scale_is_measured_and_the_exemplar_resampled_to_it() {
        // The photo shows leather_grain at 1.4 photo pixels per texel (as a planar mapping would):
        // the synthesis must measure about that, resample, say so once, and keep the slopes.
        let integ = integrator();
        let ex = exemplar("leather_grain");
        let big = ex.resampled(1.4).unwrap();
        let (w, h) = (128, 128);
        let (tn, to) = big.window(250, 300, w, h).unwrap();
        let tile = photo(&integ, &tn, &to, w, h);
        let settings = SynthesisSettings { large_size: 128, ..SynthesisSettings::default() };
        let m = synthesize(&tile, &BRDF, &integ, &ex, &settings).unwrap();
        check_finite(&m);
        let q = &m.quality;
        let fixed = synthesize(&tile, &BRDF, &integ, &ex, &SynthesisSettings { resample: false, ..settings.clone() }).unwrap();
        let rms = swatch::mesostructure::stats::rms_slope;
        eprintln!(
            "true 1.4: measured {:.3} (photo {:.1} px, exemplar {:.1} px at 1:1); re-render {:.3} resampled vs {:.3} at 1:1; \
             TV {:.3} vs {:.3}; RMS slope {:.3} vs {:.3} (truth {:.3}); warnings {:?}",
            q.scale.factor, q.scale.photo_scale_px, q.scale.exemplar_scale_px, q.rerender_error, fixed.quality.rerender_error,
            slope_tv_distance(&m.tile_normals, &tn), slope_tv_distance(&fixed.tile_normals, &tn),
            rms(&m.tile_normals), rms(&fixed.tile_normals), rms(&tn), m.warnings
        );
        assert!((q.scale.factor / 1.4 - 1.0).abs() < 0.15, "measured {} for 1.4", q.scale.factor);
        assert!(q.rerender_error < fixed.quality.rerender_error, "resampling did not help");
        // Within [1/1.5, 1.5]: no scale warning; none carries a doubled prefix either way.
        assert!(m.warnings.iter().all(|w| !w.starts_with("mesostructure:")), "{:?}", m.warnings);
        // At 2.2x the warning reports the ratio and what was done.
        let bigger = ex.resampled(2.2).unwrap();
        let (tn2, to2) = bigger.window(400, 400, w, h).unwrap();
        let m2 = synthesize(&photo(&integ, &tn2, &to2, w, h), &BRDF, &integ, &ex, &settings).unwrap();
        eprintln!("true 2.2: measured {:.3}; warnings {:?}", m2.quality.scale.factor, m2.warnings);
        let warning = m2.warnings.iter().find(|w| w.contains("resampled by")).expect("a scale warning");
        assert!(warning.contains(&format!("{:.2}", m2.quality.scale.factor)) && warning.contains("leather_grain"), "{warning}");
        assert!((m2.quality.scale.factor / 2.2 - 1.0).abs() < 0.2, "measured {} for 2.2", m2.quality.scale.factor);
    }

    #[test]
    fn the_microfacet_brdf_is_fitted_with_the_mesostructure() {
        // A flat patch of leather_grain photographed with m = 0.06, rho_s = 0.08: a smooth-surface
        // fit would read a wider lobe; with the exemplar's normals the fit finds the microfacet
        // values back, starting from a wrong BRDF.
        let integ = integrator();
        let ex = exemplar("leather_grain");
        let truth = Brdf { specular_albedo: 0.08, roughness: 0.06, ..BRDF };
        let (w, h) = (128, 128);
        let (tn, to) = ex.window(200, 150, w, h).unwrap();
        let mut tile = render_flat(&integ, &truth, w, h, &tn, &to).unwrap();
        swatch::synth::add_shot_noise(&mut tile, &swatch::image::Mask::filled(w, h, true), 2000.0, 5);
        let start = Brdf { specular_albedo: 0.02, roughness: 0.15, ..BRDF };
        let fit = swatch::mesostructure::joint::fit_microfacet_brdf(&tile, &start, &integ, &ex).unwrap();
        eprintln!("fitted m {:.4} (truth 0.06), rho_s {:.4} (truth 0.08)", fit.brdf.roughness, fit.brdf.specular_albedo);
        assert!((fit.brdf.roughness / 0.06 - 1.0).abs() < 0.2, "m {}", fit.brdf.roughness);
        assert!((fit.brdf.specular_albedo / 0.08 - 1.0).abs() < 0.25, "rho_s {}", fit.brdf.specular_albedo);
        assert_eq!(fit.brdf.diffuse_albedo, start.diffuse_albedo);
        assert!(fit.losses.iter().all(|l| l.2.is_finite() && l.2 >= 0.0));
        assert!(swatch::mesostructure::joint::fit_microfacet_brdf(&RgbImage::new(8, 8), &start, &integ, &ex).is_err());
    }

    #[test]
    fn a_mismatched_exemplar_is_reported() {
        let integ = integrator();
        let fine = exemplar("fine_grain");
        assert_eq!(Neighbourhood::Auto.side(6.57), 3);
        let (w, h) = (96, 96);
        let (tn, to) = fine.window(100, 50, w, h).unwrap();
        let tile = photo(&integ, &tn, &to, w, h);
        let settings = SynthesisSettings { large_size: 64, ..SynthesisSettings::default() };
        let good = synthesize(&tile, &BRDF, &integ, &fine, &settings).unwrap();
        assert_eq!(good.neighbourhood_px, 3, "fine_grain (6.6 px features) is fine: 3x3");
        for name in ["cobble", "fabric_crumpled"] {
            let bad = synthesize(&tile, &BRDF, &integ, &exemplar(name), &settings).unwrap();
            check_finite(&bad);
            eprintln!(
                "{name}: re-render {:.3} (fine_grain {:.3}), scale ratio {:.2} (fine_grain {:.2}); warnings {:?}",
                bad.quality.rerender_error, good.quality.rerender_error, bad.quality.scale_ratio,
                good.quality.scale_ratio, bad.warnings
            );
            assert!(bad.quality.rerender_error > good.quality.rerender_error);
            assert!(!bad.warnings.is_empty(), "{name}: no warning for a photo of fine grain");
            assert!(bad.warnings.iter().any(|w| w.contains(name)), "{:?}", bad.warnings);
        }
        assert!(good.warnings.is_empty(), "matched exemplar warned: {:?}", good.warnings);
    }

    #[test]
    fn exhaustive_opencv_search_and_patchmatch_agree() {
        // The exact search (OpenCV matchTemplate at every source position) is the reference the
        // default PatchMatch-style search is measured against; on a small case both must explain
        // the photo about equally well.
        let integ = integrator();
        let ex = exemplar("leather_pebble");
        let (w, h) = (24, 24);
        let (tn, to) = ex.window(200, 20, w, h).unwrap();
        let tile = photo(&integ, &tn, &to, w, h);
        for nb in [Neighbourhood::Px3, Neighbourhood::Px15] {
            let base = SynthesisSettings { neighbourhood: nb, source_size: 96, large_size: 48, ..SynthesisSettings::default() };
            let pm = synthesize(&tile, &BRDF, &integ, &ex, &base).unwrap();
            let exact =
                synthesize(&tile, &BRDF, &integ, &ex, &SynthesisSettings { search: Search::Exhaustive, ..base }).unwrap();
            check_finite(&exact);
            let (a, b) = (pm.quality.rerender_error, exact.quality.rerender_error);
            eprintln!("{nb:?}: re-render error patchmatch {a:.3}, exhaustive {b:.3}, flat {:.3}", pm.quality.flat_baseline_error);
            assert!(b < 0.7 * exact.quality.flat_baseline_error, "exhaustive {b}");
            assert!(a < 1.25 * b + 0.02, "patchmatch {a} vs exhaustive {b}");
        }
    }

    #[test]
    fn bad_master_tiles_are_clear_errors() {
        let photo = RgbImage::new(100, 80);
        let err = crop_master_tile(&photo, [90, 10, 20, 20]).unwrap_err().to_string();
        assert!(err.contains("not inside") && err.contains("100x80"), "{err}");
        let err = crop_master_tile(&photo, [10, 10, 0, 20]).unwrap_err().to_string();
        assert!(err.contains("empty"), "{err}");
        let err = crop_master_tile(&photo, [10, 10, 4, 4]).unwrap_err().to_string();
        assert!(err.contains("too small"), "{err}");
        assert!(crop_master_tile(&photo, [u32::MAX, 0, 16, 16]).is_err());
        assert_eq!(crop_master_tile(&photo, [84, 64, 16, 16]).unwrap().width, 16);

        let integ = integrator();
        let ex = exemplar("leather_grain");
        let settings = SynthesisSettings::default();
        let err = synthesize(&RgbImage::new(4, 4), &BRDF, &integ, &ex, &settings).unwrap_err().to_string();
        assert!(err.contains("at least"), "{err}");
        let mut nan = RgbImage::from_pixels(16, 16, vec![[0.2, 0.2, 0.2]; 256]);
        nan.pixels[37] = [f32::NAN, 0.0, 0.0];
        let err = synthesize(&nan, &BRDF, &integ, &ex, &settings).unwrap_err().to_string();
        assert!(err.contains("NaN") && err.contains("(5, 2)"), "{err}");
        let err = synthesize(&RgbImage::new(16, 16), &BRDF, &integ, &ex, &settings).unwrap_err().to_string();
        assert!(err.contains("black"), "{err}");
        let bad_brdf = Brdf { roughness: f32::NAN, ..BRDF };
        let grey = RgbImage::from_pixels(16, 16, vec![[0.2, 0.2, 0.2]; 256]);
        assert!(synthesize(&grey, &bad_brdf, &integ, &ex, &settings).is_err());
    }

    /// Mean |n(p) - n(p + e)| over the pairs that cross the wrap-around edge, over the interior
    /// pairs, for e = +x and +y: (seam x, interior x, seam y, interior y).
    fn seam_stats(n: &[Vec3], w: usize, h: usize) -> (f32, f32, f32, f32) {
        let d = |a: usize, b: usize| (n[a] - n[b]).length();
        let (mut sx, mut ix, mut sy, mut iy) = (0.0, 0.0, 0.0, 0.0);
        for y in 0..h {
            for x in 0..w {
                let p = y * w + x;
                let right = y * w + (x + 1) % w;
                let down = ((y + 1) % h) * w + x;
                if x == w - 1 { sx += d(p, right) / h as f32 } else { ix += d(p, right) / ((w - 1) * h) as f32 }
                if y == h - 1 { sy += d(p, down) / w as f32 } else { iy += d(p, down) / ((h - 1) * w) as f32 }
            }
        }
        (sx, ix, sy, iy)
    }

    #[test]
    fn larger_texture_tiles_seamlessly_and_is_not_a_repeat() {
        // A 128x128 crop of a leather map stands in for a synthesised master tile (it does not tile).
        let ex = exemplar("leather_pebble");
        let (mw, mh) = (128, 128);
        let (tn, to) = ex.window(37, 101, mw, mh).unwrap();
        let (msx, mix, msy, miy) = seam_stats(&tn, mw, mh);
        let t = synthesize_tileable(mw, mh, &tn, &to, &TilingSettings::default()).unwrap();
        let n = t.size;
        assert_eq!(n, 256);
        let (sx, ix, sy, iy) = seam_stats(&t.normals, n, n);
        // Shift of every output pixel's source, modulo the master tile: one class everywhere is a
        // plain repetition.
        let mut classes = std::collections::HashMap::new();
        for (p, &(cx, cy)) in t.source.iter().enumerate() {
            let (x, y) = ((p % n) as i64, (p / n) as i64);
            let k = ((i64::from(cx) - x).rem_euclid(mw as i64), (i64::from(cy) - y).rem_euclid(mh as i64));
            *classes.entry(k).or_insert(0usize) += 1;
        }
        let top = *classes.values().max().unwrap() as f32 / (n * n) as f32;
        let big = classes.values().filter(|&&c| c >= 64).count();
        eprintln!(
            "seams/interior: master {:.2} {:.2}, tileable {:.2} {:.2}; largest coherent class {:.3}, {big} classes >= 64 px; \
             RMS slope {:.3} vs master {:.3}",
            msx / mix, msy / miy, sx / ix, sy / iy, top, rms_slope(&t.normals), rms_slope(&tn)
        );
        // The crop's own wrap seam is much worse than its interior (the statistic can tell);
        // the synthesised texture's seams look like its interior.
        assert!(msx / mix > 2.0 && msy / miy > 2.0);
        assert!((0.67..1.5).contains(&(sx / ix)) && (0.67..1.5).contains(&(sy / iy)), "seams {sx}/{ix}, {sy}/{iy}");
        assert!(top < 0.5, "one copy offset covers {top} of the texture");
        assert!(big >= 8, "only {big} coherent pieces");
        assert!((rms_slope(&t.normals) / rms_slope(&tn) - 1.0).abs() < 0.1);
        // Output pixels stay close to the master pixels they were matched to (blending at seams
        // and the slope matching move them), and the slopes keep the master's distribution and
        // mean normal; with zero_mean_slope the mean normal is +z.
        let off: f32 = t.source.iter().enumerate().map(|(p, &(cx, cy))| angle_deg(t.normals[p], tn[cy as usize * mw + cx as usize])).sum::<f32>() / (n * n) as f32;
        let tv = slope_tv_distance(&t.normals, &tn);
        let unmatched = synthesize_tileable(mw, mh, &tn, &to, &TilingSettings { match_slopes: false, ..TilingSettings::default() }).unwrap();
        let tv_unmatched = slope_tv_distance(&unmatched.normals, &tn);
        let zero = synthesize_tileable(mw, mh, &tn, &to, &TilingSettings { zero_mean_slope: true, ..TilingSettings::default() }).unwrap();
        eprintln!(
            "mean angle from the matched master pixel {off:.2} deg; slope TV from the master {tv:.3} ({tv_unmatched:.3} unmatched); \
             mean normal {:.2} deg from the master's (master {:.2} deg from +z), zero-mean texture {:.2} deg from +z",
            angle_deg(mean_normal(&t.normals), mean_normal(&tn)), angle_deg(mean_normal(&tn), Vec3::Z), angle_deg(mean_normal(&zero.normals), Vec3::Z)
        );
        assert!(off < 5.0, "mean angle from the matched master pixel {off} deg");
        assert!(tv < 0.03 && tv < tv_unmatched, "slope TV {tv} from the master ({tv_unmatched} unmatched)");
        assert!(angle_deg(mean_normal(&t.normals), mean_normal(&tn)) < 0.3);
        assert!(angle_deg(mean_normal(&zero.normals), Vec3::Z) < 0.5);
        // Without blending and matching: a plain copy, up to one slope shift for the whole texture.
        let plain = TilingSettings { blend: false, match_slopes: false, zero_mean_slope: true, ..TilingSettings::default() };
        let copy = synthesize_tileable(mw, mh, &tn, &to, &plain).unwrap();
        let shift = |p: usize| {
            let (cx, cy) = copy.source[p];
            let (a, b) = (slope(copy.normals[p]), slope(tn[cy as usize * mw + cx as usize]));
            (a.0 - b.0, a.1 - b.1)
        };
        let s0 = shift(0);
        for (p, &(cx, cy)) in copy.source.iter().enumerate() {
            let s = shift(p);
            assert!((s.0 - s0.0).abs() < 1e-3 && (s.1 - s0.1).abs() < 1e-3, "pixel {p}: slope shift {s:?} vs {s0:?}");
            assert_eq!(copy.occlusion[p], to[cy as usize * mw + cx as usize]);
        }
        // Bad input is an error.
        assert!(synthesize_tileable(mw, mh, &tn[1..], &to, &TilingSettings::default()).is_err());
        assert!(synthesize_tileable(2, 2, &tn[..4], &to[..4], &TilingSettings::default()).is_err());
    }

    #[test]
    fn sliced_transport_moves_slopes_onto_the_target_distribution() {
        use swatch::mesostructure::tiling::match_slope_distribution;
        // Gaussian slopes N(0, 0.2^2 I) moved onto N((0.1, -0.05), diag(0.3^2, 0.1^2)): the
        // result has the target's mean and standard deviations (the optimal map of Gaussians is
        // linear), and a texture that already has the target's slopes is left where it is.
        let mut rng = swatch::synth::SplitMix64(9);
        let mut gauss = || {
            let (u, v) = (rng.uniform().max(1e-12), rng.uniform());
            ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
        };
        let from_slope = |x: f32, y: f32| Vec3::new(x, y, 1.0).normalize();
        let src: Vec<Vec3> = (0..20000).map(|_| from_slope(0.2 * gauss(), 0.2 * gauss())).collect();
        let target: Vec<Vec3> = (0..8000).map(|_| from_slope(0.1 + 0.3 * gauss(), -0.05 + 0.1 * gauss())).collect();
        let out = match_slope_distribution(&src, &target, 16);
        let stats = |n: &[Vec3]| {
            let s: Vec<(f32, f32)> = n.iter().map(|&v| slope(v)).collect();
            let m = |f: &dyn Fn(&(f32, f32)) -> f32| s.iter().map(f).sum::<f32>() / s.len() as f32;
            let (mx, my) = (m(&|v| v.0), m(&|v| v.1));
            (mx, my, m(&|v| (v.0 - mx).powi(2)).sqrt(), m(&|v| (v.1 - my).powi(2)).sqrt())
        };
        let (mx, my, sx, sy) = stats(&out);
        eprintln!("after transport: mean ({mx:.4}, {my:.4}), sd ({sx:.4}, {sy:.4}); TV to target {:.3}, before {:.3}",
            slope_tv_distance(&out, &target), slope_tv_distance(&src, &target));
        assert!((mx - 0.1).abs() < 0.01 && (my + 0.05).abs() < 0.01, "mean ({mx}, {my})");
        assert!((sx / 0.3 - 1.0).abs() < 0.05 && (sy / 0.1 - 1.0).abs() < 0.05, "sd ({sx}, {sy})");
        assert!(slope_tv_distance(&out, &target) < 0.05);
        // Rank-preserving: a slope field with the target's own values does not move.
        let same = match_slope_distribution(&target, &target, 16);
        let worst = same.iter().zip(&target).map(|(a, b)| (*a - *b).length()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "the target itself moved by {worst}");
        assert_eq!(match_slope_distribution(&src, &[], 16), src);
    }

    #[test]
    fn package_files_are_written() {
        let integ = integrator();
        let ex = exemplar("leather_grain");
        let (w, h) = (56, 40); // not square, so a swapped axis would show
        let (tn, to) = ex.window(0, 0, w, h).unwrap();
        let tile = photo(&integ, &tn, &to, w, h);
        let settings = SynthesisSettings { source_size: 128, large_size: 96, ..SynthesisSettings::default() };
        let m = synthesize(&tile, &BRDF, &integ, &ex, &settings).unwrap();
        let dir = scratch("meso-package");
        write_mesostructure(&dir, &m, &BRDF, &integ).unwrap();
        let normal = swatch::io::read_radiance(&dir.join("normal.exr")).unwrap();
        assert_eq!((normal.width, normal.height), (96, 96));
        for (p, n) in normal.pixels.iter().zip(&m.large.normals) {
            assert!((Vec3::from(*p) - *n).length() < 1e-6);
        }
        let png = image::open(dir.join("normal.png")).unwrap().to_rgb8();
        assert_eq!(png.dimensions(), (96, 96));
        for (p, n) in png.pixels().zip(&m.large.normals) {
            for k in 0..3 {
                let decoded = f32::from(p.0[k]) / 255.0 * 2.0 - 1.0;
                assert!((decoded - n[k]).abs() <= 1.0 / 255.0 + 1e-6, "png {:?} vs {n}", p.0);
            }
        }
        // The master tile's own maps, registered to the photo crop.
        let master = swatch::io::read_radiance(&dir.join("master_normal.exr")).unwrap();
        assert_eq!((master.width, master.height), (w, h));
        for (p, n) in master.pixels.iter().zip(&m.tile_normals) {
            assert!((Vec3::from(*p) - *n).length() < 1e-6);
        }
        let mocc = swatch::io::read_radiance(&dir.join("master_specular_occlusion.exr")).unwrap();
        assert!(mocc.pixels.iter().zip(&m.tile_occlusion).all(|(p, o)| (p[0] - o).abs() < 1e-6));
        assert_eq!(image::open(dir.join("master_normal.png")).unwrap().to_rgb8().dimensions(), (w as u32, h as u32));
        let occ = swatch::io::read_radiance(&dir.join("specular_occlusion.exr")).unwrap();
        for (p, o) in occ.pixels.iter().zip(&m.large.occlusion) {
            assert!(p.iter().all(|v| (v - o).abs() < 1e-6), "{p:?} vs {o}");
        }
        let preview = image::open(dir.join("mesostructure_preview.png")).unwrap().to_rgb8();
        assert_eq!(preview.dimensions().0, swatch::mesostructure::output::PREVIEW_SIZE as u32);
        assert!(preview.pixels().any(|p| p.0[0] > 100), "preview is black");
        // A folder that does not exist is an error naming it.
        let err = write_mesostructure(&dir.join("missing"), &m, &BRDF, &integ).unwrap_err().to_string();
        assert!(err.contains("missing"), "{err}");
    }
}
