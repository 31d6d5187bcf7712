//! The source tile of mesostructure synthesis (paper section 4, Fig. 7b): a sphere rendered with
//! the estimated BRDF under the probe, its normals perturbed by an exemplar's tangent-space
//! normal map and its specular albedo scaled by the exemplar's occlusion, cropped around the
//! dominant highlight. Every source pixel keeps the normals and occlusion that shaded it.
//!
//! **Tangent-space convention** (used by every map in this module and written to `normal.exr`):
//! a tangent-space normal `t = (tx, ty, tz)` has +x towards increasing image column (right),
//! +y towards decreasing image row (up, OpenGL "green up") and +z out of the surface. On a
//! surface point with camera-frame normal `N` it is mapped by the planar (camera-projected)
//! frame of [`tangent_frame`]: `T = normalize(X - (X . N) N)` with `X = +x` of the camera,
//! `B = N x T`, `world = tx T + ty B + tz N`. On a front-facing patch (`N = +z`) this is the
//! identity: tangent space is the camera frame (+x right, +y up, +z towards the viewer).
//! The exemplar is projected 1:1 in pixels: sphere image pixel `(col, row)` takes exemplar
//! texel `(col, row)`, wrapping.

use glam::Vec3;
use rayon::prelude::*;

use super::exemplar::MesoExemplar;
use crate::brdf::Brdf;
use crate::error::{Error, Result};
use crate::image::{luminance, RgbImage};
use crate::render::integrator::SpecularPlan;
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

/// The rendered source tile with everything that shaded each pixel (row-major, `size x size`).
#[derive(Clone, Debug)]
pub struct SourceTile {
    /// Rendered radiance, linear RGB in the probe's units.
    pub appearance: RgbImage,
    /// Camera-frame (world) normal that shaded each pixel (exemplar normal on the sphere).
    pub world_normals: Vec<Vec3>,
    /// The exemplar's tangent-space normal at each pixel (module convention).
    pub tangent_normals: Vec<Vec3>,
    /// Specular occlusion (rho_s scale, [0, 1]) used at each pixel.
    pub occlusion: Vec<f32>,
    /// Sphere radius in pixels.
    pub sphere_radius_px: f32,
    /// Top-left `(col, row)` of the crop in the sphere image (whose centre is `(r, r)`).
    pub origin: (usize, usize),
    /// Meso-free sphere normal at the dominant highlight (camera frame).
    pub highlight_normal: Vec3,
    /// Angle between `highlight_normal` and +z, degrees.
    pub highlight_tilt_deg: f32,
}

impl SourceTile {
    /// Side of the square tile, pixels.
    pub fn size(&self) -> usize {
        self.appearance.width
    }
}

/// Camera-frame normal of the meso-free sphere of radius `r` px at image pixel centre
/// `(col + 0.5, row + 0.5)`, or `None` off the disc.
fn sphere_normal(col: usize, row: usize, r: f32) -> Option<Vec3> {
    let x = (col as f32 + 0.5 - r) / r;
    let y = -(row as f32 + 0.5 - r) / r;
    let z2 = 1.0 - x * x - y * y;
    (z2 > 0.0).then(|| Vec3::new(x, y, z2.sqrt()))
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

/// Renders the `size x size` source tile: a sphere of radius `radius_px` pixels with the
/// exemplar's mesostructure, cropped around the dominant highlight (moved towards the sphere
/// centre just enough that every crop pixel has base `N.z >= MIN_BASE_NZ`).
pub fn render_source_tile(
    integrator: &Integrator,
    brdf: &Brdf,
    exemplar: &MesoExemplar,
    size: usize,
    radius_px: f32,
) -> Result<SourceTile> {
    if size < 4 {
        return Err(Error::Usage(format!("mesostructure source tile of {size} px is too small (at least 4)")));
    }
    if !(radius_px.is_finite() && radius_px > 0.0) {
        return Err(Error::Usage(format!("source sphere radius must be positive, got {radius_px}")));
    }
    let half = size as f32 / 2.0;
    // A square of half-side `half` centred at offset c (pixels from the sphere centre) stays
    // where N.z >= MIN_BASE_NZ iff its far corner is within rho = r sqrt(1 - MIN_BASE_NZ^2).
    let rho = radius_px * (1.0 - MIN_BASE_NZ * MIN_BASE_NZ).sqrt();
    if half * std::f32::consts::SQRT_2 >= rho {
        return Err(Error::Usage(format!(
            "source tile of {size} px does not fit on a sphere of radius {radius_px} px"
        )));
    }
    let highlight = locate_highlight(integrator, brdf)?;
    let mut c = glam::Vec2::new(highlight.x, -highlight.y) * radius_px; // image offset (x right, y down)
    let far = |c: glam::Vec2| (glam::Vec2::new(c.x.abs(), c.y.abs()) + glam::Vec2::splat(half)).length();
    if far(c) > rho {
        // Bisect the scale of c so the far corner sits on the allowed circle.
        let (mut lo, mut hi) = (0.0f32, 1.0f32);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if far(c * mid) <= rho { lo = mid } else { hi = mid }
        }
        c *= lo;
    }
    let centre = radius_px + c;
    let x0 = (centre.x - half).round().max(0.0) as usize;
    let y0 = (centre.y - half).round().max(0.0) as usize;
    let plan = integrator.specular_plan(brdf.roughness);
    // Per pixel: radiance, world normal, tangent normal, occlusion.
    type Shaded = ([f32; 3], Vec3, Vec3, f32);
    let rows: Vec<Vec<Shaded>> = (0..size)
        .into_par_iter()
        .map(|j| {
            (0..size)
                .map(|i| {
                    let (col, row) = (x0 + i, y0 + j);
                    let base = sphere_normal(col, row, radius_px).unwrap_or(Vec3::Z);
                    let t = exemplar.normal_at(col as i64, row as i64);
                    let occ = exemplar.occlusion_at(col as i64, row as i64);
                    let w = to_world(t, base);
                    (shade(&plan, integrator, brdf, w, occ), w, t, occ)
                })
                .collect()
        })
        .collect();
    let flat: Vec<_> = rows.into_iter().flatten().collect();
    Ok(SourceTile {
        appearance: RgbImage::from_pixels(size, size, flat.iter().map(|p| p.0).collect()),
        world_normals: flat.iter().map(|p| p.1).collect(),
        tangent_normals: flat.iter().map(|p| p.2).collect(),
        occlusion: flat.iter().map(|p| p.3).collect(),
        sphere_radius_px: radius_px,
        origin: (x0, y0),
        highlight_normal: highlight,
        highlight_tilt_deg: highlight.z.clamp(-1.0, 1.0).acos().to_degrees(),
    })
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
