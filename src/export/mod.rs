//! The package's exports for artists' tools: glTF 2.0 (`material.gltf` + `.bin`), OpenUSD
//! (`material.usda`, UsdPreviewSurface) and MaterialX 1.39 (`material.mtlx`, OpenPBR Surface),
//! all from one [`Material`] converted once ([`ExportedMaterial`]): GGX roughness from the fit
//! of [`fit_ggx`], F0 = rho_s, and with mesostructure the normal map and the specular occlusion.
//!
//! Every format here uses GGX with alpha = roughness^2 (glTF `roughnessFactor`,
//! UsdPreviewSurface `roughness`, OpenPBR `specular_roughness`), so each gets
//! `sqrt(alpha)` of the fit.

pub mod gltf;
pub mod mesh;
pub mod mtlx;
pub mod usd;

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::brdf::{Brdf, Lobe};
use crate::error::{Error, Result};
use crate::image::{Mask, RgbImage};
use crate::probe::Probe;
use crate::render::shapes::{render_shape, Shape};
use crate::render::Integrator;
use crate::material::{fit_ggx, ior_for_f0, GgxFit, Material};

/// The sRGB-encoded 8-bit copy of `specular_occlusion.exr` the exports reference (glTF reads
/// only PNG and JPEG; its `specularColorTexture` is sRGB-encoded by definition).
pub const SPECULAR_OCCLUSION_PNG: &str = "specular_occlusion.png";

/// Maps the exports reference, file names relative to the package folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExportMaps {
    /// Tangent-space normal map, 8-bit linear, green up.
    pub normal_png: String,
    /// Specular occlusion (F0 scale), 8-bit sRGB-encoded grey.
    pub specular_occlusion_png: String,
    /// The float original it is encoded from.
    pub specular_occlusion_exr: String,
}

/// The material as the exports write it (material.json `exports`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExportedMaterial {
    /// Which BRDF of material.json the exports carry.
    pub source: String,
    /// Its values (rho_d, rho_s, and the source lobe's m).
    pub brdf: Brdf,
    /// The GGX lobe fitted to it.
    pub ggx: GgxFit,
    /// Index of refraction giving F0 = rho_s (`((ior - 1) / (ior + 1))^2 * specular_colour`).
    pub ior: f32,
    /// Grey specular colour making up F0 beyond [`crate::material::MAX_IOR`] (1 below it).
    pub specular_colour: f32,
    /// Normal and specular-occlusion maps, when the package has mesostructure.
    pub maps: Option<ExportMaps>,
    /// Files written.
    pub files: Vec<String>,
}

impl ExportedMaterial {
    /// Converts `material` (fits the GGX lobe: about 0.1 s).
    pub fn new(material: &Material) -> Self {
        let brdf = material.exported_brdf();
        let ggx = fit_ggx(material.lobe, brdf.roughness, brdf.specular_albedo);
        let (ior, specular_colour) = ior_for_f0(brdf.specular_albedo);
        let maps = material.maps.as_ref().map(|m| ExportMaps {
            normal_png: m.normal_png.clone(),
            specular_occlusion_png: SPECULAR_OCCLUSION_PNG.into(),
            specular_occlusion_exr: m.specular_occlusion_exr.clone(),
        });
        let source = if material.maps.is_some() {
            "mesostructure.brdf: the BRDF for rendering with the normal map (microfacet roughness and rho_s when the joint fit ran)"
        } else {
            "brdf: the estimate"
        };
        let mut files = vec![gltf::GLTF_FILE, gltf::BIN_FILE, usd::USD_FILE, mtlx::MTLX_FILE];
        if maps.is_some() {
            files.push(SPECULAR_OCCLUSION_PNG);
        }
        Self { source: source.into(), brdf, ggx, ior, specular_colour, maps, files: files.into_iter().map(String::from).collect() }
    }
}

impl ExportedMaterial {
    /// Measures [`GgxFit::sphere_relative_rms`]: renders the exported BRDF with the fitted GGX
    /// alpha on the sphere of `reference` (the same view and size, [`Shape::Sphere`] of radius 1)
    /// under `probe` and compares it with `reference` over the pixels of `mask`.
    pub fn measure_on_sphere(&mut self, probe: &Probe, reference: &RgbImage, mask: &Mask) {
        let ggx = Brdf { roughness: self.ggx.alpha, ..self.brdf };
        let integrator = Integrator::with_lobe(probe, Lobe::Ggx);
        let (img, _) = render_shape(&integrator, &ggx, &Shape::Sphere { radius: 1.0 }, reference.width);
        self.ggx.sphere_relative_rms = relative_rms(&img, reference, mask);
    }
}

/// Relative RMS difference of `a` from `reference` over the pixels of `mask` (all channels):
/// `sqrt(sum (a - ref)^2 / sum ref^2)`; `None` when the sizes differ or the reference is black.
pub fn relative_rms(a: &RgbImage, reference: &RgbImage, mask: &Mask) -> Option<f32> {
    if (a.width, a.height) != (reference.width, reference.height) || (mask.width, mask.height) != (a.width, a.height) {
        return None;
    }
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for ((p, q), &inside) in a.pixels.iter().zip(&reference.pixels).zip(&mask.inside) {
        if inside {
            for k in 0..3 {
                num += ((p[k] - q[k]) as f64).powi(2);
                den += (q[k] as f64).powi(2);
            }
        }
    }
    (den > 0.0 && num.is_finite()).then(|| (num / den).sqrt() as f32)
}

/// A name usable as a USD prim, a MaterialX node and a glTF name: ASCII letters, digits and
/// `_`, not starting with a digit.
pub fn identifier(name: &str) -> String {
    let mut s: String = name.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
    if s.is_empty() || s.starts_with(|c: char| c.is_ascii_digit()) {
        s.insert_str(0, "m_");
    }
    s
}

/// Writes the sRGB 8-bit grey PNG of a specular-occlusion EXR.
fn write_occlusion_png(exr: &Path, png: &Path) -> Result<()> {
    let occ = crate::io::read_radiance(exr)?;
    let bytes: Vec<u8> = occ
        .pixels
        .iter()
        .map(|p| {
            let o = if p[0].is_finite() { p[0].clamp(0.0, 1.0) } else { 1.0 };
            (crate::io::srgb_encode(o) * 255.0).round() as u8
        })
        .collect();
    let (Ok(w), Ok(h)) = (u32::try_from(occ.width), u32::try_from(occ.height)) else {
        return Err(Error::invalid(exr, "too large for a PNG"));
    };
    image::GrayImage::from_raw(w, h, bytes)
        .ok_or_else(|| Error::invalid(exr, "pixel count does not match its size"))?
        .save_with_format(png, image::ImageFormat::Png)
        .map_err(|e| Error::invalid(png, format!("cannot write PNG: {e}")))
}

/// Writes every export of `mat` into the package folder `dir` (which must already hold the
/// mesostructure maps it references), `name` naming the material inside the files.
pub fn write_all(dir: &Path, mat: &ExportedMaterial, name: &str) -> Result<()> {
    if let Some(maps) = &mat.maps {
        write_occlusion_png(&dir.join(&maps.specular_occlusion_exr), &dir.join(&maps.specular_occlusion_png))?;
    }
    let mesh = mesh::SphereMesh::new();
    let id = identifier(name);
    gltf::write(dir, mat, &mesh, &id)?;
    usd::write(dir, mat, &mesh, &id)?;
    mtlx::write(dir, mat, &id)
}
