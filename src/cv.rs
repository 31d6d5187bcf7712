//! The one place swatch calls OpenCV: conversion between [`RgbImage`] and `Mat`, and the
//! image filters built on it (edge-preserving bilateral filter, 2x area downsampling).
//!
//! Images cross into OpenCV as continuous `CV_32FC3` mats with the channels kept in swatch's
//! R, G, B order (no BGR swap): the operations here treat the three channels alike, so the
//! order does not matter to them, and it keeps a round trip free of surprises. Arguments are
//! validated here and reported as [`Error::Usage`] in swatch's terms, rather than surfacing as
//! OpenCV exceptions.

use opencv::core::{self, Mat, MatTraitConst as _, MatTraitConstManual as _, MatTraitManual as _};
use opencv::core::{Scalar, Size, Vec3f};
use opencv::imgproc;

use crate::error::{Error, Result};
use crate::image::RgbImage;

/// Copies `img` into a new continuous `CV_32FC3` `Mat` (rows = height), channels in R, G, B order.
pub fn to_mat(img: &RgbImage) -> Result<Mat> {
    let (rows, cols) = mat_dims(img)?;
    let mut mat = Mat::new_rows_cols_with_default(rows, cols, core::CV_32FC3, Scalar::all(0.0))
        .map_err(Error::cv("Mat::new"))?;
    let data = mat.data_typed_mut::<Vec3f>().map_err(Error::cv("Mat::data_typed_mut"))?;
    for (dst, src) in data.iter_mut().zip(&img.pixels) {
        *dst = Vec3f::from(*src);
    }
    Ok(mat)
}

/// Copies a `Mat` back into an [`RgbImage`], checking it is a continuous 2-D `CV_32FC3` mat
/// (channel order is taken as R, G, B, as [`to_mat`] writes it).
pub fn from_mat(mat: &Mat) -> Result<RgbImage> {
    if mat.typ() != core::CV_32FC3 || mat.dims() != 2 {
        return Err(Error::Usage(format!(
            "expected a 2-D CV_32FC3 Mat, got type {} with {} dimensions",
            core::type_to_string(mat.typ()).unwrap_or_else(|_| mat.typ().to_string()),
            mat.dims()
        )));
    }
    if !mat.is_continuous() {
        return Err(Error::Usage("expected a continuous Mat".into()));
    }
    let (width, height) = (usize::try_from(mat.cols()), usize::try_from(mat.rows()));
    let (Ok(width), Ok(height)) = (width, height) else {
        return Err(Error::Usage(format!("Mat has negative size {}x{}", mat.cols(), mat.rows())));
    };
    let data = mat.data_typed::<Vec3f>().map_err(Error::cv("Mat::data_typed"))?;
    if data.len() != width * height {
        return Err(Error::Usage(format!(
            "Mat holds {} pixels, expected {width}x{height}",
            data.len()
        )));
    }
    Ok(RgbImage::from_pixels(width, height, data.iter().map(|v| v.0).collect()))
}

/// Edge-preserving smoothing: OpenCV `bilateralFilter` with neighbourhood `diameter` (pixels,
/// at least 1), range sigma `sigma_color` (in radiance units) and spatial sigma `sigma_space`
/// (pixels), both finite and positive. Borders are mirrored without repeating the edge pixel
/// (`BORDER_REFLECT_101`: `gfedcb|abcdefgh|gfedcba`). Every pixel must be finite.
pub fn bilateral_filter(
    img: &RgbImage,
    diameter: i32,
    sigma_color: f32,
    sigma_space: f32,
) -> Result<RgbImage> {
    if diameter < 1 {
        return Err(Error::Usage(format!(
            "bilateral filter diameter must be at least 1, got {diameter}"
        )));
    }
    for (name, sigma) in [("sigma_color", sigma_color), ("sigma_space", sigma_space)] {
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(Error::Usage(format!(
                "bilateral filter {name} must be finite and positive, got {sigma}"
            )));
        }
    }
    // OpenCV's float path indexes a lookup table by colour distance; NaN or infinity would
    // index outside it.
    if let Some(i) = img.pixels.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(Error::Usage(format!(
            "bilateral filter input has a non-finite value at pixel ({}, {})",
            i % img.width,
            i / img.width
        )));
    }
    let src = to_mat(img)?;
    let mut dst = Mat::default();
    imgproc::bilateral_filter(
        &src,
        &mut dst,
        diameter,
        f64::from(sigma_color),
        f64::from(sigma_space),
        core::BORDER_REFLECT_101,
    )
    .map_err(Error::cv("bilateralFilter"))?;
    from_mat(&dst)
}

/// Halves the resolution to `(width / 2, height / 2)` (rounded down) with OpenCV `resize`,
/// `INTER_AREA` (each output pixel is the area-weighted mean of the input it covers); the
/// image must be at least 2x2.
pub fn downsample_half(img: &RgbImage) -> Result<RgbImage> {
    let (w, h) = (img.width / 2, img.height / 2);
    if w == 0 || h == 0 {
        return Err(Error::Usage(format!(
            "cannot halve a {}x{} image: it must be at least 2x2",
            img.width, img.height
        )));
    }
    let src = to_mat(img)?;
    let mut dst = Mat::default();
    // w and h are below the source's i32 dimensions, checked by to_mat.
    let size = Size::new(w as i32, h as i32);
    imgproc::resize(&src, &mut dst, size, 0.0, 0.0, imgproc::INTER_AREA)
        .map_err(Error::cv("resize"))?;
    from_mat(&dst)
}

/// `(rows, cols)` of `img` as OpenCV wants them: non-empty, consistent, each fitting in `i32`.
fn mat_dims(img: &RgbImage) -> Result<(i32, i32)> {
    if img.width == 0 || img.height == 0 {
        return Err(Error::Usage(format!(
            "empty {}x{} image given to OpenCV",
            img.width, img.height
        )));
    }
    if img.pixels.len() != img.width * img.height {
        return Err(Error::Usage(format!(
            "image claims {}x{} but holds {} pixels",
            img.width,
            img.height,
            img.pixels.len()
        )));
    }
    match (i32::try_from(img.height), i32::try_from(img.width)) {
        (Ok(rows), Ok(cols)) => Ok((rows, cols)),
        _ => {
            Err(Error::Usage(format!("image {}x{} is too large for OpenCV", img.width, img.height)))
        }
    }
}
