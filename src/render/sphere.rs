//! The analysis sphere: a unit sphere seen orthographically (view +z), sampled at the pixel
//! centres of a `diameter`-pixel disc, and its shading bases for a set of roughness values.

use super::integrator::{Integrator, ShadingBasis};
use crate::image::{luminance, RgbImage};
use glam::Vec3;
use rayon::prelude::*;

/// Normals of the analysis sphere, one per disc pixel (row-major, top row first).
#[derive(Clone, Debug)]
pub struct AnalysisSphere {
    /// Disc diameter in pixels.
    pub diameter: usize,
    /// Unit normal of each sample, camera frame.
    pub normals: Vec<Vec3>,
    /// Pixel `(x, y)` of each sample in the `diameter x diameter` image.
    pub pixels: Vec<(usize, usize)>,
}

impl AnalysisSphere {
    /// Samples the pixel centres strictly inside the disc of `diameter` pixels.
    pub fn new(diameter: usize) -> Self {
        let r = diameter as f32 / 2.0;
        let mut normals = Vec::new();
        let mut pixels = Vec::new();
        for y in 0..diameter {
            for x in 0..diameter {
                let nx = (x as f32 + 0.5 - r) / r;
                let ny = -(y as f32 + 0.5 - r) / r;
                let rr = nx * nx + ny * ny;
                if rr < 1.0 {
                    normals.push(Vec3::new(nx, ny, (1.0 - rr).sqrt()));
                    pixels.push((x, y));
                }
            }
        }
        Self { diameter, normals, pixels }
    }

    /// Renders per-sample radiance into a `diameter x diameter` image (black outside the disc).
    pub fn to_image(&self, radiance: &[[f32; 3]]) -> RgbImage {
        let mut img = RgbImage::new(self.diameter, self.diameter);
        for (&(x, y), c) in self.pixels.iter().zip(radiance) {
            *img.get_mut(x, y) = *c;
        }
        img
    }
}

/// Shading bases of a set of normals for one roughness: radiance of normal `i` is
/// `rho_d * cd[i] + rho_s * cs_a[i] + cs_b[i]` (Eq. 1 of the paper with Schlick kept).
#[derive(Clone, Debug)]
pub struct SpecularBasis {
    /// Roughness m of this basis.
    pub roughness: f32,
    /// Per-normal specular part proportional to rho_s.
    pub cs_a: Vec<[f32; 3]>,
    /// Per-normal specular part independent of rho_s.
    pub cs_b: Vec<[f32; 3]>,
    /// Luminance of the bright texels' share of `cs_a` and `cs_b` per normal.
    pub bright: Vec<[f32; 2]>,
}

/// A `k x k` grid of unit normals (camera frame) centred on unit `centre`, spanning
/// `+-half_angle` radians along two axes perpendicular to it (gnomonic: equal steps in
/// tan), row-major; just `centre` when `k < 2`.
pub fn patch_normals(centre: Vec3, half_angle: f32, k: usize) -> Vec<Vec3> {
    if k < 2 {
        return vec![centre];
    }
    let q = glam::Quat::from_rotation_arc(Vec3::Z, centre);
    let step = |i: usize| (i as f32 / (k - 1) as f32 * 2.0 - 1.0) * half_angle;
    (0..k * k).map(|i| q * Vec3::new(step(i % k).tan(), step(i / k).tan(), 1.0).normalize()).collect()
}

/// Diffuse convolution `Cd` of every normal, in parallel.
pub fn diffuse_basis(integrator: &Integrator, normals: &[Vec3]) -> Vec<[f32; 3]> {
    normals.par_iter().map(|&n| integrator.diffuse(n)).collect()
}

/// Specular bases of every normal for roughness `m`, in parallel.
pub fn specular_basis(integrator: &Integrator, normals: &[Vec3], m: f32) -> SpecularBasis {
    let plan = integrator.specular_plan(m);
    let split: Vec<_> = normals.par_iter().map(|&n| plan.eval_split(n)).collect();
    SpecularBasis {
        roughness: m,
        cs_a: split.iter().map(|s| s.cs_a).collect(),
        cs_b: split.iter().map(|s| s.cs_b).collect(),
        bright: split.iter().map(|s| [luminance(s.bright_a), luminance(s.bright_b)]).collect(),
    }
}

impl SpecularBasis {
    /// Full shading basis of normal `i` given the shared diffuse convolution.
    #[inline]
    pub fn basis(&self, cd: &[[f32; 3]], i: usize) -> ShadingBasis {
        ShadingBasis { cd: cd[i], cs_a: self.cs_a[i], cs_b: self.cs_b[i] }
    }

    /// Radiance of every normal for albedos `rho_d`, `rho_s`.
    pub fn radiance(&self, cd: &[[f32; 3]], rho_d: [f32; 3], rho_s: f32) -> Vec<[f32; 3]> {
        (0..cd.len()).map(|i| self.basis(cd, i).radiance(rho_d, rho_s)).collect()
    }
}
