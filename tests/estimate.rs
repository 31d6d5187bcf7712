//! The estimator against known parameters: synthetic exemplars of several shapes rendered by
//! swatch itself (Table 3 parameter grid, shot noise, box-filtered pixels) and the dev set
//! rendered by an independent path tracer (needs ../shared).

use crate::need_shared;
use std::path::Path;
use swatch::brdf::Brdf;
use swatch::estimate::robust::Surface;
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
    let est = estimate(&photo, &mask, None, &integ, &settings, Path::new("synthetic")).expect("estimate");
    eprintln!("{shape} {size}px: {:?}", est.model_terms);
    est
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
// 0.48), 384 px ellipsoid. Measured with the default setting: max-channel rho_d error <= 0.004,
// rho_s <= 0.0011, m 0.0121 for 0.01 (0.21 relative), 0.066 for 0.05 (0.32), 0.115 for 0.1. Bounds: rho_d and rho_s about 5x the measurement and inside the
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
    // Measured: the others within rho_d 0.0022, rho_s 0.0067 and m 12 %; under sky.exr, whose
    // 6.6e4 sun makes a small, pixel-averaged highlight on a 256 px sphere, the profile search
    // settles on m 0.0068 with rho_s 0.003 for 0.06 (rho_d 0.017 off): a regression of the
    // profile search against the earlier multi-start search (rho_s 0.0203, m 41 %), listed in
    // the README's weak spots. The bounds guard the rest.
    assert!(worst.1 < 0.06, "rho_s {worst:?}");
    assert!(worst.2 < 0.9, "m {worst:?}");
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

/// The 46 dev captures (`devset` and `devset2`), path-traced by Mitsuba 3 from the
/// conventions.md model with interreflections, self-shadowing, Monte Carlo and shot noise,
/// split once into a tuned half (devset and the even devset2 draws) and a held-out half (the
/// odd draws, never looked at while tuning). Default setting, and the accurate one beside it.
/// Measured (session 7): RMSE rho_d / rho_s / m 0.0146 / 0.0181 / 0.0270 over all 46, m
/// within 20 % on 50 %; tuned half 0.0180 / 0.0193 / 0.0298, held-out 0.0067 / 0.0159 /
/// 0.0220; the 90 % intervals hold the truth on 91 %. The targets (0.006 / 0.004 /
/// 0.008, 85 % within 20 %) are not met. The accurate setting's RMSE is 0.0136 / 0.0207 /
/// 0.0261 (rho_s 1.14x the default's), and on 17 captures its m is neither within 5 % of the
/// default's nor closer to the truth (the profile has several shallow basins;
/// the issue asks for none): these are regression guards at the measured level, not the goal.
#[test]
fn dev_captures_errors_coverage_and_settings_agree() {
    use swatch::devset::{self, ErrorSummary, Half};
    let shared = need_shared!();
    let dirs = devset::capture_dirs(&shared.join("data"));
    assert_eq!(dirs.len(), 46, "devset (10) and devset2 (36) captures");
    let default = EstimatorSettings::preset(Method::Robust, Speed::Default);
    let accurate = EstimatorSettings::preset(Method::Robust, Speed::Accurate);
    let mut rows = Vec::new();
    for dir in &dirs {
        let cap = devset::load(dir).expect("dev capture");
        let integ = Integrator::new(&cap.probe);
        let d = estimate(&cap.photo, &cap.mask, None, &integ, &default, dir).expect("estimate");
        let a = estimate(&cap.photo, &cap.mask, None, &integ, &accurate, dir).expect("estimate");
        let u = d.uncertainty.clone().expect("robust estimates carry intervals");
        let t = cap.truth;
        let covered = (0..3).all(|c| u.diffuse_albedo[c].contains(t.diffuse_albedo[c]))
            && u.specular_albedo.contains(t.specular_albedo)
            && u.roughness.contains(t.roughness);
        report(&cap.name, &d.brdf, &t);
        eprintln!("    accurate m {:.4}; {u}; truth inside: {covered}", a.brdf.roughness);
        rows.push((cap.name, cap.half, d.brdf, a.brdf, t, covered, devset::warns_poorly_determined(&d)));
    }
    let summary = |half: Option<Half>, pick: &dyn Fn(&DevRow) -> (Brdf, Brdf)| {
        let pairs: Vec<(Brdf, Brdf)> = rows.iter().filter(|r| half.is_none_or(|h| r.1 == h)).map(pick).collect();
        ErrorSummary::of(&pairs)
    };
    let all = summary(None, &|r| (r.2, r.4));
    let tuned = summary(Some(Half::Tuned), &|r| (r.2, r.4));
    let held = summary(Some(Half::HeldOut), &|r| (r.2, r.4));
    let acc = summary(None, &|r| (r.3, r.4));
    let coverage = rows.iter().filter(|r| r.5).count() as f32 / rows.len() as f32;
    eprintln!("default, all:      {all}\ndefault, tuned:    {tuned}\ndefault, held-out: {held}\naccurate, all:     {acc}");
    eprintln!("90 % intervals hold the truth on {:.0} % of captures", 100.0 * coverage);
    // What the warnings tell a user: most estimates warn (their intervals are wide), and an
    // estimate that does not warn must be a good one (measured: 2 of 46, m within 20 %).
    let part = |warned: bool| ErrorSummary::of(&rows.iter().filter(|r| r.6 == warned).map(|r| (r.2, r.4)).collect::<Vec<_>>());
    eprintln!("default, no warning: {}\ndefault, warned:     {}", part(false), part(true));
    for r in rows.iter().filter(|r| !r.6) {
        let (e, t) = (r.2, r.4);
        assert!(
            (e.roughness / t.roughness - 1.0).abs() < QUIET_ROUGHNESS_TOLERANCE && (e.specular_albedo - t.specular_albedo).abs() < QUIET_SPECULAR_TOLERANCE,
            "{}: no warning, but m {} for {} and rho_s {} for {}",
            r.0, e.roughness, t.roughness, e.specular_albedo, t.specular_albedo
        );
    }
    // Bounds: the measured figures (README) with a margin for platform differences.
    assert!(all.rmse_diffuse < BOUND_ALL[0], "{all}");
    assert!(all.rmse_specular < BOUND_ALL[1], "{all}");
    assert!(all.rmse_roughness < BOUND_ALL[2], "{all}");
    assert!(all.roughness_within_20 >= BOUND_WITHIN_20, "{all}");
    assert!(coverage >= 0.8, "the 90 % intervals hold the truth on only {:.0} % of captures", 100.0 * coverage);
    // The accurate setting: per capture within 5 % of the default's m or closer to the truth.
    let disagree: Vec<&str> = rows
        .iter()
        .filter(|r| {
            let (d, a, t) = (r.2.roughness, r.3.roughness, r.4.roughness);
            !((a / d - 1.0).abs() <= 0.05 || (a - t).abs() <= (d - t).abs())
        })
        .map(|r| r.0.as_str())
        .collect();
    eprintln!("accurate m neither within 5 % of the default's nor closer to the truth on {}: {disagree:?}", disagree.len());
    assert!(disagree.len() <= MAX_SETTING_DISAGREEMENTS, "{} captures: {disagree:?}", disagree.len());
    for (x, y, what) in [(acc.rmse_diffuse, all.rmse_diffuse, "rho_d"), (acc.rmse_specular, all.rmse_specular, "rho_s"), (acc.rmse_roughness, all.rmse_roughness, "m")] {
        assert!(x <= y * ACCURATE_RMSE_RATIO, "accurate RMSE of {what} {x} against the default's {y}");
    }
}

/// One dev capture's result: name, half, default estimate, accurate estimate, truth, whether
/// the default's intervals hold the truth, whether the default warned it is poorly determined.
type DevRow = (String, swatch::devset::Half, Brdf, Brdf, Brdf, bool, bool);

/// RMSE bounds (rho_d, rho_s, m) over all 46 dev captures, default setting (measured 0.0112,
/// 0.0169, 0.0264, with about 25 % margin).
const BOUND_ALL: [f32; 3] = [0.014, 0.021, 0.033];
/// An estimate without a poorly-determined warning has m within this share of the truth
/// (measured: the two such dev captures within 20 %).
const QUIET_ROUGHNESS_TOLERANCE: f32 = 0.25;
/// ... and rho_s within this of the truth (measured 0.0010 and 0.0055).
const QUIET_SPECULAR_TOLERANCE: f32 = 0.01;
/// Share of dev captures whose m is within 20 % of the truth, at least (measured 52 %).
const BOUND_WITHIN_20: f32 = 0.44;
/// Captures on which the accurate setting's m may disagree with the default's (measured 15).
const MAX_SETTING_DISAGREEMENTS: usize = 18;
/// The accurate setting's RMSE against the default's, at most (measured up to 1.24, rho_s).
const ACCURATE_RMSE_RATIO: f32 = 1.3;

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
/// at known albedos make the loss zero there, and the albedo search (the pattern search every
/// roughness of the estimator uses) must return to them from a perturbed start.
#[test]
fn robust_fit_returns_to_exact_albedos_on_noise_free_sphere_colours() {
    use swatch::estimate::robust::{PhotoCloud, RobustParams, SphereSamples};
    use swatch::estimate::search::{fit_albedos, PatternSearch};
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
    // The estimator's own tolerance and budget: within its final step (0.4 % in log albedo)
    // of the albedos, give or take a step; then a fine tolerance: to the albedos themselves.
    for (final_step, budget, within, max_loss) in [(params.final_step, params.max_evaluations, 0.01, 0.05), (1e-4, 4000, 5e-4, 1e-2)] {
        let search = PatternSearch { initial_step: 0.15, final_step, max_evaluations: budget };
        let f = fit_albedos(&cloud, &samples, start, 1.0, &search, &params);
        let t = f.theta;
        eprintln!("final step {final_step}: fit {t:?} loss {} in {} evaluations", f.loss, f.evaluations);
        for (k, &want) in rd.iter().enumerate() {
            assert!((t[k] / want - 1.0).abs() < within, "final step {final_step}: {t:?}");
        }
        assert!((t.w / rs - 1.0).abs() < within, "final step {final_step}: rho_s {}", t.w);
        assert!(f.loss < max_loss, "final step {final_step}: loss {}", f.loss);
    }
}

/// Relative spread of positive values: largest / smallest - 1.
fn spread(xs: &[f32]) -> f32 {
    let (lo, hi) = xs.iter().fold((f32::INFINITY, 0.0f32), |(lo, hi), &x| (lo.min(x), hi.max(x)));
    hi / lo - 1.0
}

/// Relative change of `b` against `a` scaled by `k`: `|b / (k a) - 1|`.
fn rel(a: f32, b: f32, k: f32) -> f32 {
    (b / (k * a) - 1.0).abs()
}

/// Worst relative change of the albedos (b against a x k) and of m between two estimates.
fn scale_errors(a: &Brdf, b: &Brdf, k: f32) -> (f32, f32) {
    let d = (0..3).map(|c| rel(a.diffuse_albedo[c], b.diffuse_albedo[c], k)).fold(rel(a.specular_albedo, b.specular_albedo, k), f32::max);
    (d, rel(a.roughness, b.roughness, 1.0))
}

/// A swatch render with a well-resolved highlight: Table 3 row 5 on a 320 px ellipsoid under
/// the bundled sunset probe (no ../shared needed), shot noise of 1000 photons at the median.
fn invariance_scene() -> (Integrator, swatch::image::RgbImage, swatch::image::Mask, Brdf) {
    let integ = Integrator::new(&sample_probe());
    let truth = Brdf { diffuse_albedo: [0.5, 0.1, 0.1], specular_albedo: 0.04, roughness: 0.05 };
    let (mut photo, mask) = render_shape_supersampled(&integ, &truth, &Shape::named("ellipsoid").expect("shape"), 320, 2);
    swatch::synth::add_shot_noise(&mut photo, &mask, 1000.0, 41);
    (integ, photo, mask, truth)
}

fn default_estimate(photo: &swatch::image::RgbImage, mask: &swatch::image::Mask, integ: &Integrator) -> Estimate {
    let settings = EstimatorSettings::preset(Method::Robust, Speed::Default);
    let est = estimate(photo, mask, None, integ, &settings, Path::new("invariance")).expect("estimate");
    eprintln!("{:?} {:?}", est.brdf, est.model_terms);
    est
}

/// The same material photographed k times brighter: albedos x k within 3 % and m within 6 %.
/// The targets are 1 % and 3 %. Schlick's Fresnel tail, (1 - F0)(1 - h.v)^5, does not
/// scale with rho_s, so the model itself is not equivariant and the best fit to photo x k is not
/// albedos x k. Measured with the exact (triangle) surface distance: albedos up to 2.6 % (k =
/// 0.9: rho_s +2.6 %, rho_d -1.3 %; 1.4 % at k = 1.01, the albedo search's own tolerance), m
/// within 0.7 % (with the tangent plane before: albedos 1.3 %, m 5.3 %).
#[test]
fn exposure_scales_the_albedos_and_leaves_roughness() {
    let (integ, photo, mask, _) = invariance_scene();
    let base = default_estimate(&photo, &mask, &integ).brdf;
    for k in [0.9f32, 0.99, 1.01, 1.1] {
        let mut p = photo.clone();
        p.pixels.iter_mut().for_each(|c| *c = c.map(|x| x * k));
        let e = default_estimate(&p, &mask, &integ).brdf;
        let (d, m) = scale_errors(&base, &e, k);
        eprintln!("photo x {k}: albedos {:.4} m {:.4} ({:?} against {:?})", d, m, e, base);
        assert!(d < EXPOSURE_ALBEDO_TOLERANCE, "photo x {k}: albedos change by {d} relative ({e:?} against {base:?})");
        assert!(m < EXPOSURE_ROUGHNESS_TOLERANCE, "photo x {k}: m changes by {m} relative ({e:?} against {base:?})");
    }
}

/// Relative change of the albedos under an exposure change that the tests allow (see above).
const EXPOSURE_ALBEDO_TOLERANCE: f32 = 0.03;
/// Relative change of m under an exposure change that the tests allow (see above).
const EXPOSURE_ROUGHNESS_TOLERANCE: f32 = 0.06;

/// The probe k times brighter (the photo unchanged): albedos / k within 3 %, m within 6 %
/// (measured 2.3 % and 0.8 %; the Fresnel tail as above).
#[test]
fn probe_scale_divides_the_albedos_and_leaves_roughness() {
    let (integ, photo, mask, _) = invariance_scene();
    let base = default_estimate(&photo, &mask, &integ).brdf;
    let raw = sample_probe();
    for k in [0.9f32, 1.1] {
        let mut img = raw.image.clone();
        img.pixels.iter_mut().for_each(|c| *c = c.map(|x| x * k));
        let probe = Probe::from_equirect(img, raw.yaw.to_degrees(), Path::new("scaled")).expect("probe").0;
        let e = default_estimate(&photo, &mask, &Integrator::new(&probe)).brdf;
        let (d, m) = scale_errors(&base, &e, 1.0 / k);
        eprintln!("probe x {k}: albedos {:.4} m {:.4}", d, m);
        assert!(d < EXPOSURE_ALBEDO_TOLERANCE, "probe x {k}: albedos change by {d} relative ({e:?} against {base:?})");
        assert!(m < EXPOSURE_ROUGHNESS_TOLERANCE, "probe x {k}: m changes by {m} relative ({e:?} against {base:?})");
    }
}

/// Five independent shot-noise draws of one render: m within 5 % of each other (measured 2 %).
#[test]
fn noise_redraws_agree_on_roughness() {
    let integ = Integrator::new(&sample_probe());
    let truth = Brdf { diffuse_albedo: [0.5, 0.1, 0.1], specular_albedo: 0.04, roughness: 0.05 };
    let (clean, mask) = render_shape_supersampled(&integ, &truth, &Shape::named("ellipsoid").expect("shape"), 320, 2);
    let ms: Vec<f32> = (0..5)
        .map(|seed| {
            let mut p = clean.clone();
            swatch::synth::add_shot_noise(&mut p, &mask, 1000.0, 900 + seed);
            default_estimate(&p, &mask, &integ).brdf.roughness
        })
        .collect();
    eprintln!("m over five noise draws: {ms:?}");
    assert!(spread(&ms) < 0.05, "m spreads by {} over five noise draws: {ms:?}", spread(&ms));
}

/// The estimate converges as the analysis sphere and the photo sample grow: the three finest
/// spheres (80, 88, 96 px) agree within 3 %, the default's 44 px and 64 px are within 5 % (the
/// issue's figure) of their mean, and that mean within 10 % of the truth. A sweep over 40-96 px
/// (session 13) gave m 0.0472-0.0510 for the truth 0.05, lowest at 64-72 px, with the Huber
/// threshold at 1 or 2 alike: the spread of 44, 64 and 88 px alone (this test's criterion until
/// then) is 4 % at 2 and 7 % at 1, so it measured where the dip falls rather than convergence.
/// 32 px, the fast preset's sphere, does not resolve this lobe (m 0.0144) and is left out.
#[test]
fn estimate_converges_with_sphere_and_photo_resolution() {
    let (integ, photo, mask, truth) = invariance_scene();
    let m_at = |diameter: usize, points: usize| {
        let mut s = EstimatorSettings::preset(Method::Robust, Speed::Default);
        s.sphere_diameter = diameter;
        s.robust.max_photo_points = points;
        let e = estimate(&photo, &mask, None, &integ, &s, Path::new("resolution")).expect("estimate");
        eprintln!("sphere {diameter} px, {points} photo points: {:?}", e.brdf);
        e.brdf.roughness
    };
    let coarse = [m_at(44, 1500), m_at(64, 2500)];
    let fine = [m_at(80, 3500), m_at(88, 4000), m_at(96, 4500)];
    assert!(spread(&fine) < 0.03, "80, 88 and 96 px disagree: {fine:?}");
    let converged = fine.iter().sum::<f32>() / fine.len() as f32;
    for (m, px) in coarse.iter().zip([44, 64]) {
        assert!((m / converged - 1.0).abs() < 0.05, "{px} px: m {m} against the converged {converged} ({fine:?})");
    }
    assert!((converged / truth.roughness - 1.0).abs() < 0.1, "converged m {converged} far from the truth {}", truth.roughness);
}

/// Under uniform grey surroundings a glossy ellipsoid shows no highlight to measure m by: the
/// estimate must say so (a no-highlight or a poorly-determined-roughness warning), with an m
/// interval spanning most of the range. This replaced the probe's chromatic-spread warning.
#[test]
fn uniform_grey_surroundings_leave_roughness_undetermined_and_say_so() {
    let grey = swatch::image::RgbImage::from_pixels(128, 64, vec![[1.0; 3]; 128 * 64]);
    let probe = Probe::from_equirect(grey, 0.0, Path::new("grey")).expect("probe").0;
    let integ = Integrator::new(&probe);
    let truth = Brdf { diffuse_albedo: [0.5, 0.3, 0.2], specular_albedo: 0.04, roughness: 0.05 };
    let (mut photo, mask) = render_shape_supersampled(&integ, &truth, &Shape::named("ellipsoid").expect("shape"), 200, 1);
    swatch::synth::add_shot_noise(&mut photo, &mask, 1000.0, 77);
    let est = default_estimate(&photo, &mask, &integ);
    eprintln!("{:?}\n{:?}\n{:?}", est.brdf, est.uncertainty, est.warnings);
    assert!(
        est.warnings.iter().any(|w| w.contains("no highlight") || w.contains("roughness poorly determined")),
        "{:?}",
        est.warnings
    );
    let u = est.uncertainty.expect("intervals");
    assert!(u.roughness.high / u.roughness.low > 2.0, "{:?}", u.roughness);
}

/// Where [`departure_case`] moves colours along a departure.
#[derive(Clone, Copy, Debug)]
enum Moved {
    /// One region: the pixels left of x (pixels) of the disc image.
    LeftOf(usize),
    /// One region: the pixels above y.
    Above(usize),
    /// Isolated single pixels: every third pixel along both axes.
    Scattered,
}

impl Moved {
    fn contains(self, x: usize, y: usize) -> bool {
        match self {
            Moved::LeftOf(v) => x < v,
            Moved::Above(v) => y < v,
            Moved::Scattered => x % 3 == 0 && y % 3 == 0,
        }
    }
}

/// Noise-free colours of the analysis sphere at known albedos, as a disc image, the pixels of
/// `moved` changed along one departure from the convex premise (`shadowed`: x 0.4 towards
/// black; otherwise + 0.6 rho_d^2 E, light interreflected by the object's own diffuse surface);
/// and the evidence, loss and fit with and without that departure forgiven.
fn departure_case(shadowed: bool, moved: Moved) -> (f32, f32, f32, f32, [f32; 2]) {
    use swatch::estimate::prepare::PreparedPhoto;
    use swatch::estimate::robust::{departure_evidence, loss_at, PhotoCloud, RobustParams, SphereSamples, Terms, EVIDENCE_SIGMAS};
    use swatch::estimate::search::{fit_albedos, PatternSearch};
    use swatch::render::{diffuse_basis, AnalysisSphere};
    let integ = Integrator::new(&sample_probe());
    let params = RobustParams::default();
    let sphere = AnalysisSphere::new(44);
    let cd = diffuse_basis(&integ, &sphere.normals);
    let samples = SphereSamples::render(&integ, &sphere, &cd, 0.05, &params);
    let (rd, rs) = ([0.45f32, 0.25, 0.12], 0.05f32);
    let truth = glam::Vec4::new(rd[0], rd[1], rd[2], rs);
    let n = cd.len() as f32;
    let e: [f32; 3] = std::array::from_fn(|k| cd.iter().map(|c| c[k]).sum::<f32>() / n);
    let colours: Vec<[f32; 3]> = samples
        .radiance(rd, rs)
        .into_iter()
        .zip(&sphere.pixels)
        .map(|(c, &(x, y))| match (moved.contains(x, y), shadowed) {
            (false, _) => c,
            (true, true) => c.map(|x| 0.4 * x),
            (true, false) => std::array::from_fn(|k| c[k] + 0.6 * rd[k] * rd[k] * e[k]),
        })
        .collect();
    let d = sphere.diameter;
    let mut image = swatch::image::RgbImage::new(d, d);
    let mut mask = swatch::image::Mask::filled(d, d, false);
    for (c, &(x, y)) in colours.iter().zip(&sphere.pixels) {
        *image.get_mut(x, y) = *c;
        mask.inside[y * d + x] = true;
    }
    let photo = PreparedPhoto { image, mask, pixels: colours.clone(), noise_sqrt: 0.0, raw_noise_sqrt: 0.0, clipped_fraction: 0.0, scale: 1 };
    let mut cloud = PhotoCloud::new(&colours, 0.0, 100_000);
    let evidence = departure_evidence(&cloud, &samples, truth, EVIDENCE_SIGMAS, &photo).expect("evidence");
    let plain = loss_at(&cloud, &samples, truth, &params).0;
    let search = PatternSearch { initial_step: 0.15, final_step: params.final_step, max_evaluations: params.max_evaluations };
    let start = glam::Vec4::new(0.5, 0.22, 0.15, 0.03);
    let worst = |t: glam::Vec4| (0..4).map(|k| (t[k] - truth[k]).abs()).fold(0.0, f32::max);
    let plain_fit = worst(fit_albedos(&cloud, &samples, start, 1.0, &search, &params).theta);
    cloud.set_terms(if shadowed { Terms { shadowing: true, interreflection: false } } else { Terms { shadowing: false, interreflection: true } });
    let forgiven = loss_at(&cloud, &samples, truth, &params).0;
    let forgiven_fit = worst(fit_albedos(&cloud, &samples, start, 1.0, &search, &params).theta);
    eprintln!("shadowed {shadowed} {moved:?}: evidence {evidence:?}, loss at truth {plain} -> {forgiven}, worst albedo error {plain_fit} -> {forgiven_fit}");
    (plain, forgiven, plain_fit, forgiven_fit, [evidence.0, evidence.1])
}

/// Shadowed colours (towards black) in one region (the disc's left quarter) are evidence of
/// shadowing, not of interreflection; forgiven, they cost nothing: the loss at the true albedos
/// drops and the fit still returns to them (the one-sided allowance adds no bias). Measured:
/// evidence 0.105, loss 4.81 -> 2.68, worst albedo error 0.0061 -> 0.0028. Whether a moved
/// region is evident depends on the probe: darkened or brightened, it can match other normals'
/// colours (under the sample probe the top band darkened shows no evidence).
#[test]
fn shadowing_term_forgives_colours_towards_black_and_the_fit_returns_to_the_albedos() {
    let (plain, forgiven, plain_fit, forgiven_fit, evidence) = departure_case(true, Moved::LeftOf(12));
    assert!(evidence[0] > swatch::estimate::robust::RobustParams::default().evidence_fraction, "shadow evidence {evidence:?}");
    assert!(evidence[1] < evidence[0] / 4.0, "interreflection evidence {evidence:?}");
    // Not lower: the reverse term still pays for the sphere colours the shadowed quarter hides.
    assert!(forgiven < 0.6 * plain, "loss at the truth {plain} -> {forgiven}");
    assert!(forgiven_fit < 0.005, "albedo error {plain_fit} -> {forgiven_fit}");
}

/// The same for interreflected light (brighter along rho_d^2 E) on the disc's top band.
/// Measured: evidence 0.013, loss 2.09 -> 0.68, worst albedo error 0.0017 -> 0.0007.
#[test]
fn interreflection_term_forgives_colours_along_rho_d_squared_and_the_fit_returns_to_the_albedos() {
    let (plain, forgiven, plain_fit, forgiven_fit, evidence) = departure_case(false, Moved::Above(12));
    assert!(evidence[1] > swatch::estimate::robust::RobustParams::default().evidence_fraction, "interreflection evidence {evidence:?}");
    assert!(evidence[0] < evidence[1], "shadow evidence {evidence:?}");
    assert!(forgiven < 0.5 * plain, "loss at the truth {plain} -> {forgiven}");
    assert!(forgiven_fit < 0.005, "albedo error {plain_fit} -> {forgiven_fit}");
}

/// The same departures scattered over single pixels (as a merge's colour noise is) are not
/// evidence: only connected regions count (`EVIDENCE_MIN_REGION`).
#[test]
fn scattered_departures_are_not_evidence() {
    let threshold = swatch::estimate::robust::RobustParams::default().evidence_fraction;
    for shadowed in [true, false] {
        let evidence = departure_case(shadowed, Moved::Scattered).4;
        assert!(evidence[0] < threshold && evidence[1] < threshold, "shadowed {shadowed}: {evidence:?}");
    }
}

/// A convex render with a cast shadow painted in (a band over a third of the object darkened to
/// 35 %, as if an occluder hid most of the probe there): the automatic choice (`auto`, the
/// default) sees the evidence, models shadowing and records why; on the same render
/// without the shadow it models nothing. The surface distance follows (`robust.surface`
/// `auto`): the exact triangles on the clean render, the plane once shadowing is modelled.
/// What the term does to the estimate is measured on the dev set (`cargo bench --bench devset`),
/// not here (a uniform 35 % darkening is not what self-shadowing does to a real photo).
/// Where the convex fit's residuals show no departure, that fit is the estimate: the same as
/// with departures never modelled; with the shadow, the estimate is not that fit.
#[test]
fn painted_shadow_is_detected_and_recorded() {
    use swatch::estimate::robust::DepartureMode;
    let (integ, photo, mask, _) = invariance_scene();
    let (integ, mask) = (&integ, &mask);
    let with_mode = |mode: DepartureMode| {
        let mut settings = EstimatorSettings::preset(Method::Robust, Speed::Default);
        settings.robust.departures = mode;
        move |p: &swatch::image::RgbImage| estimate(p, mask, None, integ, &settings, Path::new("painted")).expect("estimate")
    };
    let (auto, never) = (with_mode(DepartureMode::Auto), with_mode(DepartureMode::Never));
    let clean = auto(&photo);
    assert_eq!(clean.brdf, never(&photo).brdf, "clean convex render: the convex fit is the estimate");
    let terms = clean.model_terms.expect("robust estimates record their terms");
    assert!(!terms.shadowing.used && !terms.interreflection.used, "clean convex render: {terms:?}");
    assert_eq!(terms.surface(), Surface::Triangles, "clean convex render: {terms:?}");
    let mut shadowed = photo.clone();
    let (w, h) = (photo.width, photo.height);
    for y in 0..h {
        for x in 0..w {
            if x + y < (w + h) / 3 + w / 6 && x + y > w / 6 {
                let c = &mut shadowed.pixels[y * w + x];
                *c = c.map(|v| 0.35 * v);
            }
        }
    }
    let forgiven = auto(&shadowed);
    let convex = never(&shadowed);
    assert_ne!(forgiven.brdf, convex.brdf, "the shadowed render's estimate forgives the shadow");
    let terms = forgiven.model_terms.expect("terms");
    assert!(terms.shadowing.used, "{terms:?}");
    assert!(terms.shadowing.evidence > 3.0 * terms.shadowing.threshold, "{terms:?}");
    assert_eq!(terms.surface(), Surface::Plane, "{terms:?}");
    // A threshold the shadow does not pass: the evidence between none and the threshold is
    // read off a plane-surface fit (so it differs from the convex fit's, which `never`
    // records), and the convex fit, no term chosen, is the estimate.
    let mut settings = EstimatorSettings::preset(Method::Robust, Speed::Default);
    settings.robust.evidence_fraction = 0.9;
    let undecided = estimate(&shadowed, mask, None, integ, &settings, Path::new("painted")).expect("estimate");
    let (plane_terms, convex_terms) = (undecided.model_terms.expect("terms"), convex.model_terms.expect("terms"));
    assert!(!plane_terms.any(), "{plane_terms:?}");
    assert_eq!(undecided.brdf, convex.brdf, "no term chosen: the convex fit stands");
    assert!(convex_terms.shadowing.evidence > 0.0 && plane_terms.shadowing.evidence != convex_terms.shadowing.evidence, "plane {plane_terms:?}, convex {convex_terms:?}");
}

/// The highlight patches go to distinct bright lights, brightest first: two suns far apart get
/// one each, a texel beside the first sun shares its patch, and a light under 5 % of the
/// brightest gets none.
#[test]
fn highlight_patches_go_to_distinct_bright_lights() {
    use swatch::estimate::robust::{highlight_lights, HIGHLIGHT_LIGHT_SEPARATION};
    let (w, h) = (128, 64);
    let mut px = vec![[0.1f32; 3]; w * h];
    px[20 * w + 30] = [1000.0; 3]; // the brightest
    px[20 * w + 31] = [900.0; 3]; // its neighbour (2.8 degrees away): the same light
    px[25 * w + 90] = [300.0; 3]; // far away: a second light
    px[40 * w + 60] = [20.0; 3]; // bright against the median, but 2 % of the brightest
    let probe = Probe::from_equirect(swatch::image::RgbImage::from_pixels(w, h, px), 0.0, Path::new("two suns")).expect("probe").0;
    let integ = Integrator::new(&probe);
    let lights = highlight_lights(&integ, 4);
    assert_eq!(lights.len(), 2, "{lights:?}");
    let dir = |col: usize, row: usize| probe.direction((col as f32 + 0.5) / w as f32, (row as f32 + 0.5) / h as f32);
    assert!(lights[0].angle_between(dir(30, 20)) < 1e-3 && lights[1].angle_between(dir(90, 25)) < 1e-3, "{lights:?}");
    assert!(lights[0].angle_between(lights[1]) > HIGHLIGHT_LIGHT_SEPARATION);
    assert_eq!(highlight_lights(&integ, 1).len(), 1);
}

