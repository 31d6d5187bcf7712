//! `capture.toml` (specs/capture-format.md) parsed strictly: an unknown key or a wrong type is
//! an error naming the key and the line. Also resolves the files of a capture folder.

use crate::error::{Error, Result};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The whole capture description.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CaptureSpec {
    /// `[exemplar]`.
    #[serde(default)]
    pub exemplar: ExemplarSpec,
    /// `[probe]`; its `kind` is the only key without a default.
    pub probe: ProbeSpec,
    /// `[chart]`.
    #[serde(default)]
    pub chart: ChartSpec,
    /// `[mesostructure]`: present turns synthesis on.
    pub mesostructure: Option<MesostructureSpec>,
    /// `[exposures]`: seconds per bracket file name.
    #[serde(default)]
    pub exposures: BTreeMap<String, f64>,
}

/// `[exemplar]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ExemplarSpec {
    /// Mask file, relative to the capture folder.
    #[serde(default = "default_roi")]
    pub roi: String,
    /// Region of interest as a polygon in exemplar pixels instead of a mask.
    pub polygon: Option<Vec<[f64; 2]>>,
    /// Window of front-facing pixels `[x, y, w, h]` for the diffuse initialisation.
    pub frontal: Option<[u32; 4]>,
}

fn default_roi() -> String {
    "mask.png".into()
}

impl Default for ExemplarSpec {
    fn default() -> Self {
        Self { roi: default_roi(), polygon: None, frontal: None }
    }
}

/// Kind of light probe.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ProbeKind {
    /// Equirectangular panorama.
    Equirect,
    /// Photograph of a chrome ball.
    Mirrorball,
}

/// `[probe]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ProbeSpec {
    /// Equirect or mirror ball.
    pub kind: ProbeKind,
    /// Panorama longitude of the camera's viewing direction, degrees (equirect only).
    #[serde(default)]
    pub yaw_deg: f32,
    /// Ball image circle `[cx, cy, r]`, probe pixels (mirror ball only).
    pub circle: Option<[f32; 3]>,
    /// Reflectance of the ball (mirror ball only).
    #[serde(default = "one")]
    pub ball_reflectance: f32,
}

fn one() -> f32 {
    1.0
}

/// `[chart]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ChartSpec {
    /// Find a ColorChecker in the exemplar photo.
    #[serde(default = "yes")]
    pub detect: bool,
    /// The chart's outer corners, dark skin patch first, clockwise.
    pub corners: Option<[[f32; 2]; 4]>,
}

fn yes() -> bool {
    true
}

impl Default for ChartSpec {
    fn default() -> Self {
        Self { detect: true, corners: None }
    }
}

/// `[mesostructure]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MesostructureSpec {
    /// Flat, front-facing patch `[x, y, w, h]` with a strong highlight.
    pub master_tile: [u32; 4],
    /// Name of a mesostructure exemplar shipped in calib/.
    pub exemplar: String,
}

impl CaptureSpec {
    /// Parses capture.toml text; `path` names the file in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let spec: Self = parse_toml(text).map_err(|m| Error::invalid(path, m))?;
        spec.validate(path)?;
        Ok(spec)
    }

    /// Reads and parses `path`.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, "reading the capture description", e))?;
        Self::parse(&text, path)
    }

    fn validate(&self, path: &Path) -> Result<()> {
        if self.probe.kind == ProbeKind::Mirrorball {
            match self.probe.circle {
                None => return Err(Error::invalid(path, "[probe] kind = \"mirrorball\" needs circle = [cx, cy, r]")),
                // TOML has nan and inf: a circle must be real pixel coordinates.
                Some(c) if c.iter().any(|v| !v.is_finite()) => {
                    return Err(Error::invalid(
                        path,
                        format!("[probe] circle = {c:?}: cx, cy and r must be finite numbers (probe pixels)"),
                    ))
                }
                Some([_, _, r]) if r <= 0.0 => {
                    return Err(Error::invalid(path, format!("[probe] circle radius must be positive, got {r}")))
                }
                _ => {}
            }
        }
        let k = self.probe.ball_reflectance;
        if k.is_nan() || k <= 0.0 || k > 1.0 {
            return Err(Error::invalid(
                path,
                format!("[probe] ball_reflectance must be in (0, 1], got {}", self.probe.ball_reflectance),
            ));
        }
        if let Some([_, _, w, h]) = self.exemplar.frontal {
            if w == 0 || h == 0 {
                return Err(Error::invalid(path, "[exemplar] frontal window must have a positive width and height"));
            }
        }
        let (shortest, longest) = crate::hdr::brackets::EXPOSURE_SECONDS_RANGE;
        for (name, t) in &self.exposures {
            if !(*t >= shortest && *t <= longest) {
                return Err(Error::invalid(
                    path,
                    format!(
                        "[exposures] \"{name}\" = {}: exposure times must be positive seconds, {shortest:e} to {longest}",
                        crate::hdr::brackets::seconds_text(*t)
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Deserialises TOML `text` strictly; the error is "line N: [table] key: message", naming the
/// key a wrong type or value is about (toml's own message names only the line, for example
/// `invalid type: string "zero", expected f32`), found by `serde_path_to_error`.
pub(crate) fn parse_toml<T: serde::de::DeserializeOwned>(text: &str) -> std::result::Result<T, String> {
    let de = toml::Deserializer::parse(text).map_err(|e| toml_message(text, &e))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        use serde_path_to_error::Segment;
        let inner = toml_message(text, e.inner());
        // An unknown key is already named by toml ("unknown field `kidn`"), the path then
        // ending at its table.
        let segments: Vec<&Segment> = e.path().iter().collect();
        let Some(last_key) = segments.iter().rposition(|s| !matches!(s, Segment::Seq { .. })) else { return inner };
        if e.inner().message().starts_with("unknown field") {
            return inner;
        }
        // `[probe] circle[2]`: the tables, then the key with any array indices after it.
        let key: String = segments[last_key..].iter().map(|s| s.to_string()).collect();
        let tables: Vec<String> = segments[..last_key].iter().map(|s| s.to_string()).collect();
        let name = if tables.is_empty() { key } else { format!("[{}] {key}", tables.join(".")) };
        match inner.split_once(": ") {
            Some((line, msg)) if line.starts_with("line ") => format!("{line}: {name}: {msg}"),
            _ => format!("{name}: {inner}"),
        }
    })
}

/// toml's message with the line number spelled out ("line N: message").
pub(crate) fn toml_message(text: &str, e: &toml::de::Error) -> String {
    let msg = e.message().to_string();
    match e.span() {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            format!("line {line}: {msg}")
        }
        None => msg,
    }
}

/// The files of a capture folder holding merged HDR inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureFiles {
    /// Merged exemplar photo (.exr or .hdr).
    pub exemplar: PathBuf,
    /// Merged probe (.exr or .hdr).
    pub probe: PathBuf,
    /// Region of interest.
    pub roi: Roi,
}

/// Where the region of interest comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Roi {
    /// A mask image (white = exemplar).
    Mask(PathBuf),
    /// A polygon in exemplar pixels.
    Polygon(Vec<[f64; 2]>),
}

impl Roi {
    /// The region of interest as a mask over a `width x height` photo (`photo` names it in
    /// errors): the mask file read and checked to be that size, or the polygon rasterised.
    pub fn to_mask(&self, width: usize, height: usize, photo: &Path) -> Result<crate::image::Mask> {
        match self {
            Roi::Mask(path) => {
                let mask = crate::io::read_mask(path)?;
                if mask.count() == 0 {
                    // The file's fault, not the photo's or capture.toml's.
                    return Err(Error::invalid(
                        path,
                        "the mask selects no pixel: it is black everywhere (white, at least half of full scale, marks the exemplar)",
                    ));
                }
                if (mask.width, mask.height) != (width, height) {
                    return Err(Error::invalid(
                        path,
                        format!(
                            "the mask is {}x{} but the photo {} is {width}x{height}: they must be the same size",
                            mask.width,
                            mask.height,
                            photo.display()
                        ),
                    ));
                }
                Ok(mask)
            }
            Roi::Polygon(points) => Ok(crate::image::Mask::from_polygon(width, height, points)),
        }
    }
}

/// The merged HDR file `STEM.exr` (or else `STEM.hdr`) of a capture folder, when present.
pub fn merged_file(dir: &Path, stem: &str) -> Option<PathBuf> {
    ["exr", "hdr"].iter().map(|ext| dir.join(format!("{stem}.{ext}"))).find(|p| p.is_file())
}

/// Finds `exemplar.exr|.hdr`, `probe.exr|.hdr` and the ROI mask of a capture folder.
pub fn merged_files(dir: &Path, spec: &CaptureSpec) -> Result<CaptureFiles> {
    let find = |stem: &str| -> Result<PathBuf> {
        merged_file(dir, stem).ok_or_else(|| {
                Error::invalid(dir, format!("no {stem}.exr or {stem}.hdr in the capture folder (bracketed {stem}/ folders need `swatch process`)"))
            })
    };
    Ok(CaptureFiles { exemplar: find("exemplar")?, probe: find("probe")?, roi: roi(dir, spec)? })
}

/// The region of interest named by `[exemplar]`: the polygon, or the mask file (which must
/// exist).
pub fn roi(dir: &Path, spec: &CaptureSpec) -> Result<Roi> {
    Ok(match &spec.exemplar.polygon {
        Some(points) => {
            if points.len() < 3 || points.iter().flatten().any(|v| !v.is_finite()) {
                return Err(Error::invalid(
                    dir.join("capture.toml"),
                    "[exemplar] polygon needs at least three finite [x, y] points",
                ));
            }
            Roi::Polygon(points.clone())
        }
        None => {
            let mask = dir.join(&spec.exemplar.roi);
            if !mask.is_file() {
                return Err(Error::invalid(&mask, "the region-of-interest mask named by [exemplar] roi does not exist"));
            }
            Roi::Mask(mask)
        }
    })
}
