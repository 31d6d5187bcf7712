//! Alignment of hand-held brackets: finds the integer translation of each bracket onto the
//! middle one (the reference, as in OpenCV's `AlignMTB::process`) with OpenCV's median
//! threshold bitmaps (Ward 2003, via [`crate::cv::mtb_shift`]) and records it as the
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
    // The coarsest pyramid level (2^(max_bits - 1) times smaller) must keep enough pixels for
    // its bitmaps to mean something: at least MIN_TOP_LEVEL_PX on the short side.
    let short = w.min(h).max(1) as f64;
    let fit = ((short / MIN_TOP_LEVEL_PX).log2().floor() as i32 + 1).max(1);
    let max_bits = settings.max_bits.min(fit);
    let mut offsets = vec![(0, 0); n];
    for (i, img) in eight.iter().enumerate() {
        if i != pivot {
            offsets[i] = crate::cv::mtb_shift(&eight[pivot], img, w, h, max_bits, settings.exclude_range)?;
        }
    }
    drop(eight);
    for (i, &o) in offsets.iter().enumerate() {
        set.set_offset(i, o)?;
    }
    Ok(offsets)
}
