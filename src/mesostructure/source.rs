//! The source tile of mesostructure synthesis (paper section 4, Fig. 7b) and the shading that
//! renders it: the exemplar's normal map rendered with the estimated BRDF under the probe, its
//! specular albedo scaled by the exemplar's occlusion, every source pixel keeping the
//! tangent-space normal and occlusion that shaded it. The master tile is flat and front-facing,
//! so the source is rendered the same way (base normal +z, where tangent space is the camera
//! frame): the paper's sphere crop around the highlight would tilt every copied normal by the
//! highlight's 6-20 degrees off the view axis. [`locate_highlight`] still finds where a sphere
//! shows the dominant highlight, to warn when a front-facing tile cannot show it.
//!
//! **Tangent-space convention** (used by every map in this module and written to `normal.exr`):
//! a tangent-space normal `t = (tx, ty, tz)` has +x towards increasing image column (right),
//! +y towards decreasing image row (up, OpenGL "green up") and +z out of the surface. On a
//! surface point with camera-frame normal `N` it is mapped by the planar (camera-projected)
//! frame of [`tangent_frame`]: `T = normalize(X - (X . N) N)` with `X = +x` of the camera,
//! `B = N x T`, `world = tx T + ty B + tz N`. On a front-facing patch (`N = +z`) this is the
//! identity: tangent space is the camera frame (+x right, +y up, +z towards the viewer).

use glam::Vec3;
use rayon::prelude::*;

use super::exemplar::MesoExemplar;
use crate::brdf::Brdf;
use crate::error::{Error, Result};
use crate::image::{luminance, RgbImage};
use crate::render::integrator::{ShadingBasis, SpecularPlan};
use crate::render::{AnalysisSphere, Integrator};

/// Smallest `N.z` of the sphere's base normal anywhere in the source crop: keeps the crop away
/// from the limb, where the planar tangent frame and the shading degenerate.
pub const MIN_BASE_NZ: f32 = 0.25;

/// Diameter (pixels) of the coarse meso-free sphere used to locate the dominant highlight.
const LOCATE_DIAMETER: usize = 64;

/// Camera-frame tangent frame `(T, B, N)` of a surface point with unit normal `n`, planar
/// projection of the camera +x (see module doc); `T` and `B` are unit and orthogonal to `n`.
pub fn tangent_frame(n: Vec3) -> (Vec3, Vec3, Vec3) {
    let t = (Vec3::X - n.x * n).normalize_or(Vec3::X);
    let b = n.cross(t);
    (t, b, n)
}

/// Camera-frame (world) normal of tangent-space normal `t` on a surface of unit normal `n`
/// (module convention), unit length.
pub fn to_world(t: Vec3, n: Vec3) -> Vec3 {
    let (tt, bb, nn) = tangent_frame(n);
    (t.x * tt + t.y * bb + t.z * nn).normalize_or(n)
}

/// Radiance (linear RGB, probe units) of camera-frame normal `n` seen from +z with `brdf`,
/// its specular albedo scaled by occlusion `occ` in [0, 1] (the paper's reading of the
/// occlusion map: it scales rho_s; the Fresnel tail Cs_B, independent of rho_s, is kept).
pub fn shade(plan: &SpecularPlan<'_>, integrator: &Integrator, brdf: &Brdf, n: Vec3, occ: f32) -> [f32; 3] {
    let (a, b) = plan.eval(n);
    let cd = integrator.diffuse(n);
    let rs = brdf.specular_albedo * occ.clamp(0.0, 1.0);
    std::array::from_fn(|k| {
        let v = brdf.diffuse_albedo[k] * cd[k] + rs * a[k] + b[k];
        if v.is_finite() { v.max(0.0) } else { 0.0 }
    })
}

/// Shading of a front-facing patch tabulated over the normal: the [`ShadingBasis`] (diffuse
/// convolution and the two specular parts, which depend on the normal and m only) on a regular
/// grid of `(n.x, n.y)` (camera frame, unit normal, z >= 0) over `[-extent, extent]^2`, spaced
/// at most m / 4, bilinear in between. Any rho_d, rho_s and occlusion then shade in a few
/// nanoseconds; normals outside the grid are clamped onto its edge.
#[derive(Clone, Debug)]
pub struct ShadingTable {
    /// Grid points per axis.
    pub size: usize,
    /// Half-width of the grid in n.x and n.y.
    pub extent: f32,
    basis: Vec<ShadingBasis>,
}

/// Most grid points per axis of a [`ShadingTable`] (caps the cost at very small m).
pub const TABLE_MAX_SIZE: usize = 192;

impl ShadingTable {
    /// Tabulates `integrator` at roughness `m` for normals with `|n.x|, |n.y| <= extent`
    /// (clamped to [0.05, 0.99]).
    pub fn new(integrator: &Integrator, m: f32, extent: f32) -> Self {
        let extent = if extent.is_finite() { extent.clamp(0.05, 0.99) } else { 0.99 };
        let step = (m.max(1e-3) / 4.0).max(1e-4);
        let size = ((2.0 * extent / step).ceil() as usize + 1).clamp(17, TABLE_MAX_SIZE);
        let plan = integrator.specular_plan(m);
        let basis = (0..size * size)
            .into_par_iter()
            .map(|k| {
                let n = Self::grid_normal(k % size, k / size, size, extent);
                plan.shade(n)
            })
            .collect();
        Self { size, extent, basis }
    }

    /// Tabulates for the normals of `normals` (extent = their largest |n.x|, |n.y| plus a margin).
    pub fn for_normals<'a>(integrator: &Integrator, m: f32, normals: impl IntoIterator<Item = &'a Vec3>) -> Self {
        let e = normals.into_iter().fold(0.0f32, |e, n| e.max(n.x.abs()).max(n.y.abs()));
        Self::new(integrator, m, e + 0.02)
    }

    fn grid_normal(i: usize, j: usize, size: usize, extent: f32) -> Vec3 {
        let at = |i: usize| -extent + 2.0 * extent * i as f32 / (size - 1) as f32;
        let (x, y) = (at(i), at(j));
        let r2 = x * x + y * y;
        if r2 < 0.9999 {
            Vec3::new(x, y, (1.0 - r2).sqrt())
        } else {
            Vec3::new(x, y, 0.01).normalize()
        }
    }

    /// Bilinearly interpolated shading basis of unit normal `n`.
    pub fn basis(&self, n: Vec3) -> ShadingBasis {
        let f = |v: f32| ((v + self.extent) / (2.0 * self.extent) * (self.size - 1) as f32).clamp(0.0, (self.size - 1) as f32);
        let (u, v) = (f(n.x), f(n.y));
        let (i0, j0) = ((u.floor() as usize).min(self.size - 2), (v.floor() as usize).min(self.size - 2));
        let (fu, fv) = (u - i0 as f32, v - j0 as f32);
        let at = |i: usize, j: usize| &self.basis[j * self.size + i];
        let (a, b, c, d) = (at(i0, j0), at(i0 + 1, j0), at(i0, j0 + 1), at(i0 + 1, j0 + 1));
        let mix = |pa: [f32; 3], pb: [f32; 3], pc: [f32; 3], pd: [f32; 3]| {
            std::array::from_fn(|k| {
                (pa[k] * (1.0 - fu) + pb[k] * fu) * (1.0 - fv) + (pc[k] * (1.0 - fu) + pd[k] * fu) * fv
            })
        };
        ShadingBasis {
            cd: mix(a.cd, b.cd, c.cd, d.cd),
            cs_a: mix(a.cs_a, b.cs_a, c.cs_a, d.cs_a),
            cs_b: mix(a.cs_b, b.cs_b, c.cs_b, d.cs_b),
        }
    }

    /// Radiance (linear RGB, probe units) of front-facing normal `n` with `brdf`, rho_s scaled
    /// by occlusion `occ` (as [`shade`]); finite and >= 0.
    pub fn shade(&self, brdf: &Brdf, n: Vec3, occ: f32) -> [f32; 3] {
        let v = self.basis(n).radiance(brdf.diffuse_albedo, brdf.specular_albedo * occ.clamp(0.0, 1.0));
        v.map(|x| if x.is_finite() { x.max(0.0) } else { 0.0 })
    }

    /// A flat front-facing patch with tangent-space (= camera-frame) `normals` and `occlusion`.
    pub fn render(&self, brdf: &Brdf, width: usize, height: usize, normals: &[Vec3], occlusion: &[f32]) -> Result<RgbImage> {
        if width * height != normals.len() || normals.len() != occlusion.len() || normals.is_empty() {
            return Err(Error::Usage(format!(
                "ShadingTable::render: {} normals and {} occlusion values for {width}x{height}",
                normals.len(),
                occlusion.len()
            )));
        }
        let px = normals.par_iter().zip(occlusion.par_iter()).map(|(&n, &o)| self.shade(brdf, n.normalize_or(Vec3::Z), o)).collect();
        Ok(RgbImage::from_pixels(width, height, px))
    }
}

/// How a flat rendering is compared with the photo: the shading `table`, the `brdf`, and the
/// compression scale `s` of the matching space (`ln(1 + max(v, 0) / s)` per channel, then
/// luminance, as the synthesis compresses the photo).
#[derive(Clone, Copy, Debug)]
pub struct FlatLook<'a> {
    /// Shading of front-facing normals.
    pub table: &'a ShadingTable,
    /// The BRDF rendered.
    pub brdf: &'a Brdf,
    /// Compression scale (the master tile's median luminance).
    pub s: f32,
}

impl FlatLook<'_> {
    /// Compressed luminance of a flat front-facing `w x h` patch with `normals` and `occlusion`.
    pub fn luminance(&self, w: usize, h: usize, normals: &[Vec3], occlusion: &[f32]) -> Result<Vec<f32>> {
        let img = self.table.render(self.brdf, w, h, normals, occlusion)?;
        Ok(img.pixels.iter().map(|p| luminance(p.map(|v| (v.max(0.0) / self.s).ln_1p()))).collect())
    }
}

/// Compressed luminance of the photographed master tile ([`FlatLook`]'s space), row-major.
#[derive(Clone, Copy, Debug)]
pub struct TileLuminance<'a> {
    /// Values, `width x height`.
    pub values: &'a [f32],
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

/// The source tile: a window of the (resampled) exemplar rendered as a flat, front-facing patch
/// like the master tile, so its tangent-space normals are the normals that shaded it.
#[derive(Clone, Debug)]
pub struct SourceTile {
    /// Rendered radiance, linear RGB in the probe's units, `size x size`.
    pub appearance: RgbImage,
    /// The exemplar's tangent-space normal at each pixel (module convention).
    pub normals: Vec<Vec3>,
    /// Specular occlusion (rho_s scale, [0, 1]) at each pixel.
    pub occlusion: Vec<f32>,
    /// Top-left `(col, row)` of the window in the exemplar it was cut from.
    pub origin: (usize, usize),
}

impl SourceTile {
    /// Side of the square tile, pixels.
    pub fn size(&self) -> usize {
        self.appearance.width
    }
}

/// Renders the source tile: the centred `size x size` window of `exemplar` (at most the
/// exemplar's shorter side; never wrapping round its edges) as a flat front-facing patch.
pub fn render_flat_source(table: &ShadingTable, brdf: &Brdf, exemplar: &MesoExemplar, size: usize) -> Result<SourceTile> {
    let size = size.min(exemplar.width).min(exemplar.height);
    if size < 4 {
        return Err(Error::Usage(format!(
            "mesostructure source tile of {size} px is too small (at least 4; exemplar '{}' is {}x{})",
            exemplar.name, exemplar.width, exemplar.height
        )));
    }
    let (x0, y0) = ((exemplar.width - size) / 2, (exemplar.height - size) / 2);
    let (normals, occlusion) = exemplar.window(x0 as i64, y0 as i64, size, size)?;
    let appearance = table.render(brdf, size, size, &normals, &occlusion)?;
    Ok(SourceTile { appearance, normals, occlusion, origin: (x0, y0) })
}

/// Meso-free sphere normal of the dominant highlight: the maximum over a coarse sphere
/// (restricted to `N.z >= MIN_BASE_NZ`) of the luminance of the specular radiance due to the
/// probe's bright texels (the dominant light; the sky's grazing Fresnel reflection does not count).
pub fn locate_highlight(integrator: &Integrator, brdf: &Brdf) -> Result<Vec3> {
    let sphere = AnalysisSphere::new(LOCATE_DIAMETER);
    let plan = integrator.specular_plan(brdf.roughness);
    let best = sphere
        .normals
        .par_iter()
        .filter(|n| n.z >= MIN_BASE_NZ)
        .map(|&n| {
            let sp = plan.eval_split(n);
            let s: [f32; 3] = std::array::from_fn(|k| brdf.specular_albedo * sp.bright_a[k] + sp.bright_b[k]);
            (luminance(s), n)
        })
        .filter(|(l, _)| l.is_finite())
        .max_by(|a, b| a.0.total_cmp(&b.0));
    match best {
        Some((l, n)) if l > 0.0 => Ok(n),
        _ => Err(Error::Usage(
            "mesostructure synthesis: the estimated BRDF shows no specular highlight under this probe".into(),
        )),
    }
}


/// Renders a front-facing flat patch (base normal +z) whose tangent-space normals are
/// `normals` (then equal to the camera-frame normals) and occlusion `occlusion`, row-major
/// `width x height`: the re-render of a synthesised master tile.
pub fn render_flat(
    integrator: &Integrator,
    brdf: &Brdf,
    width: usize,
    height: usize,
    normals: &[Vec3],
    occlusion: &[f32],
) -> Result<RgbImage> {
    if width * height != normals.len() || normals.len() != occlusion.len() || normals.is_empty() {
        return Err(Error::Usage(format!(
            "render_flat: {} normals and {} occlusion values for {width}x{height}",
            normals.len(),
            occlusion.len()
        )));
    }
    let plan = integrator.specular_plan(brdf.roughness);
    let px: Vec<[f32; 3]> = normals
        .par_iter()
        .zip(occlusion.par_iter())
        .map(|(&n, &o)| shade(&plan, integrator, brdf, n.normalize_or(Vec3::Z), o))
        .collect();
    Ok(RgbImage::from_pixels(width, height, px))
}
