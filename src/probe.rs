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
    direction_from(polar_sin_cos(v), azimuth_sin_cos(u, yaw))
}

/// (sin, cos) of the polar angle (from +y) of panorama row coordinate `v`.
#[inline]
pub fn polar_sin_cos(v: f32) -> (f32, f32) {
    (PI * v).sin_cos()
}

/// (sin, cos) of the azimuth of panorama column coordinate `u` at `yaw` (radians).
#[inline]
pub fn azimuth_sin_cos(u: f32, yaw: f32) -> (f32, f32) {
    (2.0 * PI * (u - 0.5) - yaw).sin_cos()
}

/// The direction of [`direction_of`] from its polar and azimuthal (sin, cos): for grids of
/// directions that share rows and columns, bit for bit the same.
#[inline]
pub fn direction_from((st, ct): (f32, f32), (sp, cp): (f32, f32)) -> Vec3 {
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

/// Unwraps a mirror-ball photograph to a `width x width/2` equirect panorama (conventions.md):
/// the ball pixel at normalised offset (x, y) from `circle` has normal n = (x, y, sqrt(1-x^2-y^2))
/// and sees d = i - 2 (i . n) n for view ray i = (0, 0, -1); radiance is divided by
/// `reflectance`. Directions the ball cannot show (straight behind it) take the nearest rim value.
pub fn unwrap_mirror_ball(ball: &RgbImage, circle: [f32; 3], reflectance: f32, width: usize) -> RgbImage {
    let (cx, cy, r) = (circle[0], circle[1], circle[2]);
    let height = width / 2;
    let mut out = RgbImage::new(width, height);
    for row in 0..height {
        for col in 0..width {
            let d = direction_of((col as f32 + 0.5) / width as f32, (row as f32 + 0.5) / height as f32, 0.0);
            // n is the bisector of the reversed view ray (0, 0, 1) and d.
            let n = (d + Vec3::Z).try_normalize().unwrap_or(Vec3::new(0.0, 1.0, 0.0));
            let px = cx + n.x * r * 0.999;
            let py = cy - n.y * r * 0.999;
            let c = bilinear(ball, px - 0.5, py - 0.5);
            *out.get_mut(col, row) = c.map(|v| v / reflectance);
        }
    }
    out
}

/// Bilinear lookup at continuous pixel coordinates (pixel centres at integers), clamped.
fn bilinear(img: &RgbImage, x: f32, y: f32) -> [f32; 3] {
    let x = x.clamp(0.0, (img.width - 1) as f32);
    let y = y.clamp(0.0, (img.height - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(img.width - 1), (y0 + 1).min(img.height - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let (a, b, c, d) = (img.get(x0, y0), img.get(x1, y0), img.get(x0, y1), img.get(x1, y1));
    std::array::from_fn(|k| (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy)
}

/// How a probe file is to be read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ProbeLayout {
    /// Equirect panorama with the given yaw, degrees.
    Equirect {
        /// conventions.md `yaw_deg`.
        yaw_deg: f32,
    },
    /// Mirror-ball photograph.
    MirrorBall {
        /// Ball image circle `[cx, cy, r]`, pixels.
        circle: [f32; 3],
        /// Ball reflectance.
        reflectance: f32,
    },
}

/// Reads a probe file (.exr or .hdr) in the given layout, validates it and returns it with
/// warnings describing what was repaired.
pub fn load_probe(path: &Path, layout: ProbeLayout) -> Result<(Probe, Vec<String>)> {
    probe_from_image(crate::io::read_radiance(path)?, layout, path)
}

/// A probe from an image already in memory (a merge of probe brackets) in the given layout,
/// validated; `path` names its source in messages. Returns warnings describing repairs.
pub fn probe_from_image(img: RgbImage, layout: ProbeLayout, path: &Path) -> Result<(Probe, Vec<String>)> {
    let (img, yaw) = match layout {
        ProbeLayout::Equirect { yaw_deg } => (img, yaw_deg),
        ProbeLayout::MirrorBall { circle, reflectance } => {
            let [cx, cy, r] = circle;
            let fits = cx - r >= -1.0 && cy - r >= -1.0 && cx + r <= img.width as f32 + 1.0 && cy + r <= img.height as f32 + 1.0;
            // Written so that a NaN anywhere fails it too.
            if !(fits && r > 0.0) {
                return Err(Error::invalid(
                    path,
                    format!("the mirror-ball circle [{cx}, {cy}, {r}] does not fit in the {}x{} image", img.width, img.height),
                ));
            }
            (unwrap_mirror_ball(&img, circle, reflectance, 512), 0.0)
        }
    };
    let (probe, rep) = Probe::from_equirect(img, yaw, path)?;
    let mut warnings = Vec::new();
    if rep.negative > 0 {
        warnings.push(format!(
            "probe {}: {} negative values (down to {:.3e}, lossy-compression ringing) were clamped to 0",
            path.display(),
            rep.negative,
            rep.most_negative
        ));
    }
    if rep.non_finite > 0 {
        warnings.push(format!("probe {}: {} NaN or infinite values were set to 0", path.display(), rep.non_finite));
    }
    Ok((probe, warnings))
}

/// The `yaw_deg` that puts the brightest texel of `panorama` at camera azimuth `azimuth_deg`
/// (0 = the camera's viewing direction, i.e. behind the object; 180 = behind the camera).
/// Used to stage synthetic captures with the dominant light where a photographer would put it.
pub fn yaw_placing_brightest_at(panorama: &RgbImage, azimuth_deg: f32) -> f32 {
    let brightest = panorama
        .pixels
        .iter()
        .enumerate()
        .max_by(|a, b| luminance(*a.1).total_cmp(&luminance(*b.1)))
        .map(|(i, _)| i)
        .unwrap_or(0);
    let u = ((brightest % panorama.width) as f32 + 0.5) / panorama.width as f32;
    360.0 * (u - 0.5) - azimuth_deg
}
