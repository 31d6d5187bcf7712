//! Photo preprocessing of paper section 3.1: bilateral filter (OpenCV) then halving; the mask
//! follows (a halved pixel is inside only when all four of its source pixels are). Also the
//! photo's noise level and the checks a photographer can act on (clipping, mask size).

use crate::cv;
use crate::error::{Error, Result};
use crate::image::{luminance, median_in_place, Mask, RgbImage};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// How the photo is prefiltered; recorded in material.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrefilterParams {
    /// Bilateral filter diameter in pixels (OpenCV `d`).
    pub diameter: i32,
    /// Spatial Gaussian sigma, pixels.
    pub sigma_space_px: f32,
    /// Range sigma as a multiple of the photo's noise level in sqrt-radiance units. The filter
    /// runs on sqrt(radiance), where shot noise has the same spread at every brightness.
    pub sigma_color_over_noise: f32,
    /// Halve the resolution after filtering (the paper does).
    pub halve: bool,
}

impl Default for PrefilterParams {
    fn default() -> Self {
        Self { diameter: 5, sigma_space_px: 1.5, sigma_color_over_noise: 3.0, halve: true }
    }
}

/// The photo as the estimator sees it.
#[derive(Clone, Debug)]
pub struct PreparedPhoto {
    /// Filtered (and halved) photo, linear radiance, >= 0 and finite inside the mask.
    pub image: RgbImage,
    /// Mask at the prepared resolution.
    pub mask: Mask,
    /// Colours of the pixels inside the mask, row-major.
    pub pixels: Vec<[f32; 3]>,
    /// Robust noise level of the prepared pixels in sqrt-radiance units (per channel, pooled).
    pub noise_sqrt: f32,
    /// Noise level of the unfiltered photo in sqrt-radiance units.
    pub raw_noise_sqrt: f32,
    /// Fraction of in-mask input pixels that look clipped (at the photo's maximum value).
    pub clipped_fraction: f32,
    /// Scale from prepared pixels to input pixels (2 when halved).
    pub scale: usize,
}

/// Noise level in sqrt-radiance units from horizontal neighbour differences inside the mask:
/// 1.4826 * median |T(x) - T(x+1)| / sqrt(2), T = sqrt.
pub fn noise_sqrt(image: &RgbImage, mask: &Mask) -> f32 {
    let mut d = Vec::new();
    for y in 0..image.height {
        for x in 0..image.width.saturating_sub(1) {
            let i = y * image.width + x;
            if mask.inside[i] && mask.inside[i + 1] {
                let (a, b) = (image.pixels[i], image.pixels[i + 1]);
                for k in 0..3 {
                    d.push((a[k].max(0.0).sqrt() - b[k].max(0.0).sqrt()).abs());
                }
            }
        }
    }
    let Some(med) = median_in_place(&mut d) else { return 0.0 };
    1.4826 * med / std::f32::consts::SQRT_2
}

/// Validates the photo against its mask and prefilters it. `photo_path` names the file in errors.
pub fn prepare(photo: &RgbImage, mask: &Mask, params: &PrefilterParams, photo_path: &Path) -> Result<PreparedPhoto> {
    if (photo.width, photo.height) != (mask.width, mask.height) {
        return Err(Error::invalid(
            photo_path,
            format!(
                "the photo is {}x{} but the mask is {}x{}: they must be the same size",
                photo.width, photo.height, mask.width, mask.height
            ),
        ));
    }
    let inside = mask.count();
    if inside == 0 {
        return Err(Error::invalid(photo_path, "the mask selects no pixel of the photo (it is empty)"));
    }
    let mut bad = 0usize;
    let mut max_value = 0.0f32;
    for (p, &m) in photo.pixels.iter().zip(&mask.inside) {
        if !m {
            continue;
        }
        for &c in p {
            if !c.is_finite() {
                bad += 1;
            } else {
                max_value = max_value.max(c);
            }
        }
    }
    if bad > 0 {
        return Err(Error::invalid(
            photo_path,
            format!("{bad} channel values inside the mask are NaN or infinite; the photo's radiance must be finite"),
        ));
    }
    // Slightly negative values are noise around zero and are clamped; many negative pixels
    // mean the file is not linear radiance.
    let mut sane = photo.clone();
    let mut neg_lum = 0usize;
    for (p, &m) in sane.pixels.iter_mut().zip(&mask.inside) {
        if !m {
            *p = [0.0; 3];
            continue;
        }
        if luminance(*p) < 0.0 {
            neg_lum += 1;
        }
        for c in p.iter_mut() {
            *c = c.max(0.0);
        }
    }
    if neg_lum * 20 > inside {
        return Err(Error::invalid(
            photo_path,
            format!("{neg_lum} of {inside} pixels inside the mask have negative radiance; is this a linear HDR photo?"),
        ));
    }
    if max_value <= 0.0 {
        return Err(Error::invalid(
            photo_path,
            "the photo is black inside the mask: no radiance to estimate from (check the exposure and the mask)",
        ));
    }
    let clipped = sane
        .pixels
        .iter()
        .zip(&mask.inside)
        .filter(|(p, &m)| m && p.iter().any(|&c| c >= max_value * 0.9999))
        .count();
    let clipped_fraction = if max_value > 0.0 { clipped as f32 / inside as f32 } else { 0.0 };
    let raw_noise = noise_sqrt(&sane, mask);
    // Bilateral filter on sqrt(radiance).
    let mut t = sane.clone();
    t.pixels.iter_mut().for_each(|p| p.iter_mut().for_each(|c| *c = c.sqrt()));
    let sigma_color = (params.sigma_color_over_noise * raw_noise).max(1e-6);
    let filtered = cv::bilateral_filter(&t, params.diameter, sigma_color, params.sigma_space_px)?;
    let mut lin = filtered;
    lin.pixels.iter_mut().for_each(|p| p.iter_mut().for_each(|c| *c = c.max(0.0) * c.max(0.0)));
    let (image, mask_out, scale) = if params.halve && photo.width >= 2 && photo.height >= 2 {
        let half = cv::downsample_half(&lin)?;
        (half, mask.shrink_all(2), 2)
    } else {
        (lin, mask.clone(), 1)
    };
    let pixels: Vec<[f32; 3]> = image
        .pixels
        .iter()
        .zip(&mask_out.inside)
        .filter(|(_, &m)| m)
        .map(|(p, _)| *p)
        .collect();
    if pixels.is_empty() {
        return Err(Error::invalid(
            photo_path,
            format!("the mask keeps only {inside} scattered pixels, none left after halving; draw a larger region"),
        ));
    }
    let noise = noise_sqrt(&image, &mask_out);
    Ok(PreparedPhoto {
        image,
        mask: mask_out,
        pixels,
        noise_sqrt: noise,
        raw_noise_sqrt: raw_noise,
        clipped_fraction,
        scale,
    })
}
