//! The paper method (`--method paper`) end to end: Eq. 2's maximum taken on a sphere that
//! resolves the lobe, and settings that do not depend on `--speed`.

use crate::util::synthetic_probe;
use glam::Vec3;
use std::path::Path;
use swatch::brdf::Brdf;
use swatch::estimate::paper::{peak_samples, Intensity, PaperParams};
use swatch::estimate::{estimate, EstimatorSettings, Method, Speed};
use swatch::probe::Probe;
use swatch::render::shapes::{render_shape_supersampled, Shape};
use swatch::render::sphere::patch_normals;
use swatch::render::{diffuse_basis, specular_basis, AnalysisSphere, Integrator};

/// Largest intensity of `rho_d * cd + rho_s * cs_a + cs_b` over `normals`.
fn max_intensity(integ: &Integrator, normals: &[Vec3], m: f32, rho_d: [f32; 3], rho_s: f32) -> f64 {
    let cd = diffuse_basis(integ, normals);
    specular_basis(integ, normals, m)
        .radiance(&cd, rho_d, rho_s)
        .iter()
        .map(|&c| Intensity::MeanRgb.of(c))
        .fold(0.0, f64::max)
}

/// The sphere's maximum with and without the highlight patches, against a reference that
/// samples +-2 m around the half vectors of the `lights` brightest probe texels at m / 16.
fn max_errors(probe: &Probe, m: f32, lights: usize) -> (f64, f64) {
    let integ = Integrator::new(probe);
    let p = PaperParams::default();
    let disc = AnalysisSphere::new(p.sphere_diameter).normals;
    let (rho_d, rho_s) = ([0.3f32, 0.2, 0.1], 0.05f32);
    let on_disc = max_intensity(&integ, &disc, m, rho_d, rho_s);
    let peak = peak_samples(&integ, m, &p);
    let on_peak = peak
        .cd
        .iter()
        .zip(peak.cs_a.iter().zip(&peak.cs_b))
        .map(|(d, (a, b))| Intensity::MeanRgb.of(std::array::from_fn(|k| rho_d[k] * d[k] + rho_s * a[k] + b[k])))
        .fold(on_disc, f64::max);
    let dense: Vec<Vec3> = integ.environment().bright[..lights]
        .iter()
        .map(|b| (b.dir + Vec3::Z).normalize())
        .filter(|h| h.z > 0.0)
        .flat_map(|h| patch_normals(h, 2.0 * m, 65))
        .filter(|n| n.z > 0.0)
        .collect();
    let reference = max_intensity(&integ, &dense, m, rho_d, rho_s).max(on_disc);
    (1.0 - on_disc / reference, 1.0 - on_peak / reference)
}

/// Eq. 2's max(r) on the 44 px disc alone misses the peak of a sharp lobe (measured under the
/// synthetic sun: 99.8, 99.7, 62 and 8.5 % low at m = 0.005, 0.01, 0.03, 0.1); with the
/// highlight patches (m / 8 apart over +-m) it is within 0.31 % of a reference sampled at
/// m / 16 over +-2 m around every bright texel. Under the bundled sunset probe (1024 bright
/// texels) it is 0.06 % below the same reference around the 16 brightest texels at m = 0.01,
/// where the disc alone is 63 % low.
#[test]
fn the_spheres_maximum_resolves_the_lobe() {
    let sun = synthetic_probe(0.62, 0.38);
    for &m in &[0.005f32, 0.01, 0.03, 0.1, 0.3] {
        let (disc, patched) = max_errors(&sun, m, 4);
        eprintln!("synthetic sun m={m}: disc {:.1} % low, with patches {:.2} % low", 100.0 * disc, 100.0 * patched);
        assert!(patched.abs() < 5e-3, "m={m}: the patched maximum is {patched} off");
        if m <= 0.03 {
            assert!(disc > 0.5, "m={m}: the disc alone is only {disc} low");
        }
    }
    let (disc, patched) = max_errors(&crate::estimate::sample_probe(), 0.01, 16);
    eprintln!("sample probe m=0.01: disc {:.1} % low, with patches {:.2} % low", 100.0 * disc, 100.0 * patched);
    assert!(patched.abs() < 1e-2, "sample probe: the patched maximum is {patched} off");
    assert!(disc > 0.5, "sample probe: the disc alone is only {disc} low");
}

/// `--method paper` takes its sphere, grid and every other choice from PaperParams: the fast
/// and accurate presets are the same settings (speed recorded as none) and give the same
/// estimate, bit for bit.
#[test]
fn the_paper_method_ignores_speed() {
    let (fast, accurate) = (EstimatorSettings::preset(Method::Paper, Speed::Fast), EstimatorSettings::preset(Method::Paper, Speed::Accurate));
    assert_eq!(fast, accurate);
    assert_eq!(fast.speed, None);
    assert_eq!((fast.sphere_diameter, fast.roughness_grid), (fast.paper.sphere_diameter, fast.paper.roughness_values));
    let json = serde_json::to_value(&fast).expect("settings serialise");
    assert!(json["speed"].is_null(), "{json}");
    assert_eq!(EstimatorSettings::preset(Method::Robust, Speed::Fast).speed, Some(Speed::Fast));

    let probe = crate::estimate::sample_probe();
    let integ = Integrator::new(&probe);
    let truth = Brdf { diffuse_albedo: [0.5, 0.1, 0.1], specular_albedo: 0.04, roughness: 0.05 };
    let (mut photo, mask) = render_shape_supersampled(&integ, &truth, &Shape::named("ellipsoid").expect("shape"), 160, 2);
    swatch::synth::add_shot_noise(&mut photo, &mask, 1000.0, 11);
    let run = |s: &EstimatorSettings| estimate(&photo, &mask, None, &integ, s, Path::new("synthetic")).expect("estimate");
    let (a, b) = (run(&fast), run(&accurate));
    eprintln!("paper, fast and accurate: {:?} / {:?}", a.brdf, b.brdf);
    assert_eq!(a.brdf, b.brdf);
    assert_eq!(a.profile_loss, b.profile_loss);
    assert_eq!(a.iterations, b.iterations);
}
