//! Camera response curves: the linear exposure behind each 8-bit code, per channel.
//!
//! Owns the [`Response`] type, its recovery from a bracket set (a Mitsunaga-Nayar polynomial,
//! one shape for the three channels; or Debevec and Malik's method through OpenCV's
//! `CalibrateDebevec` in [`crate::cv`]) and its file form (JSON or TOML,
//! schema `swatch.response/1`), so a response recovered once from a good calibration set can
//! live in `calib/` and be reused for every capture from that camera: a response recovered per
//! capture changes with the scene, the number of samples and of exposures (opencv/opencv issue
//! 26613). Does not own merging.
//!
//! 16-bit brackets are taken as linear (see [`crate::hdr::brackets`]) and have no response.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::hdr::brackets::{BitDepth, BracketSet, SATURATION_CODE};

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

/// Settings of Debevec-Malik response recovery.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrateSettings {
    /// Number of pixel locations sampled (OpenCV default 70).
    pub samples: i32,
    /// Weight of the smoothness term (OpenCV default 10).
    pub lambda: f32,
    /// OpenCV only: random sample locations instead of its regular grid.
    pub random: bool,
    /// Which solver runs.
    pub solver: CalibrateSolver,
}

/// Who solves the Debevec-Malik system.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CalibrateSolver {
    /// OpenCV `CalibrateDebevec` on its own sample grid: its weights are 1, not 0, at codes 0
    /// and 255 (opencv/opencv issue 24966), so clipped samples pull on the curve, and on a
    /// capture that is mostly one backdrop its grid samples few distinct codes.
    OpenCv,
    /// swatch: Mitsunaga and Nayar's polynomial response (1999): `f^-1(z / 255)` a polynomial
    /// of the given degree, fitted by linear least squares to the known exposure ratios of
    /// every pair of brackets at the stratified sample pixels (clipped and near-black samples
    /// left out). A few coefficients instead of 256 free values: smooth by construction.
    /// `joint` fits one shape to the three channels' equations together (a camera's JPEG
    /// engine applies one tone curve to R, G and B): fitted alone, each channel's curve bent
    /// its own way in the shoulder (up to 19 % apart at code 245 on brackets_dev), which the
    /// chart's gains took for a colour cast (2.6-3.8 % off the linear truth's, 0.8-1.5 % joint).
    Polynomial {
        /// Polynomial degree (3..=9).
        degree: usize,
        /// One curve shape for the three channels (fitted to all their equations at once,
        /// each channel keeping its own scale) instead of one shape per channel.
        joint: bool,
    },
}

impl Default for CalibrateSettings {
    /// swatch's polynomial solver, degree 4, one shape for all channels, 1000 stratified
    /// samples. Measured (with one shape per channel) on the bundled
    /// bracketed capture (mostly backdrop): within 5 % of the true curve at codes 30..248 (at
    /// code 20 up to 49 %); OpenCV's CalibrateDebevec there up to 91 %; a free-form
    /// Debevec-Malik solve with clipped codes at weight 0 (tried, not kept) up to 30 %; degrees
    /// 6 and 8 overfit.
    fn default() -> Self {
        Self { samples: 1000, lambda: 10.0, random: false, solver: CalibrateSolver::Polynomial { degree: 4, joint: true } }
    }
}

impl CalibrateSettings {
    /// OpenCV's own defaults (70 grid samples, lambda 10), for comparison.
    pub fn opencv() -> Self {
        Self { samples: 70, lambda: 10.0, random: false, solver: CalibrateSolver::OpenCv }
    }
}

/// Recovers the camera response of an 8-bit bracket set with the default settings (see
/// [`calibrate_response_with`]).
pub fn calibrate_response(set: &BracketSet) -> Result<Response> {
    calibrate_response_with(set, &CalibrateSettings::default())
}

/// Recovers the camera response of an 8-bit bracket set (Mitsunaga and Nayar's polynomial by
/// default, Debevec and Malik's through OpenCV on request): linear value per code and channel, scaled so that code 128 maps to 1, in the units of the set's relative
/// exposures. The polynomial solver applies the brackets' alignment offsets; OpenCV's does not
/// (calibrate from a tripod set).
pub fn calibrate_response_with(set: &BracketSet, settings: &CalibrateSettings) -> Result<Response> {
    if set.depth() == BitDepth::Sixteen {
        return Err(Error::invalid(
            &set.brackets()[0].path,
            "16-bit brackets are taken as linear and need no response curve (only 8-bit brackets have one)",
        ));
    }
    let times: Vec<f32> = set.relative_exposures().iter().map(|&t| t as f32).collect();
    let names: Vec<String> = set.brackets().iter().map(|b| b.name()).collect();
    let (linear, source) = match settings.solver {
        CalibrateSolver::OpenCv => {
            let images: Vec<&[u8]> = set.brackets().iter().filter_map(|b| b.codes_u8()).collect();
            let linear = crate::cv::calibrate_debevec(
                &images,
                set.width(),
                set.height(),
                &times,
                settings.samples,
                settings.lambda,
                settings.random,
            )?;
            let how = format!("OpenCV CalibrateDebevec (samples {}, lambda {}, random {})", settings.samples, settings.lambda, settings.random);
            (linear, how)
        }
        CalibrateSolver::Polynomial { degree, joint } => {
            let samples = stratified_samples(set, settings.samples.max(3) as usize);
            let linear = solve_polynomial(&samples, &times, degree, joint)?;
            let n = samples[0].len() / 3;
            let shape = if joint { "one shape for R, G and B" } else { "a shape per channel" };
            (linear, format!("swatch polynomial response (Mitsunaga-Nayar, degree {degree}, {shape}, {n} stratified samples)"))
        }
    };
    let source = format!("{source} from {}", names.join(", "));
    check_values(&linear).map_err(|p| Error::invalid(&set.brackets()[0].path, format!("recovered response unusable: {p}")))?;
    Ok(Response { linear, source })
}

/// Debevec's hat weight of code `z` for data rows: `min(z, 255 - z)`, 0 at or below code 2 and
/// at or above [`SATURATION_CODE`].
fn data_weight(z: u8) -> f64 {
    if z <= 2 || z >= SATURATION_CODE {
        0.0
    } else {
        f64::from(z.min(255 - z))
    }
}

/// Fits `f^-1(x) = sum a_k x^k` (x = code / 255, `sum a_k = 1`) per channel to the exposure
/// ratios of every pair of brackets at the sample pixels (`samples[j]`: bracket `j`'s RGB codes,
/// `times` ascending), each equation `f^-1(x_hi) - (t_hi / t_lo) f^-1(x_lo) = 0` weighted by
/// the smaller hat weight of its two codes and divided by a gamma-2.2 guess of its size.
/// Returns values per code, made positive and increasing, scaled so code 128 maps to 1.
fn solve_polynomial(samples: &[Vec<u8>], times: &[f32], degree: usize, joint: bool) -> Result<Vec<[f32; 3]>> {
    if !(3..=9).contains(&degree) {
        return Err(Error::Usage(format!("polynomial response degree must be 3..=9, got {degree}")));
    }
    let n = samples[0].len() / 3;
    let unknowns = degree; // a_0 .. a_{degree-1}; a_degree = 1 - sum of the others
    let mut out = vec![[0.0f32; 3]; CODES];
    let fits: Vec<Vec<usize>> = if joint { vec![vec![0, 1, 2]] } else { (0..3).map(|c| vec![c]).collect() };
    for channels in fits {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for (i, c) in (0..n).flat_map(|i| channels.iter().map(move |&c| (i, c))) {
            for (j, k) in (0..samples.len()).flat_map(|j| (j + 1..samples.len()).map(move |k| (j, k))) {
                let (zl, zh) = (samples[j][i * 3 + c], samples[k][i * 3 + c]);
                let w = data_weight(zl).min(data_weight(zh));
                if w <= 0.0 {
                    continue;
                }
                let r = f64::from(times[k]) / f64::from(times[j]);
                let (xl, xh) = (f64::from(zl) / 255.0, f64::from(zh) / 255.0);
                let scale = w / (xh.powf(2.2) + r * xl.powf(2.2)).max(1e-6);
                let term = |k: i32| xh.powi(k) - r * xl.powi(k);
                let last = term(degree as i32);
                for k in 0..unknowns {
                    a.push(scale * (term(k as i32) - last));
                }
                b.push(-scale * last);
            }
        }
        if b.len() < 4 * unknowns {
            return Err(Error::Usage(format!(
                "too few well-exposed sample pairs ({}) to fit a degree-{degree} response",
                b.len()
            )));
        }
        let coef = crate::cv::least_squares(&a, b.len(), unknowns, &b)?;
        let a_last = 1.0 - coef.iter().sum::<f64>();
        let eval = |x: f64| coef.iter().enumerate().map(|(k, &v)| v * x.powi(k as i32)).sum::<f64>() + a_last * x.powi(degree as i32);
        let mut v: Vec<f64> = (0..CODES).map(|z| eval(z as f64 / 255.0)).collect();
        // Positive and strictly increasing: a polynomial may dip near code 0.
        let floor = v[CODES - 1].abs().max(1e-12) * 1e-6;
        let mut prev = 0.0f64;
        for x in v.iter_mut() {
            *x = x.max(floor).max(prev * (1.0 + 1e-6) + floor * 1e-3);
            prev = *x;
        }
        let k = v[128];
        for z in 0..CODES {
            for &c in &channels {
                out[z][c] = (v[z] / k) as f32;
            }
        }
    }
    Ok(out)
}

/// Up to `count` pixel locations (fewer when the set is small), each bracket's codes there as
/// one row of RGB bytes: for each channel a third of the locations, spread evenly over 32 bins
/// of that channel's code in the middle bracket, taken from pixels whose 4-neighbours differ
/// by at most 3 codes in every channel and bracket-aligned in every bracket. Deterministic.
fn stratified_samples(set: &BracketSet, count: usize) -> Vec<Vec<u8>> {
    let (w, h) = (set.width(), set.height());
    let brackets: Vec<(&[u8], (i32, i32))> =
        set.brackets().iter().filter_map(|b| b.codes_u8().map(|c| (c, b.offset))).collect();
    let mid = brackets[brackets.len() / 2].0;
    let at = |img: &[u8], off: (i32, i32), x: usize, y: usize| -> Option<[u8; 3]> {
        let (sx, sy) = (x as i64 - i64::from(off.0), y as i64 - i64::from(off.1));
        if sx < 0 || sy < 0 || sx >= w as i64 || sy >= h as i64 {
            return None;
        }
        let i = (sy as usize * w + sx as usize) * 3;
        Some([img[i], img[i + 1], img[i + 2]])
    };
    let smooth = |x: usize, y: usize| -> bool {
        if x == 0 || y == 0 || x + 1 >= w || y + 1 >= h {
            return false;
        }
        let c = &mid[(y * w + x) * 3..(y * w + x) * 3 + 3];
        [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)]
            .iter()
            .all(|&(nx, ny)| (0..3).all(|k| (i32::from(mid[(ny * w + nx) * 3 + k]) - i32::from(c[k])).abs() <= 3))
    };
    const BINS: usize = 32;
    // Candidate pixels per channel and bin, visited on a coarse-to-fine stride for spread.
    let stride = ((w * h) / 200_000).max(1);
    let mut bins: Vec<Vec<Vec<usize>>> = vec![vec![Vec::new(); BINS]; 3];
    let mut i = 0;
    while i < w * h {
        let (x, y) = (i % w, i / w);
        if smooth(x, y) && brackets.iter().all(|&(img, off)| at(img, off, x, y).is_some()) {
            for (c, per_bin) in bins.iter_mut().enumerate() {
                per_bin[usize::from(mid[i * 3 + c]) * BINS / 256].push(i);
            }
        }
        i += stride;
    }
    let per_channel = count / 3;
    let mut chosen: Vec<usize> = Vec::with_capacity(count);
    for per_bin in &bins {
        let filled: Vec<&Vec<usize>> = per_bin.iter().filter(|b| !b.is_empty()).collect();
        if filled.is_empty() {
            continue;
        }
        let per = per_channel.div_ceil(filled.len());
        for b in filled {
            let step = (b.len() / per).max(1);
            chosen.extend(b.iter().step_by(step).take(per));
        }
    }
    chosen.sort_unstable();
    chosen.dedup();
    if chosen.is_empty() {
        chosen.push((h / 2) * w + w / 2);
    }
    brackets
        .iter()
        .map(|&(img, off)| chosen.iter().flat_map(|&i| at(img, off, i % w, i / w).unwrap_or([0; 3])).collect())
        .collect()
}
