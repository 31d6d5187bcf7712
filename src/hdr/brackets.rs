//! Reading brackets: a folder of LDR exposures of one view (JPEG, PNG, 8- or 16-bit TIFF)
//! becomes a checked [`BracketSet`], each bracket with its samples and exposure settings.
//!
//! Owns decoding (the `image` crate, with [`image::Limits`]), the exposure of each file (EXIF
//! `ExposureTime`, `FNumber`, `ISOSpeedRatings` via the `exif` crate, or capture.toml's
//! `[exposures]` override) and the checks that make a set mergeable: at least two brackets,
//! one size, one bit depth, a complete file, a known exposure, not every bracket clipped.
//! Every problem is an [`Error::InvalidInput`] naming the file. Does not own the response
//! curve, alignment or the merge.
//!
//! Exposure normalisation: each bracket's *relative exposure* is `t * ISO / 100 / N^2`
//! (seconds at ISO 100 through f/1), so two sets shot with different shutter, aperture and
//! ISO settings merge to the same units. A value that no bracket of the set records counts as
//! ISO 100 or f/1; a value that some brackets record and others do not is an error.
//!
//! 16-bit files (PNG or TIFF, typically from a raw converter) are taken as linear in the
//! sensor exposure, 0..65535 being 0..1 of full scale; 8-bit files carry the camera's tone
//! curve and are mapped through a [`crate::hdr::Response`].

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::error::{Error, Result};

/// File extensions read as brackets (compared case-insensitively).
pub const BRACKET_EXTENSIONS: [&str; 5] = ["jpg", "jpeg", "png", "tif", "tiff"];

/// Largest width or height accepted, pixels (a corrupt header cannot ask for more): the limit
/// of every image swatch reads, [`crate::io::MAX_SIDE_PX`].
pub const MAX_SIDE_PX: u32 = crate::io::MAX_SIDE_PX;

/// Largest allocation the decoder may make for one file, bytes (1 GiB: a 100-megapixel 16-bit
/// RGB image is 600 MB).
pub const MAX_ALLOC_BYTES: u64 = 1 << 30;

/// 8-bit code at or above which a sample counts as saturated (JPEG ringing keeps clipped
/// areas a few codes under 255); 16-bit files use `code * 257`.
pub const SATURATION_CODE: u8 = 250;

/// A bracket counts as clipped when more than this fraction of its pixels has a saturated
/// channel; a set whose every bracket is clipped carries no radiance and is refused.
pub const CLIPPED_FRACTION: f64 = 0.99;

/// Shortest and longest exposure time accepted, seconds (from `[exposures]` or EXIF): a
/// microsecond to a day. Outside it a value is a typing or EXIF error, not a photograph, and
/// would overflow the merge's arithmetic.
pub const EXPOSURE_SECONDS_RANGE: (f64, f64) = (1e-6, 86_400.0);

/// Two brackets whose relative exposures differ by less than this factor count as having the
/// same exposure (EXIF rounds 1/64 s to 1/60 s, 3 %; a third of a stop is 26 %).
pub const SAME_EXPOSURE_FACTOR: f64 = 1.05;

/// Neighbouring brackets whose brightness ratio (median over pixels well exposed in both, the
/// codes linearised by the sRGB curve for 8-bit files, linear for 16-bit ones) disagrees with
/// their exposure ratio by more than this factor (one stop) get a warning: their EXIF or
/// `[exposures]` times are probably wrong. The sRGB curve stands in for the unknown camera
/// curve, which makes the measured ratio approximate, hence the wide factor.
pub const RATIO_DISAGREEMENT_FACTOR: f64 = 2.0;

/// 8-bit codes between which a sample counts as well exposed for the ratio check (16-bit:
/// times 257).
const RATIO_CHECK_CODES: (u8, u8) = (24, 230);

/// Samples (every n-th pixel's three channels) the ratio check looks at, at most.
const RATIO_CHECK_SAMPLES: usize = 300_000;

/// Sample depth of a bracket.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BitDepth {
    /// 8 bits per sample: camera-encoded, mapped through a response curve.
    Eight,
    /// 16 bits per sample: taken as linear.
    Sixteen,
}

impl BitDepth {
    /// The saturation threshold for this depth given an 8-bit `code` (16-bit: `code * 257`).
    pub fn saturation(self, code: u8) -> u16 {
        match self {
            BitDepth::Eight => u16::from(code),
            BitDepth::Sixteen => u16::from(code) * 257,
        }
    }
}

/// The samples of one bracket: interleaved R, G, B, row-major, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub enum Codes {
    /// 8-bit camera codes (0..=255).
    Eight(Vec<u8>),
    /// 16-bit linear codes (0..=65535 = 0..1 of full scale).
    Sixteen(Vec<u16>),
}

impl Codes {
    /// Number of samples (3 per pixel).
    pub fn len(&self) -> usize {
        match self {
            Codes::Eight(v) => v.len(),
            Codes::Sixteen(v) => v.len(),
        }
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sample depth.
    pub fn depth(&self) -> BitDepth {
        match self {
            Codes::Eight(_) => BitDepth::Eight,
            Codes::Sixteen(_) => BitDepth::Sixteen,
        }
    }

    /// Number of pixels with some channel at or above `threshold` (in this depth's codes).
    fn saturated_pixels(&self, threshold: u16) -> usize {
        fn count<T: Copy + Into<u16> + Sync>(v: &[T], threshold: u16) -> usize {
            v.par_chunks(3 * 4096)
                .map(|c| c.chunks_exact(3).filter(|p| p.iter().any(|&s| s.into() >= threshold)).count())
                .sum()
        }
        match self {
            Codes::Eight(v) => count(v, threshold),
            Codes::Sixteen(v) => count(v, threshold),
        }
    }
}

/// Where a bracket's exposure time came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExposureSource {
    /// The file's EXIF `ExposureTime`.
    Exif,
    /// capture.toml's `[exposures]` (wins over EXIF when both exist).
    Override,
    /// Given by the caller (synthetic or in-memory brackets).
    Given,
}

/// How one bracket was exposed.
#[derive(Clone, Debug, PartialEq)]
pub struct Exposure {
    /// Exposure time, seconds.
    pub seconds: f64,
    /// Aperture f-number `N` (EXIF `FNumber`), when recorded.
    pub f_number: Option<f64>,
    /// ISO speed (EXIF `ISOSpeedRatings`), when recorded.
    pub iso: Option<f64>,
    /// EXIF `WhiteBalance` (0 auto, 1 manual), when recorded.
    pub white_balance: Option<u32>,
    /// Where `seconds` came from.
    pub source: ExposureSource,
}

impl Exposure {
    /// An exposure of `seconds` with nothing else known (counts as ISO 100 through f/1).
    pub fn seconds(seconds: f64) -> Self {
        Self { seconds, f_number: None, iso: None, white_balance: None, source: ExposureSource::Given }
    }

    /// The settings in words, e.g. `1/4000 s at f/8, ISO 100`.
    pub fn describe(&self) -> String {
        let t = if self.seconds < 1.0 { format!("1/{} s", (1.0 / self.seconds * 10.0).round() / 10.0) } else { format!("{} s", self.seconds) };
        let n = self.f_number.map(|n| format!(" at f/{n}")).unwrap_or_default();
        let iso = self.iso.map(|i| format!(", ISO {i}")).unwrap_or_default();
        format!("{t}{n}{iso}")
    }

    /// Relative exposure `t * ISO / 100 / N^2`, in seconds at ISO 100 through f/1 (an unknown
    /// ISO counts as 100, an unknown f-number as 1).
    pub fn relative(&self) -> f64 {
        let n = self.f_number.unwrap_or(1.0);
        self.seconds * self.iso.unwrap_or(100.0) / 100.0 / (n * n)
    }
}

/// One decoded exposure.
#[derive(Clone, Debug, PartialEq)]
pub struct Bracket {
    /// The file it was read from (a label for in-memory brackets); errors name it.
    pub path: PathBuf,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// The samples, `width * height * 3` of them.
    pub codes: Codes,
    /// Its exposure settings.
    pub exposure: Exposure,
    /// Translation onto the set's reference, pixels: output pixel `(x, y)` reads this
    /// bracket's pixel `(x - dx, y - dy)`; `(0, 0)` until [`crate::hdr::align::align`] runs.
    pub offset: (i32, i32),
}

impl Bracket {
    /// The file name, for messages.
    pub fn name(&self) -> String {
        self.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| self.path.display().to_string())
    }

    /// The 8-bit samples, `None` for a 16-bit bracket.
    pub fn codes_u8(&self) -> Option<&[u8]> {
        match &self.codes {
            Codes::Eight(v) => Some(v),
            Codes::Sixteen(_) => None,
        }
    }
}

/// A checked, mergeable set of brackets: at least two, one size, one bit depth, consistent
/// exposure settings, not every bracket clipped; ordered darkest (smallest relative exposure)
/// first.
#[derive(Clone, Debug, PartialEq)]
pub struct BracketSet {
    brackets: Vec<Bracket>,
    width: usize,
    height: usize,
    depth: BitDepth,
    warnings: Vec<String>,
}

impl BracketSet {
    /// Checks `brackets` (see the type's invariants) and orders them darkest first.
    pub fn new(mut brackets: Vec<Bracket>) -> Result<Self> {
        let first = match brackets.as_slice() {
            [] => return Err(Error::Usage("no brackets given: an HDR merge needs at least two exposures".into())),
            [only] => {
                return Err(Error::invalid(
                    &only.path,
                    "only one bracket: an HDR merge needs at least two exposures of the same view",
                ))
            }
            [first, ..] => first,
        };
        let (width, height, depth) = (first.width, first.height, first.codes.depth());
        for b in &brackets {
            if b.width == 0 || b.height == 0 {
                return Err(Error::invalid(&b.path, format!("empty {}x{} image", b.width, b.height)));
            }
            if (b.width, b.height) != (width, height) {
                return Err(Error::invalid(
                    &b.path,
                    format!(
                        "bracket is {}x{} but {} is {width}x{height}: all brackets must be the same size",
                        b.width,
                        b.height,
                        first.name()
                    ),
                ));
            }
            if b.codes.depth() != depth {
                return Err(Error::invalid(
                    &b.path,
                    format!("bracket has {} but {} has {}: do not mix bit depths", depth_name(b.codes.depth()), first.name(), depth_name(depth)),
                ));
            }
            if b.codes.len() != width * height * 3 {
                return Err(Error::invalid(
                    &b.path,
                    format!("bracket holds {} samples, expected {} for {width}x{height} RGB", b.codes.len(), width * height * 3),
                ));
            }
            let e = &b.exposure;
            let (shortest, longest) = EXPOSURE_SECONDS_RANGE;
            if !(e.seconds >= shortest && e.seconds <= longest) {
                let from = match e.source {
                    ExposureSource::Override => format!("[exposures] \"{}\" = {}", b.name(), seconds_text(e.seconds)),
                    ExposureSource::Exif => format!("EXIF ExposureTime {} s", seconds_text(e.seconds)),
                    ExposureSource::Given => format!("exposure time {} s", seconds_text(e.seconds)),
                };
                return Err(Error::invalid(
                    &b.path,
                    format!("{from} is not a photographic exposure: times must be {shortest:e} to {longest} seconds"),
                ));
            }
            for (what, v) in [("FNumber", e.f_number), ("ISO", e.iso)] {
                if let Some(v) = v {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(Error::invalid(&b.path, format!("{what} must be positive, got {v}")));
                    }
                }
            }
        }
        // A setting known for some brackets and not others would mix units.
        for (what, known) in [
            ("FNumber", &(|e: &Exposure| e.f_number.is_some()) as &dyn Fn(&Exposure) -> bool),
            ("ISOSpeedRatings", &|e: &Exposure| e.iso.is_some()),
        ] {
            if let (Some(with), Some(without)) =
                (brackets.iter().find(|b| known(&b.exposure)), brackets.iter().find(|b| !known(&b.exposure)))
            {
                return Err(Error::invalid(
                    &without.path,
                    format!(
                        "no EXIF {what}, but {} records one: the brackets cannot be put in the same exposure units",
                        with.name()
                    ),
                ));
            }
        }
        brackets.sort_by(|a, b| a.exposure.relative().total_cmp(&b.exposure.relative()).then_with(|| a.path.cmp(&b.path)));

        let threshold = depth.saturation(SATURATION_CODE);
        let pixels = (width * height) as f64;
        let fractions: Vec<f64> = brackets.iter().map(|b| b.codes.saturated_pixels(threshold) as f64 / pixels).collect();
        if fractions.iter().all(|&f| f > CLIPPED_FRACTION) {
            let darkest = &brackets[0];
            return Err(Error::invalid(
                &darkest.path,
                format!(
                    "every bracket is clipped: even this darkest one ({}) has {:.1}% of its pixels saturated; add a shorter exposure",
                    darkest.exposure.describe(),
                    100.0 * fractions[0]
                ),
            ));
        }

        check_exposures_differ(&brackets)?;
        let mut warnings = exposure_ratio_warnings(&brackets);
        let wb: Vec<Option<u32>> = brackets.iter().map(|b| b.exposure.white_balance).collect();
        if wb.iter().flatten().any(|&w| w == 0) {
            warnings.push("brackets were shot with auto white balance (EXIF WhiteBalance = 0): each may carry its own colour cast".into());
        }
        if let Some(w0) = wb.first().copied().flatten() {
            if let Some(b) = brackets.iter().find(|b| b.exposure.white_balance.is_some_and(|w| w != w0)) {
                warnings.push(format!("{} has a different EXIF WhiteBalance from {}: colours may not agree between brackets", b.name(), brackets[0].name()));
            }
        }
        Ok(Self { brackets, width, height, depth, warnings })
    }

    /// The brackets, darkest first.
    pub fn brackets(&self) -> &[Bracket] {
        &self.brackets
    }

    /// Width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Sample depth of every bracket.
    pub fn depth(&self) -> BitDepth {
        self.depth
    }

    /// Relative exposures `t * ISO / 100 / N^2` of the brackets, darkest first, seconds.
    pub fn relative_exposures(&self) -> Vec<f64> {
        self.brackets.iter().map(|b| b.exposure.relative()).collect()
    }

    /// Sets bracket `index`'s translation onto the reference, pixels (see [`Bracket::offset`]).
    pub fn set_offset(&mut self, index: usize, offset: (i32, i32)) -> Result<()> {
        let (w, h) = (self.width as i64, self.height as i64);
        let b = self.brackets.get_mut(index).ok_or_else(|| Error::Usage(format!("no bracket {index}")))?;
        if i64::from(offset.0).abs() >= w || i64::from(offset.1).abs() >= h {
            return Err(Error::invalid(&b.path, format!("offset {offset:?} px moves the bracket off the {w}x{h} image")));
        }
        b.offset = offset;
        Ok(())
    }

    /// Things a photographer should know that do not stop the merge (white balance mismatch).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }
}

/// `seconds` as a person would type it: plain from 1e-4 to 1e6, in exponent form outside.
pub fn seconds_text(seconds: f64) -> String {
    if (1e-4..1e6).contains(&seconds.abs()) || seconds == 0.0 {
        format!("{seconds}")
    } else {
        format!("{seconds:e}")
    }
}

/// The brackets' names, comma-separated.
fn names(brackets: &[Bracket]) -> String {
    brackets.iter().map(Bracket::name).collect::<Vec<_>>().join(", ")
}

/// Errors when every bracket has the same exposure (within [`SAME_EXPOSURE_FACTOR`]) or the
/// same pixels: such a set has no dynamic range to merge. `brackets` are sorted darkest first.
fn check_exposures_differ(brackets: &[Bracket]) -> Result<()> {
    let (first, last) = (&brackets[0], &brackets[brackets.len() - 1]);
    if last.exposure.relative() < first.exposure.relative() * SAME_EXPOSURE_FACTOR {
        return Err(Error::invalid(
            &first.path,
            format!(
                "these brackets all have the same exposure ({}): {}; bracket the shutter time, or give the real times under [exposures] in capture.toml if the EXIF is wrong",
                first.exposure.describe(),
                names(brackets)
            ),
        ));
    }
    if brackets.iter().all(|b| b.codes == first.codes) {
        return Err(Error::invalid(
            &first.path,
            format!("these brackets all have identical pixels: {}; they are copies of one photo, not exposures of different lengths", names(brackets)),
        ));
    }
    Ok(())
}

/// Warnings for neighbouring brackets (darkest first) that share an exposure, or whose
/// brightness ratio disagrees with their exposure ratio by more than
/// [`RATIO_DISAGREEMENT_FACTOR`].
fn exposure_ratio_warnings(brackets: &[Bracket]) -> Vec<String> {
    let mut warnings = Vec::new();
    for pair in brackets.windows(2) {
        let (dark, bright) = (&pair[0], &pair[1]);
        let expected = bright.exposure.relative() / dark.exposure.relative();
        if expected < SAME_EXPOSURE_FACTOR {
            warnings.push(format!(
                "{} and {} have the same exposure ({}): one of them adds no range",
                dark.name(),
                bright.name(),
                dark.exposure.describe()
            ));
            continue;
        }
        let Some(measured) = brightness_ratio(dark, bright) else { continue };
        if measured > expected * RATIO_DISAGREEMENT_FACTOR || measured < expected / RATIO_DISAGREEMENT_FACTOR {
            warnings.push(format!(
                "{} is {measured:.2}x as bright as {} but their exposures ({} and {}) say {expected:.2}x (more than {RATIO_DISAGREEMENT_FACTOR}x off): check their EXIF or [exposures] times",
                bright.name(),
                dark.name(),
                bright.exposure.describe(),
                dark.exposure.describe()
            ));
        }
    }
    warnings
}

/// Median over samples well exposed in both brackets of `bright / dark` in linear units (8-bit
/// codes through the sRGB curve, 16-bit codes as they are); `None` with fewer than 1000 such
/// samples.
fn brightness_ratio(dark: &Bracket, bright: &Bracket) -> Option<f64> {
    let pixels = dark.width * dark.height;
    let step = pixels.div_ceil(RATIO_CHECK_SAMPLES / 3).max(1);
    let (lo, hi) = RATIO_CHECK_CODES;
    let mut ratios: Vec<f32> = match (&dark.codes, &bright.codes) {
        (Codes::Eight(d), Codes::Eight(b)) => {
            let linear: Vec<f32> = (0..=255u8).map(|c| crate::io::srgb_decode(f32::from(c) / 255.0)).collect();
            (0..pixels)
                .step_by(step)
                .flat_map(|p| (0..3).map(move |c| 3 * p + c))
                .filter(|&i| (lo..=hi).contains(&d[i]) && (lo..=hi).contains(&b[i]))
                .map(|i| linear[usize::from(b[i])] / linear[usize::from(d[i])])
                .collect()
        }
        (Codes::Sixteen(d), Codes::Sixteen(b)) => {
            let (lo, hi) = (u16::from(lo) * 257, u16::from(hi) * 257);
            (0..pixels)
                .step_by(step)
                .flat_map(|p| (0..3).map(move |c| 3 * p + c))
                .filter(|&i| (lo..=hi).contains(&d[i]) && (lo..=hi).contains(&b[i]))
                .map(|i| f32::from(b[i]) / f32::from(d[i]))
                .collect()
        }
        _ => return None,
    };
    if ratios.len() < 1000 {
        return None;
    }
    let mid = ratios.len() / 2;
    let (_, median, _) = ratios.select_nth_unstable_by(mid, f32::total_cmp);
    Some(f64::from(*median))
}

fn depth_name(d: BitDepth) -> &'static str {
    match d {
        BitDepth::Eight => "8-bit samples",
        BitDepth::Sixteen => "16-bit samples",
    }
}

/// Reads every JPEG / PNG / TIFF in `dir` (hidden files skipped, other files ignored) as one
/// bracket set. `overrides` maps file names to exposure times in seconds (capture.toml's
/// `[exposures]`); an entry wins over the file's EXIF, names not in `dir` are ignored.
pub fn read_brackets(dir: &Path, overrides: &BTreeMap<String, f64>) -> Result<BracketSet> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, "listing the brackets in", e))?;
    let mut paths = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, "listing the brackets in", e))?;
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        if !name.starts_with('.') && ext.is_some_and(|e| BRACKET_EXTENSIONS.contains(&e.as_str())) && path.is_file() {
            paths.push(path);
        }
    }
    paths.sort();
    if paths.is_empty() {
        return Err(Error::invalid(dir, "no brackets here: expected JPEG, PNG or TIFF exposures (.jpg .jpeg .png .tif .tiff)"));
    }
    read_bracket_files(&paths, overrides)
}

/// Reads the given files as one bracket set (see [`read_brackets`]); decodes in parallel.
pub fn read_bracket_files(paths: &[PathBuf], overrides: &BTreeMap<String, f64>) -> Result<BracketSet> {
    if let [only] = paths {
        return Err(Error::invalid(only, "only one bracket: an HDR merge needs at least two exposures of the same view"));
    }
    let read: Vec<Result<(Bracket, Vec<String>)>> = paths
        .par_iter()
        .map(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let mut notes = Vec::new();
            read_bracket_noting(p, overrides.get(&name).copied(), &mut notes).map(|b| (b, notes))
        })
        .collect();
    // The first failure in file order, so the message does not depend on thread timing.
    let (brackets, notes): (Vec<Bracket>, Vec<Vec<String>>) = read.into_iter().collect::<Result<Vec<_>>>()?.into_iter().unzip();
    let mut set = BracketSet::new(brackets)?;
    set.warnings.extend(notes.into_iter().flatten());
    Ok(set)
}

/// Reads one bracket file; `override_seconds` (from `[exposures]`) replaces its EXIF exposure
/// time. What was wrong with its EXIF is dropped: [`read_bracket_files`] keeps it as warnings.
pub fn read_bracket(path: &Path, override_seconds: Option<f64>) -> Result<Bracket> {
    read_bracket_noting(path, override_seconds, &mut Vec::new())
}

/// [`read_bracket`], adding what was wrong with the file's EXIF to `notes` (one line each,
/// naming the file).
fn read_bracket_noting(path: &Path, override_seconds: Option<f64>, notes: &mut Vec<String>) -> Result<Bracket> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, "reading", e))?;
    if bytes.is_empty() {
        return Err(Error::invalid(path, "file is empty (0 bytes)"));
    }
    let format = match image::guess_format(&bytes) {
        Ok(f @ (image::ImageFormat::Jpeg | image::ImageFormat::Png | image::ImageFormat::Tiff)) => f,
        Ok(other) => {
            return Err(Error::invalid(path, format!("a {other:?} file: brackets must be JPEG, PNG or TIFF")))
        }
        Err(_) => return Err(Error::invalid(path, "not a JPEG, PNG or TIFF file (unrecognised content)")),
    };
    if format == image::ImageFormat::Jpeg {
        check_jpeg_complete(path, &bytes)?;
    }
    // The declared size is checked from the header, before the decoder allocates for pixels.
    let reader = image::ImageReader::with_format(Cursor::new(&bytes), format);
    let decoded = crate::io::decode_within_limits(path, reader, (MAX_SIDE_PX, MAX_ALLOC_BYTES), |e| match e {
        image::ImageError::Limits(l) => Error::invalid(
            path,
            format!("image exceeds swatch's limits ({MAX_SIDE_PX} px a side, {} MiB decoded): {l}", MAX_ALLOC_BYTES >> 20),
        ),
        other => Error::invalid(path, format!("cannot decode {format:?}: {other}")),
    })?;
    let (width, height) = (decoded.width() as usize, decoded.height() as usize);
    use image::ColorType as C;
    let codes = match decoded.color() {
        C::L8 | C::La8 | C::Rgb8 | C::Rgba8 => Codes::Eight(decoded.into_rgb8().into_raw()),
        C::L16 | C::La16 | C::Rgb16 | C::Rgba16 => Codes::Sixteen(decoded.into_rgb16().into_raw()),
        other => {
            return Err(Error::invalid(
                path,
                format!("{other:?} samples: brackets must be 8- or 16-bit integers (give an already merged float image as exemplar.exr)"),
            ))
        }
    };
    let exposure = read_exposure(path, &bytes, override_seconds, notes)?;
    Ok(Bracket { path: path.to_path_buf(), width, height, codes, exposure, offset: (0, 0) })
}

/// A JPEG must end with its end-of-image marker (trailing zero padding allowed); the decoder
/// would otherwise fill a cut-short file with grey and carry on.
fn check_jpeg_complete(path: &Path, bytes: &[u8]) -> Result<()> {
    let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    if end < 4 || bytes[end - 2..end] != [0xFF, 0xD9] {
        return Err(Error::invalid(
            path,
            "truncated JPEG: the file ends before its end-of-image marker (copied while still being written?)",
        ));
    }
    Ok(())
}

/// The exposure of one file: `[exposures]` or EXIF `ExposureTime` for the time, EXIF for the
/// rest (read leniently, [`crate::hdr::exif`]); what was wrong with the EXIF goes to `notes`.
fn read_exposure(path: &Path, bytes: &[u8], override_seconds: Option<f64>, notes: &mut Vec<String>) -> Result<Exposure> {
    let exif = crate::hdr::exif::read_exif_exposure(bytes);
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    // A lens without electronic contacts records FNumber 0: unknown, not an error.
    let f_number = exif.f_number.filter(|n| n.is_finite() && *n > 0.0);
    let iso = exif.iso.filter(|&i| i.is_finite() && i > 0.0);
    let (seconds, source) = match (override_seconds, exif.exposure_time) {
        (Some(t), _) => (t, ExposureSource::Override),
        (None, Some(t)) if t.is_finite() && t > 0.0 => (t, ExposureSource::Exif),
        (None, Some(t)) => {
            return Err(Error::invalid(
                path,
                format!("EXIF ExposureTime is {t}; give the time under [exposures] in capture.toml (\"{name}\" = SECONDS)"),
            ))
        }
        (None, None) => {
            let mut why = exif.absent.clone().unwrap_or_else(|| "its EXIF has no ExposureTime".into());
            if !exif.problems.is_empty() {
                why = format!("{why} ({})", exif.problems.join("; "));
            }
            return Err(Error::invalid(
                path,
                format!("no exposure time: {why}; give it under [exposures] in capture.toml (\"{name}\" = SECONDS)"),
            ));
        }
    };
    // Problems only matter where EXIF was used: an override of the time leaves FNumber / ISO.
    let used_exif = source == ExposureSource::Exif || f_number.is_some() || iso.is_some();
    if used_exif {
        notes.extend(exif.problems.iter().map(|p| format!("{name}: {p}")));
    }
    Ok(Exposure { seconds, f_number, iso, white_balance: exif.white_balance, source })
}
