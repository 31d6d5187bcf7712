//! The larger tileable texture (paper section 4, last step): normals and specular occlusion of
//! a square torus synthesised from the master tile by non-parametric texture synthesis with
//! wrap-around neighbourhoods. Every output pixel holds the master pixel whose window best
//! matches the output's window around it (windows wrap around the output's edges, so the
//! result tiles seamlessly); the correspondence is optimised PatchMatch-style (initialised
//! with randomly placed blocks of the master tile, then sweeps of propagation from the
//! neighbours and random search, in alternating scanline directions), copying the centre value (no blending, so normals are
//! never averaged). Normals and occlusion are copied together, from one master pixel. Then one
//! voting step blends the copied pieces where they meet ([`vote`]), and the texture's slopes
//! are moved onto the master tile's slope distribution by sliced optimal transport
//! ([`match_slope_distribution`]): copying over-uses some parts of a 128 px tile and the vote
//! narrows the slopes a little, both of which move the slope histogram away from the tile's.
//!
//! **Mean slope.** A periodic height field has zero mean slope, but the master tile, a piece of
//! a non-periodic surface, has one (1.2-1.9 deg of tilt in the true normals of `meso_devset`,
//! what a 128 px window of 10-15 px features gives). Shifting every slope by it
//! ([`TilingSettings::zero_mean_slope`], off by default) moves the slope histogram by 0.07-0.15
//! TV from the master tile's (a uniform shift of 0.02-0.04 is a sixth to a third of a
//! 16-bin histogram's bin), more than all the rest of this step; by default the texture keeps
//! the master tile's mean normal, i.e. the photographed patch's.

use glam::Vec3;

use crate::error::{Error, Result};
use crate::synth::SplitMix64;

/// Settings of [`synthesize_tileable`].
#[derive(Clone, Debug, PartialEq)]
pub struct TilingSettings {
    /// Side of the square output, pixels.
    pub size: usize,
    /// Side of the (odd) matching window, pixels; shrunk to fit a small master tile.
    pub window: usize,
    /// PatchMatch sweeps.
    pub iterations: usize,
    /// Seed of the initialisation and random search.
    pub seed: u64,
    /// Blend the copied pieces where they meet (one voting step, see [`synthesize_tileable`]).
    pub blend: bool,
    /// Move the texture's slopes onto the master tile's slope distribution
    /// ([`match_slope_distribution`]).
    pub match_slopes: bool,
    /// Shift every slope so that the texture's mean slope is 0 (mean normal +z, see the module
    /// doc); off keeps the master tile's mean normal.
    pub zero_mean_slope: bool,
}

impl Default for TilingSettings {
    fn default() -> Self {
        Self { size: 256, window: 9, iterations: 6, seed: 1, blend: true, match_slopes: true, zero_mean_slope: false }
    }
}

/// A square tileable texture of unit tangent-space normals and specular occlusion.
#[derive(Clone, Debug, PartialEq)]
pub struct TileableTexture {
    /// Side, pixels.
    pub size: usize,
    /// Unit normals, row-major (the master tile's tangent-space convention).
    pub normals: Vec<Vec3>,
    /// Specular occlusion in [0, 1], row-major.
    pub occlusion: Vec<f32>,
    /// Master-tile pixel `(col, row)` each output pixel was matched to (before blending).
    pub source: Vec<(u32, u32)>,
}

impl TileableTexture {
    /// Row-major index of `(x, y)` wrapped onto the torus.
    pub fn index(&self, x: i64, y: i64) -> usize {
        let n = self.size as i64;
        (y.rem_euclid(n) * n + x.rem_euclid(n)) as usize
    }

    /// Normal at column `x`, row `y`, wrapping.
    pub fn normal_at(&self, x: i64, y: i64) -> Vec3 {
        self.normals[self.index(x, y)]
    }

    /// Occlusion at column `x`, row `y`, wrapping.
    pub fn occlusion_at(&self, x: i64, y: i64) -> f32 {
        self.occlusion[self.index(x, y)]
    }
}

/// Synthesises a `settings.size`-square tileable texture from the `w x h` master tile's
/// `normals` and `occlusion` (row-major). Matching features per pixel: `(n.x, n.y, k occ)`,
/// `k` scaling the occlusion's spread to half the normals'.
pub fn synthesize_tileable(
    w: usize,
    h: usize,
    normals: &[Vec3],
    occlusion: &[f32],
    settings: &TilingSettings,
) -> Result<TileableTexture> {
    if w * h != normals.len() || normals.len() != occlusion.len() || w < 4 || h < 4 {
        return Err(Error::Usage(format!(
            "tileable synthesis needs a master tile of at least 4x4 with one normal and occlusion per pixel, got {w}x{h}, {} normals, {} occlusion values",
            normals.len(),
            occlusion.len()
        )));
    }
    if normals.iter().any(|n| !n.is_finite()) || occlusion.iter().any(|o| !o.is_finite()) {
        return Err(Error::Usage("tileable synthesis: the master tile has non-finite values".into()));
    }
    let r = ((settings.window.max(3) / 2) as i64).min((w.min(h) as i64 - 2) / 2).max(1);
    let n = settings.size;
    if n < (2 * r + 1) as usize {
        return Err(Error::Usage(format!("tileable texture of {n} px is smaller than its window")));
    }
    let var = |f: &dyn Fn(usize) -> f32| {
        let m = (0..w * h).map(|i| f64::from(f(i))).sum::<f64>() / (w * h) as f64;
        (0..w * h).map(|i| (f64::from(f(i)) - m).powi(2)).sum::<f64>() / (w * h) as f64
    };
    let var_n = 0.5 * (var(&|i| normals[i].x) + var(&|i| normals[i].y));
    let var_o = var(&|i| occlusion[i]);
    let k = if var_o > 1e-12 { (0.25 * var_n / var_o).sqrt() as f32 } else { 0.0 };
    let feat: Vec<[f32; 3]> = (0..w * h).map(|i| [normals[i].x, normals[i].y, k * occlusion[i]]).collect();

    let (wi, hi, ni) = (w as i64, h as i64, n as i64);
    let clamp_q = |x: i64, y: i64| (x.clamp(r, wi - 1 - r), y.clamp(r, hi - 1 - r));
    let mut rng = SplitMix64(settings.seed);
    let rand_in = |rng: &mut SplitMix64, lo: i64, hi_excl: i64| lo + (rng.uniform() * (hi_excl - lo) as f64) as i64;
    // Coherent initialisation: the torus cut into blocks, each a copy of a random master
    // region (a per-pixel random start converges to flat, low-contrast output); the sweeps
    // then move the block seams to where they show least.
    let block = ((wi.min(hi) - 2 * r) / 2).clamp(1, 32);
    let blocks = (ni + block - 1) / block;
    let origins: Vec<(i64, i64)> = (0..blocks * blocks)
        .map(|_| (rand_in(&mut rng, r, wi - r - block + 1), rand_in(&mut rng, r, hi - r - block + 1)))
        .collect();
    let mut nnf: Vec<(i64, i64)> = (0..n * n)
        .map(|p| {
            let (x, y) = ((p % n) as i64, (p / n) as i64);
            let o = origins[((y / block) * blocks + x / block) as usize];
            (o.0 + x % block, o.1 + y % block)
        })
        .collect();
    let mut out: Vec<[f32; 3]> = nnf.iter().map(|&(x, y)| feat[(y * wi + x) as usize]).collect();
    let wrap = |v: i64| v.rem_euclid(ni);

    let cost = |out: &[[f32; 3]], px: i64, py: i64, qx: i64, qy: i64, bound: f32| -> f32 {
        let mut c = 0.0f32;
        for dy in -r..=r {
            let orow = wrap(py + dy) * ni;
            let frow = (qy + dy) * wi;
            for dx in -r..=r {
                let a = out[(orow + wrap(px + dx)) as usize];
                let b = feat[(frow + qx + dx) as usize];
                c += (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2);
            }
            if c > bound {
                return c;
            }
        }
        c
    };

    for it in 0..settings.iterations.max(1) {
        let forward = it % 2 == 0;
        let step: i64 = if forward { -1 } else { 1 };
        for k in 0..n * n {
            let idx = if forward { k } else { n * n - 1 - k };
            let (px, py) = ((idx % n) as i64, (idx / n) as i64);
            let mut best = nnf[idx];
            let mut best_c = cost(&out, px, py, best.0, best.1, f32::INFINITY);
            // Propagation from the already-visited neighbours (left/up, or right/down).
            for (ex, ey) in [(step, 0), (0, step)] {
                let nb = nnf[(wrap(py + ey) * ni + wrap(px + ex)) as usize];
                let (qx, qy) = (nb.0 - ex, nb.1 - ey);
                if qx >= r && qy >= r && qx < wi - r && qy < hi - r && (qx, qy) != best {
                    let c = cost(&out, px, py, qx, qy, best_c);
                    if c < best_c {
                        (best, best_c) = ((qx, qy), c);
                    }
                }
            }
            // Random search, radius halving from the master tile's size.
            let mut radius = wi.max(hi) / 2;
            while radius >= 1 {
                let qx = best.0 + rand_in(&mut rng, -radius, radius + 1);
                let qy = best.1 + rand_in(&mut rng, -radius, radius + 1);
                let q = clamp_q(qx, qy);
                if q != best {
                    let c = cost(&out, px, py, q.0, q.1, best_c);
                    if c < best_c {
                        (best, best_c) = (q, c);
                    }
                }
                radius /= 2;
            }
            nnf[idx] = best;
            out[idx] = feat[(best.1 * wi + best.0) as usize];
        }
    }
    let src = |&(x, y): &(i64, i64)| (y * wi + x) as usize;
    let (normals_out, occlusion_out) = if settings.blend {
        vote(&nnf, n, n, true, SourceMaps { width: w, height: h, normals, occlusion })
    } else {
        (nnf.iter().map(|q| normals[src(q)]).collect(), nnf.iter().map(|q| occlusion[src(q)]).collect())
    };
    let normals_out = if settings.match_slopes { match_slope_distribution(&normals_out, normals, SLOPE_MATCH_SLICES) } else { normals_out };
    let normals_out = if settings.zero_mean_slope { without_mean_slope(&normals_out) } else { normals_out };
    Ok(TileableTexture {
        size: n,
        normals: normals_out,
        occlusion: occlusion_out,
        source: nnf.iter().map(|&(x, y)| (x as u32, y as u32)).collect(),
    })
}

/// The normals with their mean slope removed: slopes `(n.x / n.z, n.y / n.z)` shifted so they
/// average to 0, normals rebuilt as `normalize(sx, sy, 1)`. A tileable (periodic) height field
/// has zero mean slope, so its normal map's mean normal is the macro normal +z; a copy of a
/// few features of a tile averages a few degrees off, which would tilt the whole asset.
pub fn without_mean_slope(normals: &[Vec3]) -> Vec<Vec3> {
    let z = |n: &Vec3| n.z.max(0.05);
    let count = normals.len().max(1) as f64;
    let mx = normals.iter().map(|n| f64::from(n.x / z(n))).sum::<f64>() / count;
    let my = normals.iter().map(|n| f64::from(n.y / z(n))).sum::<f64>() / count;
    normals
        .iter()
        .map(|n| Vec3::new(n.x / z(n) - mx as f32, n.y / z(n) - my as f32, 1.0).normalize_or(Vec3::Z))
        .collect()
}

/// Slices (projection directions) of the sliced optimal transport in [`synthesize_tileable`]:
/// measured on `meso_devset` (README, mesostructure section), 16 bring the
/// texture's slope histogram to within 0.012-0.013 TV of the master tile's (4: 0.025-0.058, 96:
/// 0.002-0.006), its TV from the true normals then changes by under 0.005 with more.
pub const SLOPE_MATCH_SLICES: usize = 16;

/// The normals with their slopes `(n.x / n.z, n.y / n.z)` (see [`super::stats::slope`]) moved onto
/// the distribution of `target`'s slopes by sliced optimal transport (Rabin, Peyre, Delon and
/// Bernot 2011): for each of `slices` directions d (angles k x the golden ratio x pi, mod pi) every
/// slope s is moved along d by the difference between the target's quantile and its own at its
/// rank in `s . d`. Each step moves every slope as little as a 1-D transport can, by a monotone,
/// hence smooth, function of its projection, so neighbouring texels stay neighbours and no edge is
/// made. Normals rebuilt as `normalize(sx, sy, 1)`; an empty `target` leaves `normals` as they are.
pub fn match_slope_distribution(normals: &[Vec3], target: &[Vec3], slices: usize) -> Vec<Vec3> {
    use super::stats::slope;
    if target.is_empty() || normals.is_empty() {
        return normals.to_vec();
    }
    let mut s: Vec<(f32, f32)> = normals.iter().map(|&n| slope(n)).collect();
    let t: Vec<(f32, f32)> = target.iter().map(|&n| slope(n)).collect();
    let (ns, nt) = (s.len(), t.len());
    let mut proj: Vec<(f32, u32)> = Vec::with_capacity(ns);
    let mut tproj = vec![0.0f32; nt];
    const GOLDEN: f64 = 0.618_033_988_749_895;
    for k in 0..slices {
        let a = ((k as f64 * GOLDEN).fract() * std::f64::consts::PI) as f32;
        let (dx, dy) = (a.cos(), a.sin());
        proj.clear();
        proj.extend(s.iter().enumerate().map(|(i, v)| (v.0 * dx + v.1 * dy, i as u32)));
        for (p, v) in tproj.iter_mut().zip(&t) {
            *p = v.0 * dx + v.1 * dy;
        }
        tproj.sort_unstable_by(f32::total_cmp);
        proj.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        for (rank, &(own, i)) in proj.iter().enumerate() {
            // Mid-rank quantile of the target, linearly interpolated.
            let u = ((rank as f64 + 0.5) / ns as f64 * nt as f64 - 0.5).clamp(0.0, (nt - 1) as f64);
            let j = (u.floor() as usize).min(nt - 1);
            let f = (u - j as f64) as f32;
            let q = tproj[j] * (1.0 - f) + tproj[(j + 1).min(nt - 1)] * f;
            let d = q - own;
            let v = &mut s[i as usize];
            v.0 += d * dx;
            v.1 += d * dy;
        }
    }
    s.iter().map(|&(x, y)| Vec3::new(x, y, 1.0).normalize_or(Vec3::Z)).collect()
}

/// The maps a correspondence points into: `width x height`, row-major.
#[derive(Clone, Copy, Debug)]
pub(crate) struct SourceMaps<'a> {
    pub width: usize,
    pub height: usize,
    pub normals: &'a [Vec3],
    pub occlusion: &'a [f32],
}

/// Half-width and Gaussian standard deviation (pixels) of the blending of [`vote`].
const VOTE_RADIUS: i64 = 2;
const VOTE_SIGMA: f32 = 1.2;

/// Texture-optimisation blending (Kwatra et al. 2005, one voting step): target pixel p of the
/// `tw x th` correspondence `nnf` (source positions in an `sw x sh` map of `normals` and
/// `occlusion`) becomes the Gaussian-weighted mean of what its neighbours' matches say about it
/// (source pixel `nnf(p + o) - o`, `|o| <= VOTE_RADIUS`; offsets wrap round the target when
/// `torus`, else stop at its edge; source pixels outside the map do not vote). Where
/// neighbouring matches are coherent this is the plain copy; across a seam between two copied
/// pieces it blends them, so no staircase edge remains. Normals renormalised.
pub(crate) fn vote(nnf: &[(i64, i64)], tw: usize, th: usize, torus: bool, source: SourceMaps<'_>) -> (Vec<Vec3>, Vec<f32>) {
    let SourceMaps { width: sw, height: sh, normals, occlusion } = source;
    let (twi, thi) = (tw as i64, th as i64);
    let mut out_n = Vec::with_capacity(tw * th);
    let mut out_o = Vec::with_capacity(tw * th);
    for py in 0..thi {
        for px in 0..twi {
            let (mut acc, mut occ, mut wsum) = (Vec3::ZERO, 0.0f32, 0.0f32);
            for dy in -VOTE_RADIUS..=VOTE_RADIUS {
                for dx in -VOTE_RADIUS..=VOTE_RADIUS {
                    let (nx, ny) = if torus {
                        ((px + dx).rem_euclid(twi), (py + dy).rem_euclid(thi))
                    } else {
                        (px + dx, py + dy)
                    };
                    if nx < 0 || ny < 0 || nx >= twi || ny >= thi {
                        continue;
                    }
                    let (qx, qy) = nnf[(ny * twi + nx) as usize];
                    let (sx, sy) = (qx - dx, qy - dy);
                    if sx < 0 || sy < 0 || sx >= sw as i64 || sy >= sh as i64 {
                        continue;
                    }
                    let wt = (-((dx * dx + dy * dy) as f32) / (2.0 * VOTE_SIGMA * VOTE_SIGMA)).exp();
                    let k = (sy * sw as i64 + sx) as usize;
                    acc += wt * normals[k];
                    occ += wt * occlusion[k];
                    wsum += wt;
                }
            }
            // The pixel's own match always votes (o = 0), so wsum > 0.
            out_n.push(acc.normalize_or(Vec3::Z));
            out_o.push((occ / wsum.max(1e-12)).clamp(0.0, 1.0));
        }
    }
    (out_n, out_o)
}
