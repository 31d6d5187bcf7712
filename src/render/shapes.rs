//! Test shapes rendered with the model under a probe (used by `swatch render`, previews and
//! tests that build synthetic exemplars with known parameters). Orthographic camera looking
//! along -z, the image plane spans [-1, 1] in x and y (conventions.md frame).

use super::integrator::Integrator;
use crate::brdf::Brdf;
use crate::image::{Mask, RgbImage};
use glam::{Mat3, Vec3};
use rayon::prelude::*;

/// A closed convex shape centred at the origin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Sphere of the given radius.
    Sphere {
        /// Radius in image-plane units.
        radius: f32,
    },
    /// Ellipsoid with semi-axes `axes`, rotated by `rotation` (local -> camera).
    Ellipsoid {
        /// Semi-axes in local coordinates.
        axes: Vec3,
        /// Local to camera rotation.
        rotation: Mat3,
    },
    /// Box with half-sizes `half`, rotated by `rotation` (local -> camera).
    Box {
        /// Half extents in local coordinates.
        half: Vec3,
        /// Local to camera rotation.
        rotation: Mat3,
    },
}

impl Shape {
    /// The standard shapes of `swatch render --shape NAME` (`sphere`, `ellipsoid`, `box`).
    pub fn named(name: &str) -> Option<Self> {
        let tilt = Mat3::from_rotation_y(35f32.to_radians()) * Mat3::from_rotation_x(25f32.to_radians());
        match name {
            "sphere" => Some(Shape::Sphere { radius: 0.9 }),
            "ellipsoid" => Some(Shape::Ellipsoid { axes: Vec3::new(0.92, 0.68, 0.55), rotation: tilt }),
            "box" => Some(Shape::Box { half: Vec3::splat(0.5), rotation: tilt }),
            _ => None,
        }
    }

    /// Unit surface normal where the ray through image-plane point (x, y) along -z first hits
    /// the shape, or `None` for a miss.
    pub fn normal_at(&self, x: f32, y: f32) -> Option<Vec3> {
        match *self {
            Shape::Sphere { radius } => {
                let z2 = radius * radius - x * x - y * y;
                (z2 > 0.0).then(|| Vec3::new(x, y, z2.sqrt()) / radius)
            }
            Shape::Ellipsoid { axes, rotation } => {
                // Ray o + t d in local coordinates scaled to the unit sphere.
                let inv = rotation.transpose();
                let o = inv * Vec3::new(x, y, 0.0) / axes;
                let d = inv * Vec3::NEG_Z / axes;
                let (a, b, c) = (d.dot(d), 2.0 * o.dot(d), o.dot(o) - 1.0);
                let disc = b * b - 4.0 * a * c;
                if disc <= 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / (2.0 * a);
                let p = o + t * d; // on the unit sphere, scaled coordinates
                Some((rotation * (p / axes)).normalize())
            }
            Shape::Box { half, rotation } => {
                let inv = rotation.transpose();
                let o = inv * Vec3::new(x, y, 10.0);
                let d = inv * Vec3::NEG_Z;
                let (mut t0, mut t1, mut axis) = (f32::NEG_INFINITY, f32::INFINITY, 0usize);
                for k in 0..3 {
                    if d[k].abs() < 1e-9 {
                        if o[k].abs() > half[k] {
                            return None;
                        }
                        continue;
                    }
                    let ta = (-half[k] - o[k]) / d[k];
                    let tb = (half[k] - o[k]) / d[k];
                    let (lo, hi) = if ta < tb { (ta, tb) } else { (tb, ta) };
                    if lo > t0 {
                        t0 = lo;
                        axis = k;
                    }
                    t1 = t1.min(hi);
                }
                if t0 >= t1 {
                    return None;
                }
                let mut n = Vec3::ZERO;
                n[axis] = -d[axis].signum();
                Some(rotation * n)
            }
        }
    }
}

/// Renders `shape` with `brdf` and the integrator's lobe ([`Integrator::lobe`]) under its probe
/// into a `size x size` image, and the mask of pixels whose centre and four corners all hit the
/// shape (one sample per pixel).
pub fn render_shape(integrator: &Integrator, brdf: &Brdf, shape: &Shape, size: usize) -> (RgbImage, Mask) {
    render_shape_supersampled(integrator, brdf, shape, size, 1)
}

/// The pixels `pixels` (`(col, row)` of a `size x size` image) as [`render_shape`] renders
/// them, bit for bit (one sample at the pixel centre), black where the centre misses the shape:
/// for checks that need only some of a render's pixels.
pub fn shade_pixels(integrator: &Integrator, brdf: &Brdf, shape: &Shape, size: usize, pixels: &[(usize, usize)]) -> Vec<[f32; 3]> {
    let plan = integrator.specular_plan(brdf.roughness);
    let to_plane = |p: f32| 2.0 * p / size as f32 - 1.0;
    pixels
        .par_iter()
        .map(|&(col, row)| {
            shape
                .normal_at(to_plane(col as f32 + 0.5), -to_plane(row as f32 + 0.5))
                .map_or([0.0; 3], |n| plan.shade(n).radiance(brdf.diffuse_albedo, brdf.specular_albedo))
        })
        .collect()
}

/// As [`render_shape`], each pixel the mean of an `ss x ss` grid of samples over its area
/// (a box pixel filter, as a camera or a path tracer integrates).
pub fn render_shape_supersampled(
    integrator: &Integrator,
    brdf: &Brdf,
    shape: &Shape,
    size: usize,
    ss: usize,
) -> (RgbImage, Mask) {
    let ss = ss.max(1);
    let plan = integrator.specular_plan(brdf.roughness);
    let to_plane = |p: f32| 2.0 * p / size as f32 - 1.0;
    let rows: Vec<(Vec<[f32; 3]>, Vec<bool>)> = (0..size)
        .into_par_iter()
        .map(|row| {
            let mut colours = vec![[0.0f32; 3]; size];
            let mut inside = vec![false; size];
            for col in 0..size {
                let (x, y) = (to_plane(col as f32 + 0.5), -to_plane(row as f32 + 0.5));
                if shape.normal_at(x, y).is_some() {
                    let mut acc = [0.0f32; 3];
                    let mut hits = 0;
                    for k in 0..ss * ss {
                        let (dx, dy) = (((k % ss) as f32 + 0.5) / ss as f32, ((k / ss) as f32 + 0.5) / ss as f32);
                        if let Some(n) = shape.normal_at(to_plane(col as f32 + dx), -to_plane(row as f32 + dy)) {
                            let c = plan.shade(n).radiance(brdf.diffuse_albedo, brdf.specular_albedo);
                            (0..3).for_each(|i| acc[i] += c[i]);
                            hits += 1;
                        }
                    }
                    colours[col] = acc.map(|a| a / hits.max(1) as f32);
                    let corners = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)];
                    inside[col] = corners.iter().all(|&(dx, dy)| {
                        shape.normal_at(to_plane(col as f32 + dx), -to_plane(row as f32 + dy)).is_some()
                    });
                }
            }
            (colours, inside)
        })
        .collect();
    let mut image = RgbImage::new(size, size);
    let mut mask = Mask::filled(size, size, false);
    for (row, (colours, inside)) in rows.into_iter().enumerate() {
        image.pixels[row * size..(row + 1) * size].copy_from_slice(&colours);
        mask.inside[row * size..(row + 1) * size].copy_from_slice(&inside);
    }
    (image, mask)
}
