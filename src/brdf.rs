//! The reflectance model of `specs/conventions.md`: Lambert + Cook-Torrance with Beckmann D
//! (RMS slope `m`), Schlick Fresnel (F0 = `rho_s`) and the separable Walter et al. 2007 Smith G.
//! Pure math in a local frame where cosines are passed in directly; no images, no probes.

use std::f32::consts::PI;

/// Smallest roughness the model evaluates; below it `D` overflows f32 (the spec's range starts at 0.005).
pub const MIN_ROUGHNESS: f32 = 1e-3;

/// Beckmann normal distribution `D(h)` for `cos_h = n . h`, RMS slope `m` (conventions.md), in 1/sr.
#[inline]
pub fn beckmann_d(cos_h: f32, m: f32) -> f32 {
    if cos_h <= 1e-4 {
        return 0.0;
    }
    let m = m.max(MIN_ROUGHNESS);
    let c2 = cos_h * cos_h;
    let tan2 = (1.0 - c2).max(0.0) / c2;
    let m2 = m * m;
    (-tan2 / m2).exp() / (PI * m2 * c2 * c2)
}

/// Walter et al. 2007 rational approximation of the Beckmann Smith masking term `G1` for a
/// direction at `cos_t = n . w` from the normal (dimensionless, in [0, 1]).
#[inline]
pub fn smith_g1(cos_t: f32, m: f32) -> f32 {
    if cos_t <= 0.0 {
        return 0.0;
    }
    if cos_t >= 1.0 {
        return 1.0;
    }
    let tan = (1.0 - cos_t * cos_t).sqrt() / cos_t;
    let a = 1.0 / (m.max(MIN_ROUGHNESS) * tan);
    if a >= 1.6 {
        1.0
    } else {
        (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)
    }
}

/// Schlick's Fresnel split into its two affine parts: `F = rho_s * a + b` with
/// `a = 1 - (1 - c)^5`, `b = (1 - c)^5`, `c = wi . h` (dimensionless).
#[inline]
pub fn schlick_parts(cos_d: f32) -> (f32, f32) {
    let x = (1.0 - cos_d.clamp(0.0, 1.0)).powi(5);
    (1.0 - x, x)
}

/// Material parameters of the model: `diffuse_albedo` (linear RGB), `specular_albedo` (F0) and
/// `roughness` (Beckmann RMS slope).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Brdf {
    /// Lambertian albedo rho_d per channel, in [0, 1].
    pub diffuse_albedo: [f32; 3],
    /// Schlick F0 rho_s, in [0, 1].
    pub specular_albedo: f32,
    /// Beckmann RMS slope m.
    pub roughness: f32,
}

impl Brdf {
    /// Full BRDF value `f(wi, wo)` in 1/sr for unit vectors in a frame where the normal is +z.
    pub fn eval(&self, wi: glam::Vec3, wo: glam::Vec3) -> [f32; 3] {
        let (cos_i, cos_o) = (wi.z, wo.z);
        if cos_i <= 0.0 || cos_o <= 0.0 {
            return [0.0; 3];
        }
        let spec = self.specular_scale(wi, wo);
        let [r, g, b] = self.diffuse_albedo;
        [r / PI + spec, g / PI + spec, b / PI + spec]
    }

    /// The (grey) specular term `F D G / (4 cos_i cos_o)` in 1/sr, normal = +z.
    pub fn specular_scale(&self, wi: glam::Vec3, wo: glam::Vec3) -> f32 {
        let (cos_i, cos_o) = (wi.z, wo.z);
        if cos_i <= 0.0 || cos_o <= 0.0 {
            return 0.0;
        }
        let h = (wi + wo).normalize_or_zero();
        if h == glam::Vec3::ZERO {
            return 0.0;
        }
        let m = self.roughness;
        let (fa, fb) = schlick_parts(wi.dot(h));
        let f = self.specular_albedo * fa + fb;
        f * beckmann_d(h.z, m) * smith_g1(cos_i, m) * smith_g1(cos_o, m) / (4.0 * cos_i * cos_o)
    }
}
