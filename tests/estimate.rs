//! The estimator against known parameters: synthetic exemplars of several shapes rendered by
//! swatch itself (Table 3 parameter grid, shot noise, box-filtered pixels) and the dev set
//! rendered by an independent path tracer (needs ../shared).

use crate::need_shared;
use std::path::Path;
use swatch::brdf::Brdf;
use swatch::estimate::{estimate, Estimate, EstimatorSettings, Method, Speed};
use swatch::probe::{load_probe, Probe, ProbeLayout};
use swatch::render::shapes::{render_shape_supersampled, Shape};
use swatch::render::Integrator;

/// A probe with its brightest texel turned to camera azimuth 150 degrees (behind the
/// photographer's right shoulder), so the highlight sits on the exemplar's front.
fn staged_probe(path: &Path) -> Probe {
    let raw = swatch::io::read_radiance(path).expect("probe");
    let yaw = swatch::probe::yaw_placing_brightest_at(&raw, 150.0);
    load_probe(path, ProbeLayout::Equirect { yaw_deg: yaw }).expect("probe").0
}

pub(crate) fn sample_probe() -> Probe {
    staged_probe(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture/probe.exr"))
}

/// Renders `truth` on `shape` (2x2 supersampled pixels, 1000 photons at the median pixel)
/// and estimates it back with the default settings.
fn round_trip(probe: &Probe, truth: &Brdf, shape: &str, size: usize, seed: u64) -> Estimate {
    let integ = Integrator::new(probe);
    let (mut photo, mask) = render_shape_supersampled(&integ, truth, &Shape::named(shape).expect("shape"), size, 2);
    swatch::synth::add_shot_noise(&mut photo, &mask, 1000.0, seed);
    let settings = EstimatorSettings::preset(Method::Robust, Speed::Default);
    estimate(&photo, &mask, None, &integ, &settings, Path::new("synthetic")).expect("estimate")
}

fn report(label: &str, est: &Brdf, truth: &Brdf) -> (f32, f32, f32) {
    let d = (0..3).map(|k| (est.diffuse_albedo[k] - truth.diffuse_albedo[k]).abs()).fold(0.0, f32::max);
    let s = (est.specular_albedo - truth.specular_albedo).abs();
    let m = (est.roughness - truth.roughness).abs() / truth.roughness;
    eprintln!(
        "{label}: rho_d err {d:.4} rho_s {:.4} (truth {:.3}) m {:.4} (truth {:.3}, rel err {m:.2})",
        est.specular_albedo, truth.specular_albedo, est.roughness, truth.roughness
    );
    (d, s, m)
}

// Table 3 rows 1, 5 and 9 under the bundled sunset probe (a weak sun, 905 against a median of
// 0.48), 384 px ellipsoid. Measured with the default setting: max-channel rho_d error <= 0.003,
// rho_s <= 0.0015, m 0.0139 for 0.01 (the sharpest lobe is the hardest: 0.39 relative), 0.057
// for 0.05, 0.105 for 0.1. Bounds: rho_d and rho_s about 5x the measurement and inside the
// paper's own Table 3 errors (rho_d up to 0.0265, rho_s 0.010); m at 1.5x the worst case.
#[test]
fn recovers_table3_rows_on_an_ellipsoid_without_shared_data() {
    let probe = sample_probe();
    for (i, (rd, rs, m)) in [([0.3, 0.05, 0.05], 0.06, 0.01), ([0.5, 0.1, 0.1], 0.04, 0.05), ([0.7, 0.2, 0.2], 0.02, 0.1)]
        .into_iter()
        .enumerate()
    {
        let truth = Brdf { diffuse_albedo: rd, specular_albedo: rs, roughness: m };
        let est = round_trip(&probe, &truth, "ellipsoid", 384, 100 + i as u64);
        let (d, s, mr) = report(&format!("row {}", 4 * i + 1), &est.brdf, &truth);
        assert!(d < 0.015, "rho_d error {d}");
        assert!(s < 0.01, "rho_s error {s}");
        assert!(mr < 0.6, "roughness relative error {mr}");
        assert!(est.highlight_observed);
        assert!(est.profile_loss.iter().all(|[m, l]| m.is_finite() && l.is_finite()));
    }
}

#[test]
fn shapes_and_probes_agree_on_one_material() {
    let shared = need_shared!();
    // Table 3 row 2 under several real probes, on three shapes.
    let truth = Brdf { diffuse_albedo: [0.3, 0.05, 0.05], specular_albedo: 0.06, roughness: 0.05 };
    let mut worst = (0.0f32, 0.0f32, 0.0f32);
    // (A box shows three normals: no shape-agnostic cue can work on it, so it is not here.)
    for (probe_name, shape) in [("forest", "ellipsoid"), ("lobby", "sphere"), ("park_repaired", "ellipsoid"), ("sky", "sphere")] {
        let probe = staged_probe(&shared.join("data/hdri").join(format!("{probe_name}.exr")));
        let est = round_trip(&probe, &truth, shape, 256, 7);
        let (d, s, m) = report(&format!("{probe_name}/{shape}"), &est.brdf, &truth);
        worst = (worst.0.max(d), worst.1.max(s), worst.2.max(m));
    }
    eprintln!("worst: {worst:?}");
    assert!(worst.0 < 0.03, "rho_d {worst:?}");
    // Measured: rho_d <= 0.011, rho_s <= 0.0203 and m within 41 % (all under sky.exr, whose
    // 6.6e4 sun makes a small, pixel-averaged highlight on a 256 px sphere); the others within
    // 0.004, 0.004 and 8 %.
    assert!(worst.1 < 0.03, "rho_s {worst:?}");
    assert!(worst.2 < 0.5, "m {worst:?}");
}

#[test]
fn a_matte_exemplar_skips_the_specular_search_and_says_so() {
    let probe = sample_probe();
    let truth = Brdf { diffuse_albedo: [0.2, 0.4, 0.6], specular_albedo: 0.0, roughness: 0.3 };
    let integ = Integrator::new(&probe);
    let shape = Shape::named("sphere").expect("shape");
    let (mut photo, mask) = render_shape_supersampled(&integ, &Brdf { ..truth }, &shape, 200, 1);
    swatch::synth::add_shot_noise(&mut photo, &mask, 1000.0, 3);
    // A Lambertian exemplar: no Fresnel tail either.
    let lambert = {
        let mut p = photo.clone();
        let plan = integ.specular_plan(0.3);
        for (i, px) in p.pixels.iter_mut().enumerate() {
            let (x, y) = (i % 200, i / 200);
            let (u, v) = (2.0 * (x as f32 + 0.5) / 200.0 - 1.0, 1.0 - 2.0 * (y as f32 + 0.5) / 200.0);
            if let Some(n) = shape.normal_at(u, v) {
                let b = plan.shade(n);
                let cb = b.cs_b;
                for k in 0..3 {
                    *px.get_mut(k).expect("channel") = (px[k] - cb[k]).max(0.0);
                }
            }
        }
        p
    };
    let settings = EstimatorSettings::preset(Method::Robust, Speed::Default);
    let est = estimate(&lambert, &mask, None, &integ, &settings, Path::new("matte")).expect("estimate");
    assert!(!est.highlight_observed, "found a highlight in a matte exemplar: {:?}", est.brdf);
    assert!(est.warnings.iter().any(|w| w.contains("no highlight")), "{:?}", est.warnings);
    assert_eq!(est.brdf.specular_albedo, 0.0);
    let d = (0..3).map(|k| (est.brdf.diffuse_albedo[k] - truth.diffuse_albedo[k]).abs()).fold(0.0, f32::max);
    // Measured 0.07 (blue 0.67 for 0.6): without a highlight the albedo's overall scale rests on
    // the brightest diffuse colours alone (a known weakness, noted in the README).
    assert!(d < 0.1, "rho_d {:?}", est.brdf.diffuse_albedo);
}

/// The dev set: ten captures path-traced by Mitsuba 3 from the conventions.md model, with
/// interreflections, self-shadowing, Monte Carlo and shot noise, one of them perspective and
/// one normal-mapped. Measured with the default setting (this commit): max-channel rho_d error
/// at most 0.042, rho_s at most 0.047 (vase under hall, whose dominant light is nearly
/// overhead and barely reflected), m within 0.04 of the truth except blob (0.02 -> 0.006, many
/// small highlights of several lights). Bounds allow for run-to-run differences of the search
/// between settings (see the benchmark); the means are the regression guard.
#[test]
fn dev_set_errors_stay_within_measured_bounds() {
    let shared = need_shared!();
    let mut dirs: Vec<_> = std::fs::read_dir(shared.join("data/devset"))
        .expect("devset")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("truth.json").is_file())
        .collect();
    dirs.sort();
    assert_eq!(dirs.len(), 10);
    let settings = EstimatorSettings::preset(Method::Robust, Speed::Default);
    let (mut sd, mut ss, mut sm) = (0.0f32, 0.0f32, 0.0f32);
    for dir in &dirs {
        let t: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).expect("truth")).expect("json");
        let f = |v: &serde_json::Value| v.as_f64().expect("number") as f32;
        let rd = t["diffuse_albedo"].as_array().expect("rho_d");
        let truth = Brdf {
            diffuse_albedo: [f(&rd[0]), f(&rd[1]), f(&rd[2])],
            specular_albedo: f(&t["specular_albedo"]),
            roughness: f(&t["roughness"]),
        };
        let photo = swatch::io::read_radiance(&dir.join("exemplar.exr")).expect("exemplar");
        let mask = swatch::io::read_mask(&dir.join("mask.png")).expect("mask");
        let (probe, _) = load_probe(&dir.join("probe.exr"), ProbeLayout::Equirect { yaw_deg: 0.0 }).expect("probe");
        let integ = Integrator::new(&probe);
        let est = estimate(&photo, &mask, None, &integ, &settings, dir).expect("estimate");
        let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let (d, s, _) = report(&name, &est.brdf, &truth);
        let m = (est.brdf.roughness - truth.roughness).abs();
        assert!(d < 0.07, "{name}: rho_d error {d}");
        assert!(s < 0.07, "{name}: rho_s error {s}");
        assert!(m < 0.1, "{name}: m error {m}");
        sd += d;
        ss += s;
        sm += m;
    }
    let n = dirs.len() as f32;
    eprintln!("dev set means: rho_d {:.4} rho_s {:.4} m {:.4}", sd / n, ss / n, sm / n);
    assert!(sd / n < 0.03, "mean rho_d error {}", sd / n);
    assert!(ss / n < 0.025, "mean rho_s error {}", ss / n);
    assert!(sm / n < 0.03, "mean m error {}", sm / n);
}

/// The whole Table 3 parameter grid under park_repaired (sun behind the photographer's right
/// shoulder), 320 px ellipsoid. The paper's own errors on its grid (Table 3): mean max-channel
/// rho_d 0.0141, rho_s 0.0030, m 0.0106. swatch must do no worse on average here; measured
/// (default setting, this test): 0.0026, 0.0014, 0.0032; the worst row's m is 35 % off (row 4,
/// 0.0135 for 0.01).
#[test]
fn table3_grid_beats_the_papers_mean_errors() {
    let shared = need_shared!();
    let probe = staged_probe(&shared.join("data/hdri/park_repaired.exr"));
    let rows = [
        ([0.3, 0.05, 0.05], 0.06, 0.01),
        ([0.3, 0.05, 0.05], 0.06, 0.05),
        ([0.3, 0.05, 0.05], 0.06, 0.10),
        ([0.5, 0.1, 0.1], 0.04, 0.01),
        ([0.5, 0.1, 0.1], 0.04, 0.05),
        ([0.5, 0.1, 0.1], 0.04, 0.10),
        ([0.7, 0.2, 0.2], 0.02, 0.01),
        ([0.7, 0.2, 0.2], 0.02, 0.05),
        ([0.7, 0.2, 0.2], 0.02, 0.10),
    ];
    let (mut sd, mut ss, mut sm) = (0.0f32, 0.0f32, 0.0f32);
    for (i, (rd, rs, m)) in rows.into_iter().enumerate() {
        let truth = Brdf { diffuse_albedo: rd, specular_albedo: rs, roughness: m };
        let est = round_trip(&probe, &truth, "ellipsoid", 320, 500 + i as u64);
        let (d, s, _) = report(&format!("table 3 row {}", i + 1), &est.brdf, &truth);
        sd += d;
        ss += s;
        sm += (est.brdf.roughness - m).abs();
    }
    let n = rows.len() as f32;
    eprintln!("means: rho_d {:.4} rho_s {:.4} m {:.4}", sd / n, ss / n, sm / n);
    assert!(sd / n < 0.0141, "mean rho_d error {}", sd / n);
    assert!(ss / n < 0.0030, "mean rho_s error {}", ss / n);
    assert!(sm / n < 0.0106, "mean m error {}", sm / n);
}

/// Closed-form check of the robust fit: photo colours that ARE the analysis sphere's colours
/// at known albedos make the loss zero there, and Gauss-Newton must return to them from a
/// perturbed start.
#[test]
fn robust_fit_returns_to_exact_albedos_on_noise_free_sphere_colours() {
    use swatch::estimate::robust::{fit, PhotoCloud, RobustParams, SphereSamples};
    use swatch::render::{diffuse_basis, AnalysisSphere};
    let probe = sample_probe();
    let integ = Integrator::new(&probe);
    let params = RobustParams::default();
    let sphere = AnalysisSphere::new(44);
    let cd = diffuse_basis(&integ, &sphere.normals);
    let samples = SphereSamples::render(&integ, &sphere, &cd, 0.05, &params);
    let (rd, rs) = ([0.45f32, 0.25, 0.12], 0.05f32);
    let colours = samples.radiance(rd, rs);
    let cloud = PhotoCloud::new(&colours, 0.0, 100_000);
    let start = glam::Vec4::new(0.5, 0.22, 0.15, 0.03);
    let f = fit(&cloud, &samples, start, 1.0, &params);
    eprintln!("fit {:?} {} loss {} in {} iterations", f.diffuse_albedo, f.specular_albedo, f.loss, f.iterations);
    for k in 0..3 {
        assert!((f.diffuse_albedo[k] - rd[k]).abs() < 2e-3, "{:?}", f.diffuse_albedo);
    }
    assert!((f.specular_albedo - rs).abs() < 2e-3, "{}", f.specular_albedo);
    assert!(f.loss < 1e-2, "loss {}", f.loss);
}
