//! Merging a bracket set into linear radiance, in one of two modes:
//!
//! - [`MergeMode::Debevec`] reproduces OpenCV 4.6's `MergeDebevec`: one weight per pixel, the
//!   mean over channels of OpenCV's triangle weights (`w(z) = z + 1` below 128, `256 - z`
//!   from 128, so 1 rather than 0 at codes 0 and 255: opencv/opencv issue 24966), and a
//!   weighted mean of `ln E(z) - ln t` exponentiated at the end (a geometric mean). Kept to
//!   compare with OpenCV and older captures.
//! - [`MergeMode::Robust`] (the default) is an inverse-variance weighted mean in the linear
//!   domain. Each bracket `i` gives the estimate `X_i = E(z_i) / t_i` of radiance `X` with
//!   variance `Var(E(z_i)) / t_i^2`, so its weight is `w_i = t_i^2 / Var(E(z_i))` with the
//!   noise model `Var(E) = sigma_read^2 + g E + (sigma_code E'(z))^2` (read noise, shot noise
//!   of gain `g`, and the code error of 8-bit quantisation plus JPEG compression carried
//!   through the slope `E'` of the response: see [`NoiseModel`]). Long exposures win where they
//!   are not clipped, and the flat shoulder of the tone curve gets little weight on its own.
//!   A bracket whose pixel is saturated in ANY channel is dropped from that pixel for all
//!   channels (LuminanceHDR issue 210 / pull request 263: mixing clipped and unclipped
//!   channels gives dark suns and odd colours), and so is every brighter bracket, as is a
//!   bracket that the next darker one predicts to be over full scale: exposure is monotone,
//!   but JPEG compression blurs a small clipped highlight to a few codes under the threshold,
//!   and such a value would otherwise carry the largest weight. Code 0 (black-clipped) gets a negligible weight,
//!   so it only counts when every bracket is black there. A pixel saturated in every bracket
//!   carries no radiance: it gets the darkest bracket's estimate (a lower bound), is flagged in
//!   [`Merged::clipped`] and counted, and a warning says so.
//!
//! Both are hand-written loops over rows, data-parallel with rayon, using per-bracket lookup
//! tables built once. Owns nothing else: reading, alignment and responses live beside it.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::hdr::brackets::{BitDepth, Bracket, BracketSet, Codes, SATURATION_CODE};
use crate::hdr::response::Response;
use crate::image::{Mask, RgbImage};

/// Which merge runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum MergeMode {
    /// OpenCV `MergeDebevec`, reproduced (triangle weights, log-domain mean; 8-bit only).
    Debevec,
    /// Noise-aware linear-domain merge that drops saturated pixels (the default).
    #[default]
    Robust,
}

/// The sensor and encoding noise assumed by the robust merge, in units that do not depend on
/// the response's arbitrary scale: electrons at full scale (the saturation code) and codes.
#[derive(Clone, Debug, PartialEq)]
pub struct NoiseModel {
    /// Photo-electrons collected at full scale (the saturation code), e-; sets the shot-noise
    /// gain `g = full scale / full_well_electrons`. Typical at base ISO: 5 000 .. 40 000.
    pub full_well_electrons: f32,
    /// Read noise, e- rms (typical 2 .. 10).
    pub read_noise_electrons: f32,
    /// Error of the codes themselves, codes rms of the file's depth: quantisation (0.29) plus
    /// JPEG compression (about 1 at quality 90).
    pub code_sigma: f32,
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self { full_well_electrons: 10_000.0, read_noise_electrons: 5.0, code_sigma: 1.0 }
    }
}

/// Settings of [`merge`].
#[derive(Clone, Debug, PartialEq)]
pub struct MergeSettings {
    /// Which merge runs.
    pub mode: MergeMode,
    /// 8-bit code at or above which a sample is saturated (16-bit: `code * 257`); robust mode
    /// drops such brackets, both modes flag pixels saturated in every bracket.
    pub saturation_code: u8,
    /// Noise model of the robust mode's weights.
    pub noise: NoiseModel,
}

impl Default for MergeSettings {
    fn default() -> Self {
        Self { mode: MergeMode::Robust, saturation_code: SATURATION_CODE, noise: NoiseModel::default() }
    }
}

impl MergeSettings {
    /// Default settings for `mode`.
    pub fn mode(mode: MergeMode) -> Self {
        Self { mode, ..Self::default() }
    }
}

/// A merged linear radiance image and what the merge could not recover.
#[derive(Clone, Debug, PartialEq)]
pub struct Merged {
    /// Linear radiance, response units per unit of relative exposure (seconds at ISO 100
    /// through f/1); clipped pixels hold the darkest bracket's estimate (a lower bound).
    pub image: RgbImage,
    /// Pixels saturated in every bracket that covers them (no radiance recovered).
    pub clipped: Mask,
    /// Number of `true` pixels in `clipped`.
    pub clipped_pixels: usize,
    /// The mode that ran.
    pub mode: MergeMode,
    /// Things a photographer should know (clipped pixels, white balance), in words.
    pub warnings: Vec<String>,
}

/// OpenCV's triangle weight of 8-bit code `z` (`z + 1` below 128, `256 - z` from 128: 1 at
/// both ends, opencv/opencv issue 24966).
pub fn debevec_weight(z: u8) -> f32 {
    if z < 128 {
        f32::from(z) + 1.0
    } else {
        256.0 - f32::from(z)
    }
}

/// Merges `set` into linear radiance. 8-bit brackets need a `response` in robust mode; debevec
/// mode falls back to OpenCV's linear one when none is given. 16-bit brackets are linear, merge
/// in robust mode only and ignore `response`.
pub fn merge(set: &BracketSet, response: Option<&Response>, settings: &MergeSettings) -> Result<Merged> {
    check_settings(settings)?;
    let (w, h) = (set.width(), set.height());
    let mut image = RgbImage::new(w, h);
    let mut clipped = Mask::filled(w, h, false);
    let sat = usize::from(set.depth().saturation(settings.saturation_code));
    let clipped_pixels = match (settings.mode, set.depth()) {
        (MergeMode::Debevec, BitDepth::Sixteen) => {
            return Err(Error::invalid(
                &set.brackets()[0].path,
                "debevec mode reproduces OpenCV's 8-bit MergeDebevec; merge 16-bit brackets in robust mode",
            ))
        }
        (MergeMode::Debevec, BitDepth::Eight) => {
            let fallback;
            let response = match response {
                Some(r) => r,
                None => {
                    fallback = Response::opencv_linear();
                    &fallback
                }
            };
            let tables = debevec_tables(set, response);
            let codes: Vec<&[u8]> = set.brackets().iter().filter_map(Bracket::codes_u8).collect();
            run_rows(set, &codes, &mut image, &mut clipped, |ctx, out, clip| debevec_row(ctx, &tables, sat, out, clip))
        }
        (MergeMode::Robust, BitDepth::Eight) => {
            let response = response.ok_or_else(|| {
                Error::Usage("8-bit brackets need a response curve: recover one (calibrate_response) or load one from calib/".into())
            })?;
            let linear: Vec<[f32; 3]> = response.values().to_vec();
            let tables = robust_tables(set, &linear, settings);
            let codes: Vec<&[u8]> = set.brackets().iter().filter_map(Bracket::codes_u8).collect();
            run_rows(set, &codes, &mut image, &mut clipped, |ctx, out, clip| robust_row(ctx, &tables, sat, out, clip))
        }
        (MergeMode::Robust, BitDepth::Sixteen) => {
            let linear: Vec<[f32; 3]> = (0..=u16::MAX).map(|z| [f32::from(z) / 65535.0; 3]).collect();
            let tables = robust_tables(set, &linear, settings);
            let codes: Vec<&[u16]> = set
                .brackets()
                .iter()
                .filter_map(|b| match &b.codes {
                    Codes::Sixteen(v) => Some(v.as_slice()),
                    Codes::Eight(_) => None,
                })
                .collect();
            run_rows(set, &codes, &mut image, &mut clipped, |ctx, out, clip| robust_row(ctx, &tables, sat, out, clip))
        }
    };
    let mut warnings: Vec<String> = set.warnings().to_vec();
    if clipped_pixels > 0 {
        let darkest = &set.brackets()[0];
        warnings.push(format!(
            "{clipped_pixels} pixels ({:.3}%) are saturated in every bracket, even the darkest ({}): their values are lower bounds, not radiance; add a shorter exposure to recover them",
            100.0 * clipped_pixels as f64 / (w * h) as f64,
            darkest.name()
        ));
    }
    Ok(Merged { image, clipped, clipped_pixels, mode: settings.mode, warnings })
}

fn check_settings(s: &MergeSettings) -> Result<()> {
    let n = &s.noise;
    if !(n.full_well_electrons.is_finite() && n.full_well_electrons > 0.0) {
        return Err(Error::Usage(format!("full_well_electrons must be positive, got {}", n.full_well_electrons)));
    }
    for (name, v) in [
        ("read_noise_electrons", n.read_noise_electrons),
        ("code_sigma", n.code_sigma),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(Error::Usage(format!("{name} must be finite and non-negative, got {v}")));
        }
    }
    if s.saturation_code < 2 {
        return Err(Error::Usage(format!("saturation_code must be at least 2, got {}", s.saturation_code)));
    }
    Ok(())
}

/// What a row kernel needs about one output row: each bracket's source row (`None` when the
/// bracket's offset moves it off this row) and column offset.
struct RowCtx<'a, T> {
    width: usize,
    rows: Vec<Option<&'a [T]>>,
    dx: Vec<isize>,
}

impl<T: Copy + Into<usize>> RowCtx<'_, T> {
    /// Every bracket covers the whole row unshifted (no alignment offsets): the fast path.
    fn plain(&self) -> Option<Vec<&[T]>> {
        if self.dx.iter().any(|&d| d != 0) {
            return None;
        }
        self.rows.iter().copied().collect()
    }

    /// The codes bracket `i` has for output column `x`, if it covers it.
    #[inline(always)]
    fn pixel(&self, i: usize, x: usize) -> Option<[usize; 3]> {
        let row = self.rows[i]?;
        let sx = x as isize - self.dx[i];
        if sx < 0 || sx as usize >= self.width {
            return None;
        }
        let s = 3 * sx as usize;
        Some([row[s].into(), row[s + 1].into(), row[s + 2].into()])
    }

}

/// Access to the brackets' codes along one output row: `get(i, x)` is bracket `i`'s
/// `[r, g, b]` at output column `x`, `None` where it does not cover it. Kernels are generic
/// over it, so the common unshifted case compiles without coverage checks.
trait Pixels {
    fn get(&self, i: usize, x: usize) -> Option<[usize; 3]>;
}

/// Unshifted brackets, all covering the row.
struct Plain<'a, T>(Vec<&'a [T]>);

impl<T: Copy + Into<usize>> Pixels for Plain<'_, T> {
    #[inline(always)]
    fn get(&self, i: usize, x: usize) -> Option<[usize; 3]> {
        let p = &self.0[i][3 * x..3 * x + 3];
        Some([p[0].into(), p[1].into(), p[2].into()])
    }
}

/// Brackets with alignment offsets.
struct Shifted<'r, 'a, T>(&'r RowCtx<'a, T>);

impl<T: Copy + Into<usize>> Pixels for Shifted<'_, '_, T> {
    #[inline(always)]
    fn get(&self, i: usize, x: usize) -> Option<[usize; 3]> {
        self.0.pixel(i, x)
    }
}

/// Runs `kernel` over every output row in parallel; returns the number of clipped pixels.
fn run_rows<T: Copy + Sync>(
    set: &BracketSet,
    codes: &[&[T]],
    image: &mut RgbImage,
    clipped: &mut Mask,
    kernel: impl Fn(&RowCtx<'_, T>, &mut [[f32; 3]], &mut [bool]) -> usize + Sync,
) -> usize {
    let (w, h) = (set.width(), set.height());
    let offsets: Vec<(isize, isize)> = set.brackets().iter().map(|b| (b.offset.0 as isize, b.offset.1 as isize)).collect();
    image
        .pixels
        .par_chunks_mut(w)
        .zip(clipped.inside.par_chunks_mut(w))
        .enumerate()
        .map(|(y, (out, clip))| {
            let rows = codes
                .iter()
                .zip(&offsets)
                .map(|(c, &(_, dy))| {
                    let sy = y as isize - dy;
                    (sy >= 0 && (sy as usize) < h).then(|| &c[3 * w * sy as usize..3 * w * (sy as usize + 1)])
                })
                .collect();
            let ctx = RowCtx { width: w, rows, dx: offsets.iter().map(|o| o.0).collect() };
            kernel(&ctx, out, clip)
        })
        .sum()
}

/// Per-bracket tables of the debevec mode: `ln E_c(z) - ln t_i` at `[z * 3 + c]`, and the
/// triangle weight per code.
struct DebevecTables {
    log: Vec<Vec<f32>>,
    weight: [f32; 256],
}

fn debevec_tables(set: &BracketSet, response: &Response) -> DebevecTables {
    // OpenCV works in f32 throughout: ln of the f32 response and of the f32 times.
    let log = set
        .relative_exposures()
        .iter()
        .map(|&t| {
            let ln_t = (t as f32).ln();
            response.values().iter().flat_map(|v| v.map(|e| e.ln() - ln_t)).collect()
        })
        .collect();
    DebevecTables { log, weight: std::array::from_fn(|z| debevec_weight(z as u8)) }
}

fn debevec_row(ctx: &RowCtx<'_, u8>, t: &DebevecTables, sat: usize, out: &mut [[f32; 3]], clip: &mut [bool]) -> usize {
    let clipped = match ctx.plain() {
        Some(rows) => debevec_pixels(&Plain(rows), t, sat, out, clip),
        None => debevec_pixels(&Shifted(ctx), t, sat, out, clip),
    };
    // The log-domain means are in; one vectorisable exp pass over the row.
    for v in out.as_flattened_mut() {
        *v = exp_f32(*v);
    }
    clipped
}

/// The debevec mode's log-domain weighted means along one row (exponentiated by the caller).
#[inline(always)]
fn debevec_pixels(px: &impl Pixels, t: &DebevecTables, sat: usize, out: &mut [[f32; 3]], clip: &mut [bool]) -> usize {
    let mut clipped = 0;
    for (x, (o, c)) in out.iter_mut().zip(clip.iter_mut()).enumerate() {
        let (mut sum, mut wsum, mut usable) = ([0f32; 3], 0f32, false);
        for (i, log) in t.log.iter().enumerate() {
            let Some(z) = px.get(i, x) else { continue };
            usable |= z[0].max(z[1]).max(z[2]) < sat;
            let w = (t.weight[z[0]] + t.weight[z[1]] + t.weight[z[2]]) / 3.0;
            for k in 0..3 {
                sum[k] += w * log[z[k] * 3 + k];
            }
            wsum += w;
        }
        *o = if wsum > 0.0 {
            let inv = 1.0 / wsum;
            sum.map(|s| s * inv)
        } else {
            [f32::NEG_INFINITY; 3]
        };
        if !usable {
            *c = true;
            clipped += 1;
        }
    }
    clipped
}

/// `e^x` for f32 within 2e-7 relative (Cody-Waite range reduction, degree-6 polynomial) on
/// [-87.3, 88.3] (radiance up to 2e38); 0 below, `e^88.3` up to 88.7 and +infinity above.
/// Written branch-free so a row of it vectorises.
#[inline(always)]
fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Round to nearest by the 1.5 * 2^23 trick (no libm call, so it vectorises).
    const MAGIC: f32 = 12_582_912.0;
    let xc = x.clamp(-87.3, 88.3);
    let n = (xc * LOG2E + MAGIC) - MAGIC;
    let r = (xc - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let scale = f32::from_bits((((n as i32) + 127) as u32) << 23);
    let y = p * scale;
    if x < -87.3 {
        0.0
    } else if x > 88.7 {
        f32::INFINITY
    } else {
        y
    }
}

/// Per-bracket tables of the robust mode: `[w E / t, w]` at `[z * 3 + c]` with the
/// inverse-variance weight `w`; each bracket's plain estimate `E / t` per code; and, for each
/// pair of brackets `j` darker than `i`, the codes of `j` from which `i` must be over full
/// scale (`E_j(z) / t_j >= E(saturation) / t_i`), at `[j * n + i]`.
struct RobustTables {
    n: usize,
    terms: Vec<Vec<[f32; 2]>>,
    estimate: Vec<Vec<[f32; 3]>>,
    over: Vec<[usize; 3]>,
}

fn robust_tables(set: &BracketSet, linear: &[[f32; 3]], s: &MergeSettings) -> RobustTables {
    let codes = linear.len();
    let sat = usize::from(set.depth().saturation(s.saturation_code)).min(codes - 1);
    let times = set.relative_exposures();
    let n = times.len();
    let t_max = times.iter().cloned().fold(f64::MIN_POSITIVE, f64::max);
    let nm = &s.noise;
    // Variance of E(z) in units of full scale squared (full scale = E at the saturation code),
    // so the weights do not depend on the response's arbitrary scale.
    let variance: Vec<[f32; 3]> = (0..codes)
        .map(|z| {
            std::array::from_fn(|c| {
                let full = linear[sat][c].max(f32::MIN_POSITIVE);
                let e = linear[z][c] / full;
                let (lo, hi) = (z.saturating_sub(1), (z + 1).min(codes - 1));
                let slope = ((linear[hi][c] - linear[lo][c]) / full / (hi - lo) as f32).abs();
                let shot = e.max(0.0) / nm.full_well_electrons;
                let read = nm.read_noise_electrons / nm.full_well_electrons;
                let code = nm.code_sigma * slope;
                (read * read + shot + code * code).max(1e-12)
            })
        })
        .collect();
    let terms = times
        .iter()
        .map(|&t| {
            let rel = (t / t_max) as f32;
            (0..codes)
                .flat_map(|z| {
                    let v = &variance[z];
                    let lin = &linear[z];
                    std::array::from_fn::<[f32; 2], 3, _>(|c| {
                        // Code 0 is black-clipped: an upper bound, counted only when every
                        // bracket is black.
                        let black = if z == 0 { 1e-6 } else { 1.0 };
                        let w = black * rel * rel / v[c];
                        [w * lin[c] / t as f32, w]
                    })
                })
                .collect()
        })
        .collect();
    let estimate: Vec<Vec<[f32; 3]>> =
        times.iter().map(|&t| linear.iter().map(|v| v.map(|e| e / t as f32)).collect()).collect();
    let mut over = vec![[usize::MAX; 3]; n * n];
    for j in 0..n {
        for i in j + 1..n {
            over[j * n + i] = std::array::from_fn(|c| {
                let full_i = linear[sat][c] / times[i] as f32;
                (0..codes).find(|&z| estimate[j][z][c] >= full_i).unwrap_or(usize::MAX)
            });
        }
    }
    RobustTables { n, terms, estimate, over }
}

fn robust_row<T: Copy + Into<usize>>(
    ctx: &RowCtx<'_, T>,
    t: &RobustTables,
    sat: usize,
    out: &mut [[f32; 3]],
    clip: &mut [bool],
) -> usize {
    match ctx.plain() {
        Some(rows) => robust_pixels(&Plain(rows), t, sat, out, clip),
        None => robust_pixels(&Shifted(ctx), t, sat, out, clip),
    }
}

/// The robust mode along one row.
#[inline(always)]
fn robust_pixels(px: &impl Pixels, t: &RobustTables, sat: usize, out: &mut [[f32; 3]], clip: &mut [bool]) -> usize {
    let mut clipped = 0;
    for (x, (o, c)) in out.iter_mut().zip(clip.iter_mut()).enumerate() {
        let (mut num, mut den) = ([0f32; 3], [0f32; 3]);
        // The last (brightest so far) bracket used and its codes; the first one covering.
        let mut last: Option<(usize, [usize; 3])> = None;
        let mut first: Option<(usize, [usize; 3])> = None;
        // Darkest first: the first saturated bracket ends the pixel, brighter ones are too.
        for (i, terms) in t.terms.iter().enumerate() {
            let Some(z) = px.get(i, x) else { continue };
            first.get_or_insert((i, z));
            // Saturated in any channel: drop this bracket for all channels.
            if z[0].max(z[1]).max(z[2]) >= sat {
                break;
            }
            // The darker bracket used last says this one is over full scale: a small clipped
            // highlight that JPEG dimmed below the saturation code.
            if let Some((j, zj)) = last {
                let over = &t.over[j * t.n + i];
                if zj[0] >= over[0] || zj[1] >= over[1] || zj[2] >= over[2] {
                    break;
                }
            }
            last = Some((i, z));
            for k in 0..3 {
                let [a, b] = terms[z[k] * 3 + k];
                num[k] += a;
                den[k] += b;
            }
        }
        if last.is_some() {
            *o = std::array::from_fn(|k| num[k] / den[k]);
        } else {
            // Saturated even in the darkest covering bracket: its estimate, flagged.
            if let Some((i, z)) = first {
                *o = std::array::from_fn(|k| t.estimate[i][z[k]][k]);
            }
            *c = true;
            clipped += 1;
        }
    }
    clipped
}
