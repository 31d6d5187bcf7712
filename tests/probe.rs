//! Probe conventions (conventions.md "Light probes"): panorama directions, yaw, mirror-ball
//! unwrapping, validation, and the colour-variation warning.

use crate::util::synthetic_probe;
use glam::Vec3;
use std::path::Path;
use swatch::image::RgbImage;
use swatch::probe::{direction_of, unwrap_mirror_ball, uv_of, Probe};
use swatch::render::Integrator;

fn close(a: Vec3, b: Vec3) -> bool {
    (a - b).length() < 1e-5
}

#[test]
fn panorama_directions_follow_the_conventions() {
    assert!(close(direction_of(0.5, 0.5, 0.0), Vec3::NEG_Z), "centre = camera's viewing direction");
    assert!(close(direction_of(0.75, 0.5, 0.0), Vec3::X), "u = 0.75 is the camera's right");
    assert!(close(direction_of(0.25, 0.5, 0.0), Vec3::NEG_X));
    assert!(close(direction_of(0.0, 0.5, 0.0), Vec3::Z), "edges are behind the camera");
    assert!(close(direction_of(0.3, 0.0, 0.0), Vec3::Y), "top row is straight up");
    // yaw: the camera's viewing direction sits at panorama longitude yaw.
    let yaw = 40f32.to_radians();
    let u = 0.5 + 40.0 / 360.0;
    assert!(close(direction_of(u, 0.5, yaw), Vec3::NEG_Z));
    for i in 0..200 {
        let (u, v) = ((i as f32 * 0.137).fract(), 0.01 + 0.98 * (i as f32 * 0.071).fract());
        let d = direction_of(u, v, 0.3);
        let (u2, v2) = uv_of(d, 0.3);
        assert!(((u - u2 + 0.5).rem_euclid(1.0) - 0.5).abs() < 1e-4 && (v - v2).abs() < 1e-4, "{u},{v} -> {u2},{v2}");
    }
}

#[test]
fn yaw_equals_rolling_the_panorama() {
    let probe = synthetic_probe(0.62, 0.38);
    let (w, h) = (probe.width(), probe.height());
    let k = 64; // columns: 45 degrees
    let mut rolled = RgbImage::new(w, h);
    for r in 0..h {
        for c in 0..w {
            *rolled.get_mut((c + k) % w, r) = probe.image.get(c, r);
        }
    }
    let (shifted, _) = Probe::from_equirect(rolled, 360.0 * k as f32 / w as f32, Path::new("rolled")).unwrap();
    let (a, b) = (Integrator::new(&probe), Integrator::new(&shifted));
    for n in [Vec3::Z, Vec3::new(0.5, 0.5, 0.7).normalize(), Vec3::new(-0.8, 0.1, 0.3).normalize()] {
        let (da, db) = (a.diffuse(n), b.diffuse(n));
        let (sa, sb) = (a.specular_plan(0.05).eval(n).0, b.specular_plan(0.05).eval(n).0);
        for c in 0..3 {
            assert!((da[c] - db[c]).abs() <= 1e-4 * da[c].abs().max(1.0), "diffuse {da:?} vs {db:?}");
            assert!((sa[c] - sb[c]).abs() <= 1e-3 * sa[c].abs().max(1.0), "specular {sa:?} vs {sb:?}");
        }
    }
}

#[test]
fn mirror_ball_unwraps_to_the_panorama_it_reflects() {
    let probe = synthetic_probe(0.62, 0.38);
    // Photograph a chrome ball (reflectance 0.8) of radius 200 px by forward mapping.
    let (cx, cy, r) = (210.0f32, 205.0f32, 200.0f32);
    let mut ball = RgbImage::new(420, 410);
    for row in 0..ball.height {
        for col in 0..ball.width {
            let x = (col as f32 + 0.5 - cx) / r;
            let y = -(row as f32 + 0.5 - cy) / r;
            if x * x + y * y < 1.0 {
                let n = Vec3::new(x, y, (1.0 - x * x - y * y).sqrt());
                let i = Vec3::NEG_Z;
                let d = i - 2.0 * i.dot(n) * n;
                *ball.get_mut(col, row) = probe.radiance(d).map(|v| 0.8 * v);
            }
        }
    }
    let pano = unwrap_mirror_ball(&ball, [cx, cy, r], 0.8, 256);
    // Compare away from the blind spot behind the ball and away from the sun texels.
    let (mut err, mut n) = (0.0f64, 0usize);
    for row in 0..pano.height {
        for col in 0..pano.width {
            let d = direction_of((col as f32 + 0.5) / 256.0, (row as f32 + 0.5) / 128.0, 0.0);
            if d.z < -0.5 {
                continue;
            }
            let want = probe.radiance(d);
            if want[0] > 100.0 {
                continue;
            }
            let got = pano.get(col, row);
            err += ((got[1] - want[1]).abs() / want[1].max(0.05)) as f64;
            n += 1;
        }
    }
    let mean = err / n as f64;
    assert!(mean < 0.05, "mean relative error {mean} over {n} texels");
}

#[test]
fn probe_validation_rejects_and_repairs() {
    let bad = RgbImage::new(30, 20);
    assert!(Probe::from_equirect(bad, 0.0, Path::new("p.exr")).unwrap_err().to_string().contains("twice as wide"));
    let mut img = RgbImage::from_pixels(16, 8, vec![[1.0; 3]; 128]);
    img.pixels[3] = [-5.0, f32::NAN, f32::INFINITY];
    let (p, rep) = Probe::from_equirect(img, 0.0, Path::new("p.exr")).unwrap();
    assert_eq!((rep.negative, rep.non_finite), (1, 2));
    assert!(p.image.pixels.iter().flatten().all(|v| v.is_finite() && *v >= 0.0));
}

