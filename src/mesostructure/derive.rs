//! Geometry derived from a tangent-space normal map: slopes, the integrability (curl) check
//! that decides a map's green-channel convention, Frankot-Chellappa height integration, the
//! feature scale and the horizon-based specular occlusion. Pure functions on pixel grids; every
//! grid is row-major, `width` columns by `height` rows. The spectral measures treat a grid as
//! periodic; the shipped derivation ([`derive_occlusion`]) does not, because the library maps do
//! not tile: it integrates the mirrored map and marches horizons clamped at the edges.
//!
//! Conventions: a normal is `(x, y, z)` with +x towards increasing column, +y towards
//! *decreasing* row (up in the image, the OpenGL convention) and +z out of the surface. The
//! height field `h(col, row)` is in pixels of the map, so the surface normal is proportional to
//! `(-dh/dcol, +dh/drow, 1)`.

use glam::Vec3;
use rayon::prelude::*;
use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

use crate::error::{Error, Result};

/// Smallest `n.z` used when turning a normal into slopes (caps a slope at 20 pixels/pixel).
const MIN_NZ: f32 = 0.05;

/// Parameters of the horizon-based specular occlusion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OcclusionParams {
    /// How far each horizon search marches, in pixels of the map.
    pub radius_px: f32,
    /// Number of azimuths searched, evenly spaced.
    pub directions: usize,
}

impl Default for OcclusionParams {
    fn default() -> Self {
        OcclusionParams { radius_px: 16.0, directions: 16 }
    }
}

fn check_grid(width: usize, height: usize, len: usize, what: &str) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::Usage(format!("{what}: empty grid ({width}x{height})")));
    }
    if width.checked_mul(height) != Some(len) {
        return Err(Error::Usage(format!(
            "{what}: {len} values do not fill a {width}x{height} grid"
        )));
    }
    Ok(())
}

/// Slopes `(dh/dcol, dh/drow)` of the surface whose normals are `normals` (see module
/// conventions); `n.z` is floored at 0.05 so grazing normals give finite slopes.
pub fn slopes(normals: &[Vec3]) -> (Vec<f64>, Vec<f64>) {
    normals
        .iter()
        .map(|n| {
            let z = f64::from(n.z.max(MIN_NZ));
            (-f64::from(n.x) / z, f64::from(n.y) / z)
        })
        .unzip()
}

/// Default band limit of [`curl_ratio`], cycles/pixel: wavelengths of 20 pixels and longer,
/// where the lossy 8-bit sources are decisive (at 0.125 the curl floor of the shipped maps
/// rises from 0.3-0.55 to 0.35-0.7).
pub const CURL_CUTOFF: f64 = 0.05;

/// Integrability of a normal map under one green convention, measured in the Fourier domain
/// below `cutoff` cycles/pixel (where lossy 8-bit storage adds little): with P, Q the spectra of
/// the slopes, sqrt(sum |wx Q - wy P|^2 / sum (|wx Q|^2 + |wy P|^2)). 0 for an integrable field
/// (wx Q = wy P); sqrt(2) = 1.41 when the green channel is read with the wrong sign; 1 for a map
/// whose slopes vary along one axis only (undecidable). `green_up` true reads the normals as
/// given (+y up), false negates y first.
pub fn curl_ratio(
    width: usize,
    height: usize,
    normals: &[Vec3],
    green_up: bool,
    cutoff: f64,
) -> Result<f64> {
    check_grid(width, height, normals.len(), "curl_ratio")?;
    let (p, mut q) = slopes(normals);
    if !green_up {
        q.iter_mut().for_each(|v| *v = -*v);
    }
    let sp = to_spectrum(&p, width, height);
    let sq = to_spectrum(&q, width, height);
    let (mut curl2, mut parts2) = (0.0f64, 0.0f64);
    for r in 0..height {
        let wy = omega(r, height);
        for c in 0..width {
            let wx = omega(c, width);
            if (wx * wx + wy * wy).sqrt() > std::f64::consts::TAU * cutoff {
                continue;
            }
            let i = r * width + c;
            let (a, b) = (sq[i] * wx, sp[i] * wy);
            curl2 += (a - b).norm_sqr();
            parts2 += a.norm_sqr() + b.norm_sqr();
        }
    }
    if parts2 == 0.0 {
        return Ok(0.0);
    }
    Ok((curl2 / parts2).sqrt())
}

/// In-place 2-D FFT of a row-major `width` x `height` grid (unnormalised either way).
fn fft2(data: &mut [Complex<f64>], width: usize, height: usize, inverse: bool) {
    let mut planner = FftPlanner::<f64>::new();
    let (row_fft, col_fft) = if inverse {
        (planner.plan_fft_inverse(width), planner.plan_fft_inverse(height))
    } else {
        (planner.plan_fft_forward(width), planner.plan_fft_forward(height))
    };
    row_fft.process(data);
    let mut t = vec![Complex::new(0.0, 0.0); data.len()];
    for r in 0..height {
        for c in 0..width {
            t[c * height + r] = data[r * width + c];
        }
    }
    col_fft.process(&mut t);
    for r in 0..height {
        for c in 0..width {
            data[r * width + c] = t[c * height + r];
        }
    }
}

/// Angular frequency (radians per pixel) of FFT bin `k` of `n`, wrapped to [-pi, pi).
fn omega(k: usize, n: usize) -> f64 {
    let signed = if 2 * k < n { k as f64 } else { k as f64 - n as f64 };
    std::f64::consts::TAU * signed / n as f64
}

fn to_spectrum(values: &[f64], width: usize, height: usize) -> Vec<Complex<f64>> {
    let mut s: Vec<Complex<f64>> = values.iter().map(|&v| Complex::new(v, 0.0)).collect();
    fft2(&mut s, width, height, false);
    s
}

/// Frankot-Chellappa integration: the periodic height field (pixels, zero mean) whose gradient
/// is the least-squares fit to the slopes of `normals`, solved exactly in the Fourier domain.
pub fn frankot_chellappa(width: usize, height: usize, normals: &[Vec3]) -> Result<Vec<f32>> {
    check_grid(width, height, normals.len(), "frankot_chellappa")?;
    let (p, q) = slopes(normals);
    let sp = to_spectrum(&p, width, height);
    let sq = to_spectrum(&q, width, height);
    let mut sh = vec![Complex::new(0.0, 0.0); width * height];
    for r in 0..height {
        let wy = omega(r, height);
        for c in 0..width {
            let wx = omega(c, width);
            let d = wx * wx + wy * wy;
            if d > 0.0 {
                // P = i wx H, Q = i wy H  =>  H = -i (wx P + wy Q) / (wx^2 + wy^2)
                let i = r * width + c;
                sh[i] = Complex::new(0.0, -1.0) * (sp[i] * wx + sq[i] * wy) / d;
            }
        }
    }
    fft2(&mut sh, width, height, true);
    let scale = 1.0 / (width * height) as f64;
    Ok(sh.iter().map(|v| (v.re * scale) as f32).collect())
}

/// Feature scale of a normal map, in pixels: the reciprocal of the slope-power-weighted mean
/// spatial frequency (cycles per pixel). A sinusoid of wavelength L pixels gives L.
pub fn feature_scale_px(width: usize, height: usize, normals: &[Vec3]) -> Result<f32> {
    check_grid(width, height, normals.len(), "feature_scale_px")?;
    let (p, q) = slopes(normals);
    let sp = to_spectrum(&p, width, height);
    let sq = to_spectrum(&q, width, height);
    let (power, weighted) = spectral_moments(width, height, f64::INFINITY, |i| sp[i].norm_sqr() + sq[i].norm_sqr());
    if weighted == 0.0 {
        return Err(Error::Usage("feature_scale_px: the normal map is flat".into()));
    }
    Ok((power / weighted) as f32)
}

/// Sums over the non-zero frequencies up to `cutoff` (cycles per pixel, radially) of a
/// `width x height` spectrum of `energy(i)` (bin `i`, row-major) and of `energy(i) * |f|`: the
/// power and its frequency-weighted sum, whose ratio is a mean wavelength in pixels.
fn spectral_moments(width: usize, height: usize, cutoff: f64, energy: impl Fn(usize) -> f64) -> (f64, f64) {
    let (mut power, mut weighted) = (0.0f64, 0.0f64);
    for r in 0..height {
        let fy = omega(r, height) / std::f64::consts::TAU;
        for c in 0..width {
            let fx = omega(c, width) / std::f64::consts::TAU;
            let f = (fx * fx + fy * fy).sqrt();
            if f > 0.0 && f <= cutoff {
                let e = energy(r * width + c);
                power += e;
                weighted += e * f;
            }
        }
    }
    (power, weighted)
}

/// Frankot-Chellappa integration of a map that does not tile: the slopes are extended by even
/// reflection of the height field to a `2 width x 2 height` torus (mirrored copies negate n.x
/// across a vertical mirror and n.y across a horizontal one), integrated there
/// ([`frankot_chellappa`]) and cut back to the original grid. The map's opposite edges never
/// meet, and a map with a net slope keeps it (pixels, mean removed).
pub fn frankot_chellappa_mirrored(width: usize, height: usize, normals: &[Vec3]) -> Result<Vec<f32>> {
    check_grid(width, height, normals.len(), "frankot_chellappa_mirrored")?;
    let (w2, h2) = (2 * width, 2 * height);
    let mut ext = Vec::with_capacity(w2 * h2);
    for r in 0..h2 {
        let (rr, fy) = if r < height { (r, 1.0) } else { (h2 - 1 - r, -1.0) };
        for c in 0..w2 {
            let (cc, fx) = if c < width { (c, 1.0) } else { (w2 - 1 - c, -1.0) };
            let n = normals[rr * width + cc];
            ext.push(Vec3::new(fx * n.x, fy * n.y, n.z));
        }
    }
    let full = frankot_chellappa(w2, h2, &ext)?;
    let mut out = Vec::with_capacity(width * height);
    for r in 0..height {
        out.extend_from_slice(&full[r * w2..r * w2 + width]);
    }
    let mean = out.iter().map(|&v| f64::from(v)).sum::<f64>() / out.len() as f64;
    Ok(out.iter().map(|&v| v - mean as f32).collect())
}

/// How grid lookups treat the edges.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Edges {
    /// The grid tiles: lookups wrap round.
    Periodic,
    /// The grid does not tile: lookups clamp to the edge (nothing is read across it).
    Clamped,
}

/// Bilinear sample of a grid at (x, y) in pixels (column, row), wrapping or clamping.
fn sample_grid(h: &[f32], width: usize, height: usize, x: f32, y: f32, edges: Edges) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (c0, r0, c1, r1) = match edges {
        Edges::Periodic => {
            let wrap = |v: f32, n: usize| (v as i64).rem_euclid(n as i64) as usize;
            let (c0, r0) = (wrap(x0, width), wrap(y0, height));
            (c0, r0, (c0 + 1) % width, (r0 + 1) % height)
        }
        Edges::Clamped => {
            let clamp = |v: f32, n: usize| (v as i64).clamp(0, n as i64 - 1) as usize;
            (clamp(x0, width), clamp(y0, height), clamp(x0 + 1.0, width), clamp(y0 + 1.0, height))
        }
    };
    let top = h[r0 * width + c0] * (1.0 - fx) + h[r0 * width + c1] * fx;
    let bottom = h[r1 * width + c0] * (1.0 - fx) + h[r1 * width + c1] * fx;
    top * (1.0 - fy) + bottom * fy
}

/// Horizon-based specular occlusion of a height field (pixels) that tiles: for each pixel, the
/// cosine-weighted fraction of the upper hemisphere (about the macro normal +z) that the height
/// field leaves open within `radius_px`. In each of `directions` azimuths the highest horizon
/// elevation t (marched in 1-pixel steps, bilinear) blocks a share 1 - cos^2 t; the result is the
/// mean of cos^2 t, in [0, 1], exactly 1 on a flat field.
pub fn horizon_occlusion(
    width: usize,
    height: usize,
    heights: &[f32],
    params: OcclusionParams,
) -> Result<Vec<f32>> {
    horizon_occlusion_with(width, height, heights, params, Edges::Periodic)
}

/// [`horizon_occlusion`] with the edges treated as `edges` (clamped: horizons stop at the map's
/// edge instead of wrapping round it).
pub fn horizon_occlusion_with(
    width: usize,
    height: usize,
    heights: &[f32],
    params: OcclusionParams,
    edges: Edges,
) -> Result<Vec<f32>> {
    check_grid(width, height, heights.len(), "horizon_occlusion")?;
    let radius_ok = params.radius_px.is_finite() && params.radius_px >= 1.0;
    if params.directions == 0 || !radius_ok {
        return Err(Error::Usage(format!(
            "horizon_occlusion: need directions >= 1 and a finite radius >= 1 px, got {params:?}"
        )));
    }
    if heights.iter().any(|h| !h.is_finite()) {
        return Err(Error::Usage("horizon_occlusion: height field is not finite".into()));
    }
    let steps = params.radius_px.floor() as usize;
    let dirs: Vec<(f32, f32)> = (0..params.directions)
        .map(|d| {
            let a = std::f32::consts::TAU * (d as f32 + 0.5) / params.directions as f32;
            (a.cos(), a.sin())
        })
        .collect();
    let mut out = vec![0.0f32; width * height];
    out.par_chunks_mut(width).enumerate().for_each(|(r, row)| {
        for (c, o) in row.iter_mut().enumerate() {
            let h0 = heights[r * width + c];
            let mut open = 0.0f32;
            for &(dx, dy) in &dirs {
                let mut max_tan = 0.0f32;
                for s in 1..=steps {
                    let t = s as f32;
                    let (x, y) = (c as f32 + t * dx, r as f32 + t * dy);
                    if edges == Edges::Clamped && (x < 0.0 || y < 0.0 || x > (width - 1) as f32 || y > (height - 1) as f32) {
                        break;
                    }
                    let hs = sample_grid(heights, width, height, x, y, edges);
                    max_tan = max_tan.max((hs - h0) / t);
                }
                // cos^2(atan m) = 1 / (1 + m^2)
                open += 1.0 / (1.0 + max_tan * max_tan);
            }
            *o = (open / dirs.len() as f32).clamp(0.0, 1.0);
        }
    });
    Ok(out)
}

/// The shipped derivation for maps that do not tile: [`frankot_chellappa_mirrored`] height
/// (pixels) of `normals`, then [`horizon_occlusion_with`] `params`, clamped at the edges (a
/// horizon search stops at the map's edge). Returns `(heights, occlusion)`.
pub fn derive_occlusion(
    width: usize,
    height: usize,
    normals: &[Vec3],
    params: OcclusionParams,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let h = frankot_chellappa_mirrored(width, height, normals)?;
    let occ = horizon_occlusion_with(width, height, &h, params, Edges::Clamped)?;
    Ok((h, occ))
}

/// Feature scale of a scalar image (not periodic), in pixels: the reciprocal of the
/// power-weighted mean spatial frequency (cycles per pixel) of the mean-removed image under a
/// separable Hann window (which suppresses the edge discontinuity). Applied alike to the
/// photographed master tile and to the rendered source tile, their ratio compares texture
/// scales; the absolute value is about the wavelength for a sinusoid.
pub fn image_scale_px(width: usize, height: usize, values: &[f32]) -> Result<f32> {
    band_limited_scale_px(width, height, values, f64::INFINITY)
}

/// [`image_scale_px`] counting only frequencies up to `cutoff` cycles per pixel (radially):
/// white noise above it (a photo's shot noise) no longer pulls the scale down.
pub fn band_limited_scale_px(width: usize, height: usize, values: &[f32], cutoff: f64) -> Result<f32> {
    check_grid(width, height, values.len(), "image_scale_px")?;
    let mean = values.iter().map(|&v| f64::from(v)).sum::<f64>() / values.len() as f64;
    let hann = |i: usize, n: usize| 0.5 - 0.5 * (std::f64::consts::TAU * (i as f64 + 0.5) / n as f64).cos();
    let windowed: Vec<f64> = values
        .iter()
        .enumerate()
        .map(|(i, &v)| (f64::from(v) - mean) * hann(i % width, width) * hann(i / width, height))
        .collect();
    let s = to_spectrum(&windowed, width, height);
    let (power, weighted) = spectral_moments(width, height, cutoff, |i| s[i].norm_sqr());
    if !(weighted > 0.0 && weighted.is_finite()) {
        return Err(Error::Usage("image_scale_px: the image is uniform".into()));
    }
    Ok((power / weighted) as f32)
}
