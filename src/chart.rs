//! The chart stage: a ColorChecker Classic in the exemplar photo, found by OpenCV's `mcc`
//! detector on a tone-mapped 8-bit copy (or placed by `[chart] corners`), its 24 patch colours
//! read from the linear HDR values (inset from the patch borders, pixels clipped in every
//! bracket ignored), and white-balance gains from the six neutral patches.
//!
//! Conventions: chart coordinates are the units of OpenCV's chart model (box 16.75 x 11.25,
//! origin at the dark-skin corner, x along the top row, y down the columns), see
//! `calib/colorchecker.toml`; image coordinates are pixels, x right, y down, pixel centres at
//! `+0.5`. Gains multiply linear radiance and are normalised so the green gain is 1 (radiance
//! units stay those of the merge's green channel).

use crate::capture::ChartSpec;
use crate::cv;
use crate::error::{Error, Result};
use crate::image::{luminance, median_in_place, Mask, RgbImage};
use crate::io::{srgb_decode, srgb_encode};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The reference file, compiled in (its source is recorded inside it).
const REFERENCE_TOML: &str = include_str!("../calib/colorchecker.toml");

/// Index of the first neutral patch (white 9.5); the neutrals are the last six.
pub const FIRST_NEUTRAL: usize = 18;

/// One reference patch.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PatchReference {
    /// Patch name.
    pub name: String,
    /// 8-bit sRGB value.
    pub srgb8: [u8; 3],
}

impl PatchReference {
    /// Linear-sRGB reflectance in [0, 1].
    pub fn linear(&self) -> [f32; 3] {
        self.srgb8.map(|v| srgb_decode(f32::from(v) / 255.0))
    }
}

/// The chart's reference colours and geometry (calib/colorchecker.toml).
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Reference {
    /// Where the values come from.
    pub source: String,
    /// Box size, chart units (width along the top row, height).
    pub box_units: [f32; 2],
    /// Side of one square patch, chart units.
    pub patch_units: f32,
    /// Distance between neighbouring patch origins, chart units.
    pub pitch_units: f32,
    /// Distance from the box edge to the first patch, chart units.
    pub margin_units: f32,
    /// The 24 patches, row by row from dark skin.
    pub patches: Vec<PatchReference>,
}

impl Reference {
    /// The reference shipped in calib/colorchecker.toml.
    pub fn classic() -> Result<Self> {
        Self::parse(REFERENCE_TOML, Path::new("calib/colorchecker.toml"))
    }

    /// Parses a reference file's text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let r: Self = toml::from_str(text).map_err(|e| Error::invalid(path, e.message().to_string()))?;
        if r.patches.len() != 24 {
            return Err(Error::invalid(path, format!("a ColorChecker Classic has 24 patches, the file lists {}", r.patches.len())));
        }
        Ok(r)
    }

    /// The square of patch `i` (row-major, 6 per row) in chart units: `(x0, y0, side)`.
    pub fn patch_square(&self, i: usize) -> (f32, f32, f32) {
        let (col, row) = ((i % 6) as f32, (i / 6) as f32);
        (self.margin_units + col * self.pitch_units, self.margin_units + row * self.pitch_units, self.patch_units)
    }

    /// The box corners in chart units, dark-skin corner first, clockwise as seen upright.
    pub fn box_corners(&self) -> [[f32; 2]; 4] {
        let [w, h] = self.box_units;
        [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]
    }
}

/// Settings of the chart stage.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ChartSettings {
    /// Detection runs on a copy whose longer side is at most this many pixels.
    pub detect_max_side: usize,
    /// Fraction of the patch side left out at each border when reading a patch.
    pub inset: f32,
    /// Rms error (natural-log units, all 24 patches, after white balance) above which a
    /// chart is refused as not a ColorChecker Classic.
    pub max_fit_error: f32,
    /// A neutral patch with more than this fraction of clipped samples is not used.
    pub max_clipped_fraction: f32,
}

impl Default for ChartSettings {
    fn default() -> Self {
        Self { detect_max_side: 1600, inset: 0.3, max_fit_error: 0.45, max_clipped_fraction: 0.05 }
    }
}

/// How the chart's corners were found.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "lowercase", tag = "by")]
pub enum CornerSource {
    /// OpenCV mcc, with its fitting cost.
    Detected {
        /// The detector's cost.
        cost: f32,
    },
    /// `[chart] corners` in capture.toml.
    Given,
}

/// One patch read from the HDR photo.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PatchReading {
    /// Per-channel median of the unclipped samples, linear radiance (0 when none).
    pub median: [f32; 3],
    /// Samples taken.
    pub samples: usize,
    /// Samples that were clipped and left out.
    pub clipped: usize,
}

/// The chart as found and read.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ChartReading {
    /// Box corners in image pixels, dark-skin corner first, clockwise.
    pub corners: [[f32; 2]; 4],
    /// How the corners were found.
    pub source: CornerSource,
    /// The 24 patches, reference order.
    pub patches: Vec<PatchReading>,
    /// White-balance gains (green = 1).
    pub gains: [f32; 3],
    /// Neutral patches the gains rest on.
    pub neutrals_used: usize,
    /// Rms natural-log error of all patches against the reference after white balance and
    /// one overall scale (0 = a perfect ColorChecker).
    pub fit_error: f32,
    /// Largest chromatic deviation of a used neutral patch from its reference colour after
    /// white balance (max / min over channels of `gain * reading / reference`, minus 1; 0 when
    /// the gains explain the neutrals exactly).
    pub neutral_residual: f32,
}

/// The chart stage's result: the reading when there is one, and what to tell the photographer.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ChartOutcome {
    /// The chart, when found and usable.
    pub reading: Option<ChartReading>,
    /// Why there is no white balance, or what looked doubtful.
    pub warnings: Vec<String>,
}

impl ChartOutcome {
    /// Gains to apply: the chart's, or 1.
    pub fn gains(&self) -> [f32; 3] {
        self.reading.as_ref().map_or([1.0; 3], |r| r.gains)
    }
}

/// Runs the chart stage on the merged exemplar `photo` as `spec` asks. `clipped` marks pixels
/// clipped in every bracket (ignored when reading patches); `path` names the photo in
/// messages. No chart is a warning, not an error: the capture goes on with gains 1.
pub fn find_chart(
    photo: &RgbImage,
    clipped: Option<&Mask>,
    spec: &ChartSpec,
    settings: &ChartSettings,
    path: &Path,
) -> Result<ChartOutcome> {
    let reference = Reference::classic()?;
    let (corners, source) = match spec.corners {
        Some(c) => (c, CornerSource::Given),
        None if !spec.detect => return Ok(ChartOutcome::default()),
        None => match detect(photo, settings)? {
            Some(d) => (d.corners, CornerSource::Detected { cost: d.cost }),
            None => {
                return Ok(ChartOutcome {
                    reading: None,
                    warnings: vec![format!(
                        "no ColorChecker found in {}: white balance not applied (gains 1); give the chart's corners as [chart] corners in capture.toml, or set [chart] detect = false",
                        path.display()
                    )],
                })
            }
        },
    };
    if let Some(bad) = corners.iter().flatten().find(|v| !v.is_finite()) {
        return Err(Error::invalid(path, format!("chart corner coordinate {bad} is not a finite number")));
    }
    let outside = corners
        .iter()
        .any(|&[x, y]| x < -0.5 || y < -0.5 || x > photo.width as f32 + 0.5 || y > photo.height as f32 + 0.5);
    if outside {
        return Err(Error::invalid(
            path,
            format!("[chart] corners {corners:?} reach outside the {}x{} exemplar photo", photo.width, photo.height),
        ));
    }
    read_chart(photo, clipped, corners, source, &reference, settings, path)
}

/// Reads the chart at `corners` (any starting corner, either winding: the orientation whose
/// colours match the reference best is taken) and derives the gains.
pub fn read_chart(
    photo: &RgbImage,
    clipped: Option<&Mask>,
    corners: [[f32; 2]; 4],
    source: CornerSource,
    reference: &Reference,
    settings: &ChartSettings,
    path: &Path,
) -> Result<ChartOutcome> {
    /// The best orientation so far: its error, corners, patches and fit.
    type Candidate = (f32, [[f32; 2]; 4], Vec<PatchReading>, Fit);
    let mut best: Option<Candidate> = None;
    for mirrored in [false, true] {
        for start in 0..4 {
            let oriented: [[f32; 2]; 4] = std::array::from_fn(|k| {
                let k = if mirrored { (4 + start - k) % 4 } else { (start + k) % 4 };
                corners[k]
            });
            let patches = read_patches(photo, clipped, oriented, reference, settings.inset)?;
            let Some(fit) = fit_gains(&patches, reference, settings) else { continue };
            if best.as_ref().is_none_or(|b| fit.error < b.0) {
                best = Some((fit.error, oriented, patches, fit));
            }
        }
    }
    let mut warnings = Vec::new();
    let Some((error, oriented, patches, fit)) = best else {
        warnings.push(format!(
            "ColorChecker in {}: fewer than two neutral patches are usable (clipped or black): white balance not applied; expose so the chart's white patch is not clipped",
            path.display()
        ));
        return Ok(ChartOutcome { reading: None, warnings });
    };
    if error > settings.max_fit_error {
        warnings.push(format!(
            "the chart found in {} does not look like a ColorChecker Classic (rms colour error {:.2} in log units, limit {:.2}): white balance not applied; check [chart] corners",
            path.display(),
            error,
            settings.max_fit_error
        ));
        return Ok(ChartOutcome { reading: None, warnings });
    }
    if source == CornerSource::Given && oriented != corners {
        warnings.push(
            "[chart] corners do not start at the dark-skin patch going clockwise; swatch used the orientation whose colours match the chart".into(),
        );
    }
    Ok(ChartOutcome {
        reading: Some(ChartReading {
            corners: oriented,
            source,
            patches,
            gains: fit.gains,
            neutrals_used: fit.neutrals_used,
            fit_error: error,
            neutral_residual: fit.neutral_residual,
        }),
        warnings,
    })
}

/// Finds the chart with OpenCV mcc on a tone-mapped 8-bit copy of `photo` (shrunk to
/// `detect_max_side`), corners returned in `photo` pixels.
pub fn detect(photo: &RgbImage, settings: &ChartSettings) -> Result<Option<cv::CheckerDetection>> {
    let long = photo.width.max(photo.height);
    let scale = if long > settings.detect_max_side { settings.detect_max_side as f32 / long as f32 } else { 1.0 };
    let small = if scale < 1.0 {
        let w = ((photo.width as f32 * scale).round() as usize).max(1);
        let h = ((photo.height as f32 * scale).round() as usize).max(1);
        cv::resize_area(photo, w, h)?
    } else {
        photo.clone()
    };
    let (sx, sy) = (photo.width as f32 / small.width as f32, photo.height as f32 / small.height as f32);
    // Two tone mappings: the scene's median at mid-grey, then a darker one for bright scenes.
    for key in [0.18f32, 0.05] {
        let bytes = tone_map_8bit(&small, key);
        if let Some(mut d) = cv::detect_colorchecker(&bytes, small.width, small.height)? {
            for c in &mut d.corners {
                *c = [(c[0] + 0.5) * sx - 0.5, (c[1] + 0.5) * sy - 0.5];
            }
            return Ok(Some(d));
        }
    }
    Ok(None)
}

/// 8-bit sRGB bytes of `img` exposed so its median luminance maps to `key` (linear).
pub fn tone_map_8bit(img: &RgbImage, key: f32) -> Vec<u8> {
    let mut lum: Vec<f32> = img.pixels.iter().map(|p| luminance(*p)).filter(|l| l.is_finite() && *l > 0.0).collect();
    let median = median_in_place(&mut lum).unwrap_or(1.0);
    let k = key / median.max(1e-12);
    img.pixels
        .iter()
        .flat_map(|p| p.map(|c| (srgb_encode((c * k).clamp(0.0, 1.0)) * 255.0).round() as u8))
        .collect()
}

/// Per-channel medians of each patch's inner square (inset by `inset` of its side on every
/// border), sampled through the homography from chart units to the photo at `corners`.
pub fn read_patches(
    photo: &RgbImage,
    clipped: Option<&Mask>,
    corners: [[f32; 2]; 4],
    reference: &Reference,
    inset: f32,
) -> Result<Vec<PatchReading>> {
    let h = cv::perspective_transform(reference.box_corners(), corners)?;
    let map = |x: f32, y: f32| cv::project(&h, x.into(), y.into()).map(|v| v as f32);
    let inset = inset.clamp(0.0, 0.45);
    (0..reference.patches.len())
        .map(|i| {
            let (x0, y0, side) = reference.patch_square(i);
            let (a, b) = (x0 + inset * side, x0 + (1.0 - inset) * side);
            let (c, d) = (y0 + inset * side, y0 + (1.0 - inset) * side);
            // Samples: about one per photo pixel along the inner square's mapped edge.
            let p0 = map(a, c);
            let p1 = map(b, c);
            let p2 = map(a, d);
            let span = dist(p0, p1).max(dist(p0, p2));
            let n = (span.ceil() as usize).clamp(3, 48);
            let mut channels: [Vec<f32>; 3] = Default::default();
            let (mut samples, mut clipped_n) = (0usize, 0usize);
            for j in 0..n {
                for k in 0..n {
                    let u = a + (b - a) * (k as f32 + 0.5) / n as f32;
                    let v = c + (d - c) * (j as f32 + 0.5) / n as f32;
                    let [x, y] = map(u, v);
                    if !(x >= 0.0 && y >= 0.0 && (x as usize) < photo.width && (y as usize) < photo.height) {
                        continue;
                    }
                    let (px, py) = (x as usize, y as usize);
                    samples += 1;
                    let p = photo.get(px, py);
                    if clipped.is_some_and(|m| m.inside[py * m.width + px]) || p.iter().any(|v| !v.is_finite()) {
                        clipped_n += 1;
                        continue;
                    }
                    for ch in 0..3 {
                        channels[ch].push(p[ch]);
                    }
                }
            }
            let median = channels.map(|mut v| median_in_place(&mut v).unwrap_or(0.0));
            Ok(PatchReading { median, samples, clipped: clipped_n })
        })
        .collect()
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Gains and how well they explain the chart.
#[derive(Clone, Copy, Debug)]
struct Fit {
    gains: [f32; 3],
    neutrals_used: usize,
    error: f32,
    neutral_residual: f32,
}

/// Least-squares gains `g_c = sum r_c m_c / sum m_c^2` over the usable neutral patches
/// (normalised to green = 1), then the rms log error of all 24 patches against the reference
/// after the gains and one overall scale. `None` with fewer than two usable neutrals.
fn fit_gains(patches: &[PatchReading], reference: &Reference, settings: &ChartSettings) -> Option<Fit> {
    let usable = |p: &PatchReading| {
        p.samples > 0
            && (p.clipped as f32) <= settings.max_clipped_fraction * p.samples as f32
            && p.median.iter().all(|&v| v > 0.0 && v.is_finite())
    };
    let neutrals: Vec<usize> = (FIRST_NEUTRAL..patches.len()).filter(|&i| usable(&patches[i])).collect();
    if neutrals.len() < 2 {
        return None;
    }
    let mut g = [0.0f32; 3];
    for (c, gc) in g.iter_mut().enumerate() {
        let (mut num, mut den) = (0.0f64, 0.0f64);
        for &i in &neutrals {
            let (m, r) = (f64::from(patches[i].median[c]), f64::from(reference.patches[i].linear()[c]));
            num += r * m;
            den += m * m;
        }
        *gc = (num / den) as f32;
    }
    let gains = [g[0] / g[1], 1.0, g[2] / g[1]];
    if gains.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return None;
    }
    // Log residuals of every patch with a reading; one overall scale removed.
    let mut logs = Vec::new();
    for (p, r) in patches.iter().zip(&reference.patches) {
        if !usable(p) {
            continue;
        }
        let lin = r.linear();
        for c in 0..3 {
            logs.push((p.median[c] * gains[c]).max(1e-12).ln() - lin[c].max(1e-6).ln());
        }
    }
    let mean = logs.iter().sum::<f32>() / logs.len() as f32;
    let error = (logs.iter().map(|l| (l - mean).powi(2)).sum::<f32>() / logs.len() as f32).sqrt();
    let neutral_residual = neutrals
        .iter()
        .map(|&i| {
            let r = reference.patches[i].linear();
            let v: [f32; 3] = std::array::from_fn(|c| patches[i].median[c] * gains[c] / r[c].max(1e-6));
            let (lo, hi) = (v.iter().cloned().fold(f32::MAX, f32::min), v.iter().cloned().fold(0.0, f32::max));
            hi / lo.max(1e-12) - 1.0
        })
        .fold(0.0, f32::max);
    Some(Fit { gains, neutrals_used: neutrals.len(), error, neutral_residual })
}

/// Multiplies every pixel by `gains`. Pixels marked in `clipped` (no radiance recovered) are
/// set to the largest of their gained channels in all three, so a blown highlight stays white
/// instead of turning magenta (HDRMerge issue 196).
pub fn apply_white_balance(img: &mut RgbImage, gains: [f32; 3], clipped: Option<&Mask>) {
    for (i, p) in img.pixels.iter_mut().enumerate() {
        let g: [f32; 3] = std::array::from_fn(|c| p[c] * gains[c]);
        *p = if clipped.is_some_and(|m| m.inside[i]) { [g[0].max(g[1]).max(g[2]); 3] } else { g };
    }
}
