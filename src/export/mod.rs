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
use crate::render::shapes::{shade_pixels, Shape};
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
    /// Measures [`GgxFit::sphere_relative_rms`]: the exported BRDF with the fitted GGX alpha,
    /// shaded on the sphere of `reference` (the same view and size, [`Shape::Sphere`] of radius 1)
    /// under `probe`, against `reference` over the pixels of `mask`, by
    /// [`sampled_relative_rms`] (the full render's figure within 1 %, at a fifth of its cost).
    pub fn measure_on_sphere(&mut self, probe: &Probe, reference: &RgbImage, mask: &Mask) {
        let ggx = Brdf { roughness: self.ggx.alpha, ..self.brdf };
        let integrator = Integrator::with_lobe(probe, Lobe::Ggx);
        let shape = Shape::Sphere { radius: 1.0 };
        self.ggx.sphere_relative_rms =
            sampled_relative_rms(reference, mask, |pixels| shade_pixels(&integrator, &ggx, &shape, reference.width, pixels));
    }
}

/// Side, pixels, of the blocks [`sampled_relative_rms`] shades one pixel of where the
/// reference is smooth.
pub const SAMPLED_RMS_BLOCK_PX: usize = 4;
/// [`sampled_relative_rms`] shades every pixel of a block where the reference's range over the
/// block's pixels, in some channel, exceeds this fraction of the reference's RMS over the mask.
pub const SAMPLED_RMS_REFINE: f32 = 0.1;

/// [`relative_rms`] of the square image `shade` renders from `reference` over `mask`, shading
/// only some of its pixels: `shade` gets pixels `(col, row)` and returns their radiance. The
/// mask is cut into [`SAMPLED_RMS_BLOCK_PX`]-pixel blocks; where the reference varies
/// ([`SAMPLED_RMS_REFINE`]: highlights, sharp reflections, the rim) every pixel of the block
/// is shaded, elsewhere the one nearest the block's centre stands for the block's pixels in
/// the squared difference (the reference's own sum is exact). Measured against the full render
/// on three probes (a sun ahead, a sun at the rim, venice's sky) at Beckmann m 0.01 to 0.2: at
/// most 0.65 % off, shading 7 to 29 % of the pixels. `None` as [`relative_rms`].
pub fn sampled_relative_rms(reference: &RgbImage, mask: &Mask, shade: impl FnOnce(&[(usize, usize)]) -> Vec<[f32; 3]>) -> Option<f32> {
    let (w, h) = (reference.width, reference.height);
    if w != h || (mask.width, mask.height) != (w, h) {
        return None;
    }
    let (mut den, mut count) = (0.0f64, 0usize);
    for (q, &inside) in reference.pixels.iter().zip(&mask.inside) {
        if inside {
            den += q.iter().map(|&c| (c as f64).powi(2)).sum::<f64>();
            count += 1;
        }
    }
    if den.is_nan() || den <= 0.0 {
        return None;
    }
    let threshold = SAMPLED_RMS_REFINE as f64 * (den / (3 * count) as f64).sqrt();
    let k = SAMPLED_RMS_BLOCK_PX;
    // The pixels to shade, each with the number of mask pixels it stands for.
    let (mut pixels, mut weights) = (Vec::new(), Vec::new());
    let mut block = Vec::with_capacity(k * k);
    for by in (0..h).step_by(k) {
        for bx in (0..w).step_by(k) {
            block.clear();
            for y in by..(by + k).min(h) {
                for x in bx..(bx + k).min(w) {
                    if mask.inside[y * w + x] {
                        block.push((x, y));
                    }
                }
            }
            let Some(&first) = block.first() else { continue };
            let spread = (0..3)
                .map(|c| {
                    let values = block.iter().map(|&(x, y)| reference.get(x, y)[c] as f64);
                    values.clone().fold(f64::NEG_INFINITY, f64::max) - values.fold(f64::INFINITY, f64::min)
                })
                .fold(0.0, f64::max);
            if spread > threshold {
                pixels.extend_from_slice(&block);
                weights.extend(std::iter::repeat_n(1.0, block.len()));
            } else {
                let (cx, cy) = (bx + k / 2, by + k / 2);
                let d2 = |&(x, y): &(usize, usize)| x.abs_diff(cx).pow(2) + y.abs_diff(cy).pow(2);
                let centre = block.iter().copied().fold(first, |best, p| if d2(&p) < d2(&best) { p } else { best });
                pixels.push(centre);
                weights.push(block.len() as f64);
            }
        }
    }
    let shaded = shade(&pixels);
    if shaded.len() != pixels.len() {
        return None;
    }
    let num: f64 = pixels
        .iter()
        .zip(&shaded)
        .zip(&weights)
        .map(|((&(x, y), p), &wt)| {
            let q = reference.get(x, y);
            wt * (0..3).map(|c| ((p[c] - q[c]) as f64).powi(2)).sum::<f64>()
        })
        .sum();
    num.is_finite().then(|| (num / den).sqrt() as f32)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::shapes::render_shape;
    use glam::Vec3;

    /// The renderer's banded sky ([`crate::render::test_probes::banded_sky`]) with a 3x3-texel
    /// sun at about 2000 times the sky in direction `sun`.
    fn probe(sun: Vec3) -> Probe {
        crate::render::test_probes::banded_sky(sun.normalize(), 3, [2000.0, 1800.0, 1500.0])
    }

    /// The sampled relative RMS against the full render's ([`relative_rms`]) on a 256 px sphere,
    /// Beckmann reference against its fitted GGX lobe: a sun ahead of the sphere at m 0.01, 0.05
    /// and 0.2, and one behind it (its highlight on the rim) at 0.05: within 1 %, shading at most
    /// half the pixels.
    #[test]
    fn sampled_relative_rms_agrees_with_the_full_render() {
        let size = 256;
        let shape = Shape::Sphere { radius: 1.0 };
        let mut failures = Vec::new();
        for (sun, m) in [(Vec3::new(0.3, 0.5, 0.8), 0.01f32), (Vec3::new(0.3, 0.5, 0.8), 0.05), (Vec3::new(0.3, 0.5, 0.8), 0.2), (Vec3::new(0.2, 0.4, -0.9), 0.05)] {
            let p = probe(sun);
            let beckmann = Brdf { diffuse_albedo: [0.3, 0.2, 0.1], specular_albedo: 0.05, roughness: m };
            let (reference, mask) = render_shape(&Integrator::with_lobe(&p, Lobe::Beckmann), &beckmann, &shape, size);
            let ggx = Brdf { roughness: fit_ggx(Lobe::Beckmann, m, 0.05).alpha, ..beckmann };
            let integrator = Integrator::with_lobe(&p, Lobe::Ggx);
            let (full_img, _) = render_shape(&integrator, &ggx, &shape, size);
            let full = relative_rms(&full_img, &reference, &mask).expect("full");
            let mut shaded = 0;
            let sampled = sampled_relative_rms(&reference, &mask, |pixels| {
                shaded = pixels.len();
                shade_pixels(&integrator, &ggx, &shape, size, pixels)
            })
            .expect("sampled");
            let inside = mask.inside.iter().filter(|&&i| i).count();
            let off = (sampled / full - 1.0).abs();
            eprintln!("sun {sun} m {m}: full {full:.5} sampled {sampled:.5} ({:.3} % off), {shaded} of {inside} pixels shaded", 100.0 * off);
            if off >= 0.01 || 2 * shaded > inside {
                failures.push(format!("sun {sun} m {m}: full {full} sampled {sampled}, {shaded} of {inside} pixels shaded"));
            }
        }
        assert!(failures.is_empty(), "{}", failures.join("\n"));
    }

    /// The pixels `shade_pixels` shades are those of `render_shape`, bit for bit, so a block
    /// shaded pixel by pixel is the full render's.
    #[test]
    fn shaded_pixels_are_the_render_s() {
        let p = probe(Vec3::new(0.3, 0.5, 0.8));
        let brdf = Brdf { diffuse_albedo: [0.3, 0.2, 0.1], specular_albedo: 0.05, roughness: 0.05 };
        let shape = Shape::Sphere { radius: 1.0 };
        for lobe in [Lobe::Beckmann, Lobe::Ggx] {
            let integrator = Integrator::with_lobe(&p, lobe);
            let size = 40;
            let (img, _) = render_shape(&integrator, &brdf, &shape, size);
            let pixels: Vec<(usize, usize)> = (0..size * size).map(|i| (i % size, i / size)).collect();
            let shaded = shade_pixels(&integrator, &brdf, &shape, size, &pixels);
            assert!(shaded.iter().zip(&img.pixels).all(|(a, b)| a.map(f32::to_bits) == b.map(f32::to_bits)), "{lobe:?}");
        }
    }

    /// Sizes that differ, or a black reference, give no figure, as [`relative_rms`].
    #[test]
    fn sampled_relative_rms_is_none_where_relative_rms_is() {
        let black = RgbImage::new(8, 8);
        let mask = Mask::filled(8, 8, true);
        assert_eq!(sampled_relative_rms(&black, &mask, |p| vec![[1.0; 3]; p.len()]), None);
        let grey = RgbImage { pixels: vec![[0.5; 3]; 64], ..RgbImage::new(8, 8) };
        assert_eq!(sampled_relative_rms(&grey, &Mask::filled(4, 4, true), |p| vec![[1.0; 3]; p.len()]), None);
        assert_eq!(sampled_relative_rms(&grey, &mask, |p| vec![[0.5; 3]; p.len()]), Some(0.0));
        let r = sampled_relative_rms(&grey, &mask, |p| vec![[0.6; 3]; p.len()]).expect("comparable");
        assert!((r - 0.2).abs() < 1e-6, "{r}");
    }
}
