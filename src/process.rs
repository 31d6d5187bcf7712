//! `swatch process`: one capture folder (specs/capture-format.md) in, one material package out,
//! or `error.json` saying what failed in words a photographer can act on. The stages, each
//! timed into `timings_ms`:
//!
//! 1. `read`: capture.toml (strict), the region of interest;
//! 2. `merge`: exemplar and probe brackets merged with one camera response (from `calib/` when
//!    given, else recovered from the exemplar brackets), so both come out in the same units;
//!    already merged `exemplar.exr|.hdr` / `probe.exr|.hdr` are read instead;
//! 3. `chart`: ColorChecker found and read, gains applied to exemplar and probe (`chart`);
//! 4. `denoise`: the exemplar cropped to the region of interest, bilateral filter and halving;
//! 5. `probe`: equirect as is, mirror ball unwrapped;
//! 6. `estimate`, `mesostructure` (only with `[mesostructure]`: master tile, source tile,
//!    synthesis, tileable texture; `normal.exr`, `normal.png`, `specular_occlusion.exr`,
//!    `mesostructure_preview.png`), `preview`, then the package.
//!
//! The package is written to a staging folder and renamed into place; so is `error.json`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::capture::{CaptureSpec, ProbeKind};
use crate::chart::{self, ChartOutcome, ChartSettings};
use crate::error::{Error, Result};
use crate::estimate::{self, prepare, EstimatorSettings, Frontal};
use crate::hdr::{self, align::AlignSettings, brackets::BitDepth, MergeSettings, Response};
use crate::image::{Mask, RgbImage};
use crate::export::{self, ExportedMaterial};
use crate::io;
use crate::material::{
    ExemplarHdr, InputsRecord, Material, MaterialRecord, MesostructureMaps, MesostructureRecord, ProbeHdr, ProcessRecord, ViewSource,
    WhiteBalance, WhiteBalanceSource,
};
use crate::mesostructure::{self, Mesostructure, SynthesisSettings};
use crate::package::{self, ErrorRecord};
use crate::probe::{probe_from_image, ProbeLayout};
use crate::render::shapes::{render_shape, Shape};
use crate::render::Integrator;

/// Pixels of context kept around the region of interest when the exemplar is cropped.
const CROP_MARGIN: usize = 8;

/// Everything `process` can be told besides the capture itself.
#[derive(Clone, Debug)]
pub struct ProcessSettings {
    /// The estimator's settings.
    pub estimator: EstimatorSettings,
    /// The merge's settings.
    pub merge: MergeSettings,
    /// Align hand-held brackets (OpenCV AlignMTB).
    pub align: bool,
    /// A camera response file (`calib/`), reused across captures; `None` recovers one from
    /// the exemplar brackets.
    pub response: Option<PathBuf>,
    /// The chart stage's settings.
    pub chart: ChartSettings,
    /// The region of interest is shrunk (whole factors, area averaging) until its longer side
    /// is at most this many pixels before denoising; the estimator halves it again. Photos of
    /// many megapixels carry far more pixels than the profile match needs.
    pub max_roi_px: usize,
    /// Folder of the mesostructure exemplar library (`calib/mesostructure`).
    pub calib_dir: PathBuf,
    /// The mesostructure synthesis' settings (used only with `[mesostructure]`).
    pub synthesis: SynthesisSettings,
}

impl Default for ProcessSettings {
    fn default() -> Self {
        Self {
            estimator: EstimatorSettings::preset(estimate::Method::Robust, estimate::Speed::Default),
            merge: MergeSettings::default(),
            align: true,
            response: None,
            chart: ChartSettings::default(),
            max_roi_px: 1024,
            calib_dir: mesostructure::default_calib_dir(),
            synthesis: SynthesisSettings::default(),
        }
    }
}

/// What a processed capture produced.
#[derive(Clone, Debug)]
pub struct ProcessReport {
    /// Capture name (the folder's name).
    pub name: String,
    /// The package folder.
    pub package: PathBuf,
    /// The estimate.
    pub brdf: crate::brdf::Brdf,
    /// The estimate's 90 % intervals.
    pub uncertainty: Option<crate::estimate::uncertainty::Uncertainty>,
    /// White balance applied.
    pub white_balance: WhiteBalance,
    /// Every warning written to material.json.
    pub warnings: Vec<String>,
    /// Milliseconds per stage.
    pub timings_ms: BTreeMap<String, f64>,
}

/// A capture that could not be processed: the stage and the error (which names the file).
#[derive(Debug, thiserror::Error)]
#[error("{stage}: {error}")]
pub struct ProcessFailure {
    /// Stage that failed (`read`, `merge`, `chart`, `denoise`, `probe`, `estimate`, `write`).
    pub stage: &'static str,
    /// What went wrong.
    #[source]
    pub error: Error,
}

impl ProcessFailure {
    /// Whether a file of the package (in the outbox, not the capture) could not be written:
    /// a full disk, an I/O error, no permission, a name too long. Not the capture's fault, so
    /// worth trying again, and never a reason for error.json.
    pub fn is_outbox_write(&self) -> bool {
        self.stage == "write" && matches!(self.error, Error::Io { .. })
    }
}

/// Attaches a stage name to an error.
trait Stage<T> {
    fn stage(self, stage: &'static str) -> std::result::Result<T, ProcessFailure>;
}

impl<T> Stage<T> for Result<T> {
    fn stage(self, stage: &'static str) -> std::result::Result<T, ProcessFailure> {
        self.map_err(|error| ProcessFailure { stage, error })
    }
}

/// The name of a capture folder (its last path component).
pub fn capture_name(dir: &Path) -> String {
    dir.canonicalize()
        .ok()
        .as_deref()
        .unwrap_or(dir)
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "capture".into())
}

/// Processes the capture in `capture_dir` into the package folder `dest` (normally
/// `OUTBOX/<capture-name>`). On failure `dest` holds only `error.json` and the failure is
/// returned; the capture folder is never written to.
pub fn process_capture(capture_dir: &Path, dest: &Path, settings: &ProcessSettings) -> std::result::Result<ProcessReport, ProcessFailure> {
    let name = capture_name(capture_dir);
    match run(capture_dir, dest, &name, settings) {
        Ok(report) => Ok(report),
        // The outbox's fault, not the capture's: no error.json over the package there.
        Err(failure) if failure.is_outbox_write() => Err(failure),
        Err(failure) => match write_error(dest, &name, &failure) {
            Ok(()) => Err(failure),
            // error.json cannot be written either: the outbox's fault again, reported as such
            // (the capture's own failure is in the message).
            Err(Error::Io { path, source, .. }) => Err(ProcessFailure {
                stage: "write",
                error: Error::Io { path, what: "writing error.json (the capture failed too; see the log)", source },
            })
            .inspect_err(|_| tracing::warn!(capture = %name, "{failure}")),
            Err(e) => Err(ProcessFailure {
                stage: failure.stage,
                error: Error::Usage(format!("{} (and error.json could not be written: {e})", failure.error)),
            }),
        },
    }
}

impl ProcessFailure {
    /// The error.json of this failure of capture `name` (`file`: the path the error names).
    pub fn record(&self, name: &str) -> ErrorRecord {
        let file = match &self.error {
            Error::Io { path, .. } | Error::InvalidInput { path, .. } => Some(path.display().to_string()),
            _ => None,
        };
        ErrorRecord::new(name, self.stage, self.error.to_string(), file)
    }
}

/// Writes `dest/error.json` (whole, through a staging folder).
pub fn write_error(dest: &Path, name: &str, failure: &ProcessFailure) -> Result<()> {
    failure.record(name).write(dest)
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// One merged view (exemplar or probe) and how it was made.
struct View {
    image: RgbImage,
    /// Pixels clipped in every bracket (none for a merged file).
    clipped: Option<Mask>,
    /// Where it came from, for material.json.
    source: ViewSource,
    warnings: Vec<String>,
}

/// Which input a view comes from.
enum ViewInput {
    Brackets(PathBuf),
    Merged(PathBuf),
}

fn find_view(dir: &Path, stem: &str, warnings: &mut Vec<String>) -> Result<ViewInput> {
    let brackets = dir.join(stem);
    let merged = crate::capture::merged_file(dir, stem);
    match (brackets.is_dir(), merged) {
        (true, Some(m)) => {
            warnings.push(format!("both {stem}/ and {} are present: the brackets were merged and the file ignored", m.display()));
            Ok(ViewInput::Brackets(brackets))
        }
        (true, None) => Ok(ViewInput::Brackets(brackets)),
        (false, Some(m)) => Ok(ViewInput::Merged(m)),
        (false, None) => Err(Error::invalid(
            dir,
            format!("the capture has no {stem}: expected a {stem}/ folder of bracketed exposures or a merged {stem}.exr / {stem}.hdr"),
        )),
    }
}

/// Reads, aligns and merges one bracket folder. `response` is the camera response to use for
/// 8-bit brackets; when `None` one is recovered from these brackets and returned.
fn merge_view(
    dir: &Path,
    spec: &CaptureSpec,
    response: Option<&Response>,
    settings: &ProcessSettings,
    timings: &mut BTreeMap<String, f64>,
    label: &str,
) -> Result<(View, Option<Response>)> {
    let mut time = |step: &str, t: Instant| {
        *timings.entry(format!("{label}_{step}")).or_insert(0.0) += ms_since(t);
    };
    let t = Instant::now();
    let mut set = hdr::read_brackets(dir, &spec.exposures)?;
    time("read", t);
    let t = Instant::now();
    let offsets = if settings.align { hdr::align::align(&mut set, &AlignSettings::default())? } else { Vec::new() };
    time("align", t);
    let t = Instant::now();
    let recovered = match (set.depth(), response) {
        (BitDepth::Eight, None) => Some(hdr::calibrate_response(&set)?),
        _ => None,
    };
    time("response", t);
    let t = Instant::now();
    let used = match set.depth() {
        BitDepth::Eight => recovered.as_ref().or(response),
        BitDepth::Sixteen => None,
    };
    let merged = hdr::merge(&set, used, &settings.merge)?;
    time("merge", t);
    let mut warnings: Vec<String> = set.warnings().to_vec();
    warnings.extend(merged.warnings.iter().cloned());
    let source = ViewSource::Brackets {
        brackets: dir.display().to_string(),
        count: set.brackets().len(),
        relative_exposures_s: set.relative_exposures(),
        aligned_offsets_px: offsets,
        merge_mode: settings.merge.mode,
        response: used.map(|r| r.source().to_string()),
        clipped_pixels: merged.clipped_pixels,
    };
    Ok((View { image: merged.image, clipped: Some(merged.clipped), source, warnings }, recovered))
}

fn read_merged(path: &Path) -> Result<View> {
    Ok(View { image: io::read_radiance(path)?, clipped: None, source: ViewSource::File { file: path.display().to_string() }, warnings: Vec::new() })
}

/// The region of interest at the exemplar's size (`photo` names the exemplar in errors).
fn region_of_interest(dir: &Path, spec: &CaptureSpec, width: usize, height: usize, photo: &Path) -> Result<Mask> {
    let mask = crate::capture::roi(dir, spec)?.to_mask(width, height, photo)?;
    if mask.count() == 0 {
        return Err(Error::invalid(dir.join("capture.toml"), "the region of interest selects no pixel of the exemplar photo"));
    }
    Ok(mask)
}

/// The crop `(x, y, w, h)` around the mask's bounding box with a margin, on even coordinates
/// so the estimator's halving lines up with the full photo's pixel pairs.
fn roi_crop(mask: &Mask) -> (usize, usize, usize, usize) {
    let (bx, by, bw, bh) = mask.bounding_box().unwrap_or((0, 0, mask.width, mask.height));
    let x0 = bx.saturating_sub(CROP_MARGIN) & !1;
    let y0 = by.saturating_sub(CROP_MARGIN) & !1;
    let x1 = (bx + bw + CROP_MARGIN).min(mask.width);
    let y1 = (by + bh + CROP_MARGIN).min(mask.height);
    (x0, y0, x1 - x0, y1 - y0)
}

fn run(capture_dir: &Path, dest: &Path, name: &str, settings: &ProcessSettings) -> std::result::Result<ProcessReport, ProcessFailure> {
    let t_all = Instant::now();
    let mut timings = BTreeMap::new();
    let mut warnings = Vec::new();

    // 1. The capture description.
    let t = Instant::now();
    if !capture_dir.is_dir() {
        return Err(Error::invalid(capture_dir, "the capture folder does not exist")).stage("read");
    }
    let spec = CaptureSpec::load(&capture_dir.join("capture.toml")).stage("read")?;
    let exemplar_input = find_view(capture_dir, "exemplar", &mut warnings).stage("read")?;
    let probe_input = find_view(capture_dir, "probe", &mut warnings).stage("read")?;
    let calib_response = match &settings.response {
        Some(p) => Some(Response::load(p).stage("read")?),
        None => None,
    };
    timings.insert("read".to_string(), ms_since(t));

    // 2. Merge: one response for both views.
    let t = Instant::now();
    let (exemplar, recovered) = match &exemplar_input {
        ViewInput::Brackets(d) => merge_view(d, &spec, calib_response.as_ref(), settings, &mut timings, "exemplar").stage("merge")?,
        ViewInput::Merged(p) => (read_merged(p).stage("read")?, None),
    };
    let response = calib_response.as_ref().or(recovered.as_ref());
    let probe_view = match &probe_input {
        ViewInput::Brackets(d) => {
            let (view, own) = merge_view(d, &spec, response, settings, &mut timings, "probe").stage("merge")?;
            if own.is_some() {
                // The exemplar gave no 8-bit response (merged file or 16-bit brackets).
                warnings.push(
                    "the probe's camera response was recovered from its own brackets (the exemplar has none to share): exemplar and probe may not be in the same units, which scales the albedos; give a calib/ response with --response".into(),
                );
            }
            view
        }
        ViewInput::Merged(p) => read_merged(p).stage("read")?,
    };
    warnings.extend(exemplar.warnings.iter().map(|w| format!("exemplar: {w}")));
    warnings.extend(probe_view.warnings.iter().map(|w| format!("probe: {w}")));
    timings.insert("merge".to_string(), ms_since(t));
    let exemplar_path = match &exemplar_input {
        ViewInput::Brackets(d) | ViewInput::Merged(d) => d.clone(),
    };
    let probe_path = match &probe_input {
        ViewInput::Brackets(d) | ViewInput::Merged(d) => d.clone(),
    };

    let t = Instant::now();
    let mask = region_of_interest(capture_dir, &spec, exemplar.image.width, exemplar.image.height, &exemplar_path).stage("read")?;
    *timings.entry("read".to_string()).or_insert(0.0) += ms_since(t);

    // 3. Chart and white balance.
    let t = Instant::now();
    let outcome: ChartOutcome =
        chart::find_chart(&exemplar.image, exemplar.clipped.as_ref(), &spec.chart, &settings.chart, &exemplar_path).stage("chart")?;
    warnings.extend(outcome.warnings.iter().cloned());
    let gains = outcome.gains();
    let white_balance =
        WhiteBalance { source: if outcome.reading.is_some() { WhiteBalanceSource::Chart } else { WhiteBalanceSource::None }, gains };
    let View { image: mut exemplar_image, clipped: exemplar_clipped, source: exemplar_source, .. } = exemplar;
    // report.html's chart figure, while the whole photo is in memory.
    let chart_figure = outcome.reading.as_ref().and_then(|r| {
        crate::report::ChartFigure::new(&exemplar_image, r, settings.chart.inset)
            .map_err(|e| tracing::warn!("report.html gets no chart figure: {e}"))
            .ok()
    });
    // The master tile of [mesostructure], white-balanced, at the photo's full resolution.
    let master_tile = match &spec.mesostructure {
        Some(ms) => {
            let rect = ms.master_tile;
            let mut tile = mesostructure::crop_master_tile(&exemplar_image, rect)
                .map_err(|e| Error::invalid(capture_dir.join("capture.toml"), format!("[mesostructure] {e}")))
                .stage("mesostructure")?;
            let r = (rect[0] as usize, rect[1] as usize, rect[2] as usize, rect[3] as usize);
            let clipped_tile = exemplar_clipped.as_ref().map(|m| m.crop(r.0, r.1, r.2, r.3));
            chart::apply_white_balance(&mut tile, gains, clipped_tile.as_ref());
            Some(tile)
        }
        None => None,
    };
    let crop = roi_crop(&mask);
    let mut photo = exemplar_image.crop(crop.0, crop.1, crop.2, crop.3);
    drop(std::mem::take(&mut exemplar_image.pixels));
    let clipped_crop = exemplar_clipped.as_ref().map(|m| m.crop(crop.0, crop.1, crop.2, crop.3));
    chart::apply_white_balance(&mut photo, gains, clipped_crop.as_ref());
    let View { image: mut probe_image, clipped: probe_clipped, source: probe_source, .. } = probe_view;
    chart::apply_white_balance(&mut probe_image, gains, probe_clipped.as_ref());
    timings.insert("chart".to_string(), ms_since(t));

    // 4. Denoise and downsample (paper section 3.1) on the region of interest.
    let t = Instant::now();
    let mut roi = mask.crop(crop.0, crop.1, crop.2, crop.3);
    // Pixels clipped in every bracket carry no radiance (their value is a lower bound): they
    // are left out of the region of interest rather than fitted.
    if let Some(clipped) = &clipped_crop {
        let lost = roi.inside.iter().zip(&clipped.inside).filter(|(&r, &c)| r && c).count();
        if lost > 0 {
            roi.inside.iter_mut().zip(&clipped.inside).for_each(|(r, &c)| *r = *r && !c);
            warnings.push(format!(
                "{lost} pixels of the region of interest are clipped in every exemplar bracket (no radiance recovered) and were left out of the estimate; add a shorter exposure to keep the highlight"
            ));
        }
    }
    drop(clipped_crop);
    let shrink = shrink_factor(crop.2.max(crop.3), settings.max_roi_px);
    if shrink > 1 {
        photo = shrink_image(&photo, shrink).stage("denoise")?;
        roi = roi.shrink_all(shrink);
    }
    let prepared = prepare::prepare(&photo, &roi, &settings.estimator.prefilter, &exemplar_path).stage("denoise")?;
    drop(photo);
    timings.insert("denoise".to_string(), ms_since(t));

    // 5. Probe.
    let t = Instant::now();
    let layout = match spec.probe.kind {
        ProbeKind::Equirect => ProbeLayout::Equirect { yaw_deg: spec.probe.yaw_deg },
        ProbeKind::Mirrorball => ProbeLayout::MirrorBall {
            circle: spec.probe.circle.unwrap_or([0.0; 3]),
            reflectance: spec.probe.ball_reflectance,
        },
    };
    let (probe, probe_warnings) = probe_from_image(probe_image, layout, &probe_path).stage("probe")?;
    warnings.extend(probe_warnings);
    let integrator = Integrator::new(&probe);
    timings.insert("probe".to_string(), ms_since(t));

    // 6. Estimate.
    let t = Instant::now();
    let frontal = match spec.exemplar.frontal {
        Some([x, y, w, h]) => Some(frontal_in_crop([x as usize, y as usize, w as usize, h as usize], crop, &mask, capture_dir).stage("read")?),
        None => None,
    };
    let frontal = frontal.map(|f| Frontal { x: f.x / shrink, y: f.y / shrink, w: f.w.div_ceil(shrink).max(1), h: f.h.div_ceil(shrink).max(1) });
    let est = estimate::estimate_prepared(&prepared, frontal, &integrator, &settings.estimator).stage("estimate")?;
    timings.insert("estimate".to_string(), ms_since(t));

    // 7. Mesostructure, only when the capture asks for it.
    let meso: Option<(Mesostructure, Option<crate::brdf::Brdf>)> = match (&spec.mesostructure, &master_tile) {
        (Some(ms), Some(tile)) => {
            let t = Instant::now();
            let exemplar = mesostructure::load(&settings.calib_dir, &ms.exemplar).stage("mesostructure")?;
            let (m, micro) = mesostructure::joint::synthesize_jointly(tile, &est.brdf, &integrator, &exemplar, &settings.synthesis)
                .stage("mesostructure")?;
            warnings.extend(m.warnings.iter().map(|w| format!("mesostructure: {w}")));
            timings.insert("mesostructure".to_string(), ms_since(t));
            Some((m, micro))
        }
        _ => None,
    };

    // 8. Write the package.
    let t = Instant::now();
    let size = package::preview_size(&prepared.mask, package::PREVIEW_MAX_PX);
    let (sphere, sphere_mask) = render_shape(&integrator, &est.brdf, &Shape::Sphere { radius: 1.0 }, size);
    timings.insert("preview".to_string(), ms_since(t));
    let t = Instant::now();
    let mut record = Material::from_estimate(&est);
    record.maps = meso.as_ref().map(|(m, micro)| MesostructureMaps::in_package(m.large.size, micro.unwrap_or(est.brdf)));
    let mut exports = ExportedMaterial::new(&record);
    if record.maps.is_none() {
        // sphere.exr is the apparent BRDF without maps: only then is it the exports' reference.
        exports.measure_on_sphere(&probe, &sphere, &sphere_mask);
    }
    timings.insert("exports_fit".to_string(), ms_since(t));
    let mut material =
        MaterialRecord::from_material(name, &record, &est, &settings.estimator, white_balance.clone(), &warnings).stage("estimate")?;
    material.exports = Some(exports.clone());
    let all_warnings = material.diagnostics.warnings.clone();
    timings.insert("total".to_string(), ms_since(t_all));
    material.timings_ms = timings.clone();
    material.process = Some(ProcessRecord {
        chart: outcome.reading.clone(),
        chart_candidates: outcome.candidates.clone(),
        inputs: InputsRecord {
            exemplar: exemplar_source,
            probe: probe_source,
            exemplar_hdr: ExemplarHdr { crop_px: [crop.0, crop.1, crop.2, crop.3], scale: prepared.scale * shrink },
            probe_hdr: ProbeHdr { yaw_deg: probe.yaw.to_degrees() },
        },
        estimate_steps_ms: est.timings_ms.clone(),
        mesostructure: match &meso {
            Some((m, micro)) => MesostructureRecord::synthesised(m, micro.as_ref(), &est.brdf),
            None => MesostructureRecord::skipped(),
        },
    });
    package::write_package(dest, |dir| {
        package::write_json(dir, "material.json", &material)?;
        package::write_renders(dir, &sphere, &prepared.image, &prepared.mask)?;
        io::write_exr(&dir.join("exemplar_hdr.exr"), &prepared.image)?;
        io::write_exr(&dir.join("probe_hdr.exr"), &probe.image)?;
        if let Some((m, micro)) = &meso {
            mesostructure::write_mesostructure(dir, m, micro.as_ref().unwrap_or(&est.brdf), &integrator)?;
        }
        export::write_all(dir, &exports, name)?;
        crate::report::write_package_report(dir, chart_figure.as_ref())
    })
    .stage("write")?;
    timings.insert("write".to_string(), ms_since(t));
    Ok(ProcessReport { name: name.to_string(), package: dest.to_path_buf(), brdf: est.brdf, uncertainty: est.uncertainty.clone(), white_balance, warnings: all_warnings, timings_ms: timings })
}

/// Smallest whole factor that brings `long` pixels to at most `max` (1 when already there).
fn shrink_factor(long: usize, max: usize) -> usize {
    long.div_ceil(max.max(64)).max(1)
}

/// `img` shrunk by the whole factor `k` (OpenCV `INTER_AREA`: each pixel the mean of a k x k
/// block; a partial block at the edge is dropped).
fn shrink_image(img: &RgbImage, k: usize) -> Result<RgbImage> {
    let (w, h) = (img.width / k, img.height / k);
    crate::cv::resize_area(&img.crop(0, 0, w * k, h * k), w, h)
}


/// The frontal window `[x, y, w, h]` (exemplar pixels) in the crop's coordinates.
fn frontal_in_crop(f: [usize; 4], crop: (usize, usize, usize, usize), mask: &Mask, dir: &Path) -> Result<Frontal> {
    let [x, y, w, h] = f;
    let (cx, cy, cw, ch) = crop;
    if x + w > mask.width || y + h > mask.height {
        return Err(Error::invalid(
            dir.join("capture.toml"),
            format!("[exemplar] frontal = [{x}, {y}, {w}, {h}] reaches outside the {}x{} exemplar photo", mask.width, mask.height),
        ));
    }
    let (x0, y0) = (x.max(cx), y.max(cy));
    let (x1, y1) = ((x + w).min(cx + cw), (y + h).min(cy + ch));
    if x1 <= x0 || y1 <= y0 {
        return Err(Error::invalid(dir.join("capture.toml"), format!("[exemplar] frontal = [{x}, {y}, {w}, {h}] lies outside the region of interest")));
    }
    Ok(Frontal { x: x0 - cx, y: y0 - cy, w: x1 - x0, h: y1 - y0 })
}
