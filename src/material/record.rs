//! material.json (schema "swatch.material/1", capture-format.md) as one typed record:
//! [`MaterialRecord`] is what the package writer serialises and what readers (`swatch render`,
//! report.html, the station's contact sheet, tests) deserialise, block for block: the BRDF and
//! its model, white balance, diagnostics, intervals, the model terms, timings, the estimator
//! summary, `swatch process`'s additions (chart, inputs, mesostructure) and the exports.
//!
//! Figures that can be unmeasurable (some mesostructure quality figures) are `Option`s, written
//! as `null`; every other number must be finite, or the package is not written
//! ([`crate::package::write_json`]).

use std::collections::BTreeMap;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize};

use super::{BrdfRecord, Material};
use crate::chart::{Candidate, ChartReading};
use crate::error::{Error, Result};
use crate::estimate::robust::{DepartureMode, ModelTerms, Surface};
use crate::estimate::uncertainty::Uncertainty;
use crate::estimate::{Estimate, EstimatorSettings, Method, Speed};
use crate::export::ExportedMaterial;

/// Schema identifier of material.json.
pub const SCHEMA: &str = "swatch.material/1";

/// material.json, field for field as in capture-format.md, plus swatch's additions, in the
/// order written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaterialRecord {
    /// Always [`SCHEMA`].
    pub schema: String,
    /// Capture name.
    pub capture: String,
    /// The estimate (capture-format.md's `brdf` block).
    pub brdf: BrdfRecord,
    /// White balance applied before estimation.
    pub white_balance: WhiteBalance,
    /// Loss curve, warnings and the estimator's state.
    pub diagnostics: Diagnostics,
    /// 90 % intervals of the brdf's parameters (absent for the paper method).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<Uncertainty>,
    /// Shadowing and interreflection: whether the fit forgave them, the evidence and the
    /// threshold (absent for the paper method).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_terms: Option<ModelTerms>,
    /// Milliseconds per stage.
    pub timings_ms: BTreeMap<String, f64>,
    /// What the estimator was and how it was set ([`EstimatorSummary`]).
    pub estimator: EstimatorRecord,
    /// `swatch process`'s additions (absent for `swatch estimate`).
    #[serde(flatten)]
    pub process: Option<ProcessRecord>,
    /// The glTF / USD / MaterialX exports: the BRDF they carry, its GGX fit, ior and maps.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exports: Option<ExportedMaterial>,
    /// Which program wrote this.
    pub software: Software,
}

/// The keys [`ProcessRecord`] adds at the top level of material.json.
const PROCESS_KEYS: [&str; 5] = ["chart", "chart_candidates", "inputs", "estimate_steps_ms", "mesostructure"];

impl MaterialRecord {
    /// The record of an estimate: its material without maps, diagnostics, timings and the
    /// estimator summary of `settings`; no process block or exports yet.
    pub fn new(capture: &str, est: &Estimate, settings: &EstimatorSettings, wb: WhiteBalance, extra_warnings: &[String]) -> Result<Self> {
        Self::from_material(capture, &Material::from_estimate(est), est, settings, wb, extra_warnings)
    }

    /// The record of `material` (brdf, uncertainty) with the estimate's diagnostics; the
    /// warnings are `extra_warnings` followed by the estimate's.
    pub fn from_material(
        capture: &str,
        material: &Material,
        est: &Estimate,
        settings: &EstimatorSettings,
        wb: WhiteBalance,
        extra_warnings: &[String],
    ) -> Result<Self> {
        let mut warnings = extra_warnings.to_vec();
        warnings.extend(est.warnings.iter().cloned());
        Ok(Self {
            schema: SCHEMA.into(),
            capture: capture.to_string(),
            brdf: material.brdf_record(),
            white_balance: wb,
            diagnostics: Diagnostics {
                profile_loss: est.profile_loss.clone(),
                warnings,
                iterations: est.iterations,
                highlight_observed: est.highlight_observed,
                diffuse_init: est.diffuse_init,
                diffuse_init_strategy: est.diffuse_init_strategy.clone(),
                noise_sqrt: est.noise_sqrt,
                photo_pixels: est.photo_pixels,
            },
            uncertainty: material.uncertainty.clone(),
            model_terms: est.model_terms,
            timings_ms: est.timings_ms.clone(),
            estimator: EstimatorRecord::Summary(Box::new(EstimatorSummary::of(settings, est.model_terms.as_ref())?)),
            process: None,
            exports: None,
            software: Software::this(),
        })
    }

    /// Reads a whole material.json (any version of schema "swatch.material/1" swatch wrote:
    /// an older package's `estimator` reads as [`EstimatorRecord::AllSettings`]). Errors name
    /// the file and the key.
    pub fn read(path: &Path) -> Result<Self> {
        let value: serde_json::Value = read_typed(path, "reading the material")?;
        let record: Self = from_value(&value).map_err(|e| Error::invalid(path, e))?;
        if record.schema != SCHEMA {
            return Err(Error::invalid(path, format!("schema \"{}\" is not {SCHEMA}", record.schema)));
        }
        if record.process.is_none() && PROCESS_KEYS.iter().any(|k| value.get(k).is_some()) {
            // The flattened block is all or nothing: say what is wrong with it.
            let e = from_value::<ProcessRecord>(&value).err().unwrap_or_else(|| "the process block is incomplete".into());
            return Err(Error::invalid(path, e));
        }
        Ok(record)
    }

    /// The material this record describes: the model (which must be one swatch knows), its
    /// values, intervals and, with mesostructure, the maps; `path` names the file in errors.
    pub fn material(&self, path: &Path) -> Result<Material> {
        let mut m = Material::from_brdf_record(&self.brdf, self.uncertainty.clone(), path)?;
        if let (Some(exports), Some(ProcessRecord { mesostructure: MesostructureRecord::Synthesised(block), .. })) =
            (&self.exports, &self.process)
        {
            if exports.maps.is_some() {
                m.maps = Some(super::MesostructureMaps::in_package(block.texture_px, exports.brdf));
            }
        }
        Ok(m)
    }

    /// The warnings of `diagnostics`.
    pub fn warnings(&self) -> &[String] {
        &self.diagnostics.warnings
    }
}

/// The part of a material.json a hand-written material needs (`swatch render`) and the
/// station's contact sheet shows: the `brdf` block, with `uncertainty` and
/// `diagnostics.warnings` when present. The blocks are [`MaterialRecord`]'s own types.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct MaterialHead {
    /// The `brdf` block.
    pub brdf: BrdfRecord,
    /// The intervals, when present.
    #[serde(default)]
    pub uncertainty: Option<Uncertainty>,
    /// The warnings, when present.
    #[serde(default)]
    pub diagnostics: Option<DiagnosticsHead>,
}

/// `diagnostics.warnings` alone (see [`MaterialHead`]).
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct DiagnosticsHead {
    /// Advice for the photographer.
    #[serde(default)]
    pub warnings: Vec<String>,
}

impl MaterialHead {
    /// Reads the head of a material.json; errors name the file and the key.
    pub fn read(path: &Path) -> Result<Self> {
        read_typed(path, "reading the material")
    }

    /// The warnings (none when the file has no diagnostics).
    pub fn warnings(&self) -> &[String] {
        self.diagnostics.as_ref().map_or(&[], |d| &d.warnings)
    }
}

/// Reads the JSON file `path` into `T`; errors name the file and the key path.
pub fn read_typed<T: DeserializeOwned>(path: &Path, what: &'static str) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, what, e))?;
    let de = &mut serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(de).map_err(|e| Error::invalid(path, describe(e)))
}

/// `T` from a parsed JSON value; the error names the key path.
fn from_value<T: DeserializeOwned>(value: &serde_json::Value) -> std::result::Result<T, String> {
    serde_path_to_error::deserialize(value).map_err(describe)
}

/// `key.path: what is wrong` (the bare message at the top level).
fn describe<E: std::fmt::Display>(e: serde_path_to_error::Error<E>) -> String {
    let path = e.path().to_string();
    if path == "." {
        e.inner().to_string()
    } else {
        format!("{path}: {}", e.inner())
    }
}

/// Where the white-balance gains came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WhiteBalanceSource {
    /// The ColorChecker's neutral patches.
    Chart,
    /// No chart read: gains 1.
    None,
}

impl WhiteBalanceSource {
    /// The word written in material.json.
    pub fn as_str(self) -> &'static str {
        match self {
            WhiteBalanceSource::Chart => "chart",
            WhiteBalanceSource::None => "none",
        }
    }
}

impl std::fmt::Display for WhiteBalanceSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// `white_balance` of material.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WhiteBalance {
    /// "chart" or "none".
    pub source: WhiteBalanceSource,
    /// Per-channel gains applied to exemplar and probe (green = 1, dimensionless).
    pub gains: [f32; 3],
}

impl WhiteBalance {
    /// No white balance: gains 1.
    pub fn none() -> Self {
        Self { source: WhiteBalanceSource::None, gains: [1.0; 3] }
    }
}

/// `diagnostics` of material.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Diagnostics {
    /// `[m, loss]` per roughness evaluated (loss in the method's own units).
    pub profile_loss: Vec<[f32; 2]>,
    /// Advice for the photographer.
    pub warnings: Vec<String>,
    /// Optimiser iterations, all fits together.
    pub iterations: usize,
    /// Whether a highlight was found (no specular search otherwise).
    pub highlight_observed: bool,
    /// Starting diffuse albedo.
    pub diffuse_init: [f32; 3],
    /// "frontal" or "automatic".
    pub diffuse_init_strategy: String,
    /// Noise level of the prepared photo, sqrt-radiance units.
    pub noise_sqrt: f32,
    /// Pixels used after halving.
    pub photo_pixels: usize,
}

/// `software` of material.json and error.json.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Software {
    /// "swatch".
    pub name: String,
    /// Crate version.
    pub version: String,
}

impl Software {
    /// This build of swatch.
    pub fn this() -> Self {
        Self { name: "swatch".into(), version: env!("CARGO_PKG_VERSION").into() }
    }
}

// ---- the estimator ----------------------------------------------------------------------

/// material.json `estimator`: the summary this version writes, or what an older one wrote.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum EstimatorRecord {
    /// What the estimate was made with ([`EstimatorSummary`]).
    Summary(Box<EstimatorSummary>),
    /// Packages written up to commit e7e4339: every setting of that version's
    /// `EstimatorSettings` (told apart by its `prefilter` key), kept as written.
    AllSettings(serde_json::Value),
}

impl<'de> Deserialize<'de> for EstimatorRecord {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let v = serde_json::Value::deserialize(d)?;
        if v.get("prefilter").is_some() {
            return Ok(EstimatorRecord::AllSettings(v));
        }
        from_value(&v).map(|s| EstimatorRecord::Summary(Box::new(s))).map_err(serde::de::Error::custom)
    }
}

/// What the estimate was made with, enough to reproduce it: `EstimatorSettings::preset(method,
/// speed)` of swatch `version`, with `differs_from_preset` applied, is every setting the run
/// used; and which departures from the convex premise the fit modelled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EstimatorSummary {
    /// The estimator ("robust" or "paper").
    pub method: Method,
    /// The speed preset ("fast", "default", "accurate"); null for the paper method, which has
    /// one setting whatever `--speed` says.
    pub speed: Option<Speed>,
    /// Analysis-sphere diameter used, pixels (the resolution of the comparison).
    pub sphere_diameter: usize,
    /// Number of log-spaced roughness values over [0.005, 0.3] searched.
    pub roughness_grid: usize,
    /// Settings that differ from that preset, by key path into `EstimatorSettings` (for
    /// example `robust.reverse_weight`, as benches' `--set` changes them), with the value used;
    /// empty when the preset ran as it is.
    pub differs_from_preset: BTreeMap<String, serde_value::Value>,
    /// Which departures the loss forgave and why; null for the paper method (it has none).
    pub model_terms: Option<TermsSummary>,
    /// The paper method's open choices, every one (what the paper leaves open is part of the
    /// method as run); absent for the robust method.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paper: Option<crate::estimate::paper::PaperParams>,
    /// The swatch version whose presets these are.
    pub version: String,
}

/// The model terms of an estimate in words (the evidence is material.json `model_terms`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TermsSummary {
    /// How they were chosen (`robust.departures`): auto, never or always.
    pub mode: DepartureMode,
    /// The departures the loss forgave ("shadowing", "interreflection"); empty: none.
    pub used: Vec<String>,
    /// Why each was used or not, and which colour-surface distance the fit used.
    pub why: String,
    /// The colour-surface distance of the estimate's fit (`robust.surface`).
    #[serde(default)]
    pub surface: Surface,
}

impl TermsSummary {
    /// The summary of `terms`.
    pub fn of(terms: &ModelTerms) -> Self {
        let choices = [("shadowing", &terms.shadowing), ("interreflection", &terms.interreflection)];
        let used = choices.iter().filter(|(_, c)| c.used).map(|(n, _)| n.to_string()).collect();
        let why = match terms.mode {
            DepartureMode::Auto => {
                let parts: Vec<String> = choices
                    .iter()
                    .map(|(n, c)| {
                        let (rel, verdict) = if c.used { ("above", "used") } else { ("not above", "not used") };
                        format!("{n} {verdict}: evidence {:.4} {rel} the threshold {:.4}", c.evidence, c.threshold)
                    })
                    .collect();
                format!(
                    "auto: a departure is modelled when the share of the photo's pixels along it, in connected regions more than {} noise levels from a fit without it, is above the threshold; {}",
                    crate::estimate::robust::EVIDENCE_SIGMAS,
                    parts.join("; ")
                )
            }
            DepartureMode::Never => "never: the plain convex premise (robust.departures = never)".into(),
            DepartureMode::Always => "always: both departures forgiven on every capture (robust.departures = always)".into(),
        };
        let surface = match terms.surface() {
            Surface::Triangles => "the exact distance to the colour surface (triangles)",
            Surface::Plane => "the distance to the colour surface's tangent planes (plane)",
        };
        let why = format!("{why}; the fit measured {surface}");
        Self { mode: terms.mode, used, why, surface: terms.surface() }
    }
}

impl EstimatorSummary {
    /// The summary of a run with `settings` whose fit chose `terms`.
    pub fn of(settings: &EstimatorSettings, terms: Option<&ModelTerms>) -> Result<Self> {
        let preset = EstimatorSettings::preset(settings.method, settings.speed.unwrap_or(Speed::Default));
        let leaves = |s: &EstimatorSettings| -> Result<BTreeMap<String, serde_value::Value>> {
            let v = serde_value::to_value(s).map_err(|e| Error::Usage(format!("summarising the estimator settings: {e}")))?;
            let mut out = BTreeMap::new();
            flatten_leaves(&v, String::new(), &mut out);
            Ok(out)
        };
        let (used, base) = (leaves(settings)?, leaves(&preset)?);
        let differs_from_preset = used.into_iter().filter(|(k, v)| base.get(k) != Some(v)).collect();
        Ok(Self {
            method: settings.method,
            speed: settings.speed,
            sphere_diameter: settings.sphere_diameter,
            roughness_grid: settings.roughness_grid,
            differs_from_preset,
            model_terms: terms.map(TermsSummary::of),
            paper: (settings.method == Method::Paper).then(|| settings.paper.clone()),
            version: env!("CARGO_PKG_VERSION").into(),
        })
    }
}

/// The leaves of a serialised settings tree by dotted key path (struct fields and map keys;
/// sequences and options are leaves).
fn flatten_leaves(v: &serde_value::Value, prefix: String, out: &mut BTreeMap<String, serde_value::Value>) {
    use serde_value::Value;
    match v {
        Value::Map(m) => {
            for (k, child) in m {
                let key = match k {
                    Value::String(s) => s.clone(),
                    other => format!("{other:?}"),
                };
                let path = if prefix.is_empty() { key } else { format!("{prefix}.{key}") };
                flatten_leaves(child, path, out);
            }
        }
        Value::Newtype(inner) => flatten_leaves(inner, prefix, out),
        leaf => {
            out.insert(prefix, leaf.clone());
        }
    }
}

// ---- swatch process's additions ---------------------------------------------------------

/// What `swatch process` adds to material.json: the chart, where the images came from, the
/// estimator's own step times and the mesostructure block.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProcessRecord {
    /// The chart as read (null when none was accepted).
    pub chart: Option<ChartReading>,
    /// Every chart candidate, accepted or not.
    pub chart_candidates: Vec<Candidate>,
    /// The inputs and the images the estimate used.
    pub inputs: InputsRecord,
    /// Milliseconds per estimator step.
    pub estimate_steps_ms: BTreeMap<String, f64>,
    /// What was synthesised and how well, or why not (mesostructure section of the README).
    pub mesostructure: MesostructureRecord,
}

/// `inputs` of material.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExemplarHdr {
    /// `[x, y, w, h]` of the crop in photo pixels.
    pub crop_px: [usize; 4],
    /// Photo pixels per exemplar_hdr.exr pixel.
    pub scale: usize,
}

/// `inputs.probe_hdr`: the panorama's yaw (conventions.md `yaw_deg`), degrees.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProbeHdr {
    /// Panorama longitude of the camera's viewing direction, degrees.
    pub yaw_deg: f32,
}

// ---- mesostructure ----------------------------------------------------------------------

/// material.json `mesostructure`: what was synthesised and how well, or why not. Keys are
/// written in alphabetical order (as since the block's first version); figures are f64 copies
/// of the f32 measurements.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum MesostructureRecord {
    /// No `[mesostructure]` in capture.toml.
    Skipped {
        /// Why, in words.
        skipped: String,
    },
    /// Synthesised: the maps' source, quality figures and timings.
    Synthesised(Box<MesostructureBlock>),
}

impl<'de> Deserialize<'de> for MesostructureRecord {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let v = serde_json::Value::deserialize(d)?;
        match v.get("skipped").and_then(serde_json::Value::as_str) {
            Some(why) => Ok(MesostructureRecord::Skipped { skipped: why.to_string() }),
            None => from_value(&v).map(MesostructureRecord::Synthesised).map_err(serde::de::Error::custom),
        }
    }
}

/// Files of the master tile's own maps, registered to the photo crop.
pub const MASTER_TILE_FILES: [&str; 3] = ["master_normal.exr", "master_normal.png", "master_specular_occlusion.exr"];

impl MesostructureRecord {
    /// The block of a capture without `[mesostructure]`.
    pub fn skipped() -> Self {
        MesostructureRecord::Skipped { skipped: "no [mesostructure] in capture.toml: BRDF only, no normal or specular-occlusion maps".into() }
    }

    /// The block of a synthesis `m`; `micro` is the joint fit's microfacet BRDF (none when the
    /// joint fit was off), `apparent` the estimator's.
    pub fn synthesised(m: &crate::mesostructure::Mesostructure, micro: Option<&crate::brdf::Brdf>, apparent: &crate::brdf::Brdf) -> Self {
        let q = &m.quality;
        let o = &q.orientation;
        let brdf = match micro {
            Some(b) => MesostructureBrdf::Joint {
                method: "m and rho_s fitted on the master tile with the resampled exemplar's normals (quantiles of ln(1 + v / median) luminance); rho_d the estimator's".into(),
                roughness_apparent: apparent.roughness.into(),
                roughness_microfacet: b.roughness.into(),
                specular_albedo_apparent: apparent.specular_albedo.into(),
                specular_albedo_microfacet: b.specular_albedo.into(),
                used_by: "brdf (top level), sphere.exr and preview.png: the apparent BRDF, for a surface rendered without normal maps; normal.exr, master_normal.exr, specular_occlusion.exr and mesostructure_preview.png: the microfacet BRDF, for rendering with the normal map".into(),
            },
            None => MesostructureBrdf::Apparent {
                roughness_apparent: apparent.roughness.into(),
                used_by: "joint fit off: the normal maps were synthesised with the apparent BRDF (top level)".into(),
            },
        };
        MesostructureRecord::Synthesised(Box::new(MesostructureBlock {
            brdf,
            exemplar: m.exemplar.clone(),
            master_tile_files: MASTER_TILE_FILES.map(String::from).to_vec(),
            master_tile_px: [m.tile_width, m.tile_height],
            neighbourhood_px: m.neighbourhood_px,
            quality: MesostructureQuality {
                edge_statistic: EdgeStatisticRecord {
                    exemplar: finite(q.edges.exemplar),
                    master_tile: finite(q.edges.tile),
                    texture: finite(q.edges.texture),
                },
                exemplar_resampled_by: q.scale.factor.into(),
                exemplar_scale_measured: finite(q.scale.measured),
                exemplar_scale_px: finite(q.exemplar_scale_px),
                flat_baseline_error: finite(q.flat_baseline_error),
                highlight_tilt_deg: finite(q.highlight_tilt_deg),
                match_error: finite(q.match_error),
                orientation: OrientationRecord {
                    convention: format!(
                        "degrees counter-clockwise, +x right, +y up the image; the exemplar is rotated only when its anisotropy is at least {}",
                        crate::mesostructure::orientation::ANISOTROPY_MIN
                    ),
                    exemplar_anisotropy: finite(o.exemplar_anisotropy),
                    exemplar_rotated_by_deg: o.rotation_deg.into(),
                    lighting_anisotropy: finite(o.lighting_anisotropy),
                    measured_deg: finite(o.measured_deg),
                    photo_anisotropy: finite(o.photo_anisotropy),
                },
                photo_scale_px: finite(q.photo_scale_px),
                rerender_error: finite(q.rerender_error),
                scale_ratio: finite(q.scale_ratio),
                source_scale_px: finite(q.source_scale_px),
                texture_vs_master_slope_tv: finite(q.texture_tv_distance),
            },
            search: format!("{:?}", m.search),
            texture_px: m.large.size,
            timings_ms: MesostructureTimings {
                matching: m.timings.matching_ms,
                quality: m.timings.quality_ms,
                source: m.timings.source_ms,
                texture: m.timings.large_ms,
            },
        }))
    }
}

/// `Some(x)` widened to f64 when finite; `None` (null: not measured) otherwise.
fn finite(x: f32) -> Option<f64> {
    x.is_finite().then_some(f64::from(x))
}

/// A synthesised mesostructure's block (see [`MesostructureRecord::synthesised`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MesostructureBlock {
    /// The BRDF the maps were synthesised with, beside the apparent one.
    pub brdf: MesostructureBrdf,
    /// The exemplar the details were borrowed from (calib/mesostructure).
    pub exemplar: String,
    /// The master tile's own maps in the package ([`MASTER_TILE_FILES`]).
    pub master_tile_files: Vec<String>,
    /// Master tile width and height, photo pixels.
    pub master_tile_px: [usize; 2],
    /// Matching window side, pixels.
    pub neighbourhood_px: usize,
    /// How well the synthesis explains the master tile.
    pub quality: MesostructureQuality,
    /// The search method (`PatchMatch` or `Exhaustive`).
    pub search: String,
    /// Side of the square tileable texture (normal.exr, specular_occlusion.exr), pixels.
    pub texture_px: usize,
    /// Milliseconds per synthesis step.
    pub timings_ms: MesostructureTimings,
}

/// `mesostructure.brdf`: with the joint fit, the microfacet BRDF beside the apparent one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum MesostructureBrdf {
    /// The joint fit ran: m and rho_s for rendering with the normal map.
    Joint {
        /// How they were fitted.
        method: String,
        /// The estimator's m (top-level `brdf.roughness`).
        roughness_apparent: f64,
        /// m for rendering with the normal map.
        roughness_microfacet: f64,
        /// The estimator's rho_s.
        specular_albedo_apparent: f64,
        /// rho_s for rendering with the normal map.
        specular_albedo_microfacet: f64,
        /// Which files use which.
        used_by: String,
    },
    /// Joint fit off: the maps were made with the apparent BRDF.
    Apparent {
        /// The estimator's m.
        roughness_apparent: f64,
        /// Which files use which.
        used_by: String,
    },
}

/// `mesostructure.quality`; null marks a figure that could not be measured (scale or
/// orientation measurement off, a tile without texture).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MesostructureQuality {
    /// Seams between copied pieces (99th percentile of neighbour normal differences over their mean).
    pub edge_statistic: EdgeStatisticRecord,
    /// Factor the exemplar was resampled by (photo pixels per exemplar texel).
    pub exemplar_resampled_by: f64,
    /// The factor measured, before clamping.
    pub exemplar_scale_measured: Option<f64>,
    /// Feature scale of the resampled exemplar's normal map, pixels.
    pub exemplar_scale_px: Option<f64>,
    /// Relative RMS of a flat surface against the master tile (compressed space).
    pub flat_baseline_error: Option<f64>,
    /// Angle of the dominant highlight's sphere normal from the view, degrees.
    pub highlight_tilt_deg: Option<f64>,
    /// Appearance difference of the chosen matches (0 perfect, about 1 unrelated).
    pub match_error: Option<f64>,
    /// The orientation measured and the rotation applied.
    pub orientation: OrientationRecord,
    /// Texture scale of the master tile, pixels.
    pub photo_scale_px: Option<f64>,
    /// Relative RMS of the re-rendered master tile against the photo (compressed space).
    pub rerender_error: Option<f64>,
    /// `photo_scale_px / source_scale_px`.
    pub scale_ratio: Option<f64>,
    /// Texture scale of the rendered source tile, pixels.
    pub source_scale_px: Option<f64>,
    /// Total-variation distance of the texture's slope histogram from the master tile's.
    pub texture_vs_master_slope_tv: Option<f64>,
}

/// `mesostructure.quality.edge_statistic`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EdgeStatisticRecord {
    /// Of the exemplar's source window.
    pub exemplar: Option<f64>,
    /// Of the synthesised master tile.
    pub master_tile: Option<f64>,
    /// Of the tileable texture.
    pub texture: Option<f64>,
}

/// `mesostructure.quality.orientation`; the measurements are null when not estimated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrientationRecord {
    /// The angle convention and the rotation rule.
    pub convention: String,
    /// The exemplar's own anisotropy.
    pub exemplar_anisotropy: Option<f64>,
    /// Rotation applied to the exemplar, degrees counter-clockwise.
    pub exemplar_rotated_by_deg: f64,
    /// The lighting's share of the rendered anisotropy.
    pub lighting_anisotropy: Option<f64>,
    /// Rotation that best matches the master tile, degrees in [-90, 90).
    pub measured_deg: Option<f64>,
    /// The master tile's anisotropy.
    pub photo_anisotropy: Option<f64>,
}

/// `mesostructure.timings_ms`, milliseconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MesostructureTimings {
    /// Matching the master tile.
    pub matching: f64,
    /// Quality figures.
    pub quality: f64,
    /// Rendering the source tile.
    pub source: f64,
    /// The tileable texture.
    pub texture: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::robust::{SurfaceMode, TermChoice};

    fn fixture(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/e7e4339").join(name)
    }

    fn json(text: &str) -> serde_json::Value {
        serde_json::from_str(text).expect("json")
    }

    /// Packages main wrote before the typed record read into it whole: serialised again, the
    /// record is the same JSON (the old `estimator` kept as written).
    #[test]
    fn packages_written_before_the_record_read_into_it() {
        for name in ["process_sample_material.json", "estimate_sample_material.json", "process_textured_material.json"] {
            let path = fixture(name);
            let text = std::fs::read_to_string(&path).expect("fixture");
            let record = MaterialRecord::read(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(matches!(record.estimator, EstimatorRecord::AllSettings(_)), "{name}: {:?}", record.estimator);
            let again = serde_json::to_string_pretty(&record).expect("serialise");
            assert_eq!(json(&again), json(&text), "{name}: the record does not keep every value");
            let m = record.material(&path).expect("material");
            assert_eq!((m.lobe, m.brdf.roughness), (crate::brdf::Lobe::Beckmann, record.brdf.roughness));
            assert_eq!(record.process.is_some(), name.starts_with("process"), "{name}");
            assert_eq!(m.maps.is_some(), name.contains("textured"), "{name}");
        }
        let textured = MaterialRecord::read(&fixture("process_textured_material.json")).expect("textured");
        let maps = textured.material(Path::new("x")).expect("material").maps.expect("maps");
        assert_eq!((maps.texture_px, maps.normal_png.as_str()), (256, "normal.png"));
        assert_eq!(maps.brdf, textured.exports.as_ref().expect("exports").brdf);
        let Some(ProcessRecord { mesostructure: MesostructureRecord::Synthesised(block), chart, .. }) = &textured.process else {
            panic!("no synthesised mesostructure block")
        };
        assert!(chart.is_some());
        assert!(matches!(block.brdf, MesostructureBrdf::Joint { .. }));
        // The block as text: key order and number formatting as json! wrote them.
        let old = json(&std::fs::read_to_string(fixture("process_textured_material.json")).unwrap())["mesostructure"].clone();
        assert_eq!(serde_json::to_string_pretty(&textured.process.as_ref().unwrap().mesostructure).unwrap(), serde_json::to_string_pretty(&old).unwrap());
    }

    #[test]
    fn a_broken_record_is_refused_with_the_file_and_the_key() {
        let dir = std::env::temp_dir().join(format!("swatch-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut v = json(&std::fs::read_to_string(fixture("process_sample_material.json")).unwrap());
        let write = |v: &serde_json::Value| {
            let p = dir.join("material.json");
            std::fs::write(&p, v.to_string()).unwrap();
            p
        };
        v["brdf"]["roughness"] = "rough".into();
        let e = MaterialRecord::read(&write(&v)).unwrap_err().to_string();
        assert!(e.contains("material.json") && e.contains("brdf.roughness"), "{e}");
        v["brdf"]["roughness"] = 0.05.into();
        v["inputs"]["exemplar_hdr"]["scale"] = "two".into();
        let e = MaterialRecord::read(&write(&v)).unwrap_err().to_string();
        assert!(e.contains("material.json") && e.contains("inputs.exemplar_hdr.scale"), "{e}");
        v["inputs"]["exemplar_hdr"]["scale"] = 2.into();
        v["mesostructure"] = serde_json::json!({"exemplar": "x"});
        let e = MaterialRecord::read(&write(&v)).unwrap_err().to_string();
        assert!(e.contains("material.json") && e.contains("mesostructure") && e.contains("brdf"), "{e}");
        v["mesostructure"] = serde_json::json!({"skipped": "no"});
        v["estimator"] = serde_json::json!({"method": "robust"});
        let e = MaterialRecord::read(&write(&v)).unwrap_err().to_string();
        assert!(e.contains("estimator") && e.contains("missing field"), "{e}");
        v["estimator"] = serde_json::json!({"method": "robust", "speed": "default", "sphere_diameter": 44, "roughness_grid": 13,
            "differs_from_preset": {}, "model_terms": null, "version": "0"});
        v["schema"] = "swatch.material/2".into();
        let e = MaterialRecord::read(&write(&v)).unwrap_err().to_string();
        assert!(e.contains("swatch.material/2"), "{e}");
        v["schema"] = SCHEMA.into();
        assert!(MaterialRecord::read(&write(&v)).is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_estimator_summary_names_the_preset_and_what_differs() {
        let preset = EstimatorSettings::preset(Method::Robust, Speed::Fast);
        let s = EstimatorSummary::of(&preset, None).unwrap();
        assert_eq!((s.method, s.speed, s.version.as_str()), (Method::Robust, Some(Speed::Fast), env!("CARGO_PKG_VERSION")));
        assert!(s.differs_from_preset.is_empty(), "{:?}", s.differs_from_preset);
        let mut set = preset.clone();
        set.robust.reverse_weight = 0.3;
        set.prefilter.halve = false;
        let s = EstimatorSummary::of(&set, None).unwrap();
        let keys: Vec<&str> = s.differs_from_preset.keys().map(String::as_str).collect();
        assert_eq!(keys, ["prefilter.halve", "robust.reverse_weight"]);
        assert_eq!(s.differs_from_preset["robust.reverse_weight"], serde_value::Value::F32(0.3));
        // As JSON: the value as the setting holds it (0.3, not its f64 widening).
        let text = serde_json::to_string(&s).unwrap();
        assert!(text.contains("\"robust.reverse_weight\":0.3") && text.contains("\"prefilter.halve\":false"), "{text}");
        // The paper method has no speed and no model terms.
        let paper = EstimatorSummary::of(&EstimatorSettings::preset(Method::Paper, Speed::Accurate), None).unwrap();
        assert_eq!((paper.speed, paper.model_terms.clone()), (None, None));
        assert_eq!(paper.paper.as_ref(), Some(&crate::estimate::paper::PaperParams::default()), "the paper's open choices");
        assert!(s.paper.is_none() && s.sphere_diameter == preset.sphere_diameter);
        assert!(paper.differs_from_preset.is_empty(), "{:?}", paper.differs_from_preset);
        let back: EstimatorRecord = serde_json::from_str(&serde_json::to_string(&EstimatorRecord::Summary(Box::new(s.clone()))).unwrap()).unwrap();
        let EstimatorRecord::Summary(back) = back else { panic!("not a summary") };
        assert_eq!((back.method, back.speed, back.differs_from_preset.len()), (s.method, s.speed, 2));
    }

    #[test]
    fn the_terms_summary_says_which_terms_were_used_and_why() {
        let terms = ModelTerms {
            mode: DepartureMode::Auto,
            shadowing: TermChoice { used: true, evidence: 0.02, threshold: 0.008 },
            interreflection: TermChoice { used: false, evidence: 0.001, threshold: 0.008 },
            surface: Some(Surface::Plane),
        };
        let t = TermsSummary::of(&terms);
        assert_eq!(t.used, ["shadowing"]);
        assert!(t.why.contains("shadowing used: evidence 0.0200 above") && t.why.contains("interreflection not used"), "{}", t.why);
        assert!(t.why.ends_with("(plane)") && t.surface == Surface::Plane, "{}", t.why);
        let never = TermsSummary::of(&ModelTerms::from_evidence((0.5, 0.5), DepartureMode::Never, 0.008, SurfaceMode::Auto));
        assert!(never.used.is_empty() && never.why.starts_with("never"));
        assert!(never.why.ends_with("(triangles)") && never.surface == Surface::Triangles, "{}", never.why);
    }

    #[test]
    fn unmeasured_mesostructure_figures_are_null_not_nan() {
        assert_eq!(finite(f32::NAN), None);
        assert_eq!(finite(f32::INFINITY), None);
        assert_eq!(finite(0.5), Some(0.5));
        let o = OrientationRecord {
            convention: "c".into(),
            exemplar_anisotropy: finite(f32::NAN),
            exemplar_rotated_by_deg: 0.0,
            lighting_anisotropy: None,
            measured_deg: None,
            photo_anisotropy: Some(0.25),
        };
        let v = serde_json::to_value(&o).unwrap();
        assert!(v["measured_deg"].is_null() && v["photo_anisotropy"] == 0.25, "{v}");
    }
}
