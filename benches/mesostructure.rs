//! Mesostructure synthesis timings and quality: a 128x128 master tile (a flat front-facing
//! patch rendered with a shipped exemplar's normals under the bundled sample probe) matched
//! against a 256x256 source tile, at 15x15 and 3x3, by the default PatchMatch-style search; the
//! exact OpenCV `matchTemplate` search beside it on a smaller tile (it is too slow for 128x128);
//! and the larger 256x256 tileable texture. `cargo bench --bench mesostructure [-- FILTER]`;
//! with `MESO_OUT=DIR` each case's package files go to `DIR/<case number>/`.
//! Wall-clock on this machine, one run each after the probe is prepared.

use std::path::Path;
use std::time::Instant;

use swatch::brdf::Brdf;
use swatch::image::RgbImage;
use swatch::mesostructure::source::render_flat;
use swatch::mesostructure::{default_calib_dir, load, synthesize, MesoExemplar, Neighbourhood, Search, SynthesisSettings};
use swatch::probe::{load_probe, ProbeLayout};
use swatch::render::Integrator;

/// The exemplar's texels `[x0, x0 + w) x [y0, y0 + h)` rendered as a flat front-facing patch.
fn photo(integ: &Integrator, brdf: &Brdf, ex: &MesoExemplar, x0: i64, y0: i64, w: usize, h: usize) -> RgbImage {
    let (n, o) = ex.window(x0, y0, w, h).expect("window inside the exemplar");
    render_flat(integ, brdf, w, h, &n, &o).expect("render")
}

/// What one capture of `../shared/data/meso_devset` needs: its true BRDF, probe, master tile,
/// true master-tile normals, and the random-crop baseline of issue 12.
struct DevCase {
    name: String,
    brdf: Brdf,
    px_per_texel: f64,
    integ: Integrator,
    tile: RgbImage,
    truth_n: Vec<glam::Vec3>,
    exemplar: MesoExemplar,
    tv_crop: f64,
}

fn dev_case(dir: &Path) -> DevCase {
    use swatch::mesostructure::stats::slope_tv_distance;
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("?").to_string();
    let spec = swatch::capture::CaptureSpec::load(&dir.join("capture.toml")).expect("capture.toml");
    let ms = spec.mesostructure.expect("[mesostructure]");
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).expect("truth.json")).expect("truth.json");
    let f = |k: &str| truth[k].as_f64().expect("truth field") as f32;
    let rho_d = truth["diffuse_albedo"].as_array().expect("rho_d");
    let brdf = Brdf {
        diffuse_albedo: std::array::from_fn(|k| rho_d[k].as_f64().expect("rho_d") as f32),
        specular_albedo: f("specular_albedo"),
        roughness: f("roughness"),
    };
    let px_per_texel = truth["mesostructure"]["photo_px_per_texel"].as_f64().unwrap_or(f64::NAN);
    let photo = swatch::io::read_radiance(&dir.join("exemplar.exr")).expect("exemplar.exr");
    let (probe, _) = load_probe(&dir.join("probe.exr"), ProbeLayout::Equirect { yaw_deg: spec.probe.yaw_deg }).expect("probe");
    let integ = Integrator::new(&probe);
    let tile = swatch::mesostructure::crop_master_tile(&photo, ms.master_tile).expect("master tile");
    let truth_img = swatch::io::read_radiance(&dir.join("truth_normal.exr")).expect("truth_normal.exr");
    let truth_n: Vec<glam::Vec3> = truth_img.pixels.iter().map(|&p| glam::Vec3::from(p).normalize_or(glam::Vec3::Z)).collect();
    let exemplar = load(&default_calib_dir(), &ms.exemplar).expect("exemplar");
    // Baseline: random crops of the right exemplar (1:1), which never look at the photo.
    let mut rng = swatch::synth::SplitMix64(11);
    let (tw, th) = (tile.width, tile.height);
    let crops = 16;
    let mut tv_crop = 0.0;
    for _ in 0..crops {
        let x0 = (rng.uniform() * (exemplar.width - tw) as f64) as i64;
        let y0 = (rng.uniform() * (exemplar.height - th) as f64) as i64;
        tv_crop += slope_tv_distance(&exemplar.window(x0, y0, tw, th).expect("window").0, &truth_n) / crops as f64;
    }
    DevCase { name, brdf, px_per_texel, integ, tile, truth_n, exemplar, tv_crop }
}

/// Prints issue 12's figures of a synthesised master tile and tileable texture against the truth.
fn report(c: &DevCase, tile_n: &[glam::Vec3], texture: &[glam::Vec3], rerender: f64, flat: f64, resampled_by: f64) {
    use swatch::mesostructure::stats::{angle_deg, distinct_normals, edge_statistic, mean_normal, rms_slope, slope_tv_distance};
    let (tw, th) = (c.tile.width, c.tile.height);
    let n = (texture.len() as f64).sqrt() as usize;
    let rms_t = rms_slope(&c.truth_n);
    println!(
        "{:<22} TV tile {:.3} texture {:.3} (random crop {:.3}) | RMS slope tile {:.2}x texture {:.2}x (truth {rms_t:.3}) | \
         tilt tile {:.1} texture {:.1} deg (truth {:.1}; texture {:.1} deg from the truth's mean normal) | re-render {rerender:.3} / flat {flat:.3} = {:.2} | \
         edge tile {:.2} texture {:.2} truth {:.2} | distinct {}/{} | scale {resampled_by:.2} (true {})",
        c.name,
        slope_tv_distance(tile_n, &c.truth_n),
        slope_tv_distance(texture, &c.truth_n),
        c.tv_crop,
        rms_slope(tile_n) / rms_t,
        rms_slope(texture) / rms_t,
        angle_deg(mean_normal(tile_n), glam::Vec3::Z),
        angle_deg(mean_normal(texture), glam::Vec3::Z),
        angle_deg(mean_normal(&c.truth_n), glam::Vec3::Z),
        angle_deg(mean_normal(texture), mean_normal(&c.truth_n)),
        rerender / flat,
        edge_statistic(tw, th, tile_n),
        edge_statistic(n, n, texture),
        edge_statistic(tw, th, &c.truth_n),
        distinct_normals(texture),
        texture.len(),
        c.px_per_texel,
    );
}

/// One capture synthesised with its true BRDF (the synthesis alone).
fn devset_case(dir: &Path, out: Option<&Path>) {
    let c = dev_case(dir);
    let t = Instant::now();
    let m = synthesize(&c.tile, &c.brdf, &c.integ, &c.exemplar, &SynthesisSettings::default()).expect("synthesis");
    let secs = t.elapsed().as_secs_f64();
    let q = &m.quality;
    report(&c, &m.tile_normals, &m.large.normals, q.rerender_error.into(), q.flat_baseline_error.into(), q.scale.factor.into());
    let tm = &m.timings;
    println!(
        "{:<22} {secs:.2} s (source + scale + orientation {:.2} (orientation {:.2}), matching {:.2} (PCA candidates {:.2}), texture {:.2}, \
         quality {:.2}); texture-vs-tile TV {:.3}",
        "",
        tm.source_ms / 1e3,
        tm.orientation_ms / 1e3,
        tm.matching_ms / 1e3,
        tm.candidates_ms / 1e3,
        tm.large_ms / 1e3,
        tm.quality_ms / 1e3,
        q.texture_tv_distance
    );
    let o = &q.orientation;
    println!(
        "{:<22} orientation: measured {:.1} deg, rotated by {:.1} (exemplar anisotropy {:.3}, photo {:.3}, lighting {:.3})",
        "", o.measured_deg, o.rotation_deg, o.exemplar_anisotropy, o.photo_anisotropy, o.lighting_anisotropy
    );
    for w in &m.warnings {
        println!("  warning: {w}");
    }
    if let Some(out) = out {
        let d = out.join(&c.name);
        std::fs::create_dir_all(&d).expect("output folder");
        swatch::mesostructure::write_mesostructure(&d, &m, &c.brdf, &c.integ).expect("package files");
    }
}

/// One capture through the whole pipeline (`swatch process`: estimated BRDF), its package's
/// `master_normal.exr` and `normal.exr` measured against the truth, and the estimate's m.
fn devset_pipeline_case(dir: &Path, out: &Path) {
    let c = dev_case(dir);
    let t = Instant::now();
    let r = swatch::process::process_capture(dir, &out.join(&c.name), &swatch::process::ProcessSettings::default()).expect("process");
    let secs = t.elapsed().as_secs_f64();
    let read = |f: &str| -> Vec<glam::Vec3> {
        swatch::io::read_radiance(&r.package.join(f)).expect(f).pixels.iter().map(|&p| glam::Vec3::from(p)).collect()
    };
    let material: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(r.package.join("material.json")).expect("material.json")).expect("json");
    let q = &material["mesostructure"]["quality"];
    let g = |k: &str| q[k].as_f64().unwrap_or(f64::NAN);
    report(&c, &read("master_normal.exr"), &read("normal.exr"), g("rerender_error"), g("flat_baseline_error"), g("exemplar_resampled_by"));
    let b = &r.brdf;
    println!(
        "{:<22} estimated (apparent) m {:.4} (truth {:.3}, {:+.0} %), rho_s {:.4} (truth {:.3}), rho_d {:.3?} (truth {:.3?}); process {secs:.1} s",
        "",
        b.roughness,
        c.brdf.roughness,
        100.0 * (b.roughness / c.brdf.roughness - 1.0),
        b.specular_albedo,
        c.brdf.specular_albedo,
        b.diffuse_albedo,
        c.brdf.diffuse_albedo
    );
    for w in r.warnings.iter().filter(|w| w.starts_with("mesostructure")) {
        println!("  warning: {w}");
    }
    // Issue 12 point 5: the microfacet BRDF fitted with the mesostructure (the package's
    // normal maps were synthesised with it).
    let jb = &material["mesostructure"]["brdf"];
    let jm = jb["roughness_microfacet"].as_f64().unwrap_or(f64::NAN);
    let js = jb["specular_albedo_microfacet"].as_f64().unwrap_or(f64::NAN);
    println!(
        "{:<22} microfacet m {jm:.4} ({:+.0} %), rho_s {js:.4} (truth {:.3}) fitted with the mesostructure",
        "",
        100.0 * (jm / f64::from(c.brdf.roughness) - 1.0),
        c.brdf.specular_albedo
    );
}

fn main() {
    let filter = std::env::args().nth(1).filter(|a| !a.starts_with('-'));
    let out = std::env::var_os("MESO_OUT").map(std::path::PathBuf::from);
    let devset = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/meso_devset");
    if filter.as_deref().is_none_or(|f| "devset-pipeline".contains(f)) {
        if devset.is_dir() {
            let mut dirs: Vec<_> = std::fs::read_dir(&devset).expect("meso_devset").flatten().map(|e| e.path()).filter(|p| p.join("capture.toml").is_file()).collect();
            dirs.sort();
            println!("meso_devset, synthesis with the true BRDF of truth.json (targets: TV <= random crop, RMS slope within 10 %, tilt < 2 deg, re-render < 0.5 flat, <= 3 s)");
            for d in &dirs {
                devset_case(d, out.as_deref());
            }
            if filter.as_deref() == Some("devset-pipeline") {
                let tmp = std::env::temp_dir().join(format!("swatch-meso-devset-{}", std::process::id()));
                let out_dir = out.clone().unwrap_or(tmp);
                println!("meso_devset through swatch process (estimated BRDF; packages in {})", out_dir.display());
                for d in &dirs {
                    devset_pipeline_case(d, &out_dir);
                }
            }
        } else {
            println!("skipping the meso_devset cases: {} is absent", devset.display());
        }
        if filter.is_some() {
            return;
        }
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture/probe.exr");
    let (raw, _) = load_probe(&path, ProbeLayout::Equirect { yaw_deg: 0.0 }).expect("probe");
    let yaw = swatch::probe::yaw_placing_brightest_at(&raw.image, 165.0);
    let (probe, _) = load_probe(&path, ProbeLayout::Equirect { yaw_deg: yaw }).expect("probe");
    let integ = Integrator::new(&probe);
    let brdf = Brdf { diffuse_albedo: [0.30, 0.12, 0.08], specular_albedo: 0.05, roughness: 0.08 };
    println!("{:<44} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8} {:>7}", "case", "source s", "match s", "large s", "match", "rerend", "flat", "scale");
    let cases: Vec<(&str, &str, Neighbourhood, Search, usize)> = vec![
        ("leather_pebble 128 px, 15x15, patchmatch", "leather_pebble", Neighbourhood::Px15, Search::PatchMatch, 128),
        ("leather_pebble 128 px, 3x3, patchmatch", "leather_pebble", Neighbourhood::Px3, Search::PatchMatch, 128),
        ("fine_grain 128 px, 3x3, patchmatch", "fine_grain", Neighbourhood::Px3, Search::PatchMatch, 128),
        ("leather_pebble 32 px, 15x15, patchmatch", "leather_pebble", Neighbourhood::Px15, Search::PatchMatch, 32),
        ("leather_pebble 32 px, 15x15, exhaustive", "leather_pebble", Neighbourhood::Px15, Search::Exhaustive, 32),
        ("leather_pebble 32 px, 3x3, patchmatch", "leather_pebble", Neighbourhood::Px3, Search::PatchMatch, 32),
        ("leather_pebble 32 px, 3x3, exhaustive", "leather_pebble", Neighbourhood::Px3, Search::Exhaustive, 32),
    ];
    for (case, (label, name, nb, search, size)) in cases.into_iter().enumerate() {
        if filter.as_deref().is_some_and(|f| !label.contains(f)) {
            continue;
        }
        let ex = load(&default_calib_dir(), name).expect("exemplar");
        let tile = photo(&integ, &brdf, &ex, 300, 300, size, size);
        let settings = SynthesisSettings { neighbourhood: nb, search, source_size: 256, ..SynthesisSettings::default() };
        let t = Instant::now();
        let m = synthesize(&tile, &brdf, &integ, &ex, &settings).expect("synthesis");
        let total = t.elapsed().as_secs_f64();
        let q = &m.quality;
        let tm = &m.timings;
        println!(
            "{label:<44} {:>9.2} {:>9.2} {:>9.2} {:>8.3} {:>8.3} {:>8.3} {:>7.2}   (total {total:.2} s, {} px/s matching)",
            tm.source_ms / 1e3,
            tm.matching_ms / 1e3,
            tm.large_ms / 1e3,
            q.match_error,
            q.rerender_error,
            q.flat_baseline_error,
            q.scale_ratio,
            ((size * size) as f64 / (tm.matching_ms / 1e3)).round()
        );
        for w in &m.warnings {
            println!("  warning: {w}");
        }
        if let Some(dir) = &out {
            let dir = dir.join(case.to_string());
            std::fs::create_dir_all(&dir).expect("output folder");
            swatch::mesostructure::write_mesostructure(&dir, &m, &brdf, &integ).expect("package files");
            swatch::io::write_png_srgb(&dir.join("master_tile.png"), &tile, 0.5).expect("master tile");
        }
    }
    println!("columns: stage times (source tile render, master-tile matching, 256x256 tileable texture), \
              match = relative matching error, rerend = re-render relative RMS (log space), flat = the same for a flat surface, \
              scale = photo/source texture-scale ratio");
}

