//! The literal recipe of Lin, Peers and Ghosh (EGSR 2019), section 3.3 (`--method paper`):
//! for every candidate roughness, alternate maximum-intensity matching (Eq. 2) for the specular
//! albedo with colour-profile matching (Eq. 3-7) for the diffuse albedo, then pick the roughness
//! whose profile matches best (Eq. 8). [`estimate_paper`] is a pure function over prepared
//! data: the prefiltered in-mask photo pixels, the diffuse convolution `cd` of the analysis
//! sphere, its specular bases and the highlight patches of [`peak_samples`] (the one part that
//! renders, with the integrator). No I/O, no OpenCV, no randomness; the per-roughness loop runs
//! in parallel (rayon) and gives the same result whatever the thread count.
//!
//! It is kept for comparison with swatch's default estimator; `shared/notes/estimator-findings.md`
//! measures why this recipe is fragile (density-dependent maximum statistic, `e_volume`
//! dominating, Nelder-Mead stalling on a piecewise-constant loss). Nothing here corrects that.
//!
//! Every point the paper leaves open is a named field of [`PaperParams`] (recorded in
//! material.json), and the method reads nothing else: `--speed` does not apply to it. The
//! literal readings taken by default are:
//! - **Analysis sphere and roughness grid** (section 3.3 names neither a size nor a count):
//!   the pixel centres of a `sphere_diameter = 44` px disc; `roughness_values = 9` log-spaced
//!   over the paper's [0.005, 0.3].
//! - **Intensity** (Eq. 2): `(R + G + B) / 3` ([`Intensity::MeanRgb`]); Rec. 709 luminance on request.
//! - **Photo statistic** (Eq. 2, "we average out several (10-20) highest intensity pixels"):
//!   mean intensity of the `top_k = 15` brightest photo pixels. **Sphere statistic**: the
//!   maximum intensity over the sphere, as `max(r)` reads ([`SphereStat::Max`]), on samples
//!   that resolve the lobe: the disc plus, for this maximum only, dense patches of normals
//!   (m / 8 apart over +-m, `peak_half_width`, `peak_points`) around the `peak_lights = 4`
//!   bright-texel half vectors where the specular radiance is highest. The disc's pixel centres
//!   alone are 0.05 rad apart and miss a sharp highlight's peak (62-99.8 % low for m <= 0.03
//!   under a small sun, `tests/paper.rs`); the histograms stay on the disc. The same top-k mean
//!   (on the disc) on request. Both are convex, piecewise-linear functions of `rho_s`
//!   (intensity is linear; non-decreasing when `cs_a >= 0`), so `stat(rho_s) = P` is solved by bisection on `[0, 1]` to
//!   1e-9 and then exactly on the active linear piece; `rho_s` is clamped to 0 (sphere already
//!   too bright at `rho_s = 0`) or 1 (too dim at `rho_s = 1`) when there is no solution.
//! - **Histogram** (Eq. 3-4): cubic bins of side `b` in linear RGB, bin index `floor(c / b)` per
//!   channel (negative values get negative indices). `b` is chosen on the PHOTO by bisection on
//!   `log b` so that the number of occupied bins is as close as possible to `target_bins = 500`
//!   (ties go to the larger `b`); the same `b` bins every rendered sphere. The occupancy count
//!   is not strictly monotone in `b` (the grid shifts), so "as close as possible" means the
//!   best count met during the bisection.
//! - **Weights** (Eq. 5-6): `S(x, a) = 1 / (1 + exp(-(x - a)))` on RAW bin counts, `a_I = 6`
//!   for photo-only bins and `a_r = 3` for sphere-only bins; bins occupied in both or neither
//!   cost nothing. `e_profile = e_mismatch + lambda * e_volume`, `lambda = 0.3` (Eq. 7), with
//!   `e_volume` the absolute difference of occupied-bin counts (Eq. 3).
//! - **Alternation** (section 3.3, "iterating between"): start from `rho_d_init`; each round
//!   solves Eq. 2 for `rho_s` given `rho_d`, then minimises `e_profile` over `rho_d` given `rho_s`.
//!   Stops when `rho_d` moves less than `alternation_tol` (max abs over channels) or after
//!   `max_alternations` rounds. A last Eq. 2 solve makes the reported `rho_s` match the reported
//!   `rho_d`, and the recorded `e_profile` is the loss of exactly that pair.
//! - **Optimiser** for `rho_d`: Nelder-Mead as MATLAB's `fminsearch` runs it (the paper's
//!   authors' likely tool): coefficients reflection 1, expansion 2, contraction 0.5, shrink 0.5;
//!   initial simplex = `rho_d` with each coordinate in turn scaled by `1 + simplex_rel` (5%;
//!   zero coordinates set to `simplex_zero = 0.00025`); stable vertex sort; stop when both the
//!   simplex's spread of values `<= nm_tol_f` and its extent `<= nm_tol_x` (1e-4 each,
//!   fminsearch's TolFun/TolX), or with fminsearch's budget, MaxIter = MaxFunEvals = 200 per
//!   unknown (`nm_max_iter_per_variable`, `nm_max_evals_per_variable`: 600 for `rho_d`).
//!   From (-1.2, 1) on Rosenbrock it takes 85 iterations and 159 evaluations to
//!   f = 8.1777e-10, as MATLAB's documentation of fminsearch prints. `rho_d` is clamped to
//!   `[0, 1]` inside the objective (the optimiser itself is unconstrained) and the result is
//!   clamped likewise.
//!   Hand-written (a hundred lines, tested on a quadratic and Rosenbrock) rather than `argmin`
//!   0.11: argmin's Nelder-Mead stops on the standard deviation of the vertex values alone,
//!   which on this piecewise-constant loss ends the search at the first flat simplex, whereas
//!   fminsearch also requires the simplex to have shrunk below TolX; argmin would also add
//!   `argmin-math`, `rand_xoshiro`, `web-time` and `paste` to the build for one small routine.
//! - **Roughness selection** (Eq. 8, written "argmax", meaning the best match): the roughness
//!   with the LOWEST `e_profile`; ties go to the first (lowest index) basis.
//!
//! Measured on clean synthetic data (tests `sweep_init_offsets`, `curve_basin`): roughness and
//! `rho_s` come out right (`rho_s` 0.002-0.008 low: the photo's top-15 mean sits below the
//! sphere's maximum), but `rho_d` only from an init within about 0.01 of the truth on a
//! sphere-like sample set (0.002 on a 1-D colour curve): the loss is piecewise constant and
//! Nelder-Mead drifts or stalls from farther away.
//!
//! Errors instead of panics: an empty photo, an empty sphere, no roughness values, mismatched
//! basis lengths, non-finite inputs or out-of-range parameters give a [`PaperError`].

use crate::render::envmap::BrightTexel;
use crate::render::sphere::{patch_normals, SpecularBasis};
use crate::render::{diffuse_basis, specular_basis, Integrator};
use glam::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Scalar intensity of a linear RGB colour, used by maximum-intensity matching (Eq. 2).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Intensity {
    /// `(R + G + B) / 3`, the literal reading of "intensity".
    #[default]
    MeanRgb,
    /// Rec. 709 relative luminance `0.2126 R + 0.7152 G + 0.0722 B`.
    Luminance,
}

impl Intensity {
    /// Channel weights of this intensity (it is linear in RGB).
    pub fn weights(self) -> [f64; 3] {
        match self {
            Intensity::MeanRgb => [1.0 / 3.0; 3],
            Intensity::Luminance => [0.2126, 0.7152, 0.0722],
        }
    }

    /// Intensity of colour `c` (Eq. 2).
    #[inline]
    pub fn of(self, c: [f32; 3]) -> f64 {
        let w = self.weights();
        w[0] * c[0] as f64 + w[1] * c[1] as f64 + w[2] * c[2] as f64
    }
}

/// Which statistic of the rendered sphere is matched to the photo's top-k mean (Eq. 2).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum SphereStat {
    /// The sphere's maximum intensity, `max(r)` as Eq. 2 reads.
    #[default]
    Max,
    /// Mean intensity of the sphere's `top_k` brightest samples, like the photo side.
    TopKMean,
}

/// Every choice section 3.3 leaves open, named so it can be recorded in material.json. The
/// paper method reads its sphere and roughness grid from here alone: `--speed` does not apply.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(default)]
pub struct PaperParams {
    /// Analysis-sphere (disc) diameter in pixels: its pixel-centre normals make the rendered
    /// histograms of Eq. 3-4 and the automatic diffuse initialisation (the paper gives no size).
    pub sphere_diameter: usize,
    /// Number of candidate roughness values, log-spaced over the paper's [0.005, 0.3]
    /// (section 3.3 names the range, not the count or the spacing).
    pub roughness_values: usize,
    /// Intensity used by maximum-intensity matching (Eq. 2).
    pub intensity: Intensity,
    /// Photo statistic = mean intensity of the `top_k` brightest photo pixels (Eq. 2, "10-20").
    pub top_k: usize,
    /// Sphere statistic matched to the photo statistic (Eq. 2).
    pub sphere_statistic: SphereStat,
    /// Highlight patches for the sphere's maximum (Eq. 2's `max(r)`, [`SphereStat::Max`]
    /// only): this many of the bright probe texels' half vectors (view +z), those where the
    /// specular radiance is highest, each get a dense patch of normals ([`peak_samples`]).
    pub peak_lights: usize,
    /// Half-width of each highlight patch, in units of the roughness m (radians of normal).
    pub peak_half_width: f32,
    /// Normals per side of each highlight patch: spacing `2 peak_half_width m / (peak_points - 1)`
    /// (m / 8 by default), far below the lobe's width; 1 = the half vector alone.
    pub peak_points: usize,
    /// Number of occupied photo bins the bin size is bisected for (section 3.3, "500").
    pub target_bins: usize,
    /// Sigmoid offset `a_I` for photo-only bins (Eq. 5-6, "c = 6").
    pub a_photo: f32,
    /// Sigmoid offset `a_r` for sphere-only bins (Eq. 5-6, "half of c").
    pub a_sphere: f32,
    /// Weight of `e_volume` in `e_profile` (Eq. 7, "0.3").
    pub lambda: f32,
    /// Relative size of the initial Nelder-Mead simplex (fminsearch: 0.05).
    pub simplex_rel: f64,
    /// Initial simplex step of a zero coordinate (fminsearch: 0.00025).
    pub simplex_zero: f64,
    /// Nelder-Mead MaxIter per unknown (fminsearch: 200 x number of variables).
    pub nm_max_iter_per_variable: usize,
    /// Nelder-Mead MaxFunEvals per unknown (fminsearch: 200 x number of variables).
    pub nm_max_evals_per_variable: usize,
    /// Nelder-Mead TolX: largest vertex distance (max norm) to stop at (fminsearch: 1e-4).
    pub nm_tol_x: f64,
    /// Nelder-Mead TolFun: largest spread of vertex values to stop at (fminsearch: 1e-4).
    pub nm_tol_f: f64,
    /// Alternation stop rule (section 3.3, "iterating between"): stop when `rho_d` moves less
    /// than this (max abs over channels) in one round.
    pub alternation_tol: f32,
    /// Most alternation rounds (Eq. 2 solve + Eq. 7 minimisation) per roughness.
    pub max_alternations: usize,
}

impl Default for PaperParams {
    fn default() -> Self {
        Self {
            sphere_diameter: 44,
            roughness_values: 9,
            intensity: Intensity::MeanRgb,
            top_k: 15,
            sphere_statistic: SphereStat::Max,
            peak_lights: 4,
            peak_half_width: 1.0,
            peak_points: 17,
            target_bins: 500,
            a_photo: 6.0,
            a_sphere: 3.0,
            lambda: 0.3,
            simplex_rel: 0.05,
            simplex_zero: 0.00025,
            nm_max_iter_per_variable: 200,
            nm_max_evals_per_variable: 200,
            nm_tol_x: 1e-4,
            nm_tol_f: 1e-4,
            alternation_tol: 1e-4,
            max_alternations: 10,
        }
    }
}

impl PaperParams {
    /// The candidate roughness values (`roughness_values` log-spaced over [0.005, 0.3]).
    pub fn roughness_grid(&self) -> Vec<f32> {
        super::roughness_grid(self.roughness_values)
    }

    /// Nelder-Mead settings for `n` unknowns: fminsearch's, from these fields.
    pub fn nelder_mead_options(&self, n: usize) -> NelderMeadOptions {
        NelderMeadOptions {
            initial_rel: self.simplex_rel,
            zero_delta: self.simplex_zero,
            tol_x: self.nm_tol_x,
            tol_f: self.nm_tol_f,
            max_evals: self.nm_max_evals_per_variable * n,
            max_iters: self.nm_max_iter_per_variable * n,
        }
    }
}

/// Albedos fitted for one roughness and their colour-profile loss (Eq. 2 and Eq. 7).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct PaperFit {
    /// Roughness of the basis this fit used.
    pub roughness: f32,
    /// Diffuse albedo minimising `e_profile` (Eq. 7), in `[0, 1]`.
    pub diffuse_albedo: [f32; 3],
    /// Specular albedo from maximum-intensity matching (Eq. 2), in `[0, 1]`.
    pub specular_albedo: f32,
    /// `e_profile` of the reported albedos (Eq. 7).
    pub profile_loss: f32,
    /// Its `e_mismatch` term (Eq. 4).
    pub mismatch_loss: f32,
    /// Its `e_volume` term (Eq. 3), in bins.
    pub volume_loss: usize,
    /// Alternation rounds run.
    pub alternations: usize,
    /// `e_profile` evaluations spent.
    pub evaluations: usize,
}

/// Result of the paper's estimator: one fit per roughness and the selected one (Eq. 8).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct PaperResult {
    /// One fit per basis, in the order of the bases given.
    pub per_roughness: Vec<PaperFit>,
    /// Index into `per_roughness` of the lowest `e_profile` (Eq. 8).
    pub best: usize,
    /// Histogram bin side, linear RGB (section 3.3).
    pub bin_size: f32,
    /// Occupied photo bins at that size (aimed at `target_bins`).
    pub photo_bins: usize,
    /// Photo statistic: mean intensity of the `top_k` brightest photo pixels (Eq. 2).
    pub photo_statistic: f32,
}

impl PaperResult {
    /// The selected fit (Eq. 8).
    pub fn best_fit(&self) -> &PaperFit {
        &self.per_roughness[self.best]
    }
}

/// Why [`estimate_paper`] could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PaperError {
    /// No photo pixels.
    #[error("the photo has no pixels inside the mask")]
    EmptyPhoto,
    /// No sphere samples.
    #[error("the analysis sphere has no samples")]
    EmptySphere,
    /// No roughness values.
    #[error("no roughness values to fit")]
    NoRoughness,
    /// A basis whose length differs from `cd`'s.
    #[error("specular basis for roughness {roughness} has {cs_a}/{cs_b} samples, the diffuse basis {cd}")]
    LengthMismatch {
        /// Roughness of the offending basis.
        roughness: f32,
        /// Length of `cd`.
        cd: usize,
        /// Length of its `cs_a`.
        cs_a: usize,
        /// Length of its `cs_b`.
        cs_b: usize,
    },
    /// Highlight patches that are neither absent nor one per basis, or of unequal lengths.
    #[error("{peaks} highlight patches for {bases} specular bases (want none or one per basis, each of equal lengths)")]
    PeakMismatch {
        /// Number of bases.
        bases: usize,
        /// Number of highlight patches.
        peaks: usize,
    },
    /// A NaN or infinite input value.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// A parameter out of range.
    #[error("invalid paper-method parameter: {0}")]
    InvalidParams(&'static str),
}

// ---------------------------------------------------------------------------------------------
// Histograms (section 3.3, Eq. 3-4)

/// Key of the cubic bin of side `b` holding `c`: `floor(c / b)` per channel, packed so that
/// equal bins give equal keys (indices saturate at the i32 range).
#[inline]
fn bin_key(c: [f32; 3], b: f32) -> u128 {
    #[inline]
    fn idx(v: f32, b: f32) -> u128 {
        // Float-to-int casts saturate (NaN -> 0); flipping the sign bit keeps the order.
        (((v / b).floor() as i32 as u32) ^ 0x8000_0000) as u128
    }
    (idx(c[0], b) << 64) | (idx(c[1], b) << 32) | idx(c[2], b)
}

/// Number of distinct values in a sorted slice.
fn count_runs(sorted: &[u128]) -> usize {
    if sorted.is_empty() {
        return 0;
    }
    1 + sorted.windows(2).filter(|w| w[0] != w[1]).count()
}

/// Number of occupied bins of side `b` over `points` (Eq. 3's `sum B(h)`).
pub fn occupied_bins(points: &[[f32; 3]], b: f32) -> usize {
    let mut keys: Vec<u128> = points.iter().map(|&c| bin_key(c, b)).collect();
    keys.sort_unstable();
    count_runs(&keys)
}

/// Sparse RGB histogram with cubic bins of side `bin_size`: occupied bins only, raw counts.
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram {
    /// Bin side, linear RGB.
    pub bin_size: f32,
    keys: Vec<u128>,
    counts: Vec<u32>,
}

impl Histogram {
    /// Histogram of `points` with bins of side `bin_size`.
    pub fn new(points: &[[f32; 3]], bin_size: f32) -> Self {
        let mut keys: Vec<u128> = points.iter().map(|&c| bin_key(c, bin_size)).collect();
        keys.sort_unstable();
        let (keys, counts) = run_lengths(&keys);
        Self { bin_size, keys, counts }
    }

    /// Number of occupied bins.
    pub fn occupied(&self) -> usize {
        self.keys.len()
    }

    /// Raw counts of the occupied bins, in key order.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }
}

fn run_lengths(sorted: &[u128]) -> (Vec<u128>, Vec<u32>) {
    let mut keys = Vec::new();
    let mut counts: Vec<u32> = Vec::new();
    for &k in sorted {
        if keys.last() == Some(&k) {
            *counts.last_mut().expect("counts follows keys") += 1;
        } else {
            keys.push(k);
            counts.push(1);
        }
    }
    (keys, counts)
}

/// Bin side for which `points` occupy as close to `target` bins as the bisection on `log b`
/// finds (section 3.3, "the number of occupied bins is 500"); returns `(b, occupied)`.
/// Ties go to the larger `b`. Returns `(1, count)` when every point is zero or `points` is empty.
pub fn choose_bin_size(points: &[[f32; 3]], target: usize) -> (f32, usize) {
    let extent = points
        .iter()
        .flat_map(|c| c.iter())
        .map(|v| v.abs())
        .filter(|v| v.is_finite())
        .fold(0.0f32, f32::max);
    if extent <= 0.0 || target <= 1 {
        let b = if extent > 0.0 { 2.0 * extent } else { 1.0 };
        return (b, occupied_bins(points, b));
    }
    // Most bins any size can give: the number of distinct colours.
    let distinct = {
        let mut bits: Vec<u128> = points
            .iter()
            .map(|c| {
                ((c[0].to_bits() as u128) << 64) | ((c[1].to_bits() as u128) << 32) | c[2].to_bits() as u128
            })
            .collect();
        bits.sort_unstable();
        count_runs(&bits)
    };
    let goal = target.min(distinct);

    let mut scratch: Vec<u128> = Vec::with_capacity(points.len());
    let mut count = |b: f32| -> usize {
        scratch.clear();
        scratch.extend(points.iter().map(|&c| bin_key(c, b)));
        scratch.sort_unstable();
        count_runs(&scratch)
    };
    let mut best = (f32::NAN, usize::MAX, usize::MAX); // (b, count, |count - target|)
    let consider = |b: f32, n: usize, best: &mut (f32, usize, usize)| {
        let d = n.abs_diff(target);
        if d < best.2 || (d == best.2 && b > best.0) {
            *best = (b, n, d);
        }
    };

    // Upper end: one bin (plus sign splits) for a side twice the extent.
    let mut hi = 2.0 * extent as f64;
    let n_hi = count(hi as f32);
    consider(hi as f32, n_hi, &mut best);
    if n_hi >= goal {
        return (best.0, best.1);
    }
    // Lower end: halve until at least `goal` bins are occupied.
    let mut lo = hi;
    let mut found = false;
    for _ in 0..256 {
        lo *= 0.5;
        if lo < f32::MIN_POSITIVE as f64 {
            break;
        }
        let n = count(lo as f32);
        consider(lo as f32, n, &mut best);
        if n >= goal {
            found = true;
            break;
        }
        hi = lo;
    }
    if !found || best.2 == 0 {
        return (best.0, best.1);
    }
    // Bisection on log b: count(lo) >= goal > count(hi).
    for _ in 0..64 {
        let mid = (lo * hi).sqrt();
        let (mf, lf, hf) = (mid as f32, lo as f32, hi as f32);
        if mf <= lf || mf >= hf {
            break; // f32 resolution reached
        }
        let n = count(mf);
        consider(mf, n, &mut best);
        if best.2 == 0 {
            break;
        }
        if n >= goal {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (best.0, best.1)
}

/// Sigmoid `S(x, a) = 1 / (1 + exp(-(x - a)))` (Eq. 6).
#[inline]
pub fn sigmoid(x: f64, a: f64) -> f64 {
    1.0 / (1.0 + (-(x - a)).exp())
}

/// The two terms of the colour-profile loss (Eq. 3, 4) and their combination (Eq. 7).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProfileLoss {
    /// `e_mismatch` (Eq. 4).
    pub mismatch: f64,
    /// `e_volume` (Eq. 3), in bins.
    pub volume: usize,
    /// `e_profile = e_mismatch + lambda * e_volume` (Eq. 7).
    pub total: f64,
}

/// `S(count, a)` for counts `0..TABLE`, looked up instead of recomputed in the hot loop.
const TABLE: usize = 256;

#[derive(Clone, Debug)]
struct Weights {
    photo: Vec<f64>,
    sphere: Vec<f64>,
    a_photo: f64,
    a_sphere: f64,
}

impl Weights {
    fn new(a_photo: f64, a_sphere: f64) -> Self {
        Self {
            photo: (0..TABLE).map(|n| sigmoid(n as f64, a_photo)).collect(),
            sphere: (0..TABLE).map(|n| sigmoid(n as f64, a_sphere)).collect(),
            a_photo,
            a_sphere,
        }
    }
    #[inline]
    fn photo(&self, n: u32) -> f64 {
        self.photo.get(n as usize).copied().unwrap_or_else(|| sigmoid(n as f64, self.a_photo))
    }
    #[inline]
    fn sphere(&self, n: u32) -> f64 {
        self.sphere.get(n as usize).copied().unwrap_or_else(|| sigmoid(n as f64, self.a_sphere))
    }
}

/// Eq. 3-7 between the photo histogram and the SORTED bin keys of the sphere samples.
fn profile_from_sorted(photo: &Histogram, sphere_keys: &[u128], w: &Weights, lambda: f64) -> ProfileLoss {
    let (pk, pc) = (&photo.keys, &photo.counts);
    let mut i = 0;
    let mut mismatch = 0.0;
    let mut n_sphere = 0usize;
    let mut j = 0;
    while j < sphere_keys.len() {
        let k = sphere_keys[j];
        let start = j;
        while j < sphere_keys.len() && sphere_keys[j] == k {
            j += 1;
        }
        let count = (j - start) as u32;
        n_sphere += 1;
        while i < pk.len() && pk[i] < k {
            mismatch += w.photo(pc[i]); // photo-only bin
            i += 1;
        }
        if i < pk.len() && pk[i] == k {
            i += 1; // occupied in both: no cost
        } else {
            mismatch += w.sphere(count); // sphere-only bin
        }
    }
    while i < pk.len() {
        mismatch += w.photo(pc[i]);
        i += 1;
    }
    let volume = photo.occupied().abs_diff(n_sphere);
    ProfileLoss { mismatch, volume, total: mismatch + lambda * volume as f64 }
}

/// `e_profile` and its terms (Eq. 3-7) of sphere radiances `sphere` against the photo histogram
/// `photo` (binned with `photo.bin_size`), with sigmoid offsets `a_photo`, `a_sphere`.
pub fn profile_loss(
    photo: &Histogram,
    sphere: &[[f32; 3]],
    a_photo: f32,
    a_sphere: f32,
    lambda: f32,
) -> ProfileLoss {
    let mut keys: Vec<u128> = sphere.iter().map(|&c| bin_key(c, photo.bin_size)).collect();
    keys.sort_unstable();
    profile_from_sorted(photo, &keys, &Weights::new(a_photo as f64, a_sphere as f64), lambda as f64)
}

// ---------------------------------------------------------------------------------------------
// Maximum-intensity matching (Eq. 2)

/// Mean of the `k` largest values (all of them when fewer); reorders `v`. 0 when empty.
fn top_k_mean(v: &mut [f64], k: usize) -> f64 {
    let k = k.min(v.len());
    if k == 0 {
        return 0.0;
    }
    if k < v.len() {
        v.select_nth_unstable_by(k - 1, |a, b| b.total_cmp(a));
    }
    v[..k].iter().sum::<f64>() / k as f64
}

/// Photo statistic of Eq. 2: mean intensity of the `top_k` brightest pixels.
pub fn photo_statistic(photo: &[[f32; 3]], intensity: Intensity, top_k: usize) -> f64 {
    let mut v: Vec<f64> = photo.iter().map(|&c| intensity.of(c)).collect();
    top_k_mean(&mut v, top_k)
}

/// Extra normals of the analysis sphere that enter its maximum only (Eq. 2's `max(r)` with
/// [`SphereStat::Max`]), never the histograms: dense patches around the bright texels' half
/// vectors, where the disc's pixel centres would miss the peak of a sharp lobe. Radiance of
/// sample i is `rho_d * cd[i] + rho_s * cs_a[i] + cs_b[i]`, as on the disc.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PeakSamples {
    /// Diffuse convolution per sample.
    pub cd: Vec<[f32; 3]>,
    /// Specular part proportional to rho_s per sample.
    pub cs_a: Vec<[f32; 3]>,
    /// Specular part independent of rho_s per sample.
    pub cs_b: Vec<[f32; 3]>,
}

/// Candidate centres of the highlight patches for roughness `m`: the half vectors (view +z) of
/// the texels of `bright` (brightest first) that face the camera, one skipped when it lies
/// within half a patch (`peak_half_width * m / 2`) of a kept one.
pub fn peak_candidates(bright: &[BrightTexel], m: f32, p: &PaperParams) -> Vec<Vec3> {
    let min_gap = 0.5 * p.peak_half_width * m.max(crate::brdf::MIN_ROUGHNESS);
    let mut centres: Vec<Vec3> = Vec::new();
    for b in bright {
        let h = (b.dir + Vec3::Z).normalize_or_zero();
        if h.z > 0.0 && centres.iter().all(|c| c.dot(h).clamp(-1.0, 1.0).acos() > min_gap) {
            centres.push(h);
        }
    }
    centres
}

/// The highlight patches for roughness `m`, shaded under `integrator`: of the
/// [`peak_candidates`], the `peak_lights` whose specular radiance (`intensity` of
/// `cs_a + cs_b`) is highest each get a `peak_points x peak_points` grid of normals spanning
/// `+-peak_half_width * m` around them (normals facing away dropped).
pub fn peak_samples(integrator: &Integrator, m: f32, p: &PaperParams) -> PeakSamples {
    let candidates = peak_candidates(&integrator.environment().bright, m, p);
    let at = specular_basis(integrator, &candidates, m);
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    let score = |i: usize| p.intensity.of(std::array::from_fn(|k| at.cs_a[i][k] + at.cs_b[i][k]));
    order.sort_by(|&i, &j| score(j).total_cmp(&score(i)));
    let half = p.peak_half_width * m.max(crate::brdf::MIN_ROUGHNESS);
    let normals: Vec<Vec3> = order
        .iter()
        .take(p.peak_lights)
        .flat_map(|&i| patch_normals(candidates[i], half, p.peak_points))
        .filter(|n| n.z > 0.0)
        .collect();
    let basis = specular_basis(integrator, &normals, m);
    PeakSamples { cd: diffuse_basis(integrator, &normals), cs_a: basis.cs_a, cs_b: basis.cs_b }
}

/// Solves Eq. 2 for `rho_s` in `[0, 1]` given `rho_d`: the sphere statistic of
/// `rho_d * cd + rho_s * cs_a + cs_b` equals `target` (the photo statistic); clamped to 0 or 1
/// when no `rho_s` in `[0, 1]` reaches it. `peak`'s samples join the disc's for
/// [`SphereStat::Max`]; [`SphereStat::TopKMean`] stays on the disc, whose sampling density is
/// the statistic's. Intensity, statistic and `top_k` come from `p`.
pub fn match_specular(
    target: f64,
    cd: &[[f32; 3]],
    basis: &SpecularBasis,
    peak: Option<&PeakSamples>,
    rho_d: [f32; 3],
    p: &PaperParams,
) -> f32 {
    let (intensity, stat, top_k) = (p.intensity, p.sphere_statistic, p.top_k);
    // Intensity is linear: the intensity of sample i is alpha_i + beta_i * rho_s.
    let peak = peak.filter(|_| stat == SphereStat::Max);
    let (alpha, beta): (Vec<f64>, Vec<f64>) = cd
        .iter()
        .zip(basis.cs_a.iter().zip(&basis.cs_b))
        .chain(peak.into_iter().flat_map(|p| p.cd.iter().zip(p.cs_a.iter().zip(&p.cs_b))))
        .map(|(d, (a, b))| {
            let fixed: [f32; 3] = std::array::from_fn(|k| rho_d[k] * d[k] + b[k]);
            (intensity.of(fixed), intensity.of(*a))
        })
        .unzip();
    if alpha.is_empty() {
        return 0.0;
    }
    let mut scratch = vec![0.0f64; alpha.len()];
    let k = top_k.clamp(1, alpha.len());
    // The statistic at x and the (alpha, beta) of its active linear piece.
    let mut eval = |x: f64| -> (f64, f64, f64) {
        match stat {
            SphereStat::Max => {
                let mut best = (f64::NEG_INFINITY, 0.0, 0.0);
                for (&a, &b) in alpha.iter().zip(&beta) {
                    let v = a + b * x;
                    if v > best.0 {
                        best = (v, a, b);
                    }
                }
                best
            }
            SphereStat::TopKMean => {
                for (s, (&a, &b)) in scratch.iter_mut().zip(alpha.iter().zip(&beta)) {
                    *s = a + b * x;
                }
                let mut idx: Vec<usize> = (0..alpha.len()).collect();
                if k < idx.len() {
                    idx.select_nth_unstable_by(k - 1, |&i, &j| scratch[j].total_cmp(&scratch[i]));
                }
                let top = &idx[..k];
                let kf = k as f64;
                let a = top.iter().map(|&i| alpha[i]).sum::<f64>() / kf;
                let b = top.iter().map(|&i| beta[i]).sum::<f64>() / kf;
                (a + b * x, a, b)
            }
        }
    };
    if eval(0.0).0 >= target {
        return 0.0;
    }
    if eval(1.0).0 <= target {
        return 1.0;
    }
    // The statistic is convex in x with stat(0) < target < stat(1): one crossing.
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    while hi - lo > 1e-9 {
        let mid = 0.5 * (lo + hi);
        if eval(mid).0 < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    // Exact solve on the active piece, kept inside the bracket.
    let mid = 0.5 * (lo + hi);
    let (_, a, b) = eval(mid);
    let x = if b > 0.0 { ((target - a) / b).clamp(lo, hi) } else { mid };
    x as f32
}

// ---------------------------------------------------------------------------------------------
// Nelder-Mead (MATLAB fminsearch)

/// Settings of [`nelder_mead`]; [`NelderMeadOptions::fminsearch`] gives MATLAB's defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NelderMeadOptions {
    /// Initial simplex: each coordinate in turn scaled by `1 + initial_rel`.
    pub initial_rel: f64,
    /// Initial simplex step for a coordinate that is zero.
    pub zero_delta: f64,
    /// Stop when every vertex is within this (max norm) of the best one...
    pub tol_x: f64,
    /// ...and every vertex value within this of the best value.
    pub tol_f: f64,
    /// No new iteration starts once this many objective evaluations are spent (MaxFunEvals;
    /// the last iteration may overshoot it by up to n + 1, as fminsearch's does).
    pub max_evals: usize,
    /// Most iterations (MaxIter; the initial simplex counts as the first, as in fminsearch).
    pub max_iters: usize,
}

impl NelderMeadOptions {
    /// MATLAB fminsearch's defaults for `n` unknowns: a 5 % initial simplex (0.00025 for zero
    /// coordinates), TolX = TolFun = 1e-4, MaxIter = MaxFunEvals = 200 n.
    pub fn fminsearch(n: usize) -> Self {
        Self {
            initial_rel: 0.05,
            zero_delta: 0.00025,
            tol_x: 1e-4,
            tol_f: 1e-4,
            max_evals: 200 * n,
            max_iters: 200 * n,
        }
    }
}

/// Outcome of [`nelder_mead`].
#[derive(Clone, Debug, PartialEq)]
pub struct NelderMeadResult {
    /// Best vertex.
    pub x: Vec<f64>,
    /// Its value.
    pub f: f64,
    /// Objective evaluations spent.
    pub evaluations: usize,
    /// Iterations run.
    pub iterations: usize,
}

/// Spacing of f64 values at `x` (MATLAB `eps(x)`, to a factor of 2).
fn eps_at(x: f64) -> f64 {
    (x.abs() * f64::EPSILON).max(f64::MIN_POSITIVE)
}

/// Unconstrained Nelder-Mead minimisation of `f` from `x0`, step for step MATLAB's fminsearch
/// (reflection 1, expansion 2, contraction 0.5, shrink 0.5; used for `rho_d` in Eq. 7).
pub fn nelder_mead<F: FnMut(&[f64]) -> f64>(
    mut f: F,
    x0: &[f64],
    opts: &NelderMeadOptions,
) -> NelderMeadResult {
    let n = x0.len();
    let (rho, chi, psi, sigma) = (1.0, 2.0, 0.5, 0.5);
    let mut v: Vec<Vec<f64>> = Vec::with_capacity(n + 1);
    let mut fv: Vec<f64> = Vec::with_capacity(n + 1);
    v.push(x0.to_vec());
    fv.push(f(x0));
    for j in 0..n {
        let mut y = x0.to_vec();
        y[j] = if y[j] != 0.0 { (1.0 + opts.initial_rel) * y[j] } else { opts.zero_delta };
        fv.push(f(&y));
        v.push(y);
    }
    let mut evals = n + 1;
    let sort = |v: &mut Vec<Vec<f64>>, fv: &mut Vec<f64>| {
        let mut order: Vec<usize> = (0..fv.len()).collect();
        order.sort_by(|&a, &b| fv[a].total_cmp(&fv[b])); // stable, like MATLAB's sort
        *v = order.iter().map(|&i| v[i].clone()).collect();
        *fv = order.iter().map(|&i| fv[i]).collect();
    };
    sort(&mut v, &mut fv);
    let mut iters = 1;
    while n > 0 && evals < opts.max_evals && iters < opts.max_iters {
        let f_spread = fv[1..].iter().map(|&x| (fv[0] - x).abs()).fold(0.0, f64::max);
        let x_spread =
            v[1..].iter().flat_map(|y| y.iter().zip(&v[0]).map(|(a, b)| (a - b).abs())).fold(0.0, f64::max);
        let vmax = v[0].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if f_spread <= opts.tol_f.max(10.0 * eps_at(fv[0])) && x_spread <= opts.tol_x.max(10.0 * eps_at(vmax))
        {
            break;
        }
        let xbar: Vec<f64> = (0..n).map(|k| v[..n].iter().map(|y| y[k]).sum::<f64>() / n as f64).collect();
        let worst = v[n].clone();
        let along =
            |t: f64| -> Vec<f64> { xbar.iter().zip(&worst).map(|(b, w)| (1.0 + t) * b - t * w).collect() };
        let xr = along(rho);
        let fxr = f(&xr);
        evals += 1;
        let mut shrink = false;
        if fxr < fv[0] {
            let xe = along(rho * chi);
            let fxe = f(&xe);
            evals += 1;
            if fxe < fxr {
                v[n] = xe;
                fv[n] = fxe;
            } else {
                v[n] = xr;
                fv[n] = fxr;
            }
        } else if fxr < fv[n - 1] {
            v[n] = xr;
            fv[n] = fxr;
        } else if fxr < fv[n] {
            let xc = along(psi * rho);
            let fxc = f(&xc);
            evals += 1;
            if fxc <= fxr {
                v[n] = xc;
                fv[n] = fxc;
            } else {
                shrink = true;
            }
        } else {
            let xcc = along(-psi);
            let fxcc = f(&xcc);
            evals += 1;
            if fxcc < fv[n] {
                v[n] = xcc;
                fv[n] = fxcc;
            } else {
                shrink = true;
            }
        }
        if shrink {
            for j in 1..=n {
                let y: Vec<f64> = v[j].iter().zip(&v[0]).map(|(a, b)| b + sigma * (a - b)).collect();
                fv[j] = f(&y);
                v[j] = y;
            }
            evals += n;
        }
        sort(&mut v, &mut fv);
        iters += 1;
    }
    NelderMeadResult { x: v.swap_remove(0), f: fv[0], evaluations: evals, iterations: iters }
}

// ---------------------------------------------------------------------------------------------
// The estimator (section 3.3)

fn clamp01(x: [f32; 3]) -> [f32; 3] {
    x.map(|v| if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) })
}

/// What every roughness shares: the photo histogram, statistic and weights.
struct Shared<'a> {
    photo_hist: Histogram,
    target: f64,
    weights: Weights,
    cd: &'a [[f32; 3]],
    params: &'a PaperParams,
}

impl Shared<'_> {
    /// `e_profile` (Eq. 7) of the sphere for `rho_d` with the specular part fixed (`rs_a` =
    /// `rho_s * cs_a`), radiance summed in the same order as `ShadingBasis::radiance`.
    fn loss(
        &self,
        rho_d: [f32; 3],
        rs_a: &[[f32; 3]],
        cs_b: &[[f32; 3]],
        keys: &mut Vec<u128>,
    ) -> ProfileLoss {
        let b = self.photo_hist.bin_size;
        keys.clear();
        keys.extend(self.cd.iter().zip(rs_a.iter().zip(cs_b)).map(|(d, (a, s))| {
            let c: [f32; 3] = std::array::from_fn(|k| rho_d[k] * d[k] + a[k] + s[k]);
            bin_key(c, b)
        }));
        keys.sort_unstable();
        profile_from_sorted(&self.photo_hist, keys, &self.weights, self.params.lambda as f64)
    }

    fn rho_s(&self, basis: &SpecularBasis, peak: Option<&PeakSamples>, rho_d: [f32; 3]) -> f32 {
        match_specular(self.target, self.cd, basis, peak, rho_d, self.params)
    }

    /// Alternation of Eq. 2 and Eq. 7 for one roughness (`peak`: its highlight patches).
    fn fit(&self, basis: &SpecularBasis, peak: Option<&PeakSamples>, rho_d_init: [f32; 3]) -> PaperFit {
        let p = self.params;
        let opts = p.nelder_mead_options(3);
        let mut keys = Vec::with_capacity(self.cd.len());
        let mut rs_a = vec![[0.0f32; 3]; self.cd.len()];
        let mut rho_d = clamp01(rho_d_init);
        let (mut alternations, mut evaluations) = (0, 0);
        while alternations < p.max_alternations {
            let rho_s = self.rho_s(basis, peak, rho_d);
            for (o, a) in rs_a.iter_mut().zip(&basis.cs_a) {
                *o = a.map(|v| rho_s * v);
            }
            let x0 = rho_d.map(|v| v as f64);
            let nm = nelder_mead(
                |x| {
                    let rd = clamp01([x[0] as f32, x[1] as f32, x[2] as f32]);
                    self.loss(rd, &rs_a, &basis.cs_b, &mut keys).total
                },
                &x0,
                &opts,
            );
            evaluations += nm.evaluations;
            alternations += 1;
            let next = clamp01([nm.x[0] as f32, nm.x[1] as f32, nm.x[2] as f32]);
            let moved = (0..3).map(|k| (next[k] - rho_d[k]).abs()).fold(0.0f32, f32::max);
            rho_d = next;
            if moved < p.alternation_tol {
                break;
            }
        }
        let rho_s = self.rho_s(basis, peak, rho_d);
        for (o, a) in rs_a.iter_mut().zip(&basis.cs_a) {
            *o = a.map(|v| rho_s * v);
        }
        let loss = self.loss(rho_d, &rs_a, &basis.cs_b, &mut keys);
        evaluations += 1;
        PaperFit {
            roughness: basis.roughness,
            diffuse_albedo: rho_d,
            specular_albedo: rho_s,
            profile_loss: loss.total as f32,
            mismatch_loss: loss.mismatch as f32,
            volume_loss: loss.volume,
            alternations,
            evaluations,
        }
    }
}

fn validate(
    photo: &[[f32; 3]],
    cd: &[[f32; 3]],
    bases: &[SpecularBasis],
    peaks: &[PeakSamples],
    rho_d_init: [f32; 3],
    p: &PaperParams,
) -> Result<(), PaperError> {
    if photo.is_empty() {
        return Err(PaperError::EmptyPhoto);
    }
    if cd.is_empty() {
        return Err(PaperError::EmptySphere);
    }
    if bases.is_empty() {
        return Err(PaperError::NoRoughness);
    }
    for b in bases {
        if b.cs_a.len() != cd.len() || b.cs_b.len() != cd.len() {
            return Err(PaperError::LengthMismatch {
                roughness: b.roughness,
                cd: cd.len(),
                cs_a: b.cs_a.len(),
                cs_b: b.cs_b.len(),
            });
        }
    }
    let peaks_consistent = peaks.iter().all(|k| k.cs_a.len() == k.cd.len() && k.cs_b.len() == k.cd.len());
    if !(peaks.is_empty() || peaks.len() == bases.len()) || !peaks_consistent {
        return Err(PaperError::PeakMismatch { bases: bases.len(), peaks: peaks.len() });
    }
    let finite = |s: &[[f32; 3]]| s.iter().all(|c| c.iter().all(|v| v.is_finite()));
    if !peaks.iter().all(|k| finite(&k.cd) && finite(&k.cs_a) && finite(&k.cs_b)) {
        return Err(PaperError::NonFinite("a highlight patch"));
    }
    if !finite(photo) {
        return Err(PaperError::NonFinite("the photo"));
    }
    if !finite(cd) {
        return Err(PaperError::NonFinite("the diffuse basis"));
    }
    if !bases.iter().all(|b| finite(&b.cs_a) && finite(&b.cs_b)) {
        return Err(PaperError::NonFinite("a specular basis"));
    }
    if !rho_d_init.iter().all(|v| v.is_finite()) {
        return Err(PaperError::NonFinite("the initial diffuse albedo"));
    }
    if p.top_k == 0 {
        return Err(PaperError::InvalidParams("top_k must be at least 1"));
    }
    if p.target_bins == 0 {
        return Err(PaperError::InvalidParams("target_bins must be at least 1"));
    }
    let all_finite = [p.a_photo, p.a_sphere, p.lambda, p.alternation_tol, p.peak_half_width];
    let nm_finite = [p.simplex_rel, p.simplex_zero, p.nm_tol_x, p.nm_tol_f];
    if !all_finite.iter().all(|v| v.is_finite()) || !nm_finite.iter().all(|v| v.is_finite()) {
        return Err(PaperError::InvalidParams("non-finite parameter"));
    }
    if p.lambda < 0.0 || p.nm_tol_x < 0.0 || p.nm_tol_f < 0.0 || p.alternation_tol < 0.0 {
        return Err(PaperError::InvalidParams("lambda and tolerances must be >= 0"));
    }
    Ok(())
}

/// The paper's estimator (section 3.3): per roughness basis, Eq. 2 / Eq. 7 alternation from
/// `rho_d_init`; then Eq. 8, the lowest `e_profile`. `photo` holds the prefiltered in-mask photo
/// pixels (linear radiance); sphere sample `i` of basis `s` has radiance
/// `rho_d * cd[i] + rho_s * s.cs_a[i] + s.cs_b[i]`. `peaks` holds each basis's highlight patches
/// ([`peak_samples`], same order), which join the disc for Eq. 2's maximum only; empty for none.
pub fn estimate_paper(
    photo: &[[f32; 3]],
    cd: &[[f32; 3]],
    bases: &[SpecularBasis],
    peaks: &[PeakSamples],
    rho_d_init: [f32; 3],
    params: &PaperParams,
) -> Result<PaperResult, PaperError> {
    validate(photo, cd, bases, peaks, rho_d_init, params)?;
    let (bin_size, photo_bins) = choose_bin_size(photo, params.target_bins);
    let shared = Shared {
        photo_hist: Histogram::new(photo, bin_size),
        target: photo_statistic(photo, params.intensity, params.top_k),
        weights: Weights::new(params.a_photo as f64, params.a_sphere as f64),
        cd,
        params,
    };
    let per_roughness: Vec<PaperFit> =
        bases.par_iter().enumerate().map(|(i, b)| shared.fit(b, peaks.get(i), rho_d_init)).collect();
    let best = per_roughness
        .iter()
        .enumerate()
        .fold(
            (0, f32::INFINITY),
            |acc, (i, f)| if f.profile_loss < acc.1 { (i, f.profile_loss) } else { acc },
        )
        .0;
    Ok(PaperResult { per_roughness, best, bin_size, photo_bins, photo_statistic: shared.target as f32 })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::{HashMap, HashSet};

    /// Seeded 64-bit LCG (Knuth's MMIX constants); uniform in [0, 1).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn naive_bins(points: &[[f32; 3]], b: f32) -> HashMap<(i64, i64, i64), u32> {
        let mut m = HashMap::new();
        for c in points {
            let k = ((c[0] / b).floor() as i64, (c[1] / b).floor() as i64, (c[2] / b).floor() as i64);
            *m.entry(k).or_insert(0) += 1;
        }
        m
    }

    #[test]
    fn bin_size_bisection_hits_target_and_counts_match_naive() {
        let mut rng = Lcg(7);
        // A photo-like cloud: a coloured diffuse body plus a long bright tail.
        let points: Vec<[f32; 3]> = (0..20_000)
            .map(|_| {
                let s = rng.next() as f32;
                let t = (rng.next() as f32).powi(8) * 30.0;
                [
                    0.4 * s + t + 0.02 * rng.next() as f32,
                    0.2 * s + 0.9 * t,
                    0.1 * s + 0.8 * t + 0.01 * rng.next() as f32,
                ]
            })
            .collect();
        let (b, n) = choose_bin_size(&points, 500);
        assert!(n.abs_diff(500) <= 3, "occupied {n} at b = {b}");
        assert_eq!(n, occupied_bins(&points, b));
        for &bb in &[b, 0.5 * b, 2.0 * b, 0.013, 1.7] {
            let naive: HashSet<_> = naive_bins(&points, bb).into_keys().collect();
            assert_eq!(occupied_bins(&points, bb), naive.len(), "b = {bb}");
            let h = Histogram::new(&points, bb);
            assert_eq!(h.occupied(), naive.len());
            let mut naive_counts: Vec<u32> = naive_bins(&points, bb).into_values().collect();
            let mut counts = h.counts().to_vec();
            naive_counts.sort_unstable();
            counts.sort_unstable();
            assert_eq!(counts, naive_counts);
        }
        // Negative values get their own bins.
        assert_eq!(occupied_bins(&[[-0.1, 0.0, 0.0], [0.1, 0.0, 0.0]], 1.0), 2);
        // Degenerate inputs.
        assert_eq!(choose_bin_size(&[], 500).1, 0);
        assert_eq!(choose_bin_size(&[[0.0; 3]; 10], 500), (1.0, 1));
        // Fewer distinct colours than the target: all of them.
        let few: Vec<[f32; 3]> = (0..40).map(|i| [i as f32 * 0.1, 0.0, 0.0]).collect();
        assert_eq!(choose_bin_size(&few, 500).1, 40);
    }

    #[test]
    fn profile_terms_match_hand_computed_example() {
        // b = 1. Photo bins: (0,0,0) x3, (1,0,0) x1, (0,2,0) x7. Sphere bins: (0,0,0) x2,
        // (5,5,5) x1, (0,0,3) x4.
        let photo = [
            [0.1, 0.1, 0.1],
            [0.5, 0.2, 0.9],
            [0.9, 0.9, 0.9],
            [1.5, 0.5, 0.5],
            [0.2, 2.1, 0.3],
            [0.2, 2.2, 0.3],
            [0.2, 2.3, 0.3],
            [0.2, 2.4, 0.3],
            [0.2, 2.5, 0.3],
            [0.2, 2.6, 0.3],
            [0.2, 2.7, 0.3],
        ];
        let sphere = [
            [0.3, 0.3, 0.3],
            [0.4, 0.4, 0.4],
            [5.5, 5.5, 5.5],
            [0.1, 0.1, 3.1],
            [0.1, 0.1, 3.2],
            [0.1, 0.1, 3.3],
            [0.1, 0.1, 3.4],
        ];
        let h = Histogram::new(&photo, 1.0);
        assert_eq!(h.occupied(), 3);
        let l = profile_loss(&h, &sphere, 6.0, 3.0, 0.3);
        // Photo-only: (1,0,0) count 1, (0,2,0) count 7. Sphere-only: (5,5,5) count 1, (0,0,3) count 4.
        let s = |x: f64, a: f64| 1.0 / (1.0 + (a - x).exp());
        let mismatch = s(1.0, 6.0) + s(7.0, 6.0) + s(1.0, 3.0) + s(4.0, 3.0);
        assert_eq!(l.volume, 0);
        assert!((l.mismatch - mismatch).abs() < 1e-12, "{} vs {mismatch}", l.mismatch);
        assert!((l.total - mismatch).abs() < 1e-12);
        // Drop one sphere bin: volume 1.
        let l2 = profile_loss(&h, &sphere[..3], 6.0, 3.0, 0.3);
        let m2 = s(1.0, 6.0) + s(7.0, 6.0) + s(1.0, 3.0);
        assert_eq!(l2.volume, 1); // 3 photo bins vs 2 sphere bins
        assert!((l2.mismatch - m2).abs() < 1e-12);
        assert!((l2.total - (m2 + 0.3f32 as f64)).abs() < 1e-12);
        // Identical sets cost nothing.
        let same = profile_loss(&h, &photo, 6.0, 3.0, 0.3);
        assert_eq!((same.mismatch, same.volume, same.total), (0.0, 0, 0.0));
        // The paper's quoted ranges: S(0, 6) = 0.0025, S(0, 3) = 0.047.
        assert!((sigmoid(0.0, 6.0) - 0.00247).abs() < 1e-5);
        assert!((sigmoid(0.0, 3.0) - 0.04743).abs() < 1e-5);
    }

    /// A hand-made sphere: smooth coloured diffuse, peaked specular of width `w` at t = 0.3.
    fn synthetic(n: usize, widths: &[f32]) -> (Vec<[f32; 3]>, Vec<SpecularBasis>) {
        let t = |i: usize| i as f32 / (n - 1) as f32;
        let cd: Vec<[f32; 3]> = (0..n)
            .map(|i| {
                let t = t(i);
                [0.5 + 0.4 * (3.0 * t).cos(), 0.4 + 0.3 * (2.0 * t).sin(), 0.2 + 0.3 * t * t]
            })
            .collect();
        let bases = widths
            .iter()
            .map(|&w| {
                // Energy-conserving-ish: peak ~ 1/w. Sun colour at the peak, sky colour in the tail.
                let amp = 0.6 / w;
                let lobe = |i: usize| {
                    let d = t(i) - 0.3;
                    let g = (-(d * d) / (2.0 * w * w)).exp();
                    let sky = 0.8 * (-(d * d) / (2.0 * (4.0 * w) * (4.0 * w))).exp();
                    [amp * g * 1.0 + sky * 0.4, amp * g * 0.9 + sky * 0.6, amp * g * 0.7 + sky * 0.9]
                };
                let fres = |i: usize| 0.05 * t(i).powi(4);
                SpecularBasis {
                    roughness: w,
                    cs_a: (0..n).map(|i| lobe(i).map(|v| v * (1.0 - fres(i)))).collect(),
                    cs_b: (0..n).map(|i| lobe(i).map(|v| v * fres(i))).collect(),
                    bright: vec![[0.0; 2]; n],
                }
            })
            .collect();
        (cd, bases)
    }

    #[test]
    fn max_intensity_matching_reproduces_statistic_and_clamps() {
        let (cd, bases) = synthetic(400, &[0.02]);
        let basis = &bases[0];
        let rho_d = [0.3, 0.2, 0.1];
        for &intensity in &[Intensity::MeanRgb, Intensity::Luminance] {
            for &stat in &[SphereStat::Max, SphereStat::TopKMean] {
                let p = PaperParams { intensity, sphere_statistic: stat, top_k: 15, ..PaperParams::default() };
                let stat_of = |rho_s: f32| {
                    let mut v: Vec<f64> =
                        basis.radiance(&cd, rho_d, rho_s).iter().map(|&c| intensity.of(c)).collect();
                    match stat {
                        SphereStat::Max => v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                        SphereStat::TopKMean => top_k_mean(&mut v, 15),
                    }
                };
                for &truth in &[0.0371f32, 0.2, 0.77] {
                    let target = stat_of(truth);
                    let got = match_specular(target, &cd, basis, None, rho_d, &p);
                    assert!((got - truth).abs() < 2e-6, "{intensity:?} {stat:?}: {got} vs {truth}");
                    let back = stat_of(got);
                    assert!((back - target).abs() < 1e-5 * target, "{back} vs {target}");
                }
                // Too dim even at rho_s = 0: clamp to 0. Too bright even at 1: clamp to 1.
                assert_eq!(match_specular(stat_of(0.0) * 0.5, &cd, basis, None, rho_d, &p), 0.0);
                assert_eq!(match_specular(stat_of(1.0) * 2.0, &cd, basis, None, rho_d, &p), 1.0);
            }
        }
        // A highlight patch brighter than the disc's peak raises the maximum (a lower rho_s
        // reaches the same target) and leaves the top-k mean alone.
        let target = 5.0;
        let peak = PeakSamples {
            cd: vec![cd[0]],
            cs_a: vec![basis.cs_a.iter().copied().fold([0.0; 3], |m, c| std::array::from_fn(|k| m[k].max(2.0 * c[k])))],
            cs_b: vec![[0.0; 3]],
        };
        let max = PaperParams::default();
        let (disc, patched) = (
            match_specular(target, &cd, basis, None, rho_d, &max),
            match_specular(target, &cd, basis, Some(&peak), rho_d, &max),
        );
        assert!(patched < disc, "with the patch {patched}, without {disc}");
        let top = PaperParams { sphere_statistic: SphereStat::TopKMean, ..max };
        assert_eq!(
            match_specular(target, &cd, basis, Some(&peak), rho_d, &top),
            match_specular(target, &cd, basis, None, rho_d, &top)
        );
    }

    #[test]
    fn nelder_mead_minimises_quadratic_and_rosenbrock() {
        let tight = NelderMeadOptions {
            tol_x: 1e-10,
            tol_f: 1e-14,
            max_evals: 5000,
            max_iters: 5000,
            ..NelderMeadOptions::fminsearch(3)
        };
        let c = [0.3, -1.2, 2.5];
        let quad = |x: &[f64]| {
            (x[0] - c[0]).powi(2)
                + 3.0 * (x[1] - c[1]).powi(2)
                + 0.5 * (x[2] - c[2]).powi(2)
                + 0.2 * (x[0] - c[0]) * (x[2] - c[2])
        };
        let r = nelder_mead(quad, &[1.0, 1.0, 1.0], &tight);
        assert!(r.x.iter().zip(&c).all(|(x, c)| (x - c).abs() < 1e-4), "{:?}", r.x);
        let rosen = |x: &[f64]| 100.0 * (x[1] - x[0] * x[0]).powi(2) + (1.0 - x[0]).powi(2);
        let r = nelder_mead(rosen, &[-1.2, 1.0], &tight);
        assert!((r.x[0] - 1.0).abs() < 1e-4 && (r.x[1] - 1.0).abs() < 1e-4, "{:?}", r);
        // 3-D Rosenbrock.
        let rosen3 = |x: &[f64]| {
            (0..2).map(|i| 100.0 * (x[i + 1] - x[i] * x[i]).powi(2) + (1.0 - x[i]).powi(2)).sum::<f64>()
        };
        let r = nelder_mead(rosen3, &[0.5, 0.5, 0.5], &tight);
        assert!(r.x.iter().all(|&v| (v - 1.0).abs() < 1e-4), "{:?}", r);
        // Zero coordinates get the 0.00025 step; a flat function stops once the simplex is small.
        let mut calls = Vec::new();
        let r = nelder_mead(
            |x| {
                calls.push(x.to_vec());
                1.0
            },
            &[0.0, 2.0],
            &NelderMeadOptions::fminsearch(2),
        );
        assert_eq!(calls[1], vec![0.00025, 2.0]);
        assert_eq!(calls[2], vec![0.0, 2.1]);
        assert!(r.evaluations < 100);
    }

    /// fminsearch's defaults for two unknowns (MaxIter = MaxFunEvals = 400, TolX = TolFun =
    /// 1e-4) take Rosenbrock's banana from (-1.2, 1) to (1, 1); every evaluation is counted.
    #[test]
    fn nelder_mead_with_fminsearch_defaults_solves_rosenbrock_within_its_budget() {
        let opts = NelderMeadOptions::fminsearch(2);
        assert_eq!((opts.max_evals, opts.max_iters, opts.tol_x, opts.tol_f), (400, 400, 1e-4, 1e-4));
        assert_eq!((opts.initial_rel, opts.zero_delta), (0.05, 0.00025));
        let mut calls = 0usize;
        let r = nelder_mead(
            |x| {
                calls += 1;
                100.0 * (x[1] - x[0] * x[0]).powi(2) + (1.0 - x[0]).powi(2)
            },
            &[-1.2, 1.0],
            &opts,
        );
        eprintln!("fminsearch defaults on Rosenbrock: {:?} f {:.4e} in {} iterations, {} evaluations", r.x, r.f, r.iterations, r.evaluations);
        // Step for step MATLAB's: its documentation prints x = [1.0000 1.0000], fval =
        // 8.1777e-10, 85 iterations and 159 function evaluations for this example.
        assert_eq!((r.iterations, r.evaluations), (85, 159));
        assert!((r.f - 8.1777e-10).abs() < 1e-14, "{r:?}");
        assert_eq!(calls, r.evaluations);
        assert!((r.x[0] - 1.0).abs() < 1e-3 && (r.x[1] - 1.0).abs() < 1e-3, "{r:?}");
        assert!(r.f < 1e-8, "{r:?}");
        assert!(r.evaluations <= opts.max_evals && r.iterations <= opts.max_iters, "{r:?}");
        // A function without a minimum (a plane) runs the budget out: the loop stops once 400
        // evaluations are spent, overshooting by at most one iteration's n + 1.
        let mut calls = 0usize;
        let r = nelder_mead(
            |x| {
                calls += 1;
                -x[0] - 2.0 * x[1]
            },
            &[1.0, 1.0],
            &opts,
        );
        assert_eq!(calls, r.evaluations);
        assert!(r.evaluations >= opts.max_evals || r.iterations >= opts.max_iters, "{r:?}");
        assert!(r.evaluations <= opts.max_evals + 3 && r.iterations <= opts.max_iters, "{r:?}");
        // The paper's fit asks for three unknowns: 600 of each.
        let p = PaperParams::default().nelder_mead_options(3);
        assert_eq!(p, NelderMeadOptions::fminsearch(3));
        assert_eq!((p.max_evals, p.max_iters), (600, 600));
    }

    #[test]
    fn errors_instead_of_panics() {
        let (cd, bases) = synthetic(50, &[0.02]);
        let p = PaperParams::default();
        let photo = vec![[0.1f32; 3]; 10];
        assert_eq!(estimate_paper(&[], &cd, &bases, &[], [0.5; 3], &p), Err(PaperError::EmptyPhoto));
        assert_eq!(estimate_paper(&photo, &[], &bases, &[], [0.5; 3], &p), Err(PaperError::EmptySphere));
        assert_eq!(estimate_paper(&photo, &cd, &[], &[], [0.5; 3], &p), Err(PaperError::NoRoughness));
        assert!(matches!(
            estimate_paper(&photo, &cd[..10], &bases, &[], [0.5; 3], &p),
            Err(PaperError::LengthMismatch { .. })
        ));
        assert!(matches!(
            estimate_paper(&[[f32::NAN; 3]], &cd, &bases, &[], [0.5; 3], &p),
            Err(PaperError::NonFinite(_))
        ));
        let bad = PaperParams { top_k: 0, ..PaperParams::default() };
        assert!(matches!(
            estimate_paper(&photo, &cd, &bases, &[], [0.5; 3], &bad),
            Err(PaperError::InvalidParams(_))
        ));
        // A constant photo still runs.
        let r = estimate_paper(&photo, &cd, &bases, &[], [0.5; 3], &p).expect("runs");
        assert_eq!(r.per_roughness.len(), 1);
        // Params round-trip through JSON, and partial JSON fills in defaults.
        let json = serde_json::to_string(&p).expect("serialise");
        assert_eq!(serde_json::from_str::<PaperParams>(&json).expect("parse"), p);
        let partial: PaperParams =
            serde_json::from_str(r#"{"top_k": 20, "intensity": "luminance"}"#).expect("parse");
        assert_eq!(
            partial,
            PaperParams { top_k: 20, intensity: Intensity::Luminance, ..PaperParams::default() }
        );
    }

    /// Truth of the end-to-end tests: the middle of three roughness values.
    const TRUE_RHO_D: [f32; 3] = [0.45, 0.25, 0.12];
    const TRUE_RHO_S: f32 = 0.08;

    /// Photo = a seeded random 70% subset of the true-parameter sphere at the middle roughness.
    fn subset_photo(cd: &[[f32; 3]], basis: &SpecularBasis, seed: u64) -> Vec<[f32; 3]> {
        let mut rng = Lcg(seed);
        basis.radiance(cd, TRUE_RHO_D, TRUE_RHO_S).into_iter().filter(|_| rng.next() < 0.7).collect()
    }

    /// Clean, sphere-like data (1976 disc normals, lobes of width 0.1 / 0.2 / 0.4 rad), the
    /// diffuse init 0.01 off the truth in every channel. The literal recipe passes this for all
    /// 24 seed x direction combinations of `sweep_init_offsets` at 0.01, but not from farther
    /// (see there); the rho_s error comes from Eq. 2's top-15 mean vs maximum (always low).
    #[test]
    fn end_to_end_recovers_synthetic_material() {
        let (cd, bases) = synthetic_sphere(50, &[0.1, 0.2, 0.4]);
        let photo = subset_photo(&cd, &bases[1], 12345);
        let init = [TRUE_RHO_D[0] - 0.01, TRUE_RHO_D[1] + 0.01, TRUE_RHO_D[2] + 0.01];
        let p = PaperParams::default();
        let r = estimate_paper(&photo, &cd, &bases, &[], init, &p).expect("runs");
        let best = r.best_fit();
        let losses: Vec<f32> = r.per_roughness.iter().map(|f| f.profile_loss).collect();
        assert_eq!(r.best, 1, "picked roughness {}, losses {losses:?}", best.roughness);
        assert!(r.photo_bins.abs_diff(p.target_bins) <= 3, "{} photo bins", r.photo_bins);
        let rho_d_ok = best.diffuse_albedo.iter().zip(&TRUE_RHO_D).all(|(e, t)| (e - t).abs() < 0.02);
        assert!(rho_d_ok, "rho_d {:?}", best.diffuse_albedo);
        assert!((best.specular_albedo - TRUE_RHO_S).abs() < 0.01, "rho_s {}", best.specular_albedo);
        assert!(r.per_roughness.iter().all(|f| f.alternations >= 1 && f.evaluations > 0));
        // Deterministic, whatever the thread schedule.
        assert_eq!(estimate_paper(&photo, &cd, &bases, &[], init, &p).expect("runs"), r);
    }

    /// A hand-made analysis sphere: the normals of a `diameter`-pixel disc, diffuse from a
    /// coloured sky gradient, a Gaussian lobe of angular width `w` around a fixed half vector
    /// (sun colour at the peak, sky colour in a four times wider halo), Schlick tail in `cs_b`.
    fn synthetic_sphere(diameter: usize, widths: &[f32]) -> (Vec<[f32; 3]>, Vec<SpecularBasis>) {
        let normals = crate::render::sphere::AnalysisSphere::new(diameter).normals;
        let cd: Vec<[f32; 3]> = normals
            .iter()
            .map(|n| [0.35 + 0.15 * n.y + 0.1 * n.x, 0.35 + 0.2 * n.y, 0.4 + 0.3 * n.y - 0.05 * n.x])
            .collect();
        let h0 = glam::Vec3::new(0.3, 0.4, 0.87).normalize();
        let bases = widths
            .iter()
            .map(|&w| {
                let amp = 0.5 / (w * w);
                let lobe = |n: &glam::Vec3| {
                    let th = n.dot(h0).clamp(-1.0, 1.0).acos();
                    let g = (-(th * th) / (2.0 * w * w)).exp();
                    let sky = 0.8 * (-(th * th) / (2.0 * (4.0 * w) * (4.0 * w))).exp();
                    [amp * g + sky * 0.4, amp * g * 0.9 + sky * 0.6, amp * g * 0.7 + sky * 0.9]
                };
                let fres = |n: &glam::Vec3| 0.05 * (1.0 - n.z).powi(5);
                SpecularBasis {
                    roughness: w,
                    cs_a: normals.iter().map(|n| lobe(n).map(|v| v * (1.0 - fres(n)))).collect(),
                    cs_b: normals.iter().map(|n| lobe(n).map(|v| v * fres(n))).collect(),
                    bright: vec![[0.0; 2]; normals.len()],
                }
            })
            .collect();
        (cd, bases)
    }

    /// Diagnostic (prints, asserts nothing): on a 1-D colour curve (2000 samples of `synthetic`)
    /// the photo bins are tiny (b = 0.0015) and rho_d is recovered only from an init within
    /// about 0.002 of the truth; from 0.005 off, Nelder-Mead drifts to red = 0 (loss 230 vs 67
    /// at the truth), though m and rho_s stay right.
    /// `cargo test --release --lib estimate::paper::tests::curve_basin -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn curve_basin() {
        let (cd, bases) = synthetic(2000, &[0.01, 0.02, 0.04]);
        let photo = subset_photo(&cd, &bases[1], 12345);
        for d in [0.0f32, 0.002, 0.005, 0.01, 0.02, 0.05] {
            let init = [TRUE_RHO_D[0] - d, TRUE_RHO_D[1] + d, TRUE_RHO_D[2] + d];
            let r = estimate_paper(&photo, &cd, &bases, &[], init, &PaperParams::default()).expect("runs");
            let f = r.best_fit();
            let losses: Vec<f32> = r.per_roughness.iter().map(|f| f.profile_loss).collect();
            eprintln!(
                "init off {d}: b {} m {} rho_d {:?} rho_s {:.4} losses {losses:?}",
                r.bin_size, f.roughness, f.diffuse_albedo, f.specular_albedo
            );
        }
    }

    /// Diagnostic (prints, asserts nothing): the end-to-end case over 6 photo subsets x 4
    /// directions of diffuse-init error, for init offsets 0 to 0.05; counts the runs that miss
    /// m, rho_d within 0.02 or rho_s within 0.01. Measured: 0/24 fail at 0 and 0.01, 7/24 at
    /// 0.02, 13/24 at 0.03, 10/24 at 0.05 (2 of them with the wrong m).
    /// `cargo test --release --lib estimate::paper::tests::sweep_init_offsets -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn sweep_init_offsets() {
        let (rho_d, rho_s) = (TRUE_RHO_D, TRUE_RHO_S);
        let (cd, bases) = synthetic_sphere(50, &[0.1, 0.2, 0.4]);
        for off in [0.0f32, 0.01, 0.02, 0.03, 0.05] {
            let (mut worst_d, mut worst_s, mut wrong_m, mut fails) = (0.0f32, 0.0f32, 0, 0);
            let mut runs = 0;
            for seed in 1..=6u64 {
                let photo = subset_photo(&cd, &bases[1], seed);
                for dir in [[-1.0f32, 1.0, 1.0], [1.0, 1.0, 1.0], [-1.0, -1.0, -1.0], [1.0, -1.0, 1.0]] {
                    let init: [f32; 3] = std::array::from_fn(|k| rho_d[k] + off * dir[k]);
                    let r = estimate_paper(&photo, &cd, &bases, &[], init, &PaperParams::default()).expect("runs");
                    let f = r.best_fit();
                    let ed = (0..3).map(|k| (f.diffuse_albedo[k] - rho_d[k]).abs()).fold(0.0f32, f32::max);
                    let es = (f.specular_albedo - rho_s).abs();
                    runs += 1;
                    if r.best != 1 {
                        wrong_m += 1;
                    }
                    worst_d = worst_d.max(ed);
                    worst_s = worst_s.max(es);
                    if r.best != 1 || ed >= 0.02 || es >= 0.01 {
                        fails += 1;
                    }
                    if off == 0.02 {
                        eprintln!("seed {seed} dir {dir:?}: m {} err rho_d {ed:.4} rho_s {:.4} (err {es:.4}) losses {:?}", f.roughness, f.specular_albedo, r.per_roughness.iter().map(|f| f.profile_loss).collect::<Vec<_>>());
                    }
                }
            }
            eprintln!("offset {off}: {runs} runs: fails {fails}, wrong m {wrong_m}, worst rho_d err {worst_d:.4}, worst rho_s err {worst_s:.4}");
        }
    }

    /// Timing on the production size: ~20k photo pixels, 3000 sphere samples, 14 roughness values.
    /// `cargo test --release --lib estimate::paper::tests::timing -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn timing() {
        let widths: Vec<f32> = (0..14).map(|i| 0.03 * 1.24f32.powi(i)).collect();
        let (cd, bases) = synthetic_sphere(62, &widths);
        let truth = bases[6].radiance(&cd, [0.45, 0.25, 0.12], 0.08);
        let mut rng = Lcg(99);
        let photo: Vec<[f32; 3]> = (0..20_000)
            .map(|_| {
                let c = truth[(rng.next() * truth.len() as f64) as usize];
                c.map(|v| v * (1.0 + 0.02 * (rng.next() as f32 - 0.5)))
            })
            .collect();
        let t0 = std::time::Instant::now();
        let r = estimate_paper(&photo, &cd, &bases, &[], [0.4, 0.3, 0.15], &PaperParams::default()).expect("runs");
        let dt = t0.elapsed();
        let evals: usize = r.per_roughness.iter().map(|f| f.evaluations).sum();
        eprintln!(
            "estimate_paper: {:?} for {} photo px x {} sphere samples x {} roughness, {} evaluations, {} threads; best m = {}",
            dt,
            photo.len(),
            cd.len(),
            bases.len(),
            evals,
            rayon::current_num_threads(),
            r.best_fit().roughness
        );
    }
}
