//! The one place swatch calls OpenCV: conversion between [`RgbImage`] and `Mat`, the image
//! filters built on it (edge-preserving bilateral filter, 2x area downsampling), and the HDR
//! photo-module calls the merge stage builds on (`CalibrateDebevec`, `MergeDebevec` as the
//! reference merge, `AlignMTB`), resizing, connected regions (the estimator's departure
//! evidence), and the chart stage's ColorChecker detector (`mcc`)
//! and perspective transform.
//!
//! Images cross into OpenCV as continuous `CV_32FC3` mats with the channels kept in swatch's
//! R, G, B order (no BGR swap): the operations here treat the three channels alike, so the
//! order does not matter to them, and it keeps a round trip free of surprises. Arguments are
//! validated here and reported as [`Error::Usage`] in swatch's terms, rather than surfacing as
//! OpenCV exceptions.

use opencv::core::{self, Mat, MatTraitConst as _, MatTraitConstManual as _, MatTraitManual as _};
use opencv::boxed_ref::BoxedRef;
use opencv::core::{Scalar, Size, Vec3b, Vec3f, Vector};
use opencv::imgproc;
use opencv::mcc::{self, MCC_CCheckerDetectorTrait as _, MCC_CCheckerTrait as _};
use opencv::photo::{self, AlignMTBTrait as _, MergeDebevecTrait as _};
use opencv::prelude::CalibrateCRFTrait as _;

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

/// Borrows interleaved 8-bit R, G, B samples (`width * height * 3` bytes, row-major) as a
/// `CV_8UC3` `Mat` without copying.
fn rgb8_mat(data: &[u8], width: usize, height: usize) -> Result<BoxedRef<'_, Mat>> {
    let (rows, cols) = dims(width, height)?;
    if data.len() != width * height * 3 {
        return Err(Error::Usage(format!(
            "8-bit RGB image claims {width}x{height} but holds {} bytes",
            data.len()
        )));
    }
    Mat::new_rows_cols_with_bytes::<Vec3b>(rows, cols, data).map_err(Error::cv("Mat::new_rows_cols_with_bytes"))
}

/// `(rows, cols)` for OpenCV: non-empty and fitting in `i32`.
fn dims(width: usize, height: usize) -> Result<(i32, i32)> {
    if width == 0 || height == 0 {
        return Err(Error::Usage(format!("empty {width}x{height} image given to OpenCV")));
    }
    match (i32::try_from(height), i32::try_from(width)) {
        (Ok(rows), Ok(cols)) => Ok((rows, cols)),
        _ => Err(Error::Usage(format!("image {width}x{height} is too large for OpenCV"))),
    }
}

/// A stack of same-size 8-bit RGB exposures and their exposure times, borrowed for OpenCV's
/// photo module.
fn exposure_stack<'a>(
    images: &[&'a [u8]],
    width: usize,
    height: usize,
    times: &[f32],
) -> Result<Vector<BoxedRef<'a, Mat>>> {
    if images.len() != times.len() {
        return Err(Error::Usage(format!("{} images but {} exposure times", images.len(), times.len())));
    }
    if images.is_empty() {
        return Err(Error::Usage("no images given to OpenCV".into()));
    }
    if let Some(t) = times.iter().find(|t| !(t.is_finite() && **t > 0.0)) {
        return Err(Error::Usage(format!("exposure times must be finite and positive, got {t}")));
    }
    let mut stack = Vector::<BoxedRef<'a, Mat>>::new();
    for img in images {
        stack.push(rgb8_mat(img, width, height)?);
    }
    Ok(stack)
}

/// OpenCV `CalibrateDebevec`: recovers the camera response (linear value, up to one scale per
/// channel that puts code 128 at 1, for each 8-bit code 0..=255) from 8-bit RGB exposures of
/// one static scene (`width * height * 3` bytes each, R, G, B interleaved) and their exposure
/// times (any consistent unit; only ratios matter). `samples` pixel locations on a grid (or
/// random ones when `random`), smoothness weight `lambda` (OpenCV's defaults: 70, 10, false).
/// Channels are solved independently, so their order does not matter.
pub fn calibrate_debevec(
    images: &[&[u8]],
    width: usize,
    height: usize,
    times: &[f32],
    samples: i32,
    lambda: f32,
    random: bool,
) -> Result<Vec<[f32; 3]>> {
    if samples < 1 || !(lambda.is_finite() && lambda >= 0.0) {
        return Err(Error::Usage(format!(
            "CalibrateDebevec needs samples >= 1 and a finite lambda >= 0, got {samples} and {lambda}"
        )));
    }
    let stack = exposure_stack(images, width, height, times)?;
    let times_mat = Mat::from_slice(times).map_err(Error::cv("Mat::from_slice"))?;
    let mut calibrate =
        photo::create_calibrate_debevec(samples, lambda, random).map_err(Error::cv("createCalibrateDebevec"))?;
    let mut response = Mat::default();
    calibrate.process(&stack, &mut response, &times_mat).map_err(Error::cv("CalibrateDebevec::process"))?;
    if response.typ() != core::CV_32FC3 || response.total() != 256 || !response.is_continuous() {
        return Err(Error::Usage(format!(
            "CalibrateDebevec returned a {}-entry response of type {}, expected 256 CV_32FC3",
            response.total(),
            response.typ()
        )));
    }
    let data = response.data_typed::<Vec3f>().map_err(Error::cv("Mat::data_typed"))?;
    Ok(data.iter().map(|v| v.0).collect())
}

/// OpenCV `MergeDebevec` (swatch's reference for its own merge): 8-bit RGB exposures, their
/// exposure times and a 256-entry response (linear value per code and channel, as
/// [`calibrate_debevec`] returns) to linear radiance in response units per time unit.
pub fn merge_debevec(
    images: &[&[u8]],
    width: usize,
    height: usize,
    times: &[f32],
    response: &[[f32; 3]],
) -> Result<RgbImage> {
    if response.len() != 256 {
        return Err(Error::Usage(format!("a response needs 256 entries, got {}", response.len())));
    }
    let stack = exposure_stack(images, width, height, times)?;
    let times_mat = Mat::from_slice(times).map_err(Error::cv("Mat::from_slice"))?;
    let table: Vec<Vec3f> = response.iter().map(|v| Vec3f::from(*v)).collect();
    let response_mat =
        Mat::new_rows_cols_with_data(256, 1, &table).map_err(Error::cv("Mat::new_rows_cols_with_data"))?;
    let mut merge = photo::create_merge_debevec().map_err(Error::cv("createMergeDebevec"))?;
    let mut hdr = Mat::default();
    merge
        .process_with_response(&stack, &mut hdr, &times_mat, &response_mat)
        .map_err(Error::cv("MergeDebevec::process"))?;
    from_mat(&hdr)
}

/// OpenCV `AlignMTB::calculateShift` on the grey (Rec.601 luma) versions of two 8-bit RGB
/// exposures of one scene: the integer shift `(dx, dy)` in pixels that moves `moving` onto
/// `reference` (`moving` pixel `(x - dx, y - dy)` shows what `reference` shows at `(x, y)`).
/// Median threshold bitmaps make it insensitive to the exposure difference; the search covers
/// shifts up to `2^max_bits` pixels, ignoring pixels within `exclude_range` codes of the median.
pub fn mtb_shift(
    reference: &[u8],
    moving: &[u8],
    width: usize,
    height: usize,
    max_bits: i32,
    exclude_range: i32,
) -> Result<(i32, i32)> {
    if !(1..=10).contains(&max_bits) || !(0..=255).contains(&exclude_range) {
        return Err(Error::Usage(format!(
            "AlignMTB needs max_bits in 1..=10 and exclude_range in 0..=255, got {max_bits} and {exclude_range}"
        )));
    }
    let grey = |data: &[u8]| -> Result<Mat> {
        let rgb = rgb8_mat(data, width, height)?;
        let mut g = Mat::default();
        imgproc::cvt_color(&rgb, &mut g, imgproc::COLOR_RGB2GRAY, 0).map_err(Error::cv("cvtColor"))?;
        Ok(g)
    };
    let (g0, g1) = (grey(reference)?, grey(moving)?);
    let mut align =
        photo::create_align_mtb(max_bits, exclude_range, true).map_err(Error::cv("createAlignMTB"))?;
    let p = align.calculate_shift(&g0, &g1).map_err(Error::cv("AlignMTB::calculateShift"))?;
    Ok((p.x, p.y))
}

/// Resizes to `width x height` with OpenCV `resize`, `INTER_AREA` (area-weighted means when
/// shrinking); both sizes must be positive.
pub fn resize_area(img: &RgbImage, width: usize, height: usize) -> Result<RgbImage> {
    let (rows, cols) = dims(width, height)?;
    let src = to_mat(img)?;
    let mut dst = Mat::default();
    imgproc::resize(&src, &mut dst, Size::new(cols, rows), 0.0, 0.0, imgproc::INTER_AREA).map_err(Error::cv("resize"))?;
    from_mat(&dst)
}

/// Pixel counts of the 8-connected regions of `binary` (row-major, `width * height`, `true` =
/// foreground), largest first: OpenCV `connectedComponentsWithStats` (`CC_STAT_AREA`).
pub fn region_sizes(binary: &[bool], width: usize, height: usize) -> Result<Vec<usize>> {
    let (rows, cols) = dims(width, height)?;
    if binary.len() != width * height {
        return Err(Error::Usage(format!("binary image claims {width}x{height} but holds {} pixels", binary.len())));
    }
    let mut src = Mat::new_rows_cols_with_default(rows, cols, core::CV_8UC1, Scalar::all(0.0)).map_err(Error::cv("Mat::new"))?;
    let data = src.data_typed_mut::<u8>().map_err(Error::cv("Mat::data_typed_mut"))?;
    for (dst, &b) in data.iter_mut().zip(binary) {
        *dst = u8::from(b);
    }
    let (mut labels, mut stats, mut centroids) = (Mat::default(), Mat::default(), Mat::default());
    let n = imgproc::connected_components_with_stats(&src, &mut labels, &mut stats, &mut centroids, 8, core::CV_32S)
        .map_err(Error::cv("connectedComponentsWithStats"))?;
    let mut sizes = Vec::with_capacity(usize::try_from(n).unwrap_or(0));
    // Label 0 is the background.
    for label in 1..n {
        let area = *stats.at_2d::<i32>(label, imgproc::CC_STAT_AREA).map_err(Error::cv("Mat::at_2d"))?;
        sizes.push(usize::try_from(area).unwrap_or(0));
    }
    sizes.sort_unstable_by(|a, b| b.cmp(a));
    Ok(sizes)
}

/// A ColorChecker Classic found by OpenCV's `mcc` detector.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckerDetection {
    /// The chart's box corners in image pixels (x right, y down), in the detector's order.
    pub corners: [[f32; 2]; 4],
    /// The detector's fitting cost (lower is better).
    pub cost: f32,
}

/// OpenCV `mcc::CCheckerDetector::process` for one ColorChecker Classic (MCC24, no neural
/// net) on an 8-bit image given as R, G, B bytes (`width * height * 3`; swapped to OpenCV's BGR
/// here, since the detector works on colour). `None` when no chart is found.
pub fn detect_colorchecker(rgb: &[u8], width: usize, height: usize) -> Result<Option<CheckerDetection>> {
    let (rows, cols) = dims(width, height)?;
    if rgb.len() != width * height * 3 {
        return Err(Error::Usage(format!("8-bit RGB image claims {width}x{height} but holds {} bytes", rgb.len())));
    }
    let bgr: Vec<Vec3b> = rgb.chunks_exact(3).map(|p| Vec3b::from([p[2], p[1], p[0]])).collect();
    let mat = Mat::new_rows_cols_with_data(rows, cols, &bgr).map_err(Error::cv("Mat::new_rows_cols_with_data"))?;
    let mut detector = mcc::MCC_CCheckerDetector::create().map_err(Error::cv("CCheckerDetector::create"))?;
    let params = mcc::MCC_DetectorParameters::create().map_err(Error::cv("DetectorParameters::create"))?;
    let found = detector
        .process(&mat, mcc::MCC_TYPECHART::MCC24, 1, false, &params)
        .map_err(Error::cv("CCheckerDetector::process"))?;
    if !found {
        return Ok(None);
    }
    let mut checker = detector.get_best_color_checker().map_err(Error::cv("CCheckerDetector::getBestColorChecker"))?;
    let corners = checker.get_box().map_err(Error::cv("CChecker::getBox"))?;
    if corners.len() != 4 {
        return Ok(None);
    }
    let cost = checker.get_cost().map_err(Error::cv("CChecker::getCost"))?;
    let c: Vec<[f32; 2]> = corners.iter().map(|p| [p.x, p.y]).collect();
    Ok(Some(CheckerDetection { corners: [c[0], c[1], c[2], c[3]], cost }))
}

/// The 3x3 homography (row-major, OpenCV `getPerspectiveTransform`) mapping the four `from`
/// points onto the four `to` points (no three collinear).
pub fn perspective_transform(from: [[f32; 2]; 4], to: [[f32; 2]; 4]) -> Result<[[f64; 3]; 3]> {
    for q in [from, to] {
        if has_collinear_triple(q) {
            return Err(Error::Usage(format!("the quadrilateral {q:?} is degenerate (three corners in a line)")));
        }
    }
    let pts = |q: [[f32; 2]; 4]| q.map(|[x, y]| core::Point2f::new(x, y));
    let m = imgproc::get_perspective_transform_slice(pts(from), pts(to), core::DECOMP_LU)
        .map_err(Error::cv("getPerspectiveTransform"))?;
    let mut h = [[0.0f64; 3]; 3];
    for (r, row) in h.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = *m.at_2d::<f64>(r as i32, c as i32).map_err(Error::cv("Mat::at_2d"))?;
        }
    }
    if h.iter().flatten().any(|v| !v.is_finite()) {
        return Err(Error::Usage(format!("the quadrilateral {to:?} is degenerate (three corners in a line?)")));
    }
    Ok(h)
}

/// The point `(x, y)` mapped by the homography `h` (as [`perspective_transform`] returns it).
pub fn project(h: &[[f64; 3]; 3], x: f64, y: f64) -> [f64; 2] {
    let w = h[2][0] * x + h[2][1] * y + h[2][2];
    [(h[0][0] * x + h[0][1] * y + h[0][2]) / w, (h[1][0] * x + h[1][1] * y + h[1][2]) / w]
}

/// Whether three of the four points are (nearly) collinear: a triangle area below 1e-6 of the
/// squared extent of the points.
fn has_collinear_triple(q: [[f32; 2]; 4]) -> bool {
    let q = q.map(|p| p.map(f64::from));
    let extent = q.iter().flat_map(|a| q.iter().map(move |b| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2))).fold(0.0, f64::max);
    let area2 = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| ((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])).abs();
    extent.is_nan() || extent <= 0.0
        || [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)].iter().any(|&(i, j, k)| area2(q[i], q[j], q[k]) <= 1e-6 * extent)
}

/// Least-squares solution `x` of the dense system `A x = b` (`a` row-major, `rows x cols`,
/// `rows >= cols`) by OpenCV `solve` with `DECOMP_QR`.
pub fn least_squares(a: &[f64], rows: usize, cols: usize, b: &[f64]) -> Result<Vec<f64>> {
    if a.len() != rows * cols || b.len() != rows || rows < cols || cols == 0 {
        return Err(Error::Usage(format!("least squares needs a {rows}x{cols} matrix with rows >= cols and {rows} right-hand sides")));
    }
    let (r, c) = dims(cols, rows)?;
    let am = Mat::new_rows_cols_with_data(r, c, a).map_err(Error::cv("Mat::new_rows_cols_with_data"))?;
    let bm = Mat::new_rows_cols_with_data(r, 1, b).map_err(Error::cv("Mat::new_rows_cols_with_data"))?;
    let mut x = Mat::default();
    let ok = core::solve(&am, &bm, &mut x, core::DECOMP_QR).map_err(Error::cv("solve"))?;
    if !ok {
        return Err(Error::Usage("least-squares system is singular".into()));
    }
    let v = x.data_typed::<f64>().map_err(Error::cv("Mat::data_typed"))?.to_vec();
    if v.iter().any(|x| !x.is_finite()) {
        return Err(Error::Usage("least-squares solution is not finite".into()));
    }
    Ok(v)
}

/// OpenCV `PCA` of `samples` (row-major, `samples.len() / dim` rows of `dim` values): the
/// sample mean (`dim` values) and at most `max_components` principal axes (unit rows of `dim`
/// values, by decreasing variance). Used to shorten patch descriptors for nearest-neighbour
/// search; every value must be finite.
pub fn pca(samples: &[f32], dim: usize, max_components: usize) -> Result<(Vec<f32>, Vec<Vec<f32>>)> {
    if dim == 0 || samples.is_empty() || !samples.len().is_multiple_of(dim) || max_components == 0 {
        return Err(Error::Usage(format!(
            "PCA needs whole rows of {dim} values and at least one component, got {} values",
            samples.len()
        )));
    }
    if samples.iter().any(|v| !v.is_finite()) {
        return Err(Error::Usage("PCA input has a non-finite value".into()));
    }
    let rows = samples.len() / dim;
    let (Ok(r), Ok(c), Ok(k)) = (i32::try_from(rows), i32::try_from(dim), i32::try_from(max_components)) else {
        return Err(Error::Usage(format!("PCA of {rows}x{dim} samples is too large for OpenCV")));
    };
    let data = Mat::new_rows_cols_with_data(r, c, samples).map_err(Error::cv("Mat::new_rows_cols_with_data"))?;
    let pca = core::PCA::new(&data, &Mat::default(), core::PCA_Flags::DATA_AS_ROW.into(), k)
        .map_err(Error::cv("PCA"))?;
    use opencv::core::PCATraitConst as _;
    let to_f32 = |m: &Mat| -> Result<Mat> {
        let mut out = Mat::default();
        m.convert_to(&mut out, core::CV_32F, 1.0, 0.0).map_err(Error::cv("Mat::convert_to"))?;
        Ok(out)
    };
    let mean = to_f32(&pca.mean())?;
    let vectors = to_f32(&pca.eigenvectors())?;
    let mean: Vec<f32> = mean.data_typed::<f32>().map_err(Error::cv("Mat::data_typed"))?.to_vec();
    let flat = vectors.data_typed::<f32>().map_err(Error::cv("Mat::data_typed"))?;
    if mean.len() != dim || flat.len() % dim != 0 || flat.is_empty() {
        return Err(Error::Usage(format!("PCA returned {} mean values and {} axis values for dimension {dim}", mean.len(), flat.len())));
    }
    Ok((mean, flat.chunks(dim).map(<[f32]>::to_vec).collect()))
}

/// A fixed 3-channel float image prepared once for many OpenCV `matchTemplate` calls.
#[derive(Debug)]
pub struct TemplateMatcher {
    image: Mat,
    width: usize,
    height: usize,
}

impl TemplateMatcher {
    /// Wraps `pixels` (row-major, `width x height`, three channels) as a `CV_32FC3` image.
    pub fn new(pixels: &[[f32; 3]], width: usize, height: usize) -> Result<Self> {
        if pixels.len() != width * height {
            return Err(Error::Usage(format!("{} pixels do not fill {width}x{height}", pixels.len())));
        }
        let img = RgbImage::from_pixels(width, height, pixels.to_vec());
        Ok(Self { image: to_mat(&img)?, width, height })
    }

    /// OpenCV `matchTemplate` with `TM_SQDIFF`: for every placement of the `tw x th` template
    /// `templ` (top-left at column i, row j) the sum over template pixels and channels of the
    /// squared difference, each pixel's multiplied by `mask^2` when a mask is given (one
    /// float per template pixel, OpenCV's `CV_32F` weight mask: `sum ((T - I) M)^2`);
    /// row-major, `(width - tw + 1) x (height - th + 1)` values.
    pub fn sqdiff(&self, templ: &[[f32; 3]], tw: usize, th: usize, mask: Option<&[f32]>) -> Result<Vec<f32>> {
        if tw == 0 || th == 0 || tw > self.width || th > self.height || templ.len() != tw * th {
            return Err(Error::Usage(format!(
                "template {tw}x{th} ({} pixels) does not fit the {}x{} image",
                templ.len(),
                self.width,
                self.height
            )));
        }
        let t = to_mat(&RgbImage::from_pixels(tw, th, templ.to_vec()))?;
        let mut result = Mat::default();
        match mask {
            Some(m) => {
                if m.len() != tw * th {
                    return Err(Error::Usage(format!("mask of {} bytes for a {tw}x{th} template", m.len())));
                }
                let mm = Mat::new_rows_cols_with_data(th as i32, tw as i32, m)
                    .map_err(Error::cv("Mat::new_rows_cols_with_data"))?;
                imgproc::match_template(&self.image, &t, &mut result, imgproc::TM_SQDIFF, &mm)
                    .map_err(Error::cv("matchTemplate"))?;
            }
            None => imgproc::match_template_def(&self.image, &t, &mut result, imgproc::TM_SQDIFF)
                .map_err(Error::cv("matchTemplate"))?,
        }
        let data = result.data_typed::<f32>().map_err(Error::cv("Mat::data_typed"))?;
        let expect = (self.width - tw + 1) * (self.height - th + 1);
        if data.len() != expect {
            return Err(Error::Usage(format!("matchTemplate returned {} values, expected {expect}", data.len())));
        }
        Ok(data.to_vec())
    }
}
