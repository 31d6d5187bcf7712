//! Light probes in the camera frame of `specs/conventions.md`: an equirectangular panorama of
//! linear RGB radiance, validated (2:1, finite, non-negative) and rotated by `yaw_deg`.

use crate::error::{Error, Result};
use crate::image::{luminance, RgbImage};
use glam::Vec3;
use std::f32::consts::PI;
use std::path::Path;

/// An equirectangular probe, W = 2H, radiance piecewise constant per texel.
#[derive(Clone, Debug)]
pub struct Probe {
    /// Radiance texels (row 0 = straight up), linear RGB, all finite and >= 0.
    pub image: RgbImage,
    /// Panorama longitude of the camera's viewing direction, radians (conventions.md `yaw_deg`).
    pub yaw: f32,
}

/// What validation changed in a probe, so the caller can warn about it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ProbeRepairs {
    /// Channel values below zero (lossy compression ringing), set to 0.
    pub negative: usize,
    /// Most negative value seen.
    pub most_negative: f32,
    /// NaN or infinite channel values, set to 0.
    pub non_finite: usize,
}

impl Probe {
    /// Validates an equirect panorama read from `path`: it must be 2:1 and at least 8x4; negative
    /// and non-finite values are clamped to 0 and counted in the returned repairs.
    pub fn from_equirect(mut image: RgbImage, yaw_deg: f32, path: &Path) -> Result<(Self, ProbeRepairs)> {
        if image.width != 2 * image.height || image.height < 4 {
            return Err(Error::invalid(
                path,
                format!(
                    "an equirectangular probe must be twice as wide as it is high (and at least 8x4); this one is {}x{}",
                    image.width, image.height
                ),
            ));
        }
        if !yaw_deg.is_finite() {
            return Err(Error::Usage(format!("probe yaw_deg must be finite, got {yaw_deg}")));
        }
        let mut rep = ProbeRepairs::default();
        for p in image.pixels.iter_mut() {
            for c in p.iter_mut() {
                if !c.is_finite() {
                    rep.non_finite += 1;
                    *c = 0.0;
                } else if *c < 0.0 {
                    rep.negative += 1;
                    rep.most_negative = rep.most_negative.min(*c);
                    *c = 0.0;
                }
            }
        }
        if image.pixels.iter().all(|p| luminance(*p) <= 0.0) {
            return Err(Error::invalid(path, "the probe is black everywhere: it carries no light"));
        }
        Ok((Self { image, yaw: yaw_deg.to_radians() }, rep))
    }

    /// Width in texels.
    pub fn width(&self) -> usize {
        self.image.width
    }

    /// Height in texels.
    pub fn height(&self) -> usize {
        self.image.height
    }

    /// Camera-frame unit direction of continuous panorama coordinates `u, v` in [0, 1]
    /// (conventions.md: theta = pi v from +y, phi = 2 pi (u - 0.5) - yaw).
    #[inline]
    pub fn direction(&self, u: f32, v: f32) -> Vec3 {
        direction_of(u, v, self.yaw)
    }

    /// Radiance arriving from camera-frame direction `d` (piecewise constant, nearest texel).
    pub fn radiance(&self, d: Vec3) -> [f32; 3] {
        let (u, v) = uv_of(d, self.yaw);
        let (w, h) = (self.width(), self.height());
        let col = ((u * w as f32).floor() as isize).rem_euclid(w as isize) as usize;
        let row = ((v * h as f32).floor() as usize).min(h - 1);
        self.image.get(col, row)
    }
}

/// Direction for panorama coordinates (u, v) and yaw (radians), conventions.md.
#[inline]
pub fn direction_of(u: f32, v: f32, yaw: f32) -> Vec3 {
    let theta = PI * v;
    let phi = 2.0 * PI * (u - 0.5) - yaw;
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    Vec3::new(st * sp, ct, -st * cp)
}

/// Panorama coordinates (u in [0, 1), v in [0, 1]) of a unit camera-frame direction.
#[inline]
pub fn uv_of(d: Vec3, yaw: f32) -> (f32, f32) {
    let theta = d.y.clamp(-1.0, 1.0).acos();
    let phi = d.x.atan2(-d.z) + yaw;
    let u = (phi / (2.0 * PI) + 0.5).rem_euclid(1.0);
    (u, theta / PI)
}
