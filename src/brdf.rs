//! The reflectance model of `specs/conventions.md`: Lambert + Cook-Torrance with a microfacet
//! lobe ([`Lobe`]: Beckmann, RMS slope `m`, as the spec fixes; or GGX with alpha = `m`),
//! Schlick Fresnel (F0 = `rho_s`) and the separable Smith G of that lobe.
//! Pure math in a local frame where cosines are passed in directly; no images, no probes.
//!
//! Everything that depends on the microfacet distribution (D, G1, how far the lobe reaches,
//! the model's name in material.json) is a method of [`Lobe`]; [`MODEL_LOBE`] is the one line
//! that chooses the model swatch renders and estimates with.

use std::f32::consts::PI;

/// Smallest roughness the model evaluates; below it `D` overflows f32 (the spec's range starts at 0.005).
pub const MIN_ROUGHNESS: f32 = 1e-3;

/// The microfacet distribution swatch renders and estimates with (conventions.md: Beckmann).
/// Changing this line to `Lobe::Ggx` swaps the model everywhere, material.json's `model` included.
pub const MODEL_LOBE: Lobe = Lobe::Beckmann;

/// Beckmann lobes are cut where tan(theta_h) = `BECKMANN_CUT * m`: the projected area left
/// outside is exactly exp(-3.5^2) = 4.8e-6, and D there is that fraction of its peak times
/// cos^-4(theta_cut) (1 for sharp lobes, 4.4 at m = 0.3).
pub const BECKMANN_CUT: f32 = 3.5;

/// GGX lobes' core ends where tan(theta_h) = `GGX_CUT * m` (alpha = m): bright texels nearer
/// than that are sub-sampled, farther ones taken as one sample each. GGX's tail falls only as
/// tan^-4 and is never cut: the integrator adds the residual beyond the core too, at texels
/// coarser the farther they lie (`render::integrator::TAIL_SPACING`). The projected area outside
/// the core is exactly `1 / (1 + GGX_CUT^2)` = 0.5 % whatever alpha is, and D there is
/// `(1 + tan^2)^2 / (1 + GGX_CUT^2)^2` of its peak: 3e-5 for sharp lobes, 9e-3 at m = 0.3,
/// 77 degrees from the normal (measured in `tests/lobe.rs`; the integrator against brute force
/// over every texel, tail included, in `tests/render.rs` and `render::integrator`'s tests).
pub const GGX_CUT: f32 = 14.0;

/// A microfacet normal distribution with its Smith masking term; `m` is its roughness
/// (Beckmann RMS slope, or GGX alpha), at least [`MIN_ROUGHNESS`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Lobe {
    /// Beckmann `D(h) = exp(-tan^2 / m^2) / (pi m^2 cos^4)` with the Walter et al. 2007
    /// rational Smith G1 (conventions.md).
    Beckmann,
    /// GGX / Trowbridge-Reitz `D(h) = a^2 / (pi cos^4 (a^2 + tan^2)^2)`, a = m, with its exact
    /// Smith G1 `2 / (1 + sqrt(1 + a^2 tan^2))` (Walter et al. 2007, eq. 33 and 34).
    Ggx,
}

impl Default for Lobe {
    fn default() -> Self {
        MODEL_LOBE
    }
}

impl Lobe {
    /// Normal distribution `D(h)` in 1/sr for `cos_h = n . h` and roughness `m`, normalised so
    /// that the integral of `D(h) cos(theta_h)` over the hemisphere of h is 1; 0 at and below
    /// the horizon (cos_h <= 1e-4).
    #[inline]
    pub fn d(self, cos_h: f32, m: f32) -> f32 {
        if cos_h <= 1e-4 {
            return 0.0;
        }
        let m = m.max(MIN_ROUGHNESS);
        let c2 = cos_h * cos_h;
        let tan2 = (1.0 - c2).max(0.0) / c2;
        let m2 = m * m;
        match self {
            Lobe::Beckmann => (-tan2 / m2).exp() / (PI * m2 * c2 * c2),
            Lobe::Ggx => {
                let s = m2 + tan2;
                m2 / (PI * c2 * c2 * s * s)
            }
        }
    }

    /// Smith masking `G1` (dimensionless, in [0, 1]) of a direction at `cos_t = n . w` from the
    /// normal, roughness `m`: 0 at and below the horizon, 1 along the normal.
    #[inline]
    pub fn g1(self, cos_t: f32, m: f32) -> f32 {
        if cos_t <= 0.0 {
            return 0.0;
        }
        if cos_t >= 1.0 {
            return 1.0;
        }
        let m = m.max(MIN_ROUGHNESS);
        let tan = (1.0 - cos_t * cos_t).sqrt() / cos_t;
        match self {
            Lobe::Beckmann => {
                let a = 1.0 / (m * tan);
                if a >= 1.6 {
                    1.0
                } else {
                    (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)
                }
            }
            Lobe::Ggx => {
                let at = m * tan;
                2.0 / (1.0 + (1.0 + at * at).sqrt())
            }
        }
    }

    /// tan(theta_h) beyond which the integrator treats this lobe as zero (dimensionless; see
    /// [`BECKMANN_CUT`]), or, for a heavy tail ([`Lobe::heavy_tail`]), beyond which it takes
    /// each bright texel as one sample ([`GGX_CUT`]).
    #[inline]
    pub fn cut_tan(self, m: f32) -> f32 {
        let m = m.max(MIN_ROUGHNESS);
        match self {
            Lobe::Beckmann => BECKMANN_CUT * m,
            Lobe::Ggx => GGX_CUT * m,
        }
    }

    /// Width of the lobe's core as a slope (dimensionless): the Beckmann RMS slope whose D has
    /// the same curvature at the peak. `m` for Beckmann; GGX's `D ~ D0 (1 - 2 tan^2 / a^2)`
    /// near the peak is Beckmann's at `a / sqrt(2)`. The integrator spaces its samples of bright
    /// texels by it.
    #[inline]
    pub fn core_slope(self, m: f32) -> f32 {
        let m = m.max(MIN_ROUGHNESS);
        match self {
            Lobe::Beckmann => m,
            Lobe::Ggx => m * std::f32::consts::FRAC_1_SQRT_2,
        }
    }

    /// Whether a bright light beyond [`Lobe::cut_tan`] still adds to the radiance: GGX's tail
    /// falls only as tan^-4 (a sun 1e4 times the sky adds about 1 % to a normal 60 degrees
    /// from its highlight at m = 0.05), Beckmann's as exp(-tan^2 / m^2). The integrator then
    /// adds the bright texels beyond the cut, one sample per texel, and the residual over the
    /// whole hemisphere, band by band.
    #[inline]
    pub fn heavy_tail(self) -> bool {
        matches!(self, Lobe::Ggx)
    }

    /// Whether D and G1 are rational (no `exp`), so that a loop over texels evaluating them
    /// everywhere without branches vectorises: GGX's; Beckmann's D calls `exp`, so the
    /// integrator evaluates it only for the texels it keeps.
    #[inline]
    pub fn branchless_weights(self) -> bool {
        matches!(self, Lobe::Ggx)
    }

    /// The model's name in material.json's `brdf.model`.
    pub fn model_name(self) -> &'static str {
        match self {
            Lobe::Beckmann => "cook-torrance-beckmann-schlick",
            Lobe::Ggx => "cook-torrance-ggx-schlick",
        }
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
/// `roughness` (the lobe's roughness: Beckmann RMS slope for [`MODEL_LOBE`] = Beckmann).
/// The lobe itself is not a field: material.json names it in `brdf.model`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Brdf {
    /// Lambertian albedo rho_d per channel, in [0, 1].
    pub diffuse_albedo: [f32; 3],
    /// Schlick F0 rho_s, in [0, 1].
    pub specular_albedo: f32,
    /// Roughness m of the lobe (Beckmann RMS slope, or GGX alpha).
    pub roughness: f32,
}

impl Brdf {
    /// Full BRDF value `f(wi, wo)` in 1/sr with the [`MODEL_LOBE`], for unit vectors in a frame
    /// where the normal is +z.
    pub fn eval(&self, wi: glam::Vec3, wo: glam::Vec3) -> [f32; 3] {
        self.eval_with(MODEL_LOBE, wi, wo)
    }

    /// Full BRDF value `f(wi, wo)` in 1/sr with microfacet lobe `lobe`, normal = +z.
    pub fn eval_with(&self, lobe: Lobe, wi: glam::Vec3, wo: glam::Vec3) -> [f32; 3] {
        if wi.z <= 0.0 || wo.z <= 0.0 {
            return [0.0; 3];
        }
        let spec = self.specular_scale_with(lobe, wi, wo);
        let [r, g, b] = self.diffuse_albedo;
        [r / PI + spec, g / PI + spec, b / PI + spec]
    }

    /// The (grey) specular term `F D G / (4 cos_i cos_o)` in 1/sr with the [`MODEL_LOBE`],
    /// normal = +z.
    pub fn specular_scale(&self, wi: glam::Vec3, wo: glam::Vec3) -> f32 {
        self.specular_scale_with(MODEL_LOBE, wi, wo)
    }

    /// The (grey) specular term `F D G / (4 cos_i cos_o)` in 1/sr with lobe `lobe`, normal = +z.
    pub fn specular_scale_with(&self, lobe: Lobe, wi: glam::Vec3, wo: glam::Vec3) -> f32 {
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
        f * lobe.d(h.z, m) * lobe.g1(cos_i, m) * lobe.g1(cos_o, m) / (4.0 * cos_i * cos_o)
    }
}
