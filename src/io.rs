//! Image files: reading HDR radiance (OpenEXR, Radiance `.hdr`) and PNG masks, writing EXR
//! radiance, sRGB PNG previews and mask PNGs, and the sRGB transfer curve.
//!
//! Every writer is atomic: it writes a hidden sibling `.<name>.tmp-<pid>` in the destination
//! folder and renames it over the destination once complete, so a reader sees either the old
//! file or the whole new one, never half a file. Every error names the file concerned.

use std::fs::{self, File};
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use exr::prelude::{self as x, ReadChannels as _, ReadLayers as _};

use crate::error::{Error, Result};
use crate::image::{Mask, RgbImage};

mod exr_zip;
pub use exr_zip::{DEFLATE_LEVEL as EXR_DEFLATE_LEVEL, TILE as EXR_TILE};

/// File extensions [`read_radiance`] accepts, for error messages.
const RADIANCE_EXTENSIONS: &str = ".exr (OpenEXR) and .hdr (Radiance RGBE)";

/// The four bytes every OpenEXR file starts with.
const EXR_MAGIC: [u8; 4] = [0x76, 0x2f, 0x31, 0x01];

/// Largest decoded `.hdr` image accepted, in bytes: a corrupt header claiming absurd dimensions
/// becomes an error instead of an allocation failure (which would abort the process).
const HDR_MAX_ALLOC: u64 = 8 << 30;

/// Reads a linear RGB radiance image from an OpenEXR (`.exr`) or Radiance (`.hdr`) file,
/// chosen by extension, returning the values unchanged (no clamping or scaling).
///
/// For EXR: any compression, half/float/uint samples, scan lines or tiles; the first layer (part,
/// then channel-name prefix such as `diffuse.`) holding `R`, `G`, `B`, or else a single `Y`
/// channel, which is replicated to RGB; the largest resolution level; the data window's pixels.
pub fn read_radiance(path: &Path) -> Result<RgbImage> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("exr") => read_exr(path),
        Some("hdr") => read_hdr(path),
        _ => Err(Error::invalid(
            path,
            format!("unsupported radiance image type; supported: {RADIANCE_EXTENSIONS}"),
        )),
    }
}

/// Opens `path` for reading, rejecting empty files.
fn open_nonempty(path: &Path) -> Result<File> {
    let file = File::open(path).map_err(|e| Error::io(path, "opening", e))?;
    let len = file.metadata().map_err(|e| Error::io(path, "reading metadata of", e))?.len();
    if len == 0 {
        return Err(Error::invalid(path, "file is empty (0 bytes)"));
    }
    Ok(file)
}

fn read_exr(path: &Path) -> Result<RgbImage> {
    let mut file = open_nonempty(path)?;
    let mut magic = [0u8; 4];
    match file.read_exact(&mut magic) {
        Ok(()) if magic == EXR_MAGIC => {}
        Ok(()) => return Err(Error::invalid(path, "not an OpenEXR file (wrong magic number)")),
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
            return Err(Error::invalid(path, "not an OpenEXR file (shorter than its header)"));
        }
        Err(e) => return Err(Error::io(path, "reading", e)),
    }
    file.seek(SeekFrom::Start(0)).map_err(|e| Error::io(path, "reading", e))?;

    // Relaxed (non-pedantic) decoding accepts files other writers leave slightly off-spec; a
    // truncated file still fails, on the first chunk past the end. The exr crate has panicked
    // on malformed input in the past; a corrupt photo must be an error, never a crash, hence the
    // unwind guard.
    let decoded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        x::read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .all_layers()
            .all_attributes()
            .from_buffered(BufReader::new(file))
    }))
    .map_err(|_| Error::invalid(path, "malformed OpenEXR file (the decoder gave up)"))?;
    let image = decoded.map_err(|e| exr_error(path, "reading", e))?;

    for layer in &image.layer_data {
        if let Some(img) = rgb_from_layer(path, layer)? {
            return Ok(img);
        }
    }
    let found: Vec<String> = image
        .layer_data
        .iter()
        .flat_map(|l| l.channel_data.list.iter().map(|c| c.name.to_string()))
        .collect();
    Err(Error::invalid(
        path,
        format!("no R,G,B (or Y) channels in any layer; channels found: {}", found.join(", ")),
    ))
}

/// Translates an exr crate error, met while `what` (reading or writing) `path`, into one naming it.
fn exr_error(path: &Path, what: &'static str, e: x::Error) -> Error {
    let reading = what == "reading";
    match e {
        x::Error::Io(io) => Error::io(path, what, io),
        x::Error::NotSupported(msg) => {
            Error::invalid(path, format!("unsupported OpenEXR feature: {msg}"))
        }
        x::Error::Invalid(msg) if reading => {
            Error::invalid(path, format!("corrupt or truncated OpenEXR file: {msg}"))
        }
        x::Error::Invalid(msg) => {
            Error::invalid(path, format!("OpenEXR encoder rejected the image: {msg}"))
        }
        x::Error::Aborted => Error::invalid(path, format!("{what} OpenEXR aborted")),
    }
}

type FlatLayer = x::Layer<x::AnyChannels<x::FlatSamples>>;

/// The RGB image in `layer`, `Ok(None)` when it has no usable channel group.
///
/// Channel groups are tried in order: unprefixed (`R`, `G`, `B`), then each prefix
/// (`diffuse.R`, ...) in the (alphabetical) order the file lists them.
fn rgb_from_layer(path: &Path, layer: &FlatLayer) -> Result<Option<RgbImage>> {
    let channels = &layer.channel_data.list;
    let mut prefixes: Vec<String> = vec![String::new()];
    for c in channels {
        let name = c.name.to_string();
        if let Some(dot) = name.rfind('.') {
            let prefix = &name[..=dot];
            if !prefixes.iter().any(|p| p == prefix) {
                prefixes.push(prefix.to_string());
            }
        }
    }
    let find = |prefix: &str, name: &str| {
        let full = format!("{prefix}{name}");
        channels.iter().find(|c| c.name.eq(&full))
    };
    let (width, height) = (layer.size.width(), layer.size.height());
    for prefix in &prefixes {
        let chosen =
            match (find(prefix, "R"), find(prefix, "G"), find(prefix, "B"), find(prefix, "Y")) {
                (Some(r), Some(g), Some(b), _) => [r, g, b],
                (_, _, _, Some(y)) => {
                    if find(prefix, "RY").is_some() || find(prefix, "BY").is_some() {
                        return Err(Error::invalid(
                            path,
                            "luminance/chroma (Y, RY, BY) OpenEXR files are not supported; \
                         convert to RGB first",
                        ));
                    }
                    [y, y, y]
                }
                _ => continue,
            };
        let mut planes: Vec<Vec<f32>> = Vec::with_capacity(3);
        for c in chosen {
            let values: Vec<f32> = c.sample_data.values_as_f32().collect();
            if c.sampling != x::Vec2(1, 1) || values.len() != width * height {
                return Err(Error::invalid(
                    path,
                    format!("channel {} is subsampled or has the wrong sample count", c.name),
                ));
            }
            planes.push(values);
        }
        let pixels =
            (0..width * height).map(|i| [planes[0][i], planes[1][i], planes[2][i]]).collect();
        return Ok(Some(RgbImage::from_pixels(width, height, pixels)));
    }
    Ok(None)
}

fn read_hdr(path: &Path) -> Result<RgbImage> {
    let file = open_nonempty(path)?;
    let mut reader = image::ImageReader::with_format(BufReader::new(file), image::ImageFormat::Hdr);
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(HDR_MAX_ALLOC);
    reader.limits(limits);
    let decoded = reader
        .decode()
        .map_err(|e| Error::invalid(path, format!("not a readable Radiance .hdr file: {e}")))?;
    let rgb = decoded.into_rgb32f();
    let (width, height) = (rgb.width() as usize, rgb.height() as usize);
    let pixels = rgb.pixels().map(|p| p.0).collect();
    Ok(RgbImage::from_pixels(width, height, pixels))
}

/// Reads a PNG mask (8 or 16 bit; grey, grey+alpha, RGB or RGBA): a pixel is inside when its
/// Rec.709 luma is at least half of full scale; alpha is ignored.
pub fn read_mask(path: &Path) -> Result<Mask> {
    let file = open_nonempty(path)?;
    let decoded = image::ImageReader::with_format(BufReader::new(file), image::ImageFormat::Png)
        .decode()
        .map_err(|e| Error::invalid(path, format!("not a readable PNG mask: {e}")))?;
    // 16-bit RGB holds every supported layout exactly (8-bit values scale by 257), alpha dropped.
    let rgb = decoded.into_rgb16();
    let (width, height) = (rgb.width() as usize, rgb.height() as usize);
    // Exact integer test of 0.2126 r + 0.7152 g + 0.0722 b >= 65535 / 2.
    let inside = rgb
        .pixels()
        .map(|p| {
            let [r, g, b] = p.0.map(u64::from);
            2 * (2126 * r + 7152 * g + 722 * b) >= 10_000 * 65_535
        })
        .collect();
    Ok(Mask { width, height, inside })
}

/// Writes `img` as a float32 R,G,B OpenEXR file (64 x 64 tiles, ZIP compression, tiles
/// compressed in parallel; see [`EXR_TILE`], [`EXR_DEFLATE_LEVEL`]), atomically.
pub fn write_exr(path: &Path, img: &RgbImage) -> Result<()> {
    check_size(path, img.width, img.height)?;
    write_atomically(path, |out| {
        exr_zip::write_rgb_f32(out, img.width, img.height, &img.pixels).map_err(|e| exr_error(path, "writing", e))
    })
}

/// Writes `img * exposure` as an 8-bit sRGB PNG preview, atomically; NaN and negative values
/// become black, values above 1 white.
pub fn write_png_srgb(path: &Path, img: &RgbImage, exposure: f32) -> Result<()> {
    check_size(path, img.width, img.height)?;
    let bytes: Vec<u8> = img
        .pixels
        .iter()
        .flatten()
        .map(|&v| {
            let e = srgb_encode(v * exposure);
            let e = if e.is_nan() { 0.0 } else { e.clamp(0.0, 1.0) };
            (e * 255.0).round() as u8
        })
        .collect();
    write_png(path, img.width, img.height, &bytes, image::ExtendedColorType::Rgb8)
}

/// Writes `mask` as an 8-bit greyscale PNG, white inside and black outside, atomically.
pub fn write_mask_png(path: &Path, mask: &Mask) -> Result<()> {
    check_size(path, mask.width, mask.height)?;
    let bytes: Vec<u8> = mask.inside.iter().map(|&b| if b { 255 } else { 0 }).collect();
    write_png(path, mask.width, mask.height, &bytes, image::ExtendedColorType::L8)
}

/// sRGB transfer curve (IEC 61966-2-1): linear `x` to encoded value; not clamped.
pub fn srgb_encode(x: f32) -> f32 {
    if x < 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

/// Inverse of [`srgb_encode`]: encoded sRGB value to linear; not clamped.
pub fn srgb_decode(x: f32) -> f32 {
    if x < 0.040_45 {
        x / 12.92
    } else {
        ((x + 0.055) / 1.055).powf(2.4)
    }
}

/// Rejects images the file formats cannot hold (empty, or over `u32::MAX` pixels a side).
fn check_size(path: &Path, width: usize, height: usize) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::invalid(path, format!("cannot write an empty {width}x{height} image")));
    }
    if u32::try_from(width).is_err() || u32::try_from(height).is_err() {
        return Err(Error::invalid(path, format!("image {width}x{height} is too large to write")));
    }
    Ok(())
}

fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    bytes: &[u8],
    color: image::ExtendedColorType,
) -> Result<()> {
    use image::ImageEncoder as _;
    // check_size has already ensured both fit in u32.
    let (w, h) = (width as u32, height as u32);
    write_atomically(path, |out| {
        image::codecs::png::PngEncoder::new(out).write_image(bytes, w, h, color).map_err(
            |e| match e {
                image::ImageError::IoError(io) => Error::io(path, "writing", io),
                other => Error::invalid(path, format!("PNG encoding failed: {other}")),
            },
        )
    })
}

/// The hidden sibling `.<name>.tmp-<pid>` that [`write_atomically`] writes first.
fn temp_sibling(path: &Path) -> Result<PathBuf> {
    let name =
        path.file_name().ok_or_else(|| Error::invalid(path, "output path has no file name"))?;
    let mut temp_name = std::ffi::OsString::from(".");
    temp_name.push(name);
    temp_name.push(format!(".tmp-{}", std::process::id()));
    Ok(path.with_file_name(temp_name))
}

/// Runs `write` on a buffered temporary sibling of `path`, flushes and syncs it, then renames it
/// over `path`; on any failure the temporary file is removed and `path` is left untouched.
pub(crate) fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<()>,
) -> Result<()> {
    let temp = temp_sibling(path)?;
    let result = (|| {
        let file = File::create(&temp).map_err(|e| Error::io(&temp, "creating", e))?;
        let mut out = BufWriter::new(file);
        write(&mut out)?;
        out.flush().map_err(|e| Error::io(&temp, "writing", e))?;
        let file = out.into_inner().map_err(|e| Error::io(&temp, "writing", e.into_error()))?;
        file.sync_all().map_err(|e| Error::io(&temp, "syncing", e))?;
        fs::rename(&temp, path).map_err(|e| Error::io(path, "renaming the temporary file to", e))
    })();
    if result.is_err() {
        // Best effort: the temporary may not exist, and the original error matters more.
        let _ = fs::remove_file(&temp);
    }
    result
}
