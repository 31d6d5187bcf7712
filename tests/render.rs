//! The integrator against brute-force quadrature over every texel of the probe, and the
//! reflectance model against closed forms (white furnace, normalisation, reciprocity).

use crate::util::synthetic_probe;
use glam::Vec3;
use swatch::brdf::{Brdf, Lobe};
use swatch::probe::{direction_of, Probe};
use swatch::render::envmap::band_solid_angle;
use swatch::render::Integrator;

/// Brute force: every native texel split into `s x s` sub-samples, full BRDF with `lobe`, view
/// +z. Returns (Cd, Cs_A, Cs_B).
fn brute_force(probe: &Probe, lobe: Lobe, n: Vec3, m: f32, s: usize) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let (w, h) = (probe.width(), probe.height());
    let frame = glam::Quat::from_rotation_arc(Vec3::Z, n);
    let inv = frame.inverse();
    let wo_local = inv * Vec3::Z;
    let (mut cd, mut a, mut b) = ([0f64; 3], [0f64; 3], [0f64; 3]);
    let spec0 = Brdf { diffuse_albedo: [0.0; 3], specular_albedo: 0.0, roughness: m };
    let spec1 = Brdf { specular_albedo: 1.0, ..spec0 };
    for row in 0..h {
        for col in 0..w {
            let l = probe.image.get(col, row);
            for j in 0..s {
                let v0 = (row as f32 + j as f32 / s as f32) / h as f32;
                let dv = 1.0 / (h * s) as f32;
                let sa = band_solid_angle(v0, v0 + dv, 1.0 / (w * s) as f32) as f64;
                for i in 0..s {
                    let u = (col as f32 + (i as f32 + 0.5) / s as f32) / w as f32;
                    let wi = direction_of(u, v0 + 0.5 * dv, probe.yaw);
                    let cos = n.dot(wi);
                    if cos <= 0.0 {
                        continue;
                    }
                    let wl = inv * wi;
                    let f0 = spec0.specular_scale_with(lobe, wl, wo_local) as f64;
                    let f1 = spec1.specular_scale_with(lobe, wl, wo_local) as f64;
                    for k in 0..3 {
                        let e = l[k] as f64 * sa * cos as f64;
                        cd[k] += e / std::f64::consts::PI;
                        a[k] += e * (f1 - f0);
                        b[k] += e * f0;
                    }
                }
            }
        }
    }
    (cd, a, b)
}

fn rel_err(got: [f32; 3], want: [f64; 3], floor: f64) -> f64 {
    (0..3).map(|k| (got[k] as f64 - want[k]).abs() / want[k].abs().max(floor)).fold(0.0, f64::max)
}

/// Normals on the highlight, on its flank and away from it, for the sun at panorama (u, v).
fn probe_normals(sun: Vec3, m: f32) -> Vec<Vec3> {
    let h_sun = (sun + Vec3::Z).normalize();
    let side = h_sun.cross(Vec3::Y).normalize();
    vec![
        h_sun,
        (h_sun + side * m).normalize(),
        (h_sun + side * 2.0 * m).normalize(),
        Vec3::new(0.3, -0.4, 0.866).normalize(),
        Vec3::new(-0.7, 0.1, 0.5).normalize(),
    ]
}

/// The integrator with `lobe` against [`brute_force`] at normals on, beside and away from the
/// highlight of the synthetic probe's sun, for each roughness in `ms`: Cs_A within `tol_a` of the
/// normal's total specular radiance.
fn check_against_brute_force(lobe: Lobe, ms: &[f32], tol_a: f64) {
    let (su, sv) = (0.62, 0.38);
    let probe = synthetic_probe(su, sv);
    let sun = direction_of(su + 0.5 / 512.0, sv + 0.5 / 256.0, 0.0);
    let integ = Integrator::with_lobe(&probe, lobe);
    assert_eq!(integ.lobe(), lobe);
    let mut worst = 0.0f64;
    for &m in ms {
        let plan = integ.specular_plan(m);
        let s = if m < 0.02 { 16 } else { 4 };
        for n in probe_normals(sun, m) {
            let (cd, a, b) = brute_force(&probe, lobe, n, m, s);
            let got = plan.shade(n);
            // Relative to the total specular radiance at this normal (a flank value far below
            // the peak is judged against what it adds to the pixel).
            let total = (a[1] + b[1]).max(1e-3);
            let e_a = rel_err(got.cs_a, a, total);
            let e_b = rel_err(got.cs_b, b, total * 0.05);
            let e_d = rel_err(got.cd, cd, 1e-3);
            eprintln!("{lobe:?} m={m} n={n:?}: rel err Cs_A {e_a:.2e} Cs_B {e_b:.2e} Cd {e_d:.2e} (A={:.3e})", a[1]);
            assert!(e_a < tol_a, "{lobe:?}: Cs_A off by {e_a} at m={m}, n={n:?}");
            assert!(e_b < 0.02, "{lobe:?}: Cs_B off by {e_b} at m={m}, n={n:?}");
            assert!(e_d < 2e-3, "Cd off by {e_d} at n={n:?}");
            worst = worst.max(e_a);
        }
    }
    eprintln!("{lobe:?}: worst Cs_A relative error {worst:.2e}");
}

#[test]
fn specular_and_diffuse_match_brute_force_with_a_1e4_sun() {
    check_against_brute_force(Lobe::Beckmann, &[0.005, 0.01, 0.05, 0.3], 0.01);
}

/// GGX against the brute force over every texel, its whole tail included. Measured: the worst
/// case is 1.39 % on the highlight at m = 0.05 (one sample per sun texel, whose half vector at
/// n . v = 0.4 spans 2.5 times the angle it does at normal incidence, against a peak twice as
/// curved as Beckmann's, which is 0.76 % off there). The residual's banded tail alone is tested
/// within 1 % in `render::integrator`'s unit tests.
#[test]
fn ggx_specular_matches_brute_force_with_a_1e4_sun() {
    check_against_brute_force(Lobe::Ggx, &[0.005, 0.01, 0.05, 0.1, 0.3], 0.015);
}

#[test]
fn beckmann_d_is_normalised() {
    // Projected-area normalisation: integral of D(h) cos(theta_h) over the hemisphere = 1.
    for &m in &[0.005f64, 0.02, 0.1, 0.3] {
        let steps = 200_000;
        let tmax = ((12.0f64).sqrt() * m).atan().min(std::f64::consts::FRAC_PI_2);
        let mut acc = 0.0;
        for i in 0..steps {
            let t = (i as f64 + 0.5) / steps as f64 * tmax;
            let d = Lobe::Beckmann.d(t.cos() as f32, m as f32) as f64;
            acc += d * t.cos() * t.sin() * 2.0 * std::f64::consts::PI * tmax / steps as f64;
        }
        assert!((acc - 1.0).abs() < 2e-3, "m={m}: integral {acc}");
    }
}

#[test]
fn brdf_is_reciprocal_and_passes_the_white_furnace() {
    let brdf = Brdf { diffuse_albedo: [0.0; 3], specular_albedo: 1.0, roughness: 0.2 };
    let dirs = [Vec3::new(0.3, 0.2, 0.9), Vec3::new(-0.5, 0.1, 0.4), Vec3::new(0.0, 0.7, 0.3)];
    for &a in &dirs {
        for &b in &dirs {
            let (a, b) = (a.normalize(), b.normalize());
            let (x, y) = (brdf.specular_scale(a, b), brdf.specular_scale(b, a));
            assert!((x - y).abs() <= 1e-5 * x.abs().max(1.0), "f(a,b)={x} f(b,a)={y}");
        }
    }
    // Unit-radiance environment with F = 1 everywhere: reflected radiance <= 1.
    for &m in &[0.05f32, 0.3] {
        let b = Brdf { roughness: m, ..brdf };
        for &tz in &[1.0f32, 0.5, 0.2] {
            let wo = Vec3::new((1.0 - tz * tz).sqrt(), 0.0, tz);
            let steps = 400;
            let mut acc = 0.0f64;
            for i in 0..steps {
                for j in 0..steps {
                    let ct = (i as f64 + 0.5) / steps as f64;
                    let ph = (j as f64 + 0.5) / steps as f64 * 2.0 * std::f64::consts::PI;
                    let st = (1.0 - ct * ct).sqrt();
                    let wi = Vec3::new((st * ph.cos()) as f32, (st * ph.sin()) as f32, ct as f32);
                    acc += b.specular_scale(wi, wo) as f64 * ct * (2.0 * std::f64::consts::PI / (steps * steps) as f64);
                }
            }
            assert!(acc <= 1.01, "white furnace {acc} at m={m}, cos_o={tz}");
            assert!(acc > 0.5, "white furnace suspiciously low: {acc}");
        }
    }
    assert!((Lobe::Beckmann.g1(1.0, 0.1) - 1.0).abs() < 1e-6);
    assert!(Lobe::Beckmann.g1(0.05, 0.3) < 1.0);
}

/// swatch's shading (`Integrator`, conventions.md's model) against the independent path tracer
/// (Mitsuba 3) on the five dev captures whose shape is a sphere: each mask pixel's normal follows
/// from the orthographic camera and the disc the mask covers, so the truth parameters give a
/// render to compare with the photo pixel by pixel (every third pixel along each axis, normals
/// up to 81 degrees from the view). Measured: the photo over the render per channel 0.996-1.001,
/// on diffuse-only pixels 0.999-1.003, on pixels the highlight dominates 0.973-0.996 (lowest on
/// the sharp lobe under workshop, where a pixel's box filter averages the peak that the render
/// samples at the pixel centre). The estimator's dev-set errors are therefore not a model
/// mismatch between swatch's renderer and the path tracer.
#[test]
fn shading_agrees_with_the_independent_path_tracer_on_the_dev_spheres() {
    let shared = crate::need_shared!();
    let mut checked = 0;
    for dir in swatch::devset::capture_dirs(&shared.join("data")) {
        let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if !name.contains("_sphere_") {
            continue;
        }
        let cap = swatch::devset::load(&dir).expect("dev capture");
        let t = cap.truth;
        let integ = Integrator::new(&cap.probe);
        let plan = integ.specular_plan(t.roughness);
        let (w, h) = (cap.mask.width, cap.mask.height);
        let inside: Vec<(usize, usize)> = (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).filter(|&(x, y)| cap.mask.inside[y * w + x]).collect();
        let n = inside.len() as f64;
        let cx = inside.iter().map(|p| p.0 as f64 + 0.5).sum::<f64>() / n;
        let cy = inside.iter().map(|p| p.1 as f64 + 0.5).sum::<f64>() / n;
        // The mask holds the pixels the disc covers fully: about half a pixel inside its rim.
        let r = (n / std::f64::consts::PI).sqrt() + 0.6;
        let (mut photo, mut model) = ([0.0f64; 3], [0.0f64; 3]);
        let (mut photo_diffuse, mut model_diffuse, mut photo_highlight, mut model_highlight) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for &(x, y) in inside.iter().filter(|p| p.0 % 3 == 0 && p.1 % 3 == 0) {
            let (nx, ny) = (((x as f64 + 0.5 - cx) / r) as f32, (-(y as f64 + 0.5 - cy) / r) as f32);
            let rr = nx * nx + ny * ny;
            if rr >= 0.98 {
                continue;
            }
            let basis = plan.shade(Vec3::new(nx, ny, (1.0 - rr).sqrt()));
            let m = basis.radiance(t.diffuse_albedo, t.specular_albedo);
            let specular: f32 = (0..3).map(|k| t.specular_albedo * basis.cs_a[k] + basis.cs_b[k]).sum();
            let total: f32 = m.iter().sum();
            let p = cap.photo.pixels[y * w + x];
            for k in 0..3 {
                photo[k] += p[k] as f64;
                model[k] += m[k] as f64;
            }
            let p_total: f64 = p.iter().map(|&v| v as f64).sum();
            if specular > 0.5 * total {
                (photo_highlight, model_highlight) = (photo_highlight + p_total, model_highlight + total as f64);
            } else if specular < 0.05 * total {
                (photo_diffuse, model_diffuse) = (photo_diffuse + p_total, model_diffuse + total as f64);
            }
        }
        let ratio: [f64; 3] = std::array::from_fn(|k| photo[k] / model[k]);
        let diffuse = photo_diffuse / model_diffuse;
        eprintln!("{name}: photo / render per channel {ratio:.4?}, diffuse-only pixels {diffuse:.4}, highlight pixels {:.4} (none: NaN)", photo_highlight / model_highlight);
        assert!(ratio.iter().all(|r| (r - 1.0).abs() < 0.01), "{name}: {ratio:?}");
        assert!((diffuse - 1.0).abs() < 0.01, "{name}: diffuse-only {diffuse}");
        if model_highlight > 0.0 {
            let highlight = photo_highlight / model_highlight;
            assert!((highlight - 1.0).abs() < 0.05, "{name}: highlight {highlight}");
        }
        checked += 1;
    }
    assert_eq!(checked, 5, "the dev sets hold five sphere captures");
}
