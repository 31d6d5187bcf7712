//! The material record: what a package says about the material, in one typed place. The BRDF
//! values with the model that gives them meaning (conventions.md), the 90 % intervals when the
//! estimator has them, the mesostructure maps when the package has them, and the conversion to
//! the GGX lobe that glTF, USD and MaterialX use ([`GgxFit`]). Package writing, the exports,
//! `swatch render` and the estimator's result all go through [`Material`]; material.json itself
//! is [`MaterialRecord`] ([`record`]), written from it and read back into it.

pub mod record;

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::brdf::{schlick_parts, Brdf, Lobe};
use crate::error::{Error, Result};
use crate::estimate::uncertainty::Uncertainty;
use crate::estimate::Estimate;

pub use record::{
    Diagnostics, EstimatorRecord, EstimatorSummary, ExemplarHdr, InputsRecord, MaterialHead, MaterialRecord, MesostructureRecord,
    ProbeHdr, ProcessRecord, Software, TermsSummary, ViewSource, WhiteBalance, WhiteBalanceSource, SCHEMA,
};

/// Every model swatch can render, by its material.json name.
pub const KNOWN_LOBES: [Lobe; 2] = [Lobe::Beckmann, Lobe::Ggx];

/// The lobe a material.json `brdf.model` names, or `None` for a model swatch does not know.
pub fn lobe_of_model(model: &str) -> Option<Lobe> {
    KNOWN_LOBES.into_iter().find(|l| l.model_name() == model)
}

/// The mesostructure maps of a package (capture-format.md), file names relative to the
/// package folder, with the BRDF to render them with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MesostructureMaps {
    /// Tangent-space normals, 8-bit `(n + 1) / 2`, OpenGL convention (+y = green = up the image).
    pub normal_png: String,
    /// Tangent-space normals, float32 RGB = xyz.
    pub normal_exr: String,
    /// The rho_s scale in [0, 1] (replicated in R, G, B).
    pub specular_occlusion_exr: String,
    /// Side of the square tileable texture, pixels.
    pub texture_px: usize,
    /// The BRDF for rendering with the normal map: the joint fit's microfacet one, or the
    /// apparent one when the joint fit was off.
    pub brdf: Brdf,
}

impl MesostructureMaps {
    /// The maps `swatch process` writes into a package (`normal.png`, `normal.exr`,
    /// `specular_occlusion.exr`, mesostructure/output.rs) for a `texture_px` texture.
    pub fn in_package(texture_px: usize, brdf: Brdf) -> Self {
        use crate::mesostructure::output::{NORMAL_STEM, SPECULAR_OCCLUSION_STEM};
        Self {
            normal_png: format!("{NORMAL_STEM}.png"),
            normal_exr: format!("{NORMAL_STEM}.exr"),
            specular_occlusion_exr: format!("{SPECULAR_OCCLUSION_STEM}.exr"),
            texture_px,
            brdf,
        }
    }
}

/// One material: the model, its parameters, their intervals and the maps.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// The microfacet lobe the parameters belong to (material.json `brdf.model`).
    pub lobe: Lobe,
    /// rho_d, rho_s and m of that lobe: the apparent BRDF, for a surface without normal maps.
    pub brdf: Brdf,
    /// 90 % intervals of the parameters, when the estimator gives them.
    pub uncertainty: Option<Uncertainty>,
    /// The mesostructure maps, when the package has them.
    pub maps: Option<MesostructureMaps>,
}

/// material.json's `brdf` block (capture-format.md), field for field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BrdfRecord {
    /// The model's name ([`Lobe::model_name`]); read as empty when the file has none, which
    /// [`Material::from_brdf_record`] refuses.
    #[serde(default)]
    pub model: String,
    /// rho_d, linear RGB.
    pub diffuse_albedo: [f32; 3],
    /// rho_s (Schlick F0).
    pub specular_albedo: f32,
    /// Roughness m of the lobe (Beckmann RMS slope, or GGX alpha).
    pub roughness: f32,
}

impl Material {
    /// The material of an estimate (no maps yet).
    pub fn from_estimate(est: &Estimate) -> Self {
        Self { lobe: est.lobe, brdf: est.brdf, uncertainty: est.uncertainty.clone(), maps: None }
    }

    /// The `brdf` block of material.json.
    pub fn brdf_record(&self) -> BrdfRecord {
        BrdfRecord {
            model: self.lobe.model_name().to_string(),
            diffuse_albedo: self.brdf.diffuse_albedo,
            specular_albedo: self.brdf.specular_albedo,
            roughness: self.brdf.roughness,
        }
    }

    /// The BRDF the exports carry: with maps, the one to render them with; else [`Material::brdf`].
    pub fn exported_brdf(&self) -> Brdf {
        self.maps.as_ref().map(|m| m.brdf).unwrap_or(self.brdf)
    }

    /// Reads the material of a material.json ([`MaterialHead`]: its `brdf` block, whose
    /// `model` must be one swatch knows ([`KNOWN_LOBES`]), and `uncertainty` when present;
    /// no maps). Errors name the file and the key.
    pub fn read(path: &Path) -> Result<Self> {
        let head = MaterialHead::read(path)?;
        Self::from_brdf_record(&head.brdf, head.uncertainty, path)
    }

    /// The material of a `brdf` block (no maps): the model must be one swatch knows, the
    /// albedos in [0, 1] and the roughness positive; `path` names the file in errors.
    pub fn from_brdf_record(b: &BrdfRecord, uncertainty: Option<Uncertainty>, path: &Path) -> Result<Self> {
        if b.model.is_empty() {
            return Err(Error::invalid(path, "brdf.model is missing: it names the reflectance model the values belong to"));
        }
        let Some(lobe) = lobe_of_model(&b.model) else {
            let known: Vec<&str> = KNOWN_LOBES.iter().map(|l| l.model_name()).collect();
            return Err(Error::invalid(
                path,
                format!(
                    "brdf.model \"{}\" is not a model swatch knows (it renders {}); its values cannot be rendered with another model",
                    b.model,
                    known.join(", ")
                ),
            ));
        };
        let brdf = Brdf { diffuse_albedo: b.diffuse_albedo, specular_albedo: b.specular_albedo, roughness: b.roughness };
        let ok = brdf.diffuse_albedo.iter().all(|x| (0.0..=1.0).contains(x))
            && (0.0..=1.0).contains(&brdf.specular_albedo)
            && brdf.roughness.is_finite()
            && brdf.roughness > 0.0;
        if !ok {
            return Err(Error::invalid(path, "albedos must lie in [0, 1] and roughness must be positive"));
        }
        Ok(Self { lobe, brdf, uncertainty, maps: None })
    }
}

/// The GGX lobe that best reproduces a material's lobe, and how well (material.json `exports.ggx`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GgxFit {
    /// The lobe fitted from and its roughness (Beckmann RMS slope m).
    pub source_model: String,
    /// Roughness of the source lobe.
    pub source_roughness: f32,
    /// GGX alpha of the fit (dimensionless, D's width parameter).
    pub alpha: f32,
    /// `sqrt(alpha)`: glTF `roughnessFactor`, UsdPreviewSurface `roughness`, OpenPBR
    /// `specular_roughness` (each squares it back to alpha).
    pub perceptual_roughness: f32,
    /// Relative RMS difference of the cos-weighted specular term after the fit (see [`fit_ggx`]).
    pub relative_rms_error: f32,
    /// The same with alpha = m, the conversion often assumed.
    pub relative_rms_error_alpha_equals_m: f32,
    /// What was minimised.
    pub objective: String,
    /// Relative RMS difference, over the sphere's pixels, of swatch's render of the fitted GGX
    /// lobe from `sphere.exr` (the source lobe), both under the capture's probe: what the
    /// conversion changes in the picture (absent until measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sphere_relative_rms: Option<f32>,
}

/// Quadrature of the specular lobe's L2 distance, in the half-vector parametrisation: for each
/// view direction (density cos(theta_o) over the hemisphere, as the pixels of an orthographic
/// sphere image), half vectors on a log grid of tan(theta_h) (both lobes resolved whatever m)
/// times a uniform azimuth grid; the light direction is the view reflected about h.
struct LobeQuadrature {
    /// Per node: `n . h`, `cos_i`, `cos_o` and the weight (F / (4 cos_o))^2 * Jacobian * measure.
    nodes: Vec<[f32; 4]>,
}

/// View directions, tan(theta_h) and azimuth nodes of [`LobeQuadrature`].
const QUAD_VIEWS: usize = 24;
const QUAD_TAN: usize = 240;
const QUAD_AZIMUTH: usize = 48;

impl LobeQuadrature {
    /// Nodes for a lobe of roughness about `m` and Fresnel F0 `rho_s`.
    fn new(m: f32, rho_s: f32) -> Self {
        let (x0, x1) = ((0.01 * m as f64).ln(), 600f64.ln());
        let dx = (x1 - x0) / QUAD_TAN as f64;
        let dphi = 2.0 * std::f64::consts::PI / QUAD_AZIMUTH as f64;
        let mut nodes = Vec::with_capacity(QUAD_VIEWS * QUAD_TAN * QUAD_AZIMUTH);
        for iv in 0..QUAD_VIEWS {
            // cos(theta_o) sin(theta_o) d(theta_o) = d(cos^2) / 2: midpoints uniform in cos^2,
            // times 2 pi for the view azimuth (isotropic lobes: one azimuth stands for all).
            let c2 = (iv as f64 + 0.5) / QUAD_VIEWS as f64;
            let cos_o = c2.sqrt();
            let sin_o = (1.0 - c2).sqrt();
            let wo = [sin_o, 0.0, cos_o];
            let view_weight = std::f64::consts::PI / QUAD_VIEWS as f64;
            for it in 0..QUAD_TAN {
                let t = (x0 + (it as f64 + 0.5) * dx).exp();
                let cos_h = 1.0 / (1.0 + t * t).sqrt();
                let sin_h = t * cos_h;
                // d(omega_h) = sin(theta_h) d(theta_h) d(phi), d(theta_h) = dt / (1 + t^2), dt = t dx.
                let d_theta = t * dx / (1.0 + t * t);
                for ip in 0..QUAD_AZIMUTH {
                    let phi = (ip as f64 + 0.5) * dphi;
                    let h = [sin_h * phi.cos(), sin_h * phi.sin(), cos_h];
                    let oh = wo[0] * h[0] + wo[1] * h[1] + wo[2] * h[2];
                    if oh <= 0.0 {
                        continue;
                    }
                    let cos_i = 2.0 * oh * h[2] - wo[2];
                    if cos_i <= 1e-4 {
                        continue;
                    }
                    let (fa, fb) = schlick_parts(oh as f32);
                    let f = (rho_s * fa + fb) as f64;
                    // d(omega_i) = 4 (o . h) d(omega_h); residual (f_spec cos_i) = F D G / (4 cos_o).
                    let jac = 4.0 * oh * sin_h * d_theta * dphi;
                    let amp = f / (4.0 * cos_o);
                    nodes.push([cos_h as f32, cos_i as f32, cos_o as f32, (amp * amp * jac * view_weight) as f32]);
                }
            }
        }
        Self { nodes }
    }

    /// `D G` of `lobe` at roughness `r` at every node.
    fn dg(&self, lobe: Lobe, r: f32) -> Vec<f32> {
        self.nodes.iter().map(|&[ch, ci, co, _]| lobe.d(ch, r) * lobe.g1(ci, r) * lobe.g1(co, r)).collect()
    }

    /// Integral of `(a - b)^2` against the weights, in double precision.
    fn distance2(&self, a: &[f32], b: &[f32]) -> f64 {
        self.nodes.iter().zip(a.iter().zip(b)).map(|(n, (&x, &y))| n[3] as f64 * ((x - y) as f64).powi(2)).sum()
    }

    /// Integral of `a^2` against the weights.
    fn norm2(&self, a: &[f32]) -> f64 {
        self.nodes.iter().zip(a).map(|(n, &x)| n[3] as f64 * (x as f64).powi(2)).sum()
    }
}

/// Fits the GGX alpha whose specular term best reproduces `source`'s at roughness `m` and F0
/// `rho_s`: least squares of `f_spec(wi, wo) cos(theta_i)` (1/sr times cosine: the radiance a
/// sphere pixel gets per unit irradiance from `wi`) over light directions on the hemisphere and
/// view directions weighted by cos(theta_o) (the orthographic sphere's pixels), golden-section
/// search in log alpha over [m / 4, 4 m]. The error is relative RMS against the source lobe.
/// A GGX source is returned as is (alpha = m, no error).
pub fn fit_ggx(source: Lobe, m: f32, rho_s: f32) -> GgxFit {
    let m = m.max(crate::brdf::MIN_ROUGHNESS);
    let objective = "least squares of f_spec(wi, wo) cos(theta_i) over wi on the hemisphere and wo weighted by cos(theta_o) (an orthographic sphere's pixels), golden-section search in log alpha";
    if source == Lobe::Ggx {
        return GgxFit {
            source_model: source.model_name().into(),
            source_roughness: m,
            alpha: m,
            perceptual_roughness: m.sqrt(),
            relative_rms_error: 0.0,
            relative_rms_error_alpha_equals_m: 0.0,
            objective: "identity (the source lobe is GGX)".into(),
            sphere_relative_rms: None,
        };
    }
    let q = LobeQuadrature::new(m, rho_s.clamp(0.0, 1.0));
    let target = q.dg(source, m);
    let norm = q.norm2(&target).max(f64::MIN_POSITIVE);
    let err = |alpha: f32| q.distance2(&q.dg(Lobe::Ggx, alpha), &target) / norm;
    let (mut a, mut b) = ((m / 4.0).ln(), (4.0 * m).ln());
    let g = (5f32.sqrt() - 1.0) / 2.0;
    let (mut c, mut d) = (b - g * (b - a), a + g * (b - a));
    let (mut fc, mut fd) = (err(c.exp()), err(d.exp()));
    while b - a > 1e-4 {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = err(c.exp());
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = err(d.exp());
        }
    }
    let alpha = ((a + b) / 2.0).exp();
    GgxFit {
        source_model: source.model_name().into(),
        source_roughness: m,
        alpha,
        perceptual_roughness: alpha.sqrt(),
        relative_rms_error: err(alpha).sqrt() as f32,
        relative_rms_error_alpha_equals_m: err(m).sqrt() as f32,
        objective: objective.into(),
        sphere_relative_rms: None,
    }
}

/// The index of refraction whose dielectric Fresnel reflectance at normal incidence,
/// `((ior - 1) / (ior + 1))^2`, equals `f0` (dimensionless), capped at [`MAX_IOR`]; with the
/// specular colour that makes up the rest (`f0 / F0(ior)`, 1 below the cap).
pub fn ior_for_f0(f0: f32) -> (f32, f32) {
    let f0 = if f0.is_finite() { f0.clamp(0.0, 1.0) } else { 0.0 };
    let s = f0.sqrt();
    let ior = if s >= 1.0 { MAX_IOR } else { ((1.0 + s) / (1.0 - s)).min(MAX_IOR) };
    let f_ior = ((ior - 1.0) / (ior + 1.0)).powi(2);
    let colour = if f_ior > 0.0 { f0 / f_ior } else { 1.0 };
    (ior, if (colour - 1.0).abs() < 1e-6 { 1.0 } else { colour })
}

/// Largest index of refraction the exports write (F0 = 0.669): beyond it F0 goes into the
/// specular colour.
pub const MAX_IOR: f32 = 10.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ior_reproduces_f0() {
        for f0 in [0.0f32, 0.001, 0.04, 0.2, 0.6, 0.9, 1.0] {
            let (ior, colour) = ior_for_f0(f0);
            let back = ((ior - 1.0) / (ior + 1.0)).powi(2) * colour;
            assert!((back - f0).abs() < 1e-5, "f0 {f0}: ior {ior} colour {colour} gives {back}");
            assert!((1.0..=MAX_IOR).contains(&ior));
        }
        assert_eq!(ior_for_f0(0.04).1, 1.0);
        assert!((ior_for_f0(0.04).0 - 1.5).abs() < 1e-4);
    }

    #[test]
    fn unknown_models_are_not_known() {
        assert_eq!(lobe_of_model("cook-torrance-beckmann-schlick"), Some(Lobe::Beckmann));
        assert_eq!(lobe_of_model("cook-torrance-ggx-schlick"), Some(Lobe::Ggx));
        assert_eq!(lobe_of_model("disney-principled"), None);
    }
}
