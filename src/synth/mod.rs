//! Synthetic data with known parameters, for tests, the benchmarks and the demo: seeded noise
//! (here), a camera that shoots linear radiance into JPEG brackets with EXIF ([`camera`]) and
//! whole capture folders with an object, a colour chart and a probe ([`capture`]).

pub mod camera;
pub mod capture;
pub mod chart;

use crate::image::{luminance, Mask, RgbImage};

/// Small deterministic generator (SplitMix64); synthetic data must not depend on a crate's
/// random stream.
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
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

    /// Poisson sample with mean `lambda` (Knuth below 50, normal approximation above).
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

/// Applies Poisson shot noise per channel with `photons` expected photons at the median
/// luminance inside `mask` (the dev set's model: k ~ Poisson(s I), I' = k / s).
pub fn add_shot_noise(img: &mut RgbImage, mask: &Mask, photons: f64, seed: u64) {
    let mut lum: Vec<f32> =
        img.pixels.iter().zip(&mask.inside).filter(|(_, &m)| m).map(|(p, _)| luminance(*p)).collect();
    lum.sort_by(|a, b| a.total_cmp(b));
    let median = lum.get(lum.len() / 2).copied().unwrap_or(1.0).max(1e-6) as f64;
    let s = photons / median;
    let mut rng = SplitMix64(seed);
    for p in img.pixels.iter_mut() {
        for c in p.iter_mut() {
            *c = (rng.poisson(*c as f64 * s) / s) as f32;
        }
    }
}
