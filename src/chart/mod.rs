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

pub mod fit;
pub mod segment;

use crate::capture::ChartSpec;
use crate::cv;
use crate::error::{Error, Result};
use crate::image::{luminance, median_in_place, Mask, RgbImage};
use crate::io::{srgb_decode, srgb_encode};
use fit::Homography;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The reference file, compiled in (its source is recorded inside it).
const REFERENCE_TOML: &str = include_str!("../../calib/colorchecker.toml");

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

    /// The outer corners of the 24-patch area in chart units (what `[chart] corners` gives):
    /// dark skin, bluish green, black, white.
    pub fn patch_area_corners(&self) -> [[f32; 2]; 4] {
        let [w, h] = self.box_units;
        let m = self.margin_units;
        [[m, m], [w - m, m], [w - m, h - m], [m, h - m]]
    }
}

/// Settings of the chart stage.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ChartSettings {
    /// OpenCV mcc runs on a copy whose longer side is at most this many pixels.
    pub detect_max_side: usize,
    /// When nothing is accepted at `detect_max_side`, the patch segmentation runs again on a
    /// copy whose longer side is at most this many pixels (small patches in a large photo).
    pub segment_max_side: usize,
    /// Gradient levels (8-bit, per pixel) below which the segmentation calls a pixel flat;
    /// one candidate set per level.
    pub segment_flat_below: Vec<f32>,
    /// Fraction of the patch side left out at each border when reading a patch.
    pub inset: f32,
    /// Colour-order residual (rms relative error after the best 3x3 colour matrix) above
    /// which a candidate is refused as not a ColorChecker Classic.
    pub max_colour_residual: f32,
    /// Rms offset of the patch centres from one homography (pitches) above which a candidate
    /// is refused as not a flat 6 x 4 grid.
    pub max_grid_rms: f32,
    /// A neutral patch with more than this fraction of clipped samples is not used.
    pub max_clipped_fraction: f32,
    /// Neutral residual (see [`ChartReading::neutral_residual`]) above which the gains are
    /// kept but the photographer is warned.
    pub warn_neutral_residual: f32,
}

impl Default for ChartSettings {
    fn default() -> Self {
        Self {
            detect_max_side: 1600,
            segment_max_side: 3000,
            segment_flat_below: vec![4.0, 10.0],
            inset: 0.3,
            max_colour_residual: 0.25,
            max_grid_rms: 0.06,
            max_clipped_fraction: 0.05,
            warn_neutral_residual: 0.05,
        }
    }
}

/// How the chart's corners were found.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase", tag = "by")]
pub enum CornerSource {
    /// One of the detectors (its candidate's `detector`).
    Detected {
        /// Which detector and on which copy of the photo.
        detector: String,
    },
    /// `[chart] corners` in capture.toml.
    Given,
}

/// One patch read from the HDR photo.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct PatchReading {
    /// Per-channel median of the unclipped samples, linear radiance (0 when none).
    pub median: [f32; 3],
    /// Samples taken.
    pub samples: usize,
    /// Samples that were clipped and left out.
    pub clipped: usize,
}

/// The chart as found and read.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct ChartReading {
    /// Outer corners of the 24-patch area in image pixels: dark skin, bluish green, black,
    /// white (capture-format.md).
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
    /// one overall scale (0 = a perfect ColorChecker; a diagnostic: a real illuminant and
    /// camera rendering give 0.3-0.6).
    pub fit_error: f32,
    /// Largest chromatic deviation of a used neutral patch from its reference colour after
    /// white balance (max / min over channels of `gain * reading / reference`, minus 1; 0 when
    /// the gains explain the neutrals exactly).
    pub neutral_residual: f32,
}

/// One chart candidate, accepted or not, as material.json keeps it.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Candidate {
    /// Which detector found it, on which copy of the photo.
    pub detector: String,
    /// Outer corners of the 24-patch area in the best orientation found (dark skin, bluish
    /// green, black, white), image pixels.
    pub corners: [[f32; 2]; 4],
    /// Patches the detector itself found (segments in the lattice; 24 for mcc's model).
    pub patches_found: usize,
    /// Patches whose four edges were found when refining the corners (0: not refined).
    pub patches_refined: usize,
    /// Rms offset of the patch centres from one homography, pitches.
    pub grid_rms: f32,
    /// Colour-order residual of the best orientation (see [`fit::ColourOrder::residual`]).
    pub colour_residual: f32,
    /// The same for the next best orientation or placement (how clearly the best one wins).
    pub runner_up_residual: f32,
    /// Whether the neutral row falls in brightness from white to black.
    pub neutrals_in_order: bool,
    /// `colour_residual + grid_rms`: the lowest accepted score is used.
    pub score: f32,
    /// Whether the candidate passed every check.
    pub accepted: bool,
    /// Why it was accepted or refused, in words.
    pub reason: String,
}

/// The chart stage's result: the reading when there is one, every candidate considered, and
/// what to tell the photographer.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ChartOutcome {
    /// The chart, when found and usable.
    pub reading: Option<ChartReading>,
    /// Every candidate the detectors proposed, in the order tried.
    pub candidates: Vec<Candidate>,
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
/// clipped in every bracket (ignored when reading patches; when `None`, as for a merged file,
/// pixels at the photo's largest value in a channel count as clipped); `path` names the photo
/// in messages. No chart is a warning, not an error: the capture goes on with gains 1.
pub fn find_chart(
    photo: &RgbImage,
    clipped: Option<&Mask>,
    spec: &ChartSpec,
    settings: &ChartSettings,
    path: &Path,
) -> Result<ChartOutcome> {
    let reference = Reference::classic()?;
    let at_max;
    let clipped = match clipped {
        Some(m) => Some(m),
        None => {
            at_max = pixels_at_maximum(photo);
            Some(&at_max)
        }
    };
    if let Some(corners) = spec.corners {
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
        return read_chart(photo, clipped, corners, CornerSource::Given, &reference, settings, path);
    }
    if !spec.detect {
        return Ok(ChartOutcome::default());
    }
    // First both detectors at mcc's size; the segmentation at up to `segment_max_side` (small
    // patches in a large photo) only when that found nothing.
    let (small, back) = shrunk(photo, settings.detect_max_side)?;
    let maps = tone_maps(&small);
    let mut proposals = propose_mcc(&small, &maps, back, &reference)?;
    proposals.extend(propose_segments(&small, &maps, back, settings, &reference));
    drop((small, maps));
    let mut candidates: Vec<Candidate> = proposals.iter().map(|p| evaluate(photo, clipped, p, &reference, settings)).collect::<Result<_>>()?;
    if !candidates.iter().any(|c| c.accepted) && photo.width.max(photo.height) > settings.detect_max_side {
        let (small, back) = shrunk(photo, settings.segment_max_side)?;
        let maps = tone_maps(&small);
        for p in propose_segments(&small, &maps, back, settings, &reference) {
            candidates.push(evaluate(photo, clipped, &p, &reference, settings)?);
        }
    }
    let best = candidates
        .iter()
        .enumerate()
        .filter(|(_, c)| c.accepted)
        .min_by(|a, b| a.1.score.total_cmp(&b.1.score))
        .map(|(i, _)| i);
    let Some(best) = best else {
        let why = if candidates.is_empty() {
            "no detector proposed a candidate".to_string()
        } else {
            format!("{} candidates, none accepted ({})", candidates.len(), candidates.iter().map(|c| c.reason.as_str()).collect::<Vec<_>>().join("; "))
        };
        return Ok(ChartOutcome {
            reading: None,
            candidates,
            warnings: vec![format!(
                "no ColorChecker found in {}: {why}: white balance not applied (gains 1); give the chart's corners as [chart] corners in capture.toml, or set [chart] detect = false",
                path.display()
            )],
        });
    };
    for (i, c) in candidates.iter_mut().enumerate() {
        if c.accepted && i != best {
            c.reason = format!("{}; not used: candidate {best} scores better", c.reason);
        }
    }
    let chosen = candidates[best].clone();
    let patches = read_patches(photo, clipped, chosen.corners, &reference, settings.inset)?;
    let source = CornerSource::Detected { detector: chosen.detector.clone() };
    let mut outcome = gains_outcome(patches, chosen.corners, source, &reference, settings, path);
    outcome.candidates = candidates;
    Ok(outcome)
}

/// Pixels whose value in some channel is that channel's largest in `photo` (a merged file's
/// clip level), when that largest value is positive.
pub fn pixels_at_maximum(photo: &RgbImage) -> Mask {
    let max: [f32; 3] = std::array::from_fn(|c| photo.pixels.iter().map(|p| p[c]).filter(|v| v.is_finite()).fold(0.0, f32::max));
    let mut m = Mask::filled(photo.width, photo.height, false);
    for (inside, p) in m.inside.iter_mut().zip(&photo.pixels) {
        *inside = (0..3).any(|c| max[c] > 0.0 && p[c] >= max[c]);
    }
    m
}

/// A detector's proposal: quadrilaterals that may be the 24-patch area (corner order not
/// known), from one detector on one copy of the photo.
#[derive(Clone, Debug)]
struct Proposal {
    detector: String,
    quads: Vec<[[f32; 2]; 4]>,
    patches_found: usize,
}

/// A shrunk copy of `photo` (longer side at most `max_side`) and the factor back to `photo`.
fn shrunk(photo: &RgbImage, max_side: usize) -> Result<(RgbImage, [f32; 2])> {
    let long = photo.width.max(photo.height);
    if long <= max_side {
        return Ok((photo.clone(), [1.0, 1.0]));
    }
    let scale = max_side as f32 / long as f32;
    let w = ((photo.width as f32 * scale).round() as usize).max(1);
    let h = ((photo.height as f32 * scale).round() as usize).max(1);
    let small = cv::resize_area(photo, w, h)?;
    Ok((small, [photo.width as f32 / w as f32, photo.height as f32 / h as f32]))
}

/// Two tone mappings for the detectors: the scene's median at mid-grey, and the 99th
/// percentile of luminance at 0.8 (a small chart on a dark background). The percentiles come
/// from every 4th pixel.
fn tone_maps(img: &RgbImage) -> Vec<(String, Vec<u8>)> {
    let mut lum: Vec<f32> = img.pixels.iter().step_by(4).map(|p| luminance(*p)).filter(|l| l.is_finite() && *l > 0.0).collect();
    let mut at = |q: usize| -> f32 {
        if lum.is_empty() {
            return 1.0;
        }
        let k = (lum.len() * q / 100).min(lum.len() - 1);
        *lum.select_nth_unstable_by(k, f32::total_cmp).1
    };
    let (median, p99) = (at(50).max(1e-12), at(99).max(1e-12));
    vec![("median at 0.18".into(), tone_map_8bit_scaled(img, 0.18 / median)), ("99th percentile at 0.8".into(), tone_map_8bit_scaled(img, 0.8 / p99))]
}

/// OpenCV mcc's proposals on `small` (tone-mapped as `maps`), `[sx, sy]` the factors back to
/// the photo.
fn propose_mcc(small: &RgbImage, maps: &[(String, Vec<u8>)], [sx, sy]: [f32; 2], reference: &Reference) -> Result<Vec<Proposal>> {
    let mut out = Vec::new();
    let area_units = reference.patch_area_corners();
    // OpenCV's points have pixel centres at integers; swatch's at +0.5.
    let back = |c: [f32; 2]| [(c[0] + 0.5) * sx, (c[1] + 0.5) * sy];
    for (key, bytes) in maps {
        if let Some(d) = cv::detect_colorchecker(bytes, small.width, small.height)? {
            let box_px = d.corners.map(back);
            // mcc's box is the card model; the 24-patch area lies margin_units inside it.
            if let Ok(h) = cv::perspective_transform(reference.box_corners(), box_px) {
                let quad = area_units.map(|u| cv::project(&h, u[0].into(), u[1].into()).map(|v| v as f32));
                out.push(Proposal { detector: format!("opencv mcc, tone map {key}, cost {:.2}", d.cost), quads: vec![quad], patches_found: 24 });
            }
        }
    }
    Ok(out)
}

/// The patch segmentation's proposals on `small` (tone-mapped as `maps`), every flatness
/// level: each lattice placed in the 6 x 4 grid every way its cells allow.
fn propose_segments(small: &RgbImage, maps: &[(String, Vec<u8>)], [sx, sy]: [f32; 2], settings: &ChartSettings, reference: &Reference) -> Vec<Proposal> {
    let mut out = Vec::new();
    // Patches of at least ~8 px across at the segmentation scale, after the gradient's erosion.
    let min_area = 30;
    let half = fit::model_half_side(reference);
    let scale = if sx > 1.0 { format!(", at 1/{sx:.2} scale") } else { String::new() };
    for (key, bytes) in maps {
        let grad = segment::gradient(bytes, small.width, small.height);
        for &flat in &settings.segment_flat_below {
            let segs = segment::segments(&grad, small.width, small.height, flat, min_area);
            for lat in segment::lattices(&segs, 6, [6, 4]) {
                let span = lat.span();
                let mut quads = Vec::new();
                for (w, h) in [(6, 4), (4, 6)] {
                    for ox in (span[0] - w)..=0 {
                        for oy in (span[1] - h)..=0 {
                            let (x0, y0) = (ox as f32 - half, oy as f32 - half);
                            let (x1, y1) = ((ox + w - 1) as f32 + half, (oy + h - 1) as f32 + half);
                            quads.push([[x0, y0], [x1, y0], [x1, y1], [x0, y1]].map(|p| {
                                let [x, y] = lat.to_image.apply32(p);
                                [x * sx, y * sy]
                            }));
                        }
                    }
                }
                out.push(Proposal {
                    detector: format!(
                        "segments, tone map {key}, flat below {flat} levels{scale}, {} patches, lattice rms {:.3} pitch",
                        lat.cells.len(),
                        lat.rms_pitch
                    ),
                    quads,
                    patches_found: lat.cells.len(),
                });
            }
        }
    }
    out
}

/// The eight corner orders of `quad` (four starts, two windings) that face the camera.
fn orientations(quad: [[f32; 2]; 4]) -> Vec<[[f32; 2]; 4]> {
    let mut out = Vec::new();
    for mirrored in [false, true] {
        for start in 0..4 {
            let q: [[f32; 2]; 4] = std::array::from_fn(|k| quad[if mirrored { (4 + start - k) % 4 } else { (start + k) % 4 }]);
            if fit::signed_area(q) > 0.0 {
                out.push(q);
            }
        }
    }
    out
}

/// Scores one proposal: the orientation and placement whose colours follow the chart's order
/// best, refined from the patch edges, then checked (neutral order, colour residual, grid).
fn evaluate(photo: &RgbImage, clipped: Option<&Mask>, p: &Proposal, reference: &Reference, settings: &ChartSettings) -> Result<Candidate> {
    let usable = |r: &PatchReading| usable_patch(r, settings);
    let mut scored: Vec<([[f32; 2]; 4], f32)> = Vec::new();
    for quad in &p.quads {
        for q in orientations(*quad) {
            if q.iter().flatten().any(|v| !v.is_finite()) || cv::perspective_transform(reference.box_corners(), q).is_err() {
                continue;
            }
            let patches = read_patches(photo, clipped, q, reference, settings.inset)?;
            if let Some(c) = fit::colour_order(&patches, reference, usable) {
                scored.push((q, c.residual + if c.neutrals_in_order { 0.0 } else { 1.0 }));
            }
        }
    }
    scored.sort_by(|a, b| a.1.total_cmp(&b.1));
    let refused = |reason: String, corners: [[f32; 2]; 4]| Candidate {
        detector: p.detector.clone(),
        corners,
        patches_found: p.patches_found,
        patches_refined: 0,
        grid_rms: f32::NAN,
        colour_residual: f32::NAN,
        runner_up_residual: f32::NAN,
        neutrals_in_order: false,
        score: f32::INFINITY,
        accepted: false,
        reason,
    };
    let Some(&(first, _)) = scored.first() else {
        return Ok(refused("fewer than 12 patches readable (outside the photo, clipped or black)".into(), p.quads[0]));
    };
    let runner_up = scored.get(1).map_or(f32::INFINITY, |s| s.1);
    // Refine from the patch edges in the best orientation.
    let half = fit::model_half_side(reference);
    let grid = Homography(cv::perspective_transform(fit::grid_area_corners([half, half]), first)?);
    let patches0 = read_patches(photo, clipped, first, reference, settings.inset)?;
    let white = patches0[FIRST_NEUTRAL..].iter().filter(|r| usable(r)).map(|r| luminance(r.median)).fold(0.0, f32::max);
    let refined = fit::refine_from_edges(photo, grid, white);
    let (corners, grid_rms, patches_refined) = match refined {
        Some(r) => (fit::grid_area_corners(r.half_side).map(|g| r.to_image.apply32(g)), r.rms_pitch, r.patches_measured),
        None => (first, f32::NAN, 0),
    };
    let patches = read_patches(photo, clipped, corners, reference, settings.inset)?;
    let Some(order) = fit::colour_order(&patches, reference, usable) else {
        return Ok(refused("after refining, fewer than 12 patches readable".into(), corners));
    };
    let mut why = Vec::new();
    if !order.neutrals_in_order {
        why.push("the neutral row does not fall in brightness from white to black".to_string());
    }
    if order.residual > settings.max_colour_residual {
        why.push(format!("colours do not follow a ColorChecker's (residual {:.3} after a 3x3 colour fit, limit {:.3})", order.residual, settings.max_colour_residual));
    }
    if grid_rms.is_nan() || grid_rms > settings.max_grid_rms {
        why.push(format!("patch centres off one flat 6 x 4 grid (rms {grid_rms:.3} pitch, limit {:.3}; {patches_refined} patches with four edges)", settings.max_grid_rms));
    }
    if runner_up.is_finite() && order.residual > 0.8 * runner_up {
        why.push(format!("orientation ambiguous (residual {:.3} against {:.3} for the next)", order.residual, runner_up));
    }
    let accepted = why.is_empty();
    let reason = if accepted {
        format!("accepted: neutral row in order, colour residual {:.3}, grid rms {grid_rms:.3} pitch, next orientation {runner_up:.3}", order.residual)
    } else {
        format!("refused: {}", why.join(", "))
    };
    Ok(Candidate {
        detector: p.detector.clone(),
        corners,
        patches_found: p.patches_found,
        patches_refined,
        grid_rms,
        colour_residual: order.residual,
        runner_up_residual: runner_up,
        neutrals_in_order: order.neutrals_in_order,
        score: if accepted { order.residual + grid_rms } else { f32::INFINITY },
        accepted,
        reason,
    })
}

fn usable_patch(p: &PatchReading, settings: &ChartSettings) -> bool {
    p.samples > 0 && (p.clipped as f32) <= settings.max_clipped_fraction * p.samples as f32 && p.median.iter().all(|&v| v > 0.0 && v.is_finite())
}

/// One corner order's score, corners, patches and colour check.
type Oriented = (f32, [[f32; 2]; 4], Vec<PatchReading>, fit::ColourOrder);

/// Reads the chart at `corners` (the 24-patch area; any starting corner, either winding: the
/// orientation whose colours follow the reference's order best is taken) and derives the
/// gains. Refused (no reading, a warning) when no orientation passes the colour-order check.
pub fn read_chart(
    photo: &RgbImage,
    clipped: Option<&Mask>,
    corners: [[f32; 2]; 4],
    source: CornerSource,
    reference: &Reference,
    settings: &ChartSettings,
    path: &Path,
) -> Result<ChartOutcome> {
    let usable = |r: &PatchReading| usable_patch(r, settings);
    let mut best: Option<Oriented> = None;
    for mirrored in [false, true] {
        for start in 0..4 {
            let oriented: [[f32; 2]; 4] = std::array::from_fn(|k| corners[if mirrored { (4 + start - k) % 4 } else { (start + k) % 4 }]);
            let patches = read_patches(photo, clipped, oriented, reference, settings.inset)?;
            let Some(order) = fit::colour_order(&patches, reference, usable) else { continue };
            let score = order.residual + if order.neutrals_in_order { 0.0 } else { 1.0 };
            if best.as_ref().is_none_or(|b| score < b.0) {
                best = Some((score, oriented, patches, order));
            }
        }
    }
    let Some((_, oriented, patches, order)) = best else {
        return Ok(ChartOutcome {
            warnings: vec![format!(
                "ColorChecker in {}: fewer than 12 patches are readable (outside the photo, clipped or black): white balance not applied",
                path.display()
            )],
            ..Default::default()
        });
    };
    if !order.neutrals_in_order || order.residual > settings.max_colour_residual {
        return Ok(ChartOutcome {
            warnings: vec![format!(
                "the chart at [chart] corners in {} does not look like a ColorChecker Classic (neutral row in order: {}, colour residual {:.3}, limit {:.3}): white balance not applied; check [chart] corners",
                path.display(),
                order.neutrals_in_order,
                order.residual,
                settings.max_colour_residual
            )],
            ..Default::default()
        });
    }
    let mut outcome = gains_outcome(patches, oriented, source.clone(), reference, settings, path);
    if source == CornerSource::Given && oriented != corners {
        outcome.warnings.push(
            "[chart] corners do not start at the dark-skin patch going clockwise; swatch used the orientation whose colours follow the chart's".into(),
        );
    }
    Ok(outcome)
}

/// The reading and its warnings from the patches of an accepted chart.
fn gains_outcome(
    patches: Vec<PatchReading>,
    corners: [[f32; 2]; 4],
    source: CornerSource,
    reference: &Reference,
    settings: &ChartSettings,
    path: &Path,
) -> ChartOutcome {
    let mut warnings = Vec::new();
    let Some(fit) = fit_gains(&patches, reference, settings) else {
        warnings.push(format!(
            "ColorChecker in {}: fewer than two neutral patches are usable (clipped or black): white balance not applied; expose so the chart's white patch is not clipped",
            path.display()
        ));
        return ChartOutcome { reading: None, candidates: Vec::new(), warnings };
    };
    let clipped_neutrals: Vec<&str> = (FIRST_NEUTRAL..24).filter(|&i| !usable_patch(&patches[i], settings)).map(|i| reference.patches[i].name.as_str()).collect();
    if !clipped_neutrals.is_empty() {
        warnings.push(format!("ColorChecker in {}: {} left out of the white balance (clipped or black)", path.display(), clipped_neutrals.join(", ")));
    }
    if fit.neutral_residual > settings.warn_neutral_residual {
        warnings.push(format!(
            "ColorChecker in {}: after white balance the neutral patches are still {:.1} % off grey (limit {:.1} %): the light on the chart may be mixed or the camera's rendering not linear; the gains are used",
            path.display(),
            fit.neutral_residual * 100.0,
            settings.warn_neutral_residual * 100.0
        ));
    }
    ChartOutcome {
        reading: Some(ChartReading {
            corners,
            source,
            patches,
            gains: fit.gains,
            neutrals_used: fit.neutrals_used,
            fit_error: fit.error,
            neutral_residual: fit.neutral_residual,
        }),
        candidates: Vec::new(),
        warnings,
    }
}

/// 8-bit sRGB bytes of `img` times `k` (linear), clipped to [0, 1].
pub fn tone_map_8bit_scaled(img: &RgbImage, k: f32) -> Vec<u8> {
    img.pixels
        .iter()
        .flat_map(|p| p.map(|c| (srgb_encode((c * k).clamp(0.0, 1.0)) * 255.0).round() as u8))
        .collect()
}

/// Per-channel medians of each patch's inner square (inset by `inset` of its side on every
/// border), sampled through the homography from chart units to the photo at `corners` (the
/// 24-patch area, reference order).
pub fn read_patches(
    photo: &RgbImage,
    clipped: Option<&Mask>,
    corners: [[f32; 2]; 4],
    reference: &Reference,
    inset: f32,
) -> Result<Vec<PatchReading>> {
    let h = cv::perspective_transform(reference.patch_area_corners(), corners)?;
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

/// Least-squares gains `g_c = sum r_c m_c / sum m_c^2` over the usable neutral patches (a
/// patch with more than `max_clipped_fraction` of its samples clipped is left out)
/// (normalised to green = 1), then the rms log error of all 24 patches against the reference
/// after the gains and one overall scale. `None` with fewer than two usable neutrals.
fn fit_gains(patches: &[PatchReading], reference: &Reference, settings: &ChartSettings) -> Option<Fit> {
    let usable = |p: &PatchReading| usable_patch(p, settings);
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
