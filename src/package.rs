//! The material package (specs/capture-format.md): `material.json` (schema
//! "swatch.material/1"), `sphere.exr` and `preview.png`, written into a staging folder that is
//! renamed into place only when complete, so a package appears whole or not at all.

use crate::error::{Error, Result};
use crate::estimate::{Estimate, EstimatorSettings};
use crate::export::ExportedMaterial;
use crate::material::{BrdfRecord, Material};
use crate::image::{luminance, Mask, RgbImage};
use crate::io;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Schema identifier of material.json.
pub const SCHEMA: &str = "swatch.material/1";

/// material.json, field for field as in capture-format.md, plus swatch's additions.
#[derive(Debug, Serialize)]
pub struct MaterialJson<'a> {
    /// Always [`SCHEMA`].
    pub schema: &'static str,
    /// Capture name.
    pub capture: String,
    /// The estimate (capture-format.md's `brdf` block).
    pub brdf: BrdfRecord,
    /// White balance applied before estimation.
    pub white_balance: WhiteBalance,
    /// Loss curve, warnings and the estimator's state.
    pub diagnostics: Diagnostics<'a>,
    /// 90 % intervals of the brdf's parameters (absent for the paper method).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<crate::estimate::uncertainty::Uncertainty>,
    /// Shadowing and interreflection: whether the fit forgave them, the evidence and the
    /// threshold (absent for the paper method).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model_terms: Option<crate::estimate::robust::ModelTerms>,
    /// Milliseconds per stage.
    pub timings_ms: BTreeMap<String, f64>,
    /// Every setting the estimator ran with (the paper's open choices included).
    pub estimator: &'a EstimatorSettings,
    /// `swatch process`'s additions (absent for `swatch estimate`).
    #[serde(flatten)]
    pub process: Option<ProcessRecord<'a>>,
    /// The glTF / USD / MaterialX exports: the BRDF they carry, its GGX fit, ior and maps.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub exports: Option<ExportedMaterial>,
    /// Which program wrote this.
    pub software: Software,
}

/// What `swatch process` adds to material.json: the chart, where the images came from, the
/// estimator's own step times and the mesostructure block.
#[derive(Debug, Serialize)]
pub struct ProcessRecord<'a> {
    /// The chart as read (null when none was accepted).
    pub chart: Option<&'a crate::chart::ChartReading>,
    /// Every chart candidate, accepted or not.
    pub chart_candidates: &'a [crate::chart::Candidate],
    /// The inputs and the images the estimate used.
    pub inputs: InputsRecord,
    /// Milliseconds per estimator step.
    pub estimate_steps_ms: BTreeMap<String, f64>,
    /// What was synthesised and how well, or why not (mesostructure section of the README).
    pub mesostructure: serde_json::Value,
}

/// `inputs` of material.json.
#[derive(Clone, Debug, Serialize)]
pub struct InputsRecord {
    /// Where the exemplar came from.
    pub exemplar: ViewSource,
    /// Where the probe came from.
    pub probe: ViewSource,
    /// How `exemplar_hdr.exr` relates to the photo.
    pub exemplar_hdr: ExemplarHdr,
    /// How `probe_hdr.exr` is oriented.
    pub probe_hdr: ProbeHdr,
}

/// One view (exemplar or probe): merged from brackets, or read from a merged file.
#[derive(Clone, Debug, Serialize)]
#[serde(untagged)]
pub enum ViewSource {
    /// Bracketed exposures merged by swatch.
    Brackets {
        /// The bracket folder.
        brackets: String,
        /// Number of brackets.
        count: usize,
        /// Relative exposure of each bracket (t ISO / 100 / N^2, seconds).
        relative_exposures_s: Vec<f64>,
        /// Alignment shift of each bracket, pixels.
        aligned_offsets_px: Vec<(i32, i32)>,
        /// The merge mode.
        merge_mode: crate::hdr::MergeMode,
        /// Where the camera response came from (none for 16-bit brackets).
        response: Option<String>,
        /// Pixels clipped in every bracket.
        clipped_pixels: usize,
    },
    /// An already merged HDR file.
    File {
        /// Its path.
        file: String,
    },
}

/// `inputs.exemplar_hdr`: the crop of the photo and the scale of exemplar_hdr.exr.
#[derive(Clone, Debug, Serialize)]
pub struct ExemplarHdr {
    /// `[x, y, w, h]` of the crop in photo pixels.
    pub crop_px: [usize; 4],
    /// Photo pixels per exemplar_hdr.exr pixel.
    pub scale: usize,
}

/// `inputs.probe_hdr`: the panorama's yaw (conventions.md `yaw_deg`), degrees.
#[derive(Clone, Debug, Serialize)]
pub struct ProbeHdr {
    /// Panorama longitude of the camera's viewing direction, degrees.
    pub yaw_deg: f32,
}

/// `white_balance` of material.json.
#[derive(Clone, Debug, Serialize)]
pub struct WhiteBalance {
    /// "chart" or "none".
    pub source: &'static str,
    /// Per-channel gains applied to exemplar and probe.
    pub gains: [f32; 3],
}

/// `diagnostics` of material.json.
#[derive(Debug, Serialize)]
pub struct Diagnostics<'a> {
    /// `[m, loss]` per roughness evaluated.
    pub profile_loss: &'a [[f32; 2]],
    /// Advice for the photographer.
    pub warnings: Vec<String>,
    /// Optimiser iterations, all fits together.
    pub iterations: usize,
    /// Whether a highlight was found (no specular search otherwise).
    pub highlight_observed: bool,
    /// Starting diffuse albedo.
    pub diffuse_init: [f32; 3],
    /// "frontal" or "automatic".
    pub diffuse_init_strategy: &'a str,
    /// Noise level of the prepared photo, sqrt-radiance units.
    pub noise_sqrt: f32,
    /// Pixels used after halving.
    pub photo_pixels: usize,
}

/// `software` of material.json.
#[derive(Debug, Serialize)]
pub struct Software {
    /// "swatch".
    pub name: &'static str,
    /// Crate version.
    pub version: &'static str,
}

impl Software {
    /// This build of swatch.
    pub fn this() -> Self {
        Self { name: "swatch", version: env!("CARGO_PKG_VERSION") }
    }
}

/// Largest side of the preview sphere (sphere.exr, preview.png), pixels: rendering it costs as
/// much as the estimate beyond this.
pub const PREVIEW_MAX_PX: usize = 256;

/// Side of the preview sphere: the mask's bounding-box height, within `[64, max]` pixels.
pub fn preview_size(mask: &Mask, max: usize) -> usize {
    mask.bounding_box().map(|(_, _, _, h)| h).unwrap_or(256).clamp(64, max.max(64))
}

impl<'a> MaterialJson<'a> {
    /// Assembles material.json from an estimate (its material without maps or exports).
    pub fn new(capture: &str, est: &'a Estimate, settings: &'a EstimatorSettings, wb: WhiteBalance, extra_warnings: &[String]) -> Self {
        Self::from_material(capture, &Material::from_estimate(est), est, settings, wb, extra_warnings)
    }

    /// Assembles material.json from `material` (brdf, uncertainty) and the estimate's diagnostics.
    pub fn from_material(
        capture: &str,
        material: &Material,
        est: &'a Estimate,
        settings: &'a EstimatorSettings,
        wb: WhiteBalance,
        extra_warnings: &[String],
    ) -> Self {
        let mut warnings = extra_warnings.to_vec();
        warnings.extend(est.warnings.iter().cloned());
        Self {
            schema: SCHEMA,
            capture: capture.to_string(),
            brdf: material.brdf_record(),
            white_balance: wb,
            diagnostics: Diagnostics {
                profile_loss: &est.profile_loss,
                warnings,
                iterations: est.iterations,
                highlight_observed: est.highlight_observed,
                diffuse_init: est.diffuse_init,
                diffuse_init_strategy: &est.diffuse_init_strategy,
                noise_sqrt: est.noise_sqrt,
                photo_pixels: est.photo_pixels,
            },
            uncertainty: material.uncertainty.clone(),
            model_terms: est.model_terms,
            timings_ms: est.timings_ms.clone(),
            estimator: settings,
            process: None,
            exports: None,
            software: Software::this(),
        }
    }
}

/// Exposure that maps the 99th-percentile luminance inside `mask` to 0.8 (preview tone mapping
/// by exposure only, conventions.md "Colour").
pub fn preview_exposure(img: &RgbImage, mask: &Mask) -> f32 {
    let mut l: Vec<f32> = img.pixels.iter().zip(&mask.inside).filter(|(_, &m)| m).map(|(p, _)| luminance(*p)).collect();
    if l.is_empty() {
        return 1.0;
    }
    l.sort_by(|a, b| a.total_cmp(b));
    let p99 = l[((l.len() as f32 * 0.99) as usize).min(l.len() - 1)];
    if p99 > 0.0 && p99.is_finite() {
        0.8 / p99
    } else {
        1.0
    }
}

/// Exemplar crop (mask bounding box) beside the sphere, both scaled to `height` rows
/// (nearest neighbour), on one canvas.
pub fn side_by_side(crop: &RgbImage, sphere: &RgbImage) -> RgbImage {
    let h = sphere.height;
    let cw = (crop.width * h).div_ceil(crop.height.max(1)).max(1);
    let mut out = RgbImage::new(cw + sphere.width, h);
    for y in 0..h {
        let sy = (y * crop.height / h).min(crop.height - 1);
        for x in 0..cw {
            let sx = (x * crop.width / cw).min(crop.width - 1);
            *out.get_mut(x, y) = crop.get(sx, sy);
        }
        for x in 0..sphere.width {
            *out.get_mut(cw + x, y) = sphere.get(x, y);
        }
    }
    out
}

/// Staging folder beside `dest`: `.<name>.staging-<pid>@<host>[@slurm<job>_<task>]`.
pub fn staging_dir(dest: &Path) -> PathBuf {
    let name = dest.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "package".into());
    dest.with_file_name(crate::owner::staging_name(&name))
}

/// Writes a package: `write` fills the staging folder, whose files and folders are then
/// flushed to disk (fsync), and it takes the place of `dest` in one step: `renameat2` with
/// `RENAME_EXCHANGE` swaps it with an older package there, so a reader sees the old package or
/// the new one, never neither; the old one, left at the staging name, is removed after. Where
/// the file system cannot exchange (EINVAL, ENOSYS: some network file systems), the old package
/// is renamed aside first and put back if the new one cannot take its place. The outbox folder
/// is flushed after the rename, so a `done` journalled after this returns survives a power
/// cut. On failure the staging folder is removed and `dest` is left as it was.
pub fn write_package(dest: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let parent = dest.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, "creating the output folder", e))?;
    let stage = staging_dir(dest);
    let _ = std::fs::remove_dir_all(&stage);
    std::fs::create_dir_all(&stage).map_err(|e| Error::io(&stage, "creating the staging folder", e))?;
    let result = write(&stage).and_then(|()| sync_tree(&stage)).and_then(|()| {
        if dest.exists() {
            replace(&stage, dest)
        } else {
            std::fs::rename(&stage, dest).map_err(|e| Error::io(dest, "renaming the package into place", e))
        }
    });
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&stage);
        return result;
    }
    sync_dir(parent)
}

/// Puts the complete package `stage` in the place of the package `dest` (see [`write_package`]).
fn replace(stage: &Path, dest: &Path) -> Result<()> {
    use rustix::fs::{renameat_with, RenameFlags, CWD};
    match renameat_with(CWD, stage, CWD, dest, RenameFlags::EXCHANGE) {
        Ok(()) => {
            // `stage` now holds the previous package.
            let _ = std::fs::remove_dir_all(stage);
            Ok(())
        }
        Err(e) if e == rustix::io::Errno::INVAL || e == rustix::io::Errno::NOSYS || e == rustix::io::Errno::OPNOTSUPP => {
            let old = dest.with_file_name(crate::owner::set_aside_name(
                &dest.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
            ));
            std::fs::rename(dest, &old).map_err(|e| Error::io(dest, "moving the previous package aside", e))?;
            if let Err(e) = std::fs::rename(stage, dest) {
                // Put the previous package back rather than leave no package.
                let _ = std::fs::rename(&old, dest);
                return Err(Error::io(dest, "renaming the package into place", e));
            }
            let _ = std::fs::remove_dir_all(&old);
            Ok(())
        }
        Err(e) => Err(Error::io(dest, "exchanging the new package with the previous one", e.into())),
    }
}

/// Flushes every file under `dir`, the folders below it and `dir` itself to disk.
fn sync_tree(dir: &Path) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, "listing the staged package", e))?;
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, "listing the staged package", e))?;
        let path = entry.path();
        let kind = entry.file_type().map_err(|e| Error::io(&path, "reading the file type", e))?;
        if kind.is_dir() {
            sync_tree(&path)?;
        } else if kind.is_file() {
            std::fs::File::open(&path).and_then(|f| f.sync_all()).map_err(|e| Error::io(&path, "flushing to disk", e))?;
        }
    }
    sync_dir(dir)
}

/// Flushes the folder `dir` (its entries: names renamed or created in it) to disk.
fn sync_dir(dir: &Path) -> Result<()> {
    std::fs::File::open(dir).and_then(|f| f.sync_all()).map_err(|e| Error::io(dir, "flushing the folder to disk", e))
}

/// Writes `material.json` into `dir`.
pub fn write_json(dir: &Path, name: &str, value: &impl Serialize) -> Result<()> {
    let path = dir.join(name);
    let text = serde_json::to_string_pretty(value).map_err(|e| Error::invalid(&path, format!("serialising: {e}")))?;
    std::fs::write(&path, text + "\n").map_err(|e| Error::io(&path, "writing", e))
}

/// Writes the sphere and the preview of an estimate into `dir` (the preview resampled up to
/// at least [`crate::report::PREVIEW_MIN_WIDTH_PX`] wide when smaller).
pub fn write_renders(dir: &Path, sphere: &RgbImage, exemplar: &RgbImage, mask: &Mask) -> Result<()> {
    io::write_exr(&dir.join("sphere.exr"), sphere)?;
    let exposure = preview_exposure(exemplar, mask);
    let (x, y, w, h) = mask.bounding_box().unwrap_or((0, 0, exemplar.width, exemplar.height));
    let preview = crate::image::widened_to(side_by_side(&exemplar.crop(x, y, w, h), sphere), crate::report::PREVIEW_MIN_WIDTH_PX);
    io::write_png_srgb(&dir.join("preview.png"), &preview, exposure)
}
