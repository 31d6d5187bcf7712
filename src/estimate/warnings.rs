//! Checks of the inputs that a photographer can act on, phrased as advice.

use super::prepare::PreparedPhoto;
use crate::image::luminance;
use crate::render::Integrator;

/// Fewer prepared pixels than this and the colour profile is too sparse to trust.
pub const MIN_PIXELS: usize = 2000;
/// More than this fraction of pixels at the photo's maximum value means clipping.
pub const MAX_CLIPPED_FRACTION: f32 = 0.001;
/// Below this chromatic spread the probe has too little colour variation (paper section 7).
pub const MIN_PROBE_COLOUR_SPREAD: f32 = 0.02;

/// Luminance-weighted spread of the probe's chromaticity (r, g)/(r+g+b) over its smooth part
/// (bright texels excluded), dimensionless: the chromatic cue the estimator relies on.
pub fn probe_colour_spread(integrator: &Integrator) -> f32 {
    let env = integrator.environment();
    let level = env.levels.iter().rev().find(|l| l.cols >= 64).unwrap_or(&env.levels[0]);
    let (mut sw, mut sr, mut sg, mut srr, mut sgg) = (0f64, 0f64, 0f64, 0f64, 0f64);
    for (c, &sa) in level.radiance.iter().zip(&level.solid_angle) {
        let s = (c[0] + c[1] + c[2]) as f64;
        if s <= 0.0 {
            continue;
        }
        let w = luminance(*c) as f64 * sa as f64;
        let (r, g) = (c[0] as f64 / s, c[1] as f64 / s);
        sw += w;
        sr += w * r;
        sg += w * g;
        srr += w * r * r;
        sgg += w * g * g;
    }
    if sw <= 0.0 {
        return 0.0;
    }
    let (mr, mg) = (sr / sw, sg / sw);
    ((srr / sw - mr * mr).max(0.0) + (sgg / sw - mg * mg).max(0.0)).sqrt() as f32
}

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

/// Warnings about the probe: too little colour variation, no dominant light.
pub fn probe_warnings(integrator: &Integrator) -> Vec<String> {
    let mut w = Vec::new();
    let spread = probe_colour_spread(integrator);
    if spread < MIN_PROBE_COLOUR_SPREAD {
        w.push(format!(
            "probe with too little colour variation (chromatic spread {spread:.3}, below {MIN_PROBE_COLOUR_SPREAD}): \
             roughness is poorly determined under grey surroundings; capture where the surroundings are colourful"
        ));
    }
    if integrator.environment().bright.is_empty() {
        w.push(
            "probe has no dominant light (nothing brighter than 20x its median): the brightness cue for specular \
             albedo is weak"
                .into(),
        );
    }
    w
}
