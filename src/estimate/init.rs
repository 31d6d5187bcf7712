//! Diffuse initialisation (paper section 3.2): the mean colour of a user-marked frontal window,
//! or the automatic strategy (intensity 15th-20th percentile, then the 10 % most saturated),
//! turned into an albedo by dividing by the matching diffuse convolution of the probe.

use crate::image::luminance;
use glam::Vec3;

/// Lower and upper intensity percentiles of the automatic strategy.
pub const AUTO_PERCENTILES: (f32, f32) = (0.15, 0.20);
/// Fraction of the percentile band kept, most saturated first.
pub const AUTO_SATURATION_TOP: f32 = 0.10;

/// Saturation of a linear RGB colour: (max - min) / max, 0 for black.
#[inline]
pub fn saturation(c: [f32; 3]) -> f32 {
    let mx = c[0].max(c[1]).max(c[2]);
    let mn = c[0].min(c[1]).min(c[2]);
    if mx > 0.0 {
        (mx - mn) / mx
    } else {
        0.0
    }
}

/// Mean of a non-empty colour set.
fn mean(colours: &[[f32; 3]]) -> [f32; 3] {
    let s = colours.iter().fold(Vec3::ZERO, |a, c| a + Vec3::from(*c));
    (s / colours.len().max(1) as f32).to_array()
}

/// Albedo from the mean radiance of a frontal window: radiance / Cd(n = +z) per channel.
pub fn from_frontal(window: &[[f32; 3]], cd_frontal: [f32; 3]) -> [f32; 3] {
    let m = mean(window);
    std::array::from_fn(|k| (m[k] / cd_frontal[k].max(1e-12)).clamp(0.0, 1.0))
}

/// Automatic strategy: photo pixels in the 15th-20th intensity percentile, the 10 % most
/// saturated of them averaged; divided by the mean diffuse convolution of the analysis-sphere
/// normals in the same intensity band (the photo's normals are unknown, the sphere's are not).
pub fn automatic(photo: &[[f32; 3]], sphere_cd: &[[f32; 3]]) -> [f32; 3] {
    let band = |colours: &[[f32; 3]]| -> Vec<[f32; 3]> {
        let mut v: Vec<[f32; 3]> = colours.to_vec();
        v.sort_by(|a, b| luminance(*a).total_cmp(&luminance(*b)));
        let n = v.len();
        let lo = ((n as f32 * AUTO_PERCENTILES.0) as usize).min(n.saturating_sub(1));
        let hi = ((n as f32 * AUTO_PERCENTILES.1).ceil() as usize).clamp(lo + 1, n);
        v[lo..hi].to_vec()
    };
    if photo.is_empty() || sphere_cd.is_empty() {
        return [0.5; 3];
    }
    let mut sel = band(photo);
    sel.sort_by(|a, b| saturation(*b).total_cmp(&saturation(*a)));
    let keep = ((sel.len() as f32 * AUTO_SATURATION_TOP).ceil() as usize).clamp(1, sel.len());
    let photo_mean = mean(&sel[..keep]);
    let sphere_mean = mean(&band(sphere_cd));
    std::array::from_fn(|k| (photo_mean[k] / sphere_mean[k].max(1e-12)).clamp(0.0, 1.0))
}
