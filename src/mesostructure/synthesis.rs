//! Master-tile synthesis (paper section 4): for every pixel of the photographed master tile
//! (flat, front-facing, strong highlight), in scanline order, find the source-tile pixel whose
//! neighbourhood matches best and copy the exemplar's tangent-space normal and specular
//! occlusion there. Before matching, the exemplar is resampled to the photo's measured feature
//! scale ([`estimate_scale`]) and, when it is anisotropic, turned to the photo's feature
//! orientation ([`super::orientation::estimate_orientation`]); after it, one voting step blends
//! the copied pieces ([`vote`]).
//!
//! **Matching space.** Photo and source are linear radiance from the same probe, so they are
//! compared directly, after tone compression `c(v) = ln(1 + v / s)` per channel with `s` the
//! master tile's median luminance (so a highlight hundreds of times the diffuse level does not
//! swamp the texture around it, and the comparison does not depend on the exposure unit).
//! The cost of placing source pixel q at master pixel p is, over the square window W (15x15,
//! or 3x3 for fine mesostructure, [`Neighbourhood`]) clipped to the master tile,
//! `sum_W g(o) |c_photo(p+o) - c_source(q+o)|^2 + w^2 sum_{causal W} g(o) |n_xy(p+o) - n_xy_source(q+o)|^2`
//! with `g` a Gaussian of standard deviation side / 4 (at least 1 px) centred on the pixel,
//! where the causal part is the already-synthesised pixels (rows above, and to the left in the
//! current row) and `n_xy` the normals' x, y. `w` scales the normals so that their spread over
//! the source equals the appearance spread, times [`SynthesisSettings::normal_weight`].
//! Source windows must lie inside the source tile.
//!
//! **Search.** [`Search::PatchMatch`] (default): each pixel evaluates the exact cost for the
//! k nearest source patches in an 8-D PCA (OpenCV `PCA`) of the weighted appearance window (a kiddo
//! kd-tree), the coherent candidates of its synthesised neighbours (their source shifted back,
//! as PatchMatch propagation) and a PatchMatch random search around the best. Measured against
//! the exact [`Search::Exhaustive`] (OpenCV `matchTemplate`, `TM_SQDIFF`, two calls per pixel:
//! appearance, then weight-masked causal normals) it reaches the same quality at a small
//! fraction of the time (measured with the earlier sphere source, `benches/mesostructure.rs`,
//! 32x32 master tile, 256x256 source, this 2-core machine: 15x15 re-render error 0.43 vs 0.42
//! exhaustive, 3x3 0.14 vs 0.14, at 10-20k vs 46-66 master pixels per second).
//!
//! **What is copied.** The exemplar's own tangent-space normal and occlusion at the matched
//! position (as the paper does). The source is the exemplar rendered as a flat front-facing
//! patch ([`super::source`]), so this normal is also the one that shaded the source pixel, and
//! on the front-facing master tile tangent space is the camera frame: it re-renders the master
//! tile as the source pixel looked, with no tilt from where a sphere shows the highlight.

use std::num::NonZero;
use std::time::Instant;

use glam::Vec3;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use kiddo::SquaredEuclidean;
use rayon::prelude::*;

use super::derive::{band_limited_scale_px, feature_scale_px, image_scale_px};
use super::exemplar::MesoExemplar;
use super::orientation::{estimate_orientation, OrientationEstimate, ROTATION_WARN_DEG};
use super::source::{locate_highlight, render_flat, render_flat_source, FlatLook, ShadingTable, SourceTile, TileLuminance};
use super::stats::{edge_statistic, slope_tv_distance};
use super::tiling::{synthesize_tileable, vote, SourceMaps, TileableTexture, TilingSettings};
use crate::brdf::Brdf;
use crate::cv;
use crate::error::{Error, Result};
use crate::image::{luminance, RgbImage};
use crate::render::Integrator;
use crate::synth::SplitMix64;

/// Exemplar feature scale (pixels) below which [`Neighbourhood::Auto`] picks the 3x3 window.
pub const FINE_SCALE_PX: f32 = 8.0;
/// Smallest master tile side, pixels.
pub const MIN_TILE_PX: usize = 8;
/// Photo/source texture-scale ratio beyond which (or below whose inverse) a warning is given.
/// Measured: 0.75-1.17 with the photo's own exemplar, 0.58 (cobble) and 0.12 (fabric_crumpled)
/// for a fine-grain photo.
pub const SCALE_RATIO_LIMIT: f32 = 1.5;
/// Re-render error (relative RMS, see [`SynthesisQuality::rerender_error`]) above which the
/// synthesis is reported as poor. Measured (tests/mesostructure.rs, bundled probe): 0.13-0.27 at
/// 3x3 and 0.40-0.49 at 15x15 with the photo's own exemplar, 0.89-0.93 with one of a very
/// different scale, about 1.05 for a flat surface.
pub const RERENDER_ERROR_LIMIT: f32 = 0.6;
/// Highlight tilt (degrees from the view direction) above which the source crop is reported
/// as unlike a front-facing master tile.
pub const HIGHLIGHT_TILT_LIMIT_DEG: f32 = 35.0;

/// PCA descriptor length: 8 keeps the kd-tree fast; 16 gave the same quality 3x slower.
const PCA_DIM: usize = 8;
const PCA_SAMPLES: usize = 600;
type Tree = ImmutableKdTree<f32, u32, PCA_DIM, 32>;

/// Matching window of the synthesis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Neighbourhood {
    /// 3x3 when the exemplar's feature scale is below [`FINE_SCALE_PX`], else 15x15.
    Auto,
    /// 15x15 (the paper's default).
    Px15,
    /// 3x3 (the paper's choice for fine mesostructure).
    Px3,
}

impl Neighbourhood {
    /// Window side in pixels for an exemplar of feature scale `exemplar_scale_px` (pixels).
    pub fn side(self, exemplar_scale_px: f32) -> usize {
        match self {
            Neighbourhood::Px15 => 15,
            Neighbourhood::Px3 => 3,
            Neighbourhood::Auto if exemplar_scale_px < FINE_SCALE_PX => 3,
            Neighbourhood::Auto => 15,
        }
    }
}

/// How the best source pixel is searched.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Search {
    /// kd-tree candidates in PCA space + coherence + random search, exact cost on each.
    PatchMatch,
    /// Every source position, by OpenCV `matchTemplate` (exact; slow, the reference).
    Exhaustive,
}

/// Settings of [`synthesize`].
#[derive(Clone, Debug, PartialEq)]
pub struct SynthesisSettings {
    /// Matching window.
    pub neighbourhood: Neighbourhood,
    /// Search method.
    pub search: Search,
    /// Side of the square source tile, pixels: a centred window of the resampled exemplar
    /// rendered flat (at most the exemplar's shorter side).
    pub source_size: usize,
    /// Resample the exemplar to the master tile's measured feature scale ([`estimate_scale`]).
    pub resample: bool,
    /// Turn an anisotropic exemplar to the master tile's feature orientation
    /// ([`super::orientation::estimate_orientation`]).
    pub orient: bool,
    /// Blend overlapping copied pieces (one texture-optimisation vote) in the master tile and
    /// the tileable texture.
    pub blend: bool,
    /// Fit the microfacet roughness and specular albedo with the mesostructure and synthesise
    /// again with them (`super::joint::synthesize_jointly`; [`synthesize`] ignores it).
    pub joint_brdf: bool,
    /// Weight of the causal normals relative to the appearance (1 = equal spread).
    pub normal_weight: f32,
    /// Nearest PCA neighbours evaluated per pixel by [`Search::PatchMatch`]; 0 picks 16 for
    /// windows wider than 3 px and 48 for 3x3 (measured on a 32x32 tile at 3x3: re-render
    /// error 0.167 with 16, 0.139 with 48, 0.138 exhaustive; at 15x15 48 gains nothing).
    pub candidates: usize,
    /// Side of the larger tileable texture, pixels; 0 picks twice the master tile's longer side.
    pub large_size: usize,
    /// Seed of the random searches.
    pub seed: u64,
}

impl Default for SynthesisSettings {
    fn default() -> Self {
        Self {
            neighbourhood: Neighbourhood::Auto,
            search: Search::PatchMatch,
            source_size: 256,
            resample: true,
            orient: true,
            blend: true,
            joint_brdf: true,
            normal_weight: 1.0,
            candidates: 0,
            large_size: 256,
            seed: 1,
        }
    }
}

/// How well the synthesis explains the master tile.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthesisQuality {
    /// Mean per-value squared appearance difference of the chosen matches (compressed space),
    /// divided by twice the master tile's variance: 0 = perfect, about 1 = unrelated patches.
    pub match_error: f32,
    /// Relative RMS, in the compressed space, of the master tile re-rendered flat with the
    /// synthesised normals and occlusion against the photo:
    /// `sqrt(sum (c_render - c_photo)^2 / sum (c_photo - mean c_photo)^2)`.
    pub rerender_error: f32,
    /// The same for a flat surface (all normals +z, no occlusion): the no-mesostructure baseline.
    pub flat_baseline_error: f32,
    /// Texture scale of the master tile ([`image_scale_px`] of compressed luminance), pixels.
    pub photo_scale_px: f32,
    /// Texture scale of the rendered source tile (the resampled exemplar), pixels.
    pub source_scale_px: f32,
    /// `photo_scale_px / source_scale_px`: about 1 once the exemplar is resampled to fit.
    pub scale_ratio: f32,
    /// The scale measurement and the resampling it chose.
    pub scale: ScaleEstimate,
    /// The orientation measurement and the rotation it chose.
    pub orientation: OrientationEstimate,
    /// Feature scale of the exemplar's normal map after resampling, pixels.
    pub exemplar_scale_px: f32,
    /// Angle of the dominant highlight's sphere normal from the view direction, degrees.
    pub highlight_tilt_deg: f32,
    /// Total-variation distance between the 2-D slope histograms of the tileable texture and
    /// of the master tile ([`super::stats::SlopeHistogram`]): 0 = the same slopes.
    pub texture_tv_distance: f32,
    /// Seams between copied pieces ([`edge_statistic`]).
    pub edges: EdgeStatistics,
}

/// [`edge_statistic`] (99th percentile of neighbour normal differences over their mean) of the
/// master tile, the tileable texture and the source window of the exemplar they copy from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeStatistics {
    /// Of the synthesised master tile.
    pub tile: f32,
    /// Of the tileable texture.
    pub texture: f32,
    /// Of the (resampled) exemplar's source window: what an unbroken texture gives.
    pub exemplar: f32,
}

/// Wall-clock times of the stages, milliseconds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SynthesisTimings {
    /// Rendering the source tile.
    pub source_ms: f64,
    /// Matching the master tile.
    pub matching_ms: f64,
    /// Of `matching_ms`: the PCA nearest-neighbour candidates of [`Search::PatchMatch`].
    pub candidates_ms: f64,
    /// Of `source_ms`: the orientation measurement.
    pub orientation_ms: f64,
    /// The larger tileable texture.
    pub large_ms: f64,
    /// Quality figures (re-renders, scales).
    pub quality_ms: f64,
}

/// A synthesised mesostructure: the master tile's maps, the larger tileable texture, and how
/// well it went. Normals are unit tangent-space normals ([`super::source`] convention).
#[derive(Clone, Debug)]
pub struct Mesostructure {
    /// Exemplar the details were borrowed from.
    pub exemplar: String,
    /// Master tile columns.
    pub tile_width: usize,
    /// Master tile rows.
    pub tile_height: usize,
    /// Master tile normals, row-major.
    pub tile_normals: Vec<Vec3>,
    /// Master tile specular occlusion (rho_s scale in [0, 1]), row-major.
    pub tile_occlusion: Vec<f32>,
    /// Texel `(col, row)` of the resampled and rotated exemplar ([`fitted_exemplar`] of
    /// `quality`) whose match each master pixel copies (before blending).
    pub tile_source: Vec<(u32, u32)>,
    /// The larger tileable texture synthesised from the master tile.
    pub large: TileableTexture,
    /// Matching window side used, pixels.
    pub neighbourhood_px: usize,
    /// Search method used.
    pub search: Search,
    /// Quality figures.
    pub quality: SynthesisQuality,
    /// Warnings for the package's diagnostics (empty when all is well).
    pub warnings: Vec<String>,
    /// Stage timings.
    pub timings: SynthesisTimings,
}

/// Crops the master tile `[x, y, w, h]` (pixels, as in capture.toml) out of `photo`, with
/// errors for an empty rectangle, one too small, or one not inside the photo.
pub fn crop_master_tile(photo: &RgbImage, rect: [u32; 4]) -> Result<RgbImage> {
    let [x, y, w, h] = rect.map(|v| v as usize);
    if w == 0 || h == 0 {
        return Err(Error::Usage(format!("mesostructure master_tile {rect:?} is empty (width or height 0)")));
    }
    if w < MIN_TILE_PX || h < MIN_TILE_PX {
        return Err(Error::Usage(format!(
            "mesostructure master_tile {rect:?} is too small: it must be at least {MIN_TILE_PX}x{MIN_TILE_PX} pixels"
        )));
    }
    if x + w > photo.width || y + h > photo.height {
        return Err(Error::Usage(format!(
            "mesostructure master_tile {rect:?} is not inside the {}x{} exemplar photo",
            photo.width, photo.height
        )));
    }
    Ok(photo.crop(x, y, w, h))
}

/// Tone compression of the matching space: `ln(1 + max(v, 0) / s)` per channel.
fn compress(img: &RgbImage, s: f32) -> Vec<[f32; 3]> {
    img.pixels.iter().map(|p| p.map(|v| (v.max(0.0) / s).ln_1p())).collect()
}

/// Mean per-channel variance of `values`.
fn variance3(values: &[[f32; 3]]) -> f32 {
    let n = values.len().max(1) as f64;
    (0..3)
        .map(|k| {
            let m = values.iter().map(|v| f64::from(v[k])).sum::<f64>() / n;
            values.iter().map(|v| (f64::from(v[k]) - m).powi(2)).sum::<f64>() / n
        })
        .sum::<f64>() as f32
        / 3.0
}

/// Relative RMS `sqrt(sum |x - r|^2 / sum |r - mean r|^2)` over all channels.
fn relative_rms(x: &[[f32; 3]], r: &[[f32; 3]]) -> f32 {
    let n = r.len().max(1) as f64;
    let mean: [f64; 3] = std::array::from_fn(|k| r.iter().map(|v| f64::from(v[k])).sum::<f64>() / n);
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (a, b) in x.iter().zip(r) {
        for k in 0..3 {
            num += f64::from(a[k] - b[k]).powi(2);
            den += (f64::from(b[k]) - mean[k]).powi(2);
        }
    }
    if den > 0.0 { (num / den).sqrt() as f32 } else { f32::INFINITY }
}

/// The matching problem: compressed appearance of target and source, scaled source normals.
struct Problem {
    r: i64,
    /// Per window offset (row-major over the window) weight of the cost terms.
    weights: Vec<f32>,
    /// Their square roots (the patch descriptors' scale).
    sqrt_weights: Vec<f32>,
    tw: usize,
    th: usize,
    s: usize,
    t_app: Vec<[f32; 3]>,
    s_app: Vec<[f32; 3]>,
    s_nrm: Vec<[f32; 2]>,
    t_nrm: Vec<[f32; 2]>,
}

impl Problem {
    /// Whether source centre (qx, qy) has its whole window in the source.
    fn valid(&self, qx: i64, qy: i64) -> bool {
        let s = self.s as i64;
        qx >= self.r && qy >= self.r && qx < s - self.r && qy < s - self.r
    }

    /// Exact cost of source centre q at target p (see module doc), abandoning once above
    /// `bound` (then any value above `bound` is returned). Also returns the appearance part.
    fn cost(&self, px: i64, py: i64, qx: i64, qy: i64, bound: f32) -> (f32, f32) {
        let (tw, th, s) = (self.tw as i64, self.th as i64, self.s as i64);
        let (mut app, mut nrm) = (0.0f32, 0.0f32);
        for dy in -self.r..=self.r {
            let ty = py + dy;
            if ty < 0 || ty >= th {
                continue;
            }
            let srow = (qy + dy) * s;
            let trow = ty * tw;
            let wrow = ((dy + self.r) * (2 * self.r + 1) + self.r) as usize;
            for dx in -self.r..=self.r {
                let tx = px + dx;
                if tx < 0 || tx >= tw {
                    continue;
                }
                let (ti, si) = ((trow + tx) as usize, (srow + qx + dx) as usize);
                let wt = self.weights[(wrow as i64 + dx) as usize];
                let (a, b) = (self.t_app[ti], self.s_app[si]);
                app += wt * ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2));
                if dy < 0 || (dy == 0 && dx < 0) {
                    let (m, n) = (self.t_nrm[ti], self.s_nrm[si]);
                    nrm += wt * ((m[0] - n[0]).powi(2) + (m[1] - n[1]).powi(2));
                }
            }
            if app + nrm > bound {
                return (app + nrm, app);
            }
        }
        (app + nrm, app)
    }

    /// Total weight of the window values (pixels x 3 channels) of target p inside the tile.
    fn terms(&self, px: i64, py: i64) -> f32 {
        let side = 2 * self.r + 1;
        let mut sum = 0.0;
        for dy in -self.r..=self.r {
            for dx in -self.r..=self.r {
                let (x, y) = (px + dx, py + dy);
                if x >= 0 && y >= 0 && x < self.tw as i64 && y < self.th as i64 {
                    sum += self.weights[((dy + self.r) * side + dx + self.r) as usize];
                }
            }
        }
        3.0 * sum
    }

    /// Appearance window of length `3 side^2` around (x, y) in `img` (`w x h`), clamped,
    /// each value times the square root of its offset's weight (so that Euclidean distances
    /// between patches are the weighted appearance cost).
    fn patch(&self, img: &[[f32; 3]], w: usize, h: usize, x: i64, y: i64, out: &mut Vec<f32>) {
        out.clear();
        let r = self.r;
        let mut k = 0;
        for dy in -r..=r {
            let yy = (y + dy).clamp(0, h as i64 - 1) as usize;
            for dx in -r..=r {
                let xx = (x + dx).clamp(0, w as i64 - 1) as usize;
                let sw = self.sqrt_weights[k];
                out.extend(img[yy * w + xx].iter().map(|v| v * sw));
                k += 1;
            }
        }
    }
}

/// The PCA axes interleaved for [`project`]: element j of axis k at `j * PCA_DIM + k` (axes
/// beyond those given are 0).
fn interleave_axes(axes: &[Vec<f32>], dim: usize) -> Vec<[f32; PCA_DIM]> {
    (0..dim).map(|j| std::array::from_fn(|k| axes.get(k).and_then(|a| a.get(j)).copied().unwrap_or(0.0))).collect()
}

/// Projects `v` on the PCA axes (`interleaved` by [`interleave_axes`], `mean` the PCA mean): one
/// pass over `v` accumulating all PCA_DIM coordinates at once.
fn project(v: &[f32], mean: &[f32], interleaved: &[[f32; PCA_DIM]]) -> [f32; PCA_DIM] {
    let mut d = [0.0f32; PCA_DIM];
    for ((x, m), a) in v.iter().zip(mean).zip(interleaved) {
        let c = x - m;
        for k in 0..PCA_DIM {
            d[k] += c * a[k];
        }
    }
    d
}

/// k nearest source centres (linear source index) of every target pixel in PCA space.
fn pca_candidates(pb: &Problem, k: usize) -> Result<Vec<Vec<u32>>> {
    let (s, r) = (pb.s, pb.r);
    let valid: Vec<(i64, i64)> =
        (r..s as i64 - r).flat_map(|y| (r..s as i64 - r).map(move |x| (x, y))).collect();
    let side = (2 * r + 1) as usize;
    let dim = 3 * side * side;
    let stride = (valid.len() / PCA_SAMPLES).max(1);
    let mut samples = Vec::with_capacity(dim * (valid.len() / stride + 1));
    let mut buf = Vec::with_capacity(dim);
    for &(x, y) in valid.iter().step_by(stride) {
        pb.patch(&pb.s_app, s, s, x, y, &mut buf);
        samples.extend_from_slice(&buf);
    }
    let (mean, axes) = cv::pca(&samples, dim, PCA_DIM)?;
    let axes = interleave_axes(&axes, dim);
    let descs: Vec<[f32; PCA_DIM]> = valid
        .par_iter()
        .map_init(|| Vec::with_capacity(dim), |buf, &(x, y)| {
            pb.patch(&pb.s_app, s, s, x, y, buf);
            project(buf, &mean, &axes)
        })
        .collect();
    let tree: Tree = ImmutableKdTree::new_from_slice(&descs);
    let k = NonZero::new(k.clamp(1, valid.len())).unwrap_or(NonZero::<usize>::MIN);
    Ok((0..pb.tw * pb.th)
        .into_par_iter()
        .map_init(|| Vec::with_capacity(dim), |buf, p| {
            let (x, y) = ((p % pb.tw) as i64, (p / pb.tw) as i64);
            pb.patch(&pb.t_app, pb.tw, pb.th, x, y, buf);
            let d = project(buf, &mean, &axes);
            tree.nearest_n::<SquaredEuclidean>(&d, k)
                .into_iter()
                .map(|nb| {
                    let (qx, qy) = valid[nb.item as usize];
                    (qy as usize * s + qx as usize) as u32
                })
                .collect()
        })
        .collect())
}

/// Scanline synthesis with PCA candidates, coherence and random search; returns per target
/// pixel the chosen source index.
fn search_patchmatch(pb: &mut Problem, k: usize, seed: u64, candidates_ms: &mut f64) -> Result<Vec<usize>> {
    let t = Instant::now();
    let knn = pca_candidates(pb, k)?;
    *candidates_ms = ms(t);
    let (tw, th, s) = (pb.tw as i64, pb.th as i64, pb.s as i64);
    let mut rng = SplitMix64(seed);
    let mut chosen = vec![0usize; pb.tw * pb.th];
    let mut tried: Vec<usize> = Vec::with_capacity(64);
    for py in 0..th {
        for px in 0..tw {
            let p = (py * tw + px) as usize;
            tried.clear();
            let mut best = (f32::INFINITY, usize::MAX);
            let consider = |q: usize, best: &mut (f32, usize), tried: &mut Vec<usize>| {
                if tried.contains(&q) {
                    return;
                }
                tried.push(q);
                let (c, _) = pb.cost(px, py, q as i64 % s, q as i64 / s, best.0);
                if c < best.0 {
                    *best = (c, q);
                }
            };
            for &q in &knn[p] {
                consider(q as usize, &mut best, &mut tried);
            }
            // Coherence: the synthesised causal neighbours within 2 px, their source shifted back.
            for dy in -2i64..=0 {
                for dx in -2i64..=2 {
                    if dy == 0 && dx >= 0 {
                        break;
                    }
                    let (nx, ny) = (px + dx, py + dy);
                    if nx < 0 || ny < 0 || nx >= tw {
                        continue;
                    }
                    let q = chosen[(ny * tw + nx) as usize] as i64;
                    let (qx, qy) = (q % s - dx, q / s - dy);
                    if pb.valid(qx, qy) {
                        consider((qy * s + qx) as usize, &mut best, &mut tried);
                    }
                }
            }
            // Random search around the best, radius halving from the tile size.
            let mut radius = s / 2;
            while radius >= 1 && best.1 != usize::MAX {
                let (bx, by) = ((best.1 as i64) % s, (best.1 as i64) / s);
                let jitter = |rng: &mut SplitMix64| (rng.uniform() * (2 * radius + 1) as f64) as i64 - radius;
                let qx = (bx + jitter(&mut rng)).clamp(pb.r, s - 1 - pb.r);
                let qy = (by + jitter(&mut rng)).clamp(pb.r, s - 1 - pb.r);
                consider((qy * s + qx) as usize, &mut best, &mut tried);
                radius /= 2;
            }
            if best.1 == usize::MAX {
                return Err(Error::Usage("mesostructure synthesis found no source candidate".into()));
            }
            chosen[p] = best.1;
            pb.t_nrm[p] = pb.s_nrm[best.1];
        }
    }
    Ok(chosen)
}

/// Scanline synthesis trying every source position with OpenCV `matchTemplate`.
fn search_exhaustive(pb: &mut Problem) -> Result<Vec<usize>> {
    let (tw, th, s, r) = (pb.tw as i64, pb.th as i64, pb.s as i64, pb.r);
    let app = cv::TemplateMatcher::new(&pb.s_app, pb.s, pb.s)?;
    let nrm3: Vec<[f32; 3]> = pb.s_nrm.iter().map(|n| [n[0], n[1], 0.0]).collect();
    let nrm = cv::TemplateMatcher::new(&nrm3, pb.s, pb.s)?;
    let mut chosen = vec![0usize; pb.tw * pb.th];
    for py in 0..th {
        for px in 0..tw {
            let (x0, x1) = ((px - r).max(0), (px + r).min(tw - 1));
            let (y0, y1) = ((py - r).max(0), (py + r).min(th - 1));
            let (ww, wh) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
            let mut ta = Vec::with_capacity(ww * wh);
            let mut tn = Vec::with_capacity(ww * wh);
            let mut amask = Vec::with_capacity(ww * wh);
            let mut nmask = Vec::with_capacity(ww * wh);
            let side = 2 * r + 1;
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let i = (y * tw + x) as usize;
                    ta.push(pb.t_app[i]);
                    let causal = y < py || (y == py && x < px);
                    let n = if causal { pb.t_nrm[i] } else { [0.0; 2] };
                    tn.push([n[0], n[1], 0.0]);
                    let sw = pb.weights[((y - py + r) * side + x - px + r) as usize].sqrt();
                    amask.push(sw);
                    nmask.push(if causal { sw } else { 0.0 });
                }
            }
            let ra = app.sqdiff(&ta, ww, wh, Some(&amask))?;
            let rn = if nmask.iter().any(|&m| m != 0.0) { Some(nrm.sqdiff(&tn, ww, wh, Some(&nmask))?) } else { None };
            let rw = (s as usize) - ww + 1;
            let mut best = (f32::INFINITY, usize::MAX);
            for qy in r..s - r {
                let j = (qy - (py - y0)) as usize;
                for qx in r..s - r {
                    let i = (qx - (px - x0)) as usize;
                    let k = j * rw + i;
                    let c = ra[k] + rn.as_ref().map_or(0.0, |v| v[k]);
                    if c < best.0 {
                        best = (c, (qy * s + qx) as usize);
                    }
                }
            }
            if best.1 == usize::MAX {
                return Err(Error::Usage("mesostructure synthesis found no source candidate".into()));
            }
            let p = (py * tw + px) as usize;
            chosen[p] = best.1;
            pb.t_nrm[p] = pb.s_nrm[best.1];
        }
    }
    Ok(chosen)
}

/// Standard deviation (pixels) of the Gaussian weighting of a `side`-pixel matching window:
/// side / 4 (15x15: 3.75 px), at least 1 px. Measured on the benchmark's leather tile it
/// lowers the re-render error from 0.51 to 0.40 (15x15) and 0.16 to 0.13 (3x3) against a
/// uniform window: the centre pixel, whose normal is copied, counts most.
fn window_sigma(side: usize) -> f32 {
    (side as f32 / 4.0).max(1.0)
}

/// Milliseconds since `t`.
fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Largest factor the exemplar is resampled by, either way ([`estimate_scale`]).
pub const MAX_RESAMPLE: f32 = 3.0;
/// Frequencies above this (cycles per pixel) are left out of the scale measurement: there the
/// photo's shot noise, which the rendered exemplar lacks, dominates the texture.
pub const SCALE_CUTOFF: f64 = 0.25;

/// The master tile's feature scale measured against the exemplar's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScaleEstimate {
    /// Factor the exemplar is resampled by (photo pixels per exemplar texel), clamped to
    /// `[1 / MAX_RESAMPLE, MAX_RESAMPLE]`.
    pub factor: f32,
    /// The factor before clamping.
    pub measured: f32,
    /// Band-limited texture scale of the photographed master tile, pixels.
    pub photo_scale_px: f32,
    /// The same of the exemplar rendered flat at 1:1, pixels.
    pub exemplar_scale_px: f32,
}

/// Mean band-limited texture scale ([`band_limited_scale_px`] of compressed luminance, pixels)
/// of nine `w x h` windows of `exemplar` (a 3 x 3 grid over it) rendered flat (`look`):
/// one 128 px window of these maps varies by 10-20 % in scale.
fn rendered_scale_px(exemplar: &MesoExemplar, look: &FlatLook<'_>, w: usize, h: usize) -> Result<f32> {
    let (w, h) = (w.min(exemplar.width), h.min(exemplar.height));
    let mut sum = 0.0f64;
    let mut count = 0;
    for k in 0..9 {
        let (fx, fy) = ((k % 3) as f32 / 2.0, (k / 3) as f32 / 2.0);
        let x0 = ((exemplar.width - w) as f32 * fx) as i64;
        let y0 = ((exemplar.height - h) as f32 * fy) as i64;
        let (n, o) = exemplar.window(x0, y0, w, h)?;
        if let Ok(v) = band_limited_scale_px(w, h, &look.luminance(w, h, &n, &o)?, SCALE_CUTOFF) {
            sum += f64::from(v);
            count += 1;
        }
    }
    if count == 0 {
        return Err(Error::Usage(format!("mesostructure: exemplar '{}' renders without texture", exemplar.name)));
    }
    Ok((sum / count as f64) as f32)
}

/// Estimates how many photo pixels one exemplar texel spans: the fixed point of resampling the
/// exemplar until its flat rendering (same BRDF, probe and tile size) has the photo's
/// band-limited texture scale (at most four rounds; rendering commutes with resampling, so the
/// first ratio is already close). `photo` is the master tile, `look` how the exemplar is rendered.
pub fn estimate_scale(photo: &TileLuminance<'_>, exemplar: &MesoExemplar, look: &FlatLook<'_>) -> Result<ScaleEstimate> {
    let (tw, th) = (photo.width, photo.height);
    let photo_scale_px = band_limited_scale_px(tw, th, photo.values, SCALE_CUTOFF)?;
    let exemplar_scale_px = rendered_scale_px(exemplar, look, tw, th)?;
    let mut k = photo_scale_px / exemplar_scale_px;
    for _ in 0..3 {
        let kc = k.clamp(1.0 / MAX_RESAMPLE, MAX_RESAMPLE);
        let at_k = rendered_scale_px(&exemplar.resampled(kc)?, look, tw, th)?;
        let ratio = photo_scale_px / at_k;
        k = kc * ratio;
        if (ratio - 1.0).abs() < 0.01 || !k.is_finite() {
            break;
        }
    }
    if !k.is_finite() {
        return Err(Error::Usage(format!("mesostructure: the scale of exemplar '{}' could not be measured", exemplar.name)));
    }
    Ok(ScaleEstimate { factor: k.clamp(1.0 / MAX_RESAMPLE, MAX_RESAMPLE), measured: k, photo_scale_px, exemplar_scale_px })
}

/// `exemplar` as the synthesis that measured `quality` copied from it: resampled by
/// `quality.scale.factor`, then rotated by `quality.orientation.rotation_deg`.
pub fn fitted_exemplar(exemplar: &MesoExemplar, quality: &SynthesisQuality) -> Result<MesoExemplar> {
    let resampled = if quality.scale.factor == 1.0 { exemplar.clone() } else { exemplar.resampled(quality.scale.factor)? };
    if quality.orientation.rotated() { resampled.rotated(quality.orientation.rotation_deg) } else { Ok(resampled) }
}

/// Synthesises the master tile's normals and specular occlusion from `exemplar` (paper section
/// 4), then a larger tileable texture from them, with quality figures and warnings.
/// `master_tile` is linear radiance in the probe's units (see [`crop_master_tile`]).
pub fn synthesize(
    master_tile: &RgbImage,
    brdf: &Brdf,
    integrator: &Integrator,
    exemplar: &MesoExemplar,
    settings: &SynthesisSettings,
) -> Result<Mesostructure> {
    let (tw, th) = (master_tile.width, master_tile.height);
    if tw < MIN_TILE_PX || th < MIN_TILE_PX || master_tile.pixels.len() != tw * th {
        return Err(Error::Usage(format!(
            "mesostructure master tile is {tw}x{th}: it must be at least {MIN_TILE_PX}x{MIN_TILE_PX} pixels"
        )));
    }
    if let Some(i) = master_tile.pixels.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(Error::Usage(format!(
            "mesostructure master tile has a NaN or infinite value at tile pixel ({}, {})",
            i % tw,
            i / tw
        )));
    }
    let valid_brdf = brdf.diffuse_albedo.iter().chain([&brdf.specular_albedo, &brdf.roughness]).all(|v| v.is_finite())
        && brdf.roughness > 0.0;
    if !valid_brdf {
        return Err(Error::Usage(format!("mesostructure synthesis needs a finite BRDF with positive roughness, got {brdf:?}")));
    }
    if !(settings.normal_weight.is_finite() && settings.normal_weight >= 0.0) {
        return Err(Error::Usage(format!("normal_weight must be finite and >= 0, got {}", settings.normal_weight)));
    }
    let mut lum: Vec<f32> = master_tile.pixels.iter().map(|&p| luminance(p).max(0.0)).collect();
    lum.sort_by(f32::total_cmp);
    let s = lum[lum.len() / 2];
    let s = if s > 0.0 { s } else { lum.iter().sum::<f32>() / lum.len() as f32 };
    if !(s > 0.0 && s.is_finite()) {
        return Err(Error::Usage("mesostructure master tile is black".into()));
    }

    let t0 = Instant::now();
    // A rotation turns the normals' (x, y): the table covers their largest radius when it may.
    let table = if settings.orient {
        let radius = exemplar.normals.iter().fold(0.0f32, |e, n| e.max(n.truncate().length()));
        ShadingTable::new(integrator, brdf.roughness, radius + 0.02)
    } else {
        ShadingTable::for_normals(integrator, brdf.roughness, &exemplar.normals)
    };
    let highlight = locate_highlight(integrator, brdf)?;
    let highlight_tilt_deg = highlight.z.clamp(-1.0, 1.0).acos().to_degrees();
    let t_app = compress(master_tile, s);
    let t_lum: Vec<f32> = t_app.iter().map(|&v| luminance(v)).collect();
    let photo_lum = TileLuminance { values: &t_lum, width: tw, height: th };
    let look = FlatLook { table: &table, brdf, s };
    let scale = if settings.resample {
        estimate_scale(&photo_lum, exemplar, &look)?
    } else {
        ScaleEstimate { factor: 1.0, measured: f32::NAN, photo_scale_px: f32::NAN, exemplar_scale_px: f32::NAN }
    };
    let resampled = if scale.factor == 1.0 { exemplar.clone() } else { exemplar.resampled(scale.factor)? };
    let t_orient = Instant::now();
    let orientation = if settings.orient {
        estimate_orientation(&photo_lum, &resampled, &look)?
    } else {
        OrientationEstimate::not_estimated()
    };
    let resampled = if orientation.rotated() { resampled.rotated(orientation.rotation_deg)? } else { resampled };
    let orientation_ms = ms(t_orient);
    let exemplar_scale = feature_scale_px(exemplar.width, exemplar.height, &exemplar.normals)? * scale.factor;
    let side = settings.neighbourhood.side(exemplar_scale);
    let r = (side / 2) as i64;
    let source: SourceTile = render_flat_source(&table, brdf, &resampled, settings.source_size)?;
    let ss = source.size();
    if ss < side + 8 {
        return Err(Error::Usage(format!("source tile of {ss} px is too small for a {side}x{side} window")));
    }
    let source_ms = ms(t0);

    let t1 = Instant::now();
    let s_app = compress(&source.appearance, s);
    let var_app = variance3(&s_app);
    if var_app.is_nan() || var_app <= 1e-12 {
        return Err(Error::Usage(format!(
            "mesostructure synthesis: exemplar '{}' rendered with this BRDF under this probe shows no texture to match",
            exemplar.name
        )));
    }
    // Mean of var(n.x) and var(n.y): variance3 of (x, y, x) weighs x twice, so correct it.
    let nx_only: Vec<[f32; 3]> = source.normals.iter().map(|n| [n.x, n.x, n.x]).collect();
    let ny_only: Vec<[f32; 3]> = source.normals.iter().map(|n| [n.y, n.y, n.y]).collect();
    let var_n = 0.5 * (variance3(&nx_only) + variance3(&ny_only));
    let wn = if var_n > 1e-12 && var_app > 0.0 { settings.normal_weight * (var_app / var_n).sqrt() } else { 0.0 };
    let sigma = window_sigma(side);
    let weights: Vec<f32> = (0..side * side)
        .map(|k| {
            let (dx, dy) = ((k % side) as f32 - r as f32, (k / side) as f32 - r as f32);
            (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp()
        })
        .collect();
    let mut pb = Problem {
        r,
        sqrt_weights: weights.iter().map(|w| w.sqrt()).collect(),
        weights,
        tw,
        th,
        s: ss,
        s_nrm: source.normals.iter().map(|n| [n.x * wn, n.y * wn]).collect(),
        t_nrm: vec![[0.0; 2]; tw * th],
        t_app,
        s_app,
    };
    let mut candidates_ms = 0.0;
    let chosen = match settings.search {
        Search::PatchMatch => {
            let k = match settings.candidates {
                0 if side <= 3 => 48,
                0 => 16,
                k => k,
            };
            search_patchmatch(&mut pb, k, settings.seed, &mut candidates_ms)?
        }
        Search::Exhaustive => search_exhaustive(&mut pb)?,
    };
    let chosen_xy: Vec<(i64, i64)> = chosen.iter().map(|&q| ((q % ss) as i64, (q / ss) as i64)).collect();
    let (tile_normals, tile_occlusion) = if settings.blend {
        vote(&chosen_xy, tw, th, false, SourceMaps { width: ss, height: ss, normals: &source.normals, occlusion: &source.occlusion })
    } else {
        (chosen.iter().map(|&q| source.normals[q]).collect(), chosen.iter().map(|&q| source.occlusion[q]).collect())
    };
    let (ox, oy) = source.origin;
    let tile_source: Vec<(u32, u32)> = chosen_xy.iter().map(|&(x, y)| ((x as usize + ox) as u32, (y as usize + oy) as u32)).collect();
    let matching_ms = ms(t1);

    let t2 = Instant::now();
    let var_t = variance3(&pb.t_app);
    let mut app_sum = 0.0f64;
    for (p, &q) in chosen.iter().enumerate() {
        let (px, py) = ((p % tw) as i64, (p / tw) as i64);
        let (_, a) = pb.cost(px, py, (q % ss) as i64, (q / ss) as i64, f32::INFINITY);
        app_sum += f64::from(a) / f64::from(pb.terms(px, py));
    }
    let match_error = if var_t > 0.0 { (app_sum / chosen.len() as f64 / (2.0 * f64::from(var_t))) as f32 } else { 0.0 };
    let rerender = table.render(brdf, tw, th, &tile_normals, &tile_occlusion)?;
    let rerender_error = relative_rms(&compress(&rerender, s), &pb.t_app);
    // A flat surface is one colour: shade it once.
    let flat_colour = render_flat(integrator, brdf, 1, 1, &[Vec3::Z], &[1.0])?.pixels[0];
    let flat = RgbImage::from_pixels(tw, th, vec![flat_colour; tw * th]);
    let flat_baseline_error = relative_rms(&compress(&flat, s), &pb.t_app);
    let photo_scale_px = image_scale_px(tw, th, &t_lum).unwrap_or(f32::NAN);
    let src_lum: Vec<f32> = pb.s_app.iter().map(|&v| luminance(v)).collect();
    let source_scale_px = image_scale_px(ss, ss, &src_lum).unwrap_or(f32::NAN);
    let quality_ms = ms(t2);

    let mut warnings = Vec::new();
    let name = &exemplar.name;
    let limit = 1.0 / SCALE_RATIO_LIMIT..=SCALE_RATIO_LIMIT;
    if settings.resample && scale.measured != scale.factor {
        warnings.push(format!(
            "the master tile's features measure {:.2}x those of exemplar '{name}' (band-limited feature scale {:.1} px vs \
             {:.1} px rendered 1:1), beyond the {MAX_RESAMPLE}x it is resampled by: resampled by {:.2}; pick an exemplar of similar scale",
            scale.measured, scale.photo_scale_px, scale.exemplar_scale_px, scale.factor
        ));
    } else if settings.resample && !limit.contains(&scale.factor) {
        warnings.push(format!(
            "the master tile's features measure {:.2}x those of exemplar '{name}' (band-limited feature scale {:.1} px vs \
             {:.1} px rendered 1:1): the exemplar was resampled by {:.2} before matching",
            scale.factor, scale.photo_scale_px, scale.exemplar_scale_px, scale.factor
        ));
    }
    if rerender_error > RERENDER_ERROR_LIMIT || rerender_error >= flat_baseline_error {
        warnings.push(format!(
            "the synthesised normals re-render the master tile poorly (relative error {rerender_error:.2}, \
             {flat_baseline_error:.2} for a flat surface, match error {match_error:.2}): exemplar '{name}' may not fit"
        ));
    }
    if orientation.rotated() && orientation.rotation_deg.abs() >= ROTATION_WARN_DEG {
        warnings.push(format!(
            "the master tile's features are turned {:.0} deg (counter-clockwise) from those of exemplar '{name}' \
             (anisotropy {:.2} of the exemplar, {:.2} of the photo): the exemplar was rotated by {:.1} deg before matching",
            orientation.rotation_deg, orientation.exemplar_anisotropy, orientation.photo_anisotropy, orientation.rotation_deg
        ));
    }
    if highlight_tilt_deg > HIGHLIGHT_TILT_LIMIT_DEG {
        warnings.push(format!(
            "the dominant highlight is {highlight_tilt_deg:.0} deg from the view direction, so a flat front-facing master \
             tile shows it only on its steepest facets"
        ));
    }

    let t3 = Instant::now();
    let large_size = if settings.large_size > 0 { settings.large_size } else { 2 * tw.max(th) };
    let large = synthesize_tileable(
        tw,
        th,
        &tile_normals,
        &tile_occlusion,
        &TilingSettings { size: large_size, seed: settings.seed ^ 0x5EED, blend: settings.blend, ..TilingSettings::default() },
    )?;
    let large_ms = ms(t3);
    let texture_tv_distance = slope_tv_distance(&large.normals, &tile_normals) as f32;
    let edges = EdgeStatistics {
        tile: edge_statistic(tw, th, &tile_normals),
        texture: edge_statistic(large.size, large.size, &large.normals),
        exemplar: edge_statistic(ss, ss, &source.normals),
    };

    Ok(Mesostructure {
        exemplar: exemplar.name.clone(),
        tile_width: tw,
        tile_height: th,
        tile_normals,
        tile_occlusion,
        tile_source,
        large,
        neighbourhood_px: side,
        search: settings.search,
        quality: SynthesisQuality {
            match_error,
            rerender_error,
            flat_baseline_error,
            photo_scale_px,
            source_scale_px,
            scale_ratio: photo_scale_px / source_scale_px,
            scale,
            orientation,
            exemplar_scale_px: exemplar_scale,
            highlight_tilt_deg,
            texture_tv_distance,
            edges,
        },
        warnings,
        timings: SynthesisTimings { source_ms, matching_ms, candidates_ms, orientation_ms, large_ms, quality_ms },
    })
}
