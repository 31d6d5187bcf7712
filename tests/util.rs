//! Shared helpers for the integration tests: synthetic probes, seeded noise, scratch folders.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use swatch::image::RgbImage;
use swatch::probe::{direction_of, Probe};

/// `../shared` beside the checkout, when present (CI and developer machines have it; a fresh
/// clone does not, and tests that need it skip with a message).
pub fn shared_dir() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
    p.join("data").is_dir().then_some(p)
}

/// Skips the calling test (returns early) when `../shared` is absent.
#[macro_export]
macro_rules! need_shared {
    () => {
        match $crate::util::shared_dir() {
            Some(p) => p,
            None => {
                eprintln!("skipped: ../shared is not beside the checkout");
                return;
            }
        }
    };
}

/// A fresh scratch folder for one test, under the target directory.
pub fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("swatch-tests").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

/// Small deterministic generator (SplitMix64) so tests need no RNG crate.
#[derive(Clone, Debug)]
pub struct Rng(pub u64);

impl Rng {
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
    /// Poisson sample with mean `lambda` (normal approximation above 50).
    pub fn poisson(&mut self, lambda: f64) -> f64 {
        if lambda <= 0.0 {
            return 0.0;
        }
        if lambda > 50.0 {
            return (lambda + lambda.sqrt() * self.normal()).round().max(0.0);
        }
        let l = (-lambda).exp();
        let (mut k, mut p) = (0.0, 1.0);
        loop {
            p *= self.uniform();
            if p <= l {
                return k;
            }
            k += 1.0;
        }
    }
}

/// Applies Poisson shot noise with `photons` expected photons at the median pixel luminance
/// (the dev set's noise model).
pub fn add_shot_noise(img: &mut RgbImage, mask: &[bool], photons: f64, seed: u64) {
    let mut lum: Vec<f32> = img
        .pixels
        .iter()
        .zip(mask)
        .filter(|(_, &m)| m)
        .map(|(p, _)| swatch::image::luminance(*p))
        .collect();
    lum.sort_by(|a, b| a.total_cmp(b));
    let median = lum.get(lum.len() / 2).copied().unwrap_or(1.0).max(1e-6) as f64;
    let s = photons / median;
    let mut rng = Rng(seed);
    for p in img.pixels.iter_mut() {
        for c in p.iter_mut() {
            *c = (rng.poisson(*c as f64 * s) / s) as f32;
        }
    }
}

/// A synthetic 512x256 outdoor-like probe: blue-to-white sky, warm ground, a coloured wall
/// band and a 1.2e4 sun of a few texels at the given panorama position.
pub fn synthetic_probe(sun_u: f32, sun_v: f32) -> Probe {
    let (w, h) = (512usize, 256usize);
    let mut img = RgbImage::new(w, h);
    for row in 0..h {
        for col in 0..w {
            let (u, v) = ((col as f32 + 0.5) / w as f32, (row as f32 + 0.5) / h as f32);
            let d = direction_of(u, v, 0.0);
            let c = if d.y > 0.0 {
                let t = d.y;
                [0.6 + 0.4 * (1.0 - t), 0.8 + 0.2 * (1.0 - t), 1.2]
            } else {
                [0.35, 0.22, 0.1]
            };
            let wall = if (u * 8.0).fract() < 0.3 && d.y.abs() < 0.3 { [0.2, 0.9, 0.3] } else { [0.0; 3] };
            *img.get_mut(col, row) = [c[0] + wall[0], c[1] + wall[1], c[2] + wall[2]];
        }
    }
    let (sc, sr) = ((sun_u * w as f32) as usize, (sun_v * h as f32) as usize);
    for (dc, dr, k) in [(0, 0, 1.0), (1, 0, 0.5), (0, 1, 0.5), (1, 1, 0.25)] {
        *img.get_mut(sc + dc, sr + dr) = [1.2e4 * k * 1.1, 1.2e4 * k * 1.05, 1.2e4 * k];
    }
    Probe::from_equirect(img, 0.0, Path::new("synthetic")).expect("valid probe").0
}
