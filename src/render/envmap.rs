//! The probe prepared for integration: a pyramid of box-filtered levels of the smooth residual
//! (bright texels removed) and the bright texels kept apart at native resolution, so that the
//! sun is integrated exactly however sharp the lobe (estimator-findings.md, "What worked").

use crate::image::{luminance, median_in_place};
use crate::probe::{direction_of, uv_of, Probe};
use glam::Vec3;
use std::f32::consts::PI;

/// A texel is "bright" when its luminance exceeds this multiple of the probe's median luminance.
pub const BRIGHT_OVER_MEDIAN: f32 = 20.0;
/// At most this many bright texels are kept apart (the brightest); the rest stay in the residual.
pub const MAX_BRIGHT_TEXELS: usize = 1024;

/// One resolution level of the residual probe, uniform in (u, v); texel data stored flat.
#[derive(Clone, Debug)]
pub struct Level {
    /// Texel columns.
    pub cols: usize,
    /// Texel rows.
    pub rows: usize,
    /// Largest angular extent of a texel, radians (its width at the equator).
    pub texel_angle: f32,
    /// Unit direction of each texel centre, camera frame.
    pub dir: Vec<Vec3>,
    /// Solid angle of each texel, sr.
    pub solid_angle: Vec<f32>,
    /// Mean radiance over the texel (solid-angle weighted), linear RGB.
    pub radiance: Vec<[f32; 3]>,
}

/// A bright native texel: its bounds in panorama coordinates and its radiance.
#[derive(Clone, Copy, Debug)]
pub struct BrightTexel {
    /// Column and row in the native probe.
    pub col: usize,
    /// Row in the native probe.
    pub row: usize,
    /// Direction of the texel centre.
    pub dir: Vec3,
    /// Radiance, linear RGB.
    pub radiance: [f32; 3],
    /// Solid angle of the texel, sr (computed once: the diffuse convolution of every normal
    /// reads it).
    pub solid_angle: f32,
}

/// The probe split for integration.
#[derive(Clone, Debug)]
pub struct Environment {
    /// Residual pyramid, level 0 = native resolution, each next level halves both sizes.
    pub levels: Vec<Level>,
    /// Bright texels removed from the residual, brightest first.
    pub bright: Vec<BrightTexel>,
    /// The probe's yaw, radians.
    pub yaw: f32,
}

/// Solid angle (sr) of the panorama band `[v0, v1] x [u0, u0 + du]`.
#[inline]
pub fn band_solid_angle(v0: f32, v1: f32, du: f32) -> f32 {
    2.0 * PI * du * ((PI * v0).cos() - (PI * v1).cos())
}

impl Environment {
    /// Splits `probe` into bright texels and a residual pyramid.
    pub fn new(probe: &Probe) -> Self {
        let (w, h) = (probe.width(), probe.height());
        let mut lum: Vec<f32> = probe.image.pixels.iter().map(|p| luminance(*p)).collect();
        let median = median_in_place(&mut lum.clone()).unwrap_or(0.0);
        let threshold = (BRIGHT_OVER_MEDIAN * median).max(f32::MIN_POSITIVE);
        let mut idx: Vec<usize> = (0..lum.len()).filter(|&i| lum[i] > threshold).collect();
        idx.sort_by(|&a, &b| lum[b].total_cmp(&lum[a]));
        idx.truncate(MAX_BRIGHT_TEXELS);
        let mut residual = probe.image.pixels.clone();
        let bright = idx
            .iter()
            .map(|&i| {
                let (col, row) = (i % w, i / w);
                residual[i] = [0.0; 3];
                lum[i] = 0.0;
                BrightTexel {
                    col,
                    row,
                    dir: direction_of((col as f32 + 0.5) / w as f32, (row as f32 + 0.5) / h as f32, probe.yaw),
                    radiance: probe.image.pixels[i],
                    solid_angle: {
                        let v0 = row as f32 / h as f32;
                        band_solid_angle(v0, v0 + 1.0 / h as f32, 1.0 / w as f32)
                    },
                }
            })
            .collect();
        let mut levels = vec![Self::level(w, h, residual, probe.yaw)];
        while let Some(last) = levels.last() {
            if last.cols % 2 != 0 || last.rows % 2 != 0 || last.rows < 8 {
                break;
            }
            let next = Self::downsample(last, probe.yaw);
            levels.push(next);
        }
        Self { levels, bright, yaw: probe.yaw }
    }

    fn level(cols: usize, rows: usize, radiance: Vec<[f32; 3]>, yaw: f32) -> Level {
        let mut dir = Vec::with_capacity(cols * rows);
        let mut solid_angle = Vec::with_capacity(cols * rows);
        for r in 0..rows {
            let (v0, v1) = (r as f32 / rows as f32, (r + 1) as f32 / rows as f32);
            let sa = band_solid_angle(v0, v1, 1.0 / cols as f32);
            for c in 0..cols {
                dir.push(direction_of((c as f32 + 0.5) / cols as f32, (r as f32 + 0.5) / rows as f32, yaw));
                solid_angle.push(sa);
            }
        }
        Level { cols, rows, texel_angle: 2.0 * PI / cols as f32, dir, solid_angle, radiance }
    }

    fn downsample(fine: &Level, yaw: f32) -> Level {
        let (cols, rows) = (fine.cols / 2, fine.rows / 2);
        let mut radiance = vec![[0.0f32; 3]; cols * rows];
        for r in 0..rows {
            for c in 0..cols {
                let mut acc = [0.0f64; 3];
                let mut area = 0.0f64;
                for (dr, dc) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                    let i = (2 * r + dr) * fine.cols + 2 * c + dc;
                    let sa = fine.solid_angle[i] as f64;
                    for k in 0..3 {
                        acc[k] += fine.radiance[i][k] as f64 * sa;
                    }
                    area += sa;
                }
                radiance[r * cols + c] = acc.map(|a| (a / area) as f32);
            }
        }
        Self::level(cols, rows, radiance, yaw)
    }

    /// Visits every texel of `level` that may lie within `radius` radians of unit direction
    /// `centre`, passing its index; a conservative superset (caller tests exactly).
    pub fn for_texels_near(&self, level: &Level, centre: Vec3, radius: f32, mut visit: impl FnMut(usize)) {
        self.for_texel_runs_near(level, centre, radius, |run| run.for_each(&mut visit));
    }

    /// The texels of [`Environment::for_texels_near`], in the same order, as runs of
    /// consecutive indices (parts of rows), for loops that handle a run at once.
    pub fn for_texel_runs_near(&self, level: &Level, centre: Vec3, radius: f32, mut visit: impl FnMut(std::ops::Range<usize>)) {
        let (u, v) = uv_of(centre, self.yaw);
        let theta = PI * v;
        let pad = radius + level.texel_angle;
        let t0 = theta - pad;
        let t1 = theta + pad;
        let r0 = ((t0.max(0.0) / PI) * level.rows as f32).floor() as usize;
        let r1 = (((t1.min(PI) / PI) * level.rows as f32).ceil() as usize).min(level.rows);
        let whole_rows = |visit: &mut dyn FnMut(std::ops::Range<usize>)| {
            for r in r0..r1 {
                visit(r * level.cols..(r + 1) * level.cols);
            }
        };
        // A cap that reaches a pole spans every longitude; otherwise sin(pad) < sin(theta) holds.
        if t0 <= 0.0 || t1 >= PI {
            whole_rows(&mut visit);
            return;
        }
        let dphi = (pad.sin() / theta.sin()).min(1.0).asin() + level.texel_angle;
        let half_cols = ((dphi / (2.0 * PI)) * level.cols as f32).ceil() as isize + 1;
        if 2 * half_cols + 1 >= level.cols as isize {
            whole_rows(&mut visit);
            return;
        }
        let cols = level.cols as isize;
        let cc = (u * level.cols as f32).floor() as isize;
        // Columns cc - half_cols ..= cc + half_cols, wrapped: at most two runs per row.
        let first = (cc - half_cols).rem_euclid(cols) as usize;
        let count = (2 * half_cols + 1) as usize;
        let (a, b) = if first + count <= level.cols { (first..first + count, 0..0) } else { (first..level.cols, 0..first + count - level.cols) };
        for r in r0..r1 {
            let row = r * level.cols;
            visit(row + a.start..row + a.end);
            if !b.is_empty() {
                visit(row + b.start..row + b.end);
            }
        }
    }
}
