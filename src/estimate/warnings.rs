//! Checks of the inputs that a photographer can act on, phrased as advice.

use super::prepare::PreparedPhoto;
use crate::render::Integrator;

/// Fewer prepared pixels than this and the colour profile is too sparse to trust.
pub const MIN_PIXELS: usize = 2000;
/// More than this fraction of pixels at the photo's maximum value means clipping.
pub const MAX_CLIPPED_FRACTION: f32 = 0.001;

/// Warnings about the prepared photo: too few pixels, clipping.
pub fn photo_warnings(p: &PreparedPhoto) -> Vec<String> {
    let mut w = Vec::new();
    if p.pixels.len() < MIN_PIXELS {
        w.push(format!(
            "mask too small: only {} pixels remain after halving (at least {MIN_PIXELS} recommended); draw a larger \
             region of interest or move closer",
            p.pixels.len()
        ));
    }
    if p.clipped_fraction > MAX_CLIPPED_FRACTION {
        w.push(format!(
            "clipped pixels: {:.2} % of the region of interest sits at the photo's maximum value; add a shorter \
             exposure to the bracket so the highlight is not saturated",
            100.0 * p.clipped_fraction
        ));
    }
    w
}

/// Warnings about the probe: no dominant light. (How well the photo determines each parameter
/// is judged from the estimate itself: `uncertainty::warnings`.)
pub fn probe_warnings(integrator: &Integrator) -> Vec<String> {
    let mut w = Vec::new();
    if integrator.environment().bright.is_empty() {
        w.push(
            "probe has no dominant light (nothing brighter than 20x its median): the brightness cue for specular \
             albedo is weak"
                .into(),
        );
    }
    w
}
