//! Feature orientation of the master tile against the exemplar's (issue 12, point 2): the
//! anisotropy of an image's gradients (structure tensor) as one complex number, measured on the
//! photographed master tile and on the exemplar rendered flat at a grid of rotations, so that
//! the lighting's own contribution (a highlight from one side makes even isotropic bumps shade
//! with a preferred gradient direction) is in both and cancels in the comparison.
//!
//! **Convention.** Angles are radians or degrees counter-clockwise from +x (image right) with +y
//! up the image, the tangent-space convention of [`super::source`]. Rotating a map by `phi`
//! turns its features by `phi` and its anisotropy [`anisotropy`] by `2 phi`.

use rayon::prelude::*;

use super::exemplar::MesoExemplar;
use super::source::{FlatLook, TileLuminance};
use crate::error::{Error, Result};

/// Rotations tried by [`estimate_orientation`]: this many over [-90, 90) degrees (15 deg apart;
/// the best is refined by a parabola through its neighbours).
pub const ROTATIONS: usize = 12;
/// Exemplar anisotropy (amplitude of the second harmonic of its rendered anisotropy over the
/// rotation, [`OrientationEstimate::exemplar_anisotropy`]) from which the exemplar counts as
/// anisotropic and is rotated. Measured with the tests' probe and BRDF (README, mesostructure
/// section): 0.14-0.26 for leather_grain, leather_pebble, cobble and fabric_crumpled, whose
/// measured angles then scatter by up to 17 deg (a 128 px window of them has no stable
/// orientation), 0.45 for fine_grain and 0.50 for fabric_ribbed (angles within 3.3 deg); on
/// `meso_devset` 0.18 (leather_grain), 0.24 (fabric_crumpled) and 0.37 (fine_grain).
pub const ANISOTROPY_MIN: f32 = 0.35;
/// Rotations smaller than this (degrees) are not applied: the angles measured for the anisotropic
/// exemplars are off by up to 3.3 deg in the tests and 3.0 deg on `meso_finegrain_sunset` (truly
/// unturned), and the bilinear resampling of a rotation smooths the normals (a 3.5 deg turn there
/// took 5 % off the master tile's RMS slope), so a turn within the measurement's error costs more
/// than it gains.
pub const ROTATION_MIN_DEG: f32 = 5.0;
/// Rotations at least this large (degrees) are reported as a warning.
pub const ROTATION_WARN_DEG: f32 = 10.0;

/// Anisotropy of the gradients of the `w x h` row-major image `values`: with the structure tensor
/// `J = sum g g^T` of the central-difference gradients g (after a [1 2 1] / 4 smoothing in each
/// direction, which takes most of the shot noise out), the complex number
/// `((Jxx - Jyy) + i 2 Jxy) / (Jxx + Jyy)` as `[re, im]` (module convention): modulus 0 for
/// isotropic gradients, 1 when all are parallel; half its argument is the dominant gradient
/// direction (features run across it). Errors for an image under 5x5 or without gradients.
pub fn anisotropy(w: usize, h: usize, values: &[f32]) -> Result<[f32; 2]> {
    if w < 5 || h < 5 || values.len() != w * h {
        return Err(Error::Usage(format!("anisotropy: {} values for a {w}x{h} image (at least 5x5)", values.len())));
    }
    let smooth = |src: &[f32], dx: usize, dy: usize| -> Vec<f32> {
        (0..w * h)
            .map(|p| {
                let (x, y) = (p % w, p / w);
                let at = |xx: i64, yy: i64| src[yy.clamp(0, h as i64 - 1) as usize * w + xx.clamp(0, w as i64 - 1) as usize];
                let (x, y) = (x as i64, y as i64);
                let (ox, oy) = (dx as i64, dy as i64);
                0.25 * at(x - ox, y - oy) + 0.5 * at(x, y) + 0.25 * at(x + ox, y + oy)
            })
            .collect()
    };
    let v = smooth(&smooth(values, 1, 0), 0, 1);
    let (mut jxx, mut jyy, mut jxy) = (0.0f64, 0.0f64, 0.0f64);
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let gx = 0.5 * f64::from(v[y * w + x + 1] - v[y * w + x - 1]);
            // +y is up the image: rows grow downwards.
            let gy = 0.5 * f64::from(v[(y - 1) * w + x] - v[(y + 1) * w + x]);
            jxx += gx * gx;
            jyy += gy * gy;
            jxy += gx * gy;
        }
    }
    let trace = jxx + jyy;
    if !(trace > 0.0 && trace.is_finite()) {
        return Err(Error::Usage("anisotropy: the image has no gradients".into()));
    }
    Ok([((jxx - jyy) / trace) as f32, (2.0 * jxy / trace) as f32])
}

/// The master tile's orientation measured against the exemplar's, and the rotation chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrientationEstimate {
    /// Rotation (degrees, counter-clockwise, in [-90, 90)) of the exemplar whose flat rendering
    /// best matches the master tile's anisotropy; NaN when not estimated.
    pub measured_deg: f32,
    /// Rotation applied to the exemplar before matching: `measured_deg` when the exemplar is
    /// anisotropic ([`ANISOTROPY_MIN`]) and the angle at least [`ROTATION_MIN_DEG`], else 0.
    pub rotation_deg: f32,
    /// Modulus of the master tile's [`anisotropy`] (compressed luminance).
    pub photo_anisotropy: f32,
    /// The exemplar's own anisotropy, free of the lighting's: the modulus of the second
    /// harmonic `mean_k a(phi_k) exp(-2 i phi_k)` of its rendered anisotropy over the rotations.
    pub exemplar_anisotropy: f32,
    /// The part of the rendered anisotropy that does not turn with the exemplar (the lighting's):
    /// modulus of `mean_k a(phi_k)`.
    pub lighting_anisotropy: f32,
}

impl OrientationEstimate {
    /// Orientation not estimated: nothing rotated.
    pub fn not_estimated() -> Self {
        Self { measured_deg: f32::NAN, rotation_deg: 0.0, photo_anisotropy: f32::NAN, exemplar_anisotropy: f32::NAN, lighting_anisotropy: f32::NAN }
    }

    /// Whether the exemplar was rotated before matching.
    pub fn rotated(&self) -> bool {
        self.rotation_deg != 0.0
    }
}

/// Centres of the (up to four) windows of side `win` of an `n x m` map that stay inside it at
/// every rotation: a 2 x 2 grid around the map's centre, or the centre alone when the map is small.
fn window_centres(n: usize, m: usize, win: usize) -> Vec<(f32, f32)> {
    let half_diag = (win as f32 - 1.0) * std::f32::consts::FRAC_1_SQRT_2 + 1.0;
    let (cx, cy) = ((n as f32 - 1.0) / 2.0, (m as f32 - 1.0) / 2.0);
    let d = ((n.min(m) as f32 / 4.0).min(cx.min(cy) - half_diag)).floor();
    if d >= 1.0 {
        vec![(cx - d, cy - d), (cx + d, cy - d), (cx - d, cy + d), (cx + d, cy + d)]
    } else {
        vec![(cx, cy)]
    }
}

/// Estimates by how much `exemplar` (already resampled to the photo's scale) must be rotated for
/// its flat rendering (`look`) to have the anisotropy of the master tile (`photo`): the rendered anisotropy
/// `a(phi)` of up to four windows of the tile's size (at most 128 px) is measured at
/// [`ROTATIONS`] rotations and the one nearest the photo's (Euclidean in the complex plane) is
/// refined by a parabola. Rotates only an anisotropic exemplar ([`ANISOTROPY_MIN`]).
pub fn estimate_orientation(photo: &TileLuminance<'_>, exemplar: &MesoExemplar, look: &FlatLook<'_>) -> Result<OrientationEstimate> {
    let (tw, th) = (photo.width, photo.height);
    let photo = anisotropy(tw, th, photo.values)?;
    let fits = |win: usize| (win as f32 - 1.0) * std::f32::consts::SQRT_2 + 3.0 <= exemplar.width.min(exemplar.height) as f32;
    let mut win = tw.min(th).min(128);
    while win > 16 && !fits(win) {
        win -= 8;
    }
    if !fits(win) {
        return Err(Error::Usage(format!(
            "mesostructure: exemplar '{}' ({}x{}) is too small to measure its orientation",
            exemplar.name, exemplar.width, exemplar.height
        )));
    }
    let centres = window_centres(exemplar.width, exemplar.height, win);
    let angles: Vec<f32> = (0..ROTATIONS).map(|k| -90.0 + 180.0 * k as f32 / ROTATIONS as f32).collect();
    let rendered: Vec<[f32; 2]> = angles
        .par_iter()
        .map(|&deg| -> Result<[f32; 2]> {
            let mut sum = [0.0f32; 2];
            for &c in &centres {
                let (n, o) = exemplar.rotated_window(c, win, win, deg)?;
                let a = anisotropy(win, win, &look.luminance(win, win, &n, &o)?)?;
                sum = [sum[0] + a[0], sum[1] + a[1]];
            }
            Ok(sum.map(|v| v / centres.len() as f32))
        })
        .collect::<Result<_>>()?;
    // Second harmonic (turns with the exemplar) and mean (does not) of a(phi).
    let (mut hr, mut hi, mut mr, mut mi) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
    for (a, &deg) in rendered.iter().zip(&angles) {
        let t = -2.0 * deg.to_radians();
        hr += a[0] * t.cos() - a[1] * t.sin();
        hi += a[0] * t.sin() + a[1] * t.cos();
        mr += a[0];
        mi += a[1];
    }
    let k = ROTATIONS as f32;
    let exemplar_anisotropy = (hr * hr + hi * hi).sqrt() / k;
    let lighting_anisotropy = (mr * mr + mi * mi).sqrt() / k;
    let dist: Vec<f32> = rendered.iter().map(|a| (a[0] - photo[0]).powi(2) + (a[1] - photo[1]).powi(2)).collect();
    let best = (0..ROTATIONS).min_by(|&i, &j| dist[i].total_cmp(&dist[j])).unwrap_or(0);
    // Parabola through the neighbours (the rotations wrap round at 180 degrees).
    let (a, b, c) = (dist[(best + ROTATIONS - 1) % ROTATIONS], dist[best], dist[(best + 1) % ROTATIONS]);
    let curvature = a - 2.0 * b + c;
    let t = if curvature > 0.0 { (0.5 * (a - c) / curvature).clamp(-0.5, 0.5) } else { 0.0 };
    let step = 180.0 / k;
    let measured = angles[best] + t * step;
    let measured_deg = (measured + 90.0).rem_euclid(180.0) - 90.0;
    let rotation_deg = if exemplar_anisotropy >= ANISOTROPY_MIN && measured_deg.abs() >= ROTATION_MIN_DEG { measured_deg } else { 0.0 };
    Ok(OrientationEstimate {
        measured_deg,
        rotation_deg,
        photo_anisotropy: (photo[0] * photo[0] + photo[1] * photo[1]).sqrt(),
        exemplar_anisotropy,
        lighting_anisotropy,
    })
}
