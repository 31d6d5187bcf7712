//! Package files of a synthesised mesostructure (capture-format.md: `normal.exr`, `normal.png`,
//! `specular_occlusion.exr`, plus `mesostructure_preview.png`), all of the larger tileable
//! texture (the master tile itself does not tile):
//!
//! - `normal.exr`: unit tangent-space normals ([`super::source`] convention: +x right, +y up
//!   the image, +z out), float32 RGB = (x, y, z), linear, ZIP.
//! - `normal.png`: the conventional 8-bit encoding `rgb = round(255 (n + 1) / 2)`, no sRGB
//!   curve, OpenGL convention (+y = green up).
//! - `specular_occlusion.exr`: the specular-albedo scale in [0, 1], the single value
//!   replicated in R, G and B (so any EXR viewer shows it as grey, and `read_radiance` reads it).
//! - `mesostructure_preview.png`: a sphere rendered with the BRDF plus the texture tiled over
//!   it (1:1 pixels, planar projection), sRGB, exposure putting the 99th percentile at 0.8.
//!
//! and, to check the result against the photo, the master tile's own maps, registered pixel for
//! pixel to the `[mesostructure] master_tile` crop of the photo (same convention and encoding):
//! `master_normal.exr`, `master_normal.png` and `master_specular_occlusion.exr`. Their re-render
//! error against the photo is `mesostructure.quality.rerender_error` in material.json.

use std::path::Path;

use glam::Vec3;
use rayon::prelude::*;

use super::source::{shade, to_world};
use super::synthesis::Mesostructure;
use super::tiling::TileableTexture;
use crate::brdf::Brdf;
use crate::error::{Error, Result};
use crate::image::{Mask, RgbImage};
use crate::io::{write_exr, write_png_srgb};
use crate::render::Integrator;

/// Stem of the tileable texture's normal map files (`normal.exr`, `normal.png`).
pub const NORMAL_STEM: &str = "normal";
/// Stem of the tileable texture's specular occlusion file (`specular_occlusion.exr`).
pub const SPECULAR_OCCLUSION_STEM: &str = "specular_occlusion";

/// Diameter of the preview sphere's image, pixels.
pub const PREVIEW_SIZE: usize = 384;

/// Renders a `size x size` image of a sphere (radius 0.45 size, centred) with `brdf` and
/// `texture` tiled over it (texel (col, row) = image pixel (col, row), wrapping), black outside;
/// linear RGB in the probe's units, and the mask of sphere pixels.
pub fn render_textured_sphere(
    integrator: &Integrator,
    brdf: &Brdf,
    texture: &TileableTexture,
    size: usize,
) -> (RgbImage, Mask) {
    let radius = 0.45 * size as f32;
    let c = size as f32 / 2.0;
    let plan = integrator.specular_plan(brdf.roughness);
    let rows: Vec<Vec<Option<[f32; 3]>>> = (0..size)
        .into_par_iter()
        .map(|row| {
            (0..size)
                .map(|col| {
                    let x = (col as f32 + 0.5 - c) / radius;
                    let y = -(row as f32 + 0.5 - c) / radius;
                    let z2 = 1.0 - x * x - y * y;
                    (z2 > 0.0).then(|| {
                        let base = Vec3::new(x, y, z2.sqrt());
                        let t = texture.normal_at(col as i64, row as i64);
                        let o = texture.occlusion_at(col as i64, row as i64);
                        shade(&plan, integrator, brdf, to_world(t, base), o)
                    })
                })
                .collect()
        })
        .collect();
    let mut img = RgbImage::new(size, size);
    let mut mask = Mask::filled(size, size, false);
    for (i, p) in rows.into_iter().flatten().enumerate() {
        if let Some(v) = p {
            img.pixels[i] = v;
            mask.inside[i] = true;
        }
    }
    (img, mask)
}

/// Writes an 8-bit RGB PNG of `bytes` (`width * height * 3`).
fn write_rgb8(path: &Path, width: usize, height: usize, bytes: &[u8]) -> Result<()> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let (Ok(w), Ok(h)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(Error::Usage(format!("{width}x{height} is too large for a PNG")));
    };
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, "creating", e))?;
    let mut out = std::io::BufWriter::new(file);
    PngEncoder::new_with_quality(&mut out, CompressionType::Default, FilterType::Adaptive)
        .write_image(bytes, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::invalid(path, format!("cannot write PNG: {e}")))?;
    std::io::Write::flush(&mut out).map_err(|e| Error::io(path, "writing", e))
}

/// Writes a normal map as `<stem>.exr` (float32 RGB = xyz) and `<stem>.png` (8-bit) and its
/// specular occlusion as `<occlusion_stem>.exr` into `dir`.
fn write_maps(dir: &Path, stem: &str, occlusion_stem: &str, w: usize, h: usize, normals: &[Vec3], occlusion: &[f32]) -> Result<()> {
    if normals.len() != w * h || occlusion.len() != w * h || w == 0 || h == 0 {
        return Err(Error::Usage(format!("mesostructure map {stem} of {w}x{h} holds {} normals", normals.len())));
    }
    // Unit, finite, never NaN (a degenerate normal becomes +z).
    let normals: Vec<Vec3> = normals.iter().map(|v| if v.is_finite() { v.normalize_or(Vec3::Z) } else { Vec3::Z }).collect();
    let normal_img = RgbImage::from_pixels(w, h, normals.iter().map(|v| v.to_array()).collect());
    write_exr(&dir.join(format!("{stem}.exr")), &normal_img)?;
    let bytes: Vec<u8> = normals
        .iter()
        .flat_map(|v| v.to_array())
        .map(|c| ((c.clamp(-1.0, 1.0) + 1.0) * 0.5 * 255.0).round() as u8)
        .collect();
    write_rgb8(&dir.join(format!("{stem}.png")), w, h, &bytes)?;
    let occ = RgbImage::from_pixels(
        w,
        h,
        occlusion.iter().map(|&o| [if o.is_finite() { o.clamp(0.0, 1.0) } else { 1.0 }; 3]).collect(),
    );
    write_exr(&dir.join(format!("{occlusion_stem}.exr")), &occ)
}

/// Writes `normal.exr`, `normal.png`, `specular_occlusion.exr` and `mesostructure_preview.png`
/// of `m`'s tileable texture, and `master_normal.exr`, `master_normal.png` and
/// `master_specular_occlusion.exr` of its master tile, into `dir` (which must exist: the
/// caller's staging folder).
pub fn write_mesostructure(dir: &Path, m: &Mesostructure, brdf: &Brdf, integrator: &Integrator) -> Result<()> {
    if !dir.is_dir() {
        return Err(Error::invalid(dir, "the mesostructure output folder does not exist"));
    }
    let t = &m.large;
    write_maps(dir, NORMAL_STEM, SPECULAR_OCCLUSION_STEM, t.size, t.size, &t.normals, &t.occlusion)?;
    write_maps(dir, "master_normal", "master_specular_occlusion", m.tile_width, m.tile_height, &m.tile_normals, &m.tile_occlusion)?;
    let (sphere, mask) = render_textured_sphere(integrator, brdf, t, PREVIEW_SIZE);
    let exposure = crate::package::preview_exposure(&sphere, &mask);
    write_png_srgb(&dir.join("mesostructure_preview.png"), &sphere, exposure)
}
