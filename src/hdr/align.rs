//! Alignment of hand-held brackets: finds the integer translation of each bracket onto the
//! middle one (the reference, as in OpenCV's `AlignMTB::process`), step by step through its
//! neighbours, with OpenCV's median threshold bitmaps (Ward 2003, via [`crate::cv::mtb_shift`]) and records it as the
//! bracket's [`crate::hdr::Bracket::offset`]; the merge then reads each bracket shifted, and
//! pixels a shifted bracket does not cover simply get no contribution from it (no zero fill).
//!
//! Owns translation only: rotation, lens distortion and moving objects are not handled.

use crate::error::Result;
use crate::hdr::brackets::{BracketSet, Codes};

/// Smallest short side of the coarsest MTB pyramid level, pixels (small images get fewer
/// levels, so a smaller largest shift).
pub const MIN_TOP_LEVEL_PX: f64 = 32.0;

/// Settings of [`align`] (OpenCV `AlignMTB`'s parameters).
#[derive(Clone, Debug, PartialEq)]
pub struct AlignSettings {
    /// Pyramid depth: shifts up to `2^max_bits - 1` pixels are found (OpenCV default 6: 63 px);
    /// lowered for images too small for that many levels (see [`MIN_TOP_LEVEL_PX`]).
    pub max_bits: i32,
    /// Pixels within this many grey codes of the median are ignored as noise (OpenCV default 4).
    pub exclude_range: i32,
}

impl Default for AlignSettings {
    fn default() -> Self {
        Self { max_bits: 6, exclude_range: 4 }
    }
}

/// Aligns every bracket of `set` onto its middle bracket and records the offsets; returns them
/// in the set's order (darkest first), pixels, the reference's being `(0, 0)`. A tripod set
/// comes back with zero offsets.
pub fn align(set: &mut BracketSet, settings: &AlignSettings) -> Result<Vec<(i32, i32)>> {
    let (w, h) = (set.width(), set.height());
    let n = set.brackets().len();
    let pivot = n / 2;
    // MTB wants 8-bit images; 16-bit linear samples are gamma-encoded first so the dark
    // brackets keep their detail.
    let eight: Vec<std::borrow::Cow<'_, [u8]>> = set
        .brackets()
        .iter()
        .map(|b| match &b.codes {
            Codes::Eight(v) => std::borrow::Cow::Borrowed(v.as_slice()),
            Codes::Sixteen(v) => {
                let lut: Vec<u8> =
                    (0..=u16::MAX).map(|z| ((f32::from(z) / 65535.0).powf(1.0 / 2.2) * 255.0).round() as u8).collect();
                std::borrow::Cow::Owned(v.iter().map(|&z| lut[usize::from(z)]).collect())
            }
        })
        .collect();
    // Large frames are aligned on a box-averaged copy of at most ALIGN_MAX_SIDE pixels (the
    // shifts scaled back: within half the factor of the full-resolution shift, far below what
    // the estimator, working at 1/8 of a 24-megapixel frame, can see).
    let factor = w.max(h).div_ceil(ALIGN_MAX_SIDE).max(1);
    let eight: Vec<std::borrow::Cow<'_, [u8]>> =
        if factor > 1 { eight.iter().map(|img| std::borrow::Cow::Owned(box_shrink(img, w, h, factor))).collect() } else { eight };
    let (w, h) = if factor > 1 { (w / factor, h / factor) } else { (w, h) };
    // The coarsest pyramid level (2^(max_bits - 1) times smaller) must keep enough pixels for
    // its bitmaps to mean something: at least MIN_TOP_LEVEL_PX on the short side.
    let short = w.min(h).max(1) as f64;
    let fit = ((short / MIN_TOP_LEVEL_PX).log2().floor() as i32 + 1).max(1);
    let max_bits = settings.max_bits.min(fit);
    // Each bracket is aligned onto its neighbour towards the pivot (neighbours differ by one
    // exposure step, so their bitmaps agree best) and the shifts accumulate. A shift is kept
    // only when it makes the two bitmaps clearly more alike than no shift: MTB on a nearly
    // black or nearly white bracket returns arbitrary shifts.
    let greys: Vec<Vec<u8>> = eight.iter().map(|img| grey(img)).collect();
    let mut offsets = vec![(0, 0); n];
    let order: Vec<usize> = (0..pivot).rev().chain(pivot + 1..n).collect();
    for i in order {
        let towards = if i < pivot { i + 1 } else { i - 1 };
        let shift = crate::cv::mtb_shift(&eight[towards], &eight[i], w, h, max_bits, settings.exclude_range)?;
        let step = if shift != (0, 0) {
            let at_zero = bitmap_disagreement(&greys[towards], &greys[i], w, h, (0, 0), settings.exclude_range);
            let at_shift = bitmap_disagreement(&greys[towards], &greys[i], w, h, shift, settings.exclude_range);
            match (at_zero, at_shift) {
                (Some(z), Some(s)) if s < ACCEPT_RATIO * z => shift,
                _ => (0, 0),
            }
        } else {
            (0, 0)
        };
        let base = offsets[towards];
        let f = factor as i32;
        offsets[i] = (base.0 + step.0 * f, base.1 + step.1 * f);
    }
    drop(eight);
    for (i, &o) in offsets.iter().enumerate() {
        set.set_offset(i, o)?;
    }
    Ok(offsets)
}

/// Longest side, pixels, of the copy alignment runs on.
pub const ALIGN_MAX_SIDE: usize = 2048;

/// Interleaved 8-bit RGB `w x h` shrunk by the whole factor `k` (mean of each k x k block,
/// partial blocks dropped).
fn box_shrink(rgb: &[u8], w: usize, h: usize, k: usize) -> Vec<u8> {
    let (sw, sh) = (w / k, h / k);
    let mut out = vec![0u8; sw * sh * 3];
    let n = (k * k) as u32;
    for y in 0..sh {
        for x in 0..sw {
            let mut acc = [0u32; 3];
            for dy in 0..k {
                let row = ((y * k + dy) * w + x * k) * 3;
                for px in rgb[row..row + k * 3].chunks_exact(3) {
                    (0..3).for_each(|c| acc[c] += u32::from(px[c]));
                }
            }
            for c in 0..3 {
                out[(y * sw + x) * 3 + c] = ((acc[c] + n / 2) / n) as u8;
            }
        }
    }
    out
}

/// A shift is kept when its bitmaps disagree on fewer than this fraction of the pixels that
/// disagree without it.
pub const ACCEPT_RATIO: f64 = 0.8;

/// Rec.601 luma of interleaved 8-bit RGB, as OpenCV's `COLOR_RGB2GRAY` rounds it.
fn grey(rgb: &[u8]) -> Vec<u8> {
    rgb.chunks_exact(3)
        .map(|p| ((299 * u32::from(p[0]) + 587 * u32::from(p[1]) + 114 * u32::from(p[2]) + 500) / 1000) as u8)
        .collect()
}

/// Fraction of pixels (every 2nd row and column) whose median-threshold bits differ between
/// `reference` and `moving` read at `shift` (`moving` pixel `(x - dx, y - dy)` against
/// `reference` `(x, y)`), ignoring pixels within `exclude` codes of either image's median;
/// `None` when fewer than 1 % of the pixels are usable (a bracket that is nearly flat).
fn bitmap_disagreement(reference: &[u8], moving: &[u8], w: usize, h: usize, shift: (i32, i32), exclude: i32) -> Option<f64> {
    let median = |g: &[u8]| -> i32 {
        let mut hist = [0usize; 256];
        g.iter().for_each(|&v| hist[usize::from(v)] += 1);
        let mut acc = 0;
        for (v, &c) in hist.iter().enumerate() {
            acc += c;
            if acc * 2 >= g.len() {
                return v as i32;
            }
        }
        255
    };
    let (m0, m1) = (median(reference), median(moving));
    let (mut usable, mut differ, mut visited) = (0usize, 0usize, 0usize);
    for y in (0..h).step_by(2) {
        let sy = y as i64 - i64::from(shift.1);
        if sy < 0 || sy >= h as i64 {
            continue;
        }
        for x in (0..w).step_by(2) {
            let sx = x as i64 - i64::from(shift.0);
            if sx < 0 || sx >= w as i64 {
                continue;
            }
            visited += 1;
            let a = i32::from(reference[y * w + x]);
            let b = i32::from(moving[sy as usize * w + sx as usize]);
            if (a - m0).abs() <= exclude || (b - m1).abs() <= exclude {
                continue;
            }
            usable += 1;
            if (a > m0) != (b > m1) {
                differ += 1;
            }
        }
    }
    (usable * 100 >= visited.max(1)).then(|| differ as f64 / usable as f64)
}
