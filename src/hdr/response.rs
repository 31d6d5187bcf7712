//! Camera response curves: the linear exposure behind each 8-bit code, per channel.
//!
//! Owns the [`Response`] type, its recovery from a bracket set (Debevec and Malik's method,
//! through OpenCV's `CalibrateDebevec` in [`crate::cv`]) and its file form (JSON or TOML,
//! schema `swatch.response/1`), so a response recovered once from a good calibration set can
//! live in `calib/` and be reused for every capture from that camera: a response recovered per
//! capture changes with the scene, the number of samples and of exposures (opencv/opencv issue
//! 26613). Does not own merging.
//!
//! 16-bit brackets are taken as linear (see [`crate::hdr::brackets`]) and have no response.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::hdr::brackets::{BitDepth, BracketSet};

/// Number of codes of an 8-bit response.
pub const CODES: usize = 256;

/// `schema` of a response file.
pub const SCHEMA: &str = "swatch.response/1";

/// A camera response: for each 8-bit code 0..=255, the linear exposure (relative units, one
/// scale per channel) that produces it, `[r, g, b]`. Values are finite and positive.
#[derive(Clone, Debug, PartialEq)]
pub struct Response {
    linear: Vec<[f32; 3]>,
    source: String,
}

/// The file form of a [`Response`].
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ResponseFile {
    schema: String,
    /// How the curve was obtained (method, settings, calibration set).
    #[serde(default)]
    source: String,
    /// 256 `[r, g, b]` linear values, code 0 first.
    linear: Vec<[f32; 3]>,
}

impl Response {
    /// Wraps 256 `[r, g, b]` linear values (code 0 first); `source` says where they came from.
    pub fn from_linear(linear: Vec<[f32; 3]>, source: impl Into<String>) -> Result<Self> {
        check_values(&linear).map_err(Error::Usage)?;
        Ok(Self { linear, source: source.into() })
    }

    /// The response OpenCV's `MergeDebevec` assumes when given none: code `c` maps to `c`
    /// (code 0 to 1, so that its logarithm exists), the same for every channel.
    pub fn opencv_linear() -> Self {
        let linear = (0..CODES).map(|c| [c.max(1) as f32; 3]).collect();
        Self { linear, source: "linear (OpenCV MergeDebevec default)".into() }
    }

    /// The 256 `[r, g, b]` linear values, code 0 first.
    pub fn values(&self) -> &[[f32; 3]] {
        &self.linear
    }

    /// The linear value of `code`, `[r, g, b]`.
    pub fn value(&self, code: u8) -> [f32; 3] {
        self.linear[usize::from(code)]
    }

    /// Where the curve came from (method and settings, or the file it was loaded from).
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The curve as a `swatch.response/1` JSON document.
    pub fn to_json(&self) -> String {
        // Serialising plain floats and strings cannot fail.
        serde_json::to_string_pretty(&self.file()).unwrap_or_default()
    }

    /// The curve as a `swatch.response/1` TOML document.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(&self.file()).unwrap_or_default()
    }

    fn file(&self) -> ResponseFile {
        ResponseFile { schema: SCHEMA.into(), source: self.source.clone(), linear: self.linear.clone() }
    }

    /// Writes the curve to `path` (atomically), as JSON for `.json` and TOML for `.toml`.
    pub fn save(&self, path: &Path) -> Result<()> {
        use std::io::Write as _;
        let text = match extension(path).as_deref() {
            Some("json") => self.to_json(),
            Some("toml") => self.to_toml(),
            _ => return Err(Error::invalid(path, "a response file must end in .json or .toml")),
        };
        crate::io::write_atomically(path, |out| out.write_all(text.as_bytes()).map_err(|e| Error::io(path, "writing", e)))
    }

    /// Reads a curve written by [`Response::save`] (`.json` or `.toml`).
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, "reading the response curve", e))?;
        let file: ResponseFile = match extension(path).as_deref() {
            Some("json") => serde_json::from_str(&text)
                .map_err(|e| Error::invalid(path, format!("not a response curve: line {}: {e}", e.line())))?,
            Some("toml") => toml::from_str(&text).map_err(|e| Error::invalid(path, format!("not a response curve: {}", e.message())))?,
            _ => return Err(Error::invalid(path, "a response file must end in .json or .toml")),
        };
        if file.schema != SCHEMA {
            return Err(Error::invalid(path, format!("schema is {:?}, expected {SCHEMA:?}", file.schema)));
        }
        check_values(&file.linear).map_err(|p| Error::invalid(path, p))?;
        let source = if file.source.is_empty() { path.display().to_string() } else { file.source };
        Ok(Self { linear: file.linear, source })
    }
}

fn extension(path: &Path) -> Option<String> {
    path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase)
}

/// 256 finite, positive entries, or the problem in words.
fn check_values(linear: &[[f32; 3]]) -> std::result::Result<(), String> {
    if linear.len() != CODES {
        return Err(format!("a response needs {CODES} entries (one per 8-bit code), got {}", linear.len()));
    }
    for (code, v) in linear.iter().enumerate() {
        if !v.iter().all(|x| x.is_finite() && *x > 0.0) {
            return Err(format!("response value of code {code} is {v:?}: values must be finite and positive"));
        }
    }
    Ok(())
}

/// Settings of Debevec-Malik response recovery (OpenCV `CalibrateDebevec`'s parameters).
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrateSettings {
    /// Number of pixel locations sampled (OpenCV default 70).
    pub samples: i32,
    /// Weight of the smoothness term (OpenCV default 10).
    pub lambda: f32,
    /// Random sample locations instead of a regular grid (OpenCV default false; the grid is
    /// reproducible).
    pub random: bool,
}

impl Default for CalibrateSettings {
    fn default() -> Self {
        Self { samples: 70, lambda: 10.0, random: false }
    }
}

/// Recovers the camera response of an 8-bit bracket set with OpenCV's defaults (see
/// [`calibrate_debevec_with`]).
pub fn calibrate_debevec(set: &BracketSet) -> Result<Response> {
    calibrate_debevec_with(set, &CalibrateSettings::default())
}

/// Recovers the camera response of an 8-bit bracket set (Debevec and Malik 1997, via OpenCV
/// `CalibrateDebevec`): linear value per code and channel, scaled so that code 128 maps to 1,
/// in the units of the set's relative exposures. Alignment offsets are not applied (calibrate
/// from a tripod set).
pub fn calibrate_debevec_with(set: &BracketSet, settings: &CalibrateSettings) -> Result<Response> {
    if set.depth() == BitDepth::Sixteen {
        return Err(Error::invalid(
            &set.brackets()[0].path,
            "16-bit brackets are taken as linear and need no response curve (only 8-bit brackets have one)",
        ));
    }
    let images: Vec<&[u8]> = set.brackets().iter().filter_map(|b| b.codes_u8()).collect();
    let times: Vec<f32> = set.relative_exposures().iter().map(|&t| t as f32).collect();
    let linear = crate::cv::calibrate_debevec(
        &images,
        set.width(),
        set.height(),
        &times,
        settings.samples,
        settings.lambda,
        settings.random,
    )?;
    let names: Vec<String> = set.brackets().iter().map(|b| b.name()).collect();
    let source = format!(
        "OpenCV CalibrateDebevec (samples {}, lambda {}, random {}) from {}",
        settings.samples,
        settings.lambda,
        settings.random,
        names.join(", ")
    );
    check_values(&linear).map_err(|p| Error::invalid(&set.brackets()[0].path, format!("recovered response unusable: {p}")))?;
    Ok(Response { linear, source })
}
