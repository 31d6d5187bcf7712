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

/// Largest width or height of an image swatch reads (radiance, masks, brackets), pixels. Every
/// reader takes the dimensions a file declares from its header and refuses more before it
/// allocates anything for the pixels: an allocation failure aborts the process (no `Result`, no
/// unwinding), so a few hundred bytes of hostile header would otherwise stop a whole station.
/// 16384 holds a 150-megapixel medium-format photo (14204 x 10652) and a 16k x 8k panorama.
pub const MAX_SIDE_PX: u32 = 16_384;

/// Largest decoded size of one radiance image or mask, bytes (4 GiB): every channel of every
/// layer at its stored sample type for OpenEXR (swatch reads them all before choosing R,G,B),
/// 12 bytes a pixel for Radiance `.hdr`, the decoded samples for a PNG mask. A 16384 x 16384
/// float RGB image is 3 GiB. Converting to swatch's own image takes 12 bytes a pixel more.
pub const MAX_DECODED_BYTES: u64 = 4 << 30;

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

/// `bytes` in words: `512 B`, `3.0 GiB`.
fn human_bytes(bytes: u64) -> String {
    const UNITS: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    if unit == 0 { format!("{bytes} B") } else { format!("{value:.1} {}", UNITS[unit]) }
}

/// Refuses an image whose header declares more than `max_side` pixels a side or `max_bytes`
/// decoded, naming the file and the declared size (`what`: "image", "OpenEXR layer \"diffuse\"").
pub(crate) fn check_declared_size(
    path: &Path,
    what: &str,
    (width, height): (u64, u64),
    decoded_bytes: u64,
    (max_side, max_bytes): (u32, u64),
) -> Result<()> {
    if width > u64::from(max_side) || height > u64::from(max_side) || decoded_bytes > max_bytes {
        return Err(Error::invalid(
            path,
            format!(
                "the header declares a {width} x {height} {what} ({} decoded); swatch reads at most \
                 {max_side} pixels a side and {} decoded (a corrupt or hostile header?)",
                human_bytes(decoded_bytes),
                human_bytes(max_bytes)
            ),
        ));
    }
    Ok(())
}

/// Decodes the image `reader` (format set) holds, refusing it, from its header alone, when it
/// declares more than `max_side` pixels a side or `max_bytes` decoded (see
/// [`check_declared_size`]); decoder errors go through `decode_error`. The decoder is bounded by
/// the same limits while it works.
pub(crate) fn decode_within_limits<R: std::io::BufRead + Seek>(
    path: &Path,
    mut reader: image::ImageReader<R>,
    (max_side, max_bytes): (u32, u64),
    decode_error: impl Fn(image::ImageError) -> Error,
) -> Result<image::DynamicImage> {
    use image::ImageDecoder as _;
    // The header alone: no dimension limit yet, so the declared size reaches the message below;
    // the allocation limit already bounds what the PNG decoder buffers while reading it.
    let mut limits = image::Limits::no_limits();
    limits.max_alloc = Some(max_bytes);
    reader.limits(limits.clone());
    let mut decoder = reader.into_decoder().map_err(&decode_error)?;
    let (width, height) = decoder.dimensions();
    check_declared_size(path, "image", (width.into(), height.into()), decoder.total_bytes(), (max_side, max_bytes))?;
    limits.max_image_width = Some(max_side);
    limits.max_image_height = Some(max_side);
    decoder.set_limits(limits).map_err(&decode_error)?;
    image::DynamicImage::from_decoder(decoder).map_err(decode_error)
}

/// Reads the OpenEXR headers of `file` and refuses the file when its layers declare more than
/// [`MAX_SIDE_PX`] a side or [`MAX_DECODED_BYTES`] in all, before anything is allocated for
/// pixels (the exr crate allocates every sample buffer up front, from the header).
fn check_exr_header(path: &Path, file: &File) -> Result<()> {
    let meta = x::MetaData::read_from_buffered(BufReader::new(file), false)
        .map_err(|e| exr_error(path, "reading", e))?;
    let mut total: u64 = 0;
    for header in meta.headers.iter() {
        let (w, h) = (header.layer_size.width() as u64, header.layer_size.height() as u64);
        let bytes = (w * h).saturating_mul(header.channels.bytes_per_pixel as u64);
        let what = match &header.own_attributes.layer_name {
            Some(name) => format!("OpenEXR layer \"{name}\""),
            None => "OpenEXR image".to_string(),
        };
        check_declared_size(path, &what, (w, h), bytes, (MAX_SIDE_PX, MAX_DECODED_BYTES))?;
        total = total.saturating_add(bytes);
    }
    if total > MAX_DECODED_BYTES {
        return Err(Error::invalid(
            path,
            format!(
                "the header declares {} layers holding {} decoded in all; swatch reads at most {} \
                 (a corrupt or hostile header?)",
                meta.headers.len(),
                human_bytes(total),
                human_bytes(MAX_DECODED_BYTES)
            ),
        ));
    }
    Ok(())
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
    check_exr_header(path, &file)?;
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
        for c in chosen {
            if c.sampling != x::Vec2(1, 1) || c.sample_data.len() != width * height {
                return Err(Error::invalid(
                    path,
                    format!("channel {} is subsampled or has the wrong sample count", c.name),
                ));
            }
        }
        // Straight into RGB triples, without a float copy of each plane first.
        let [r, g, b] = chosen.map(|c| c.sample_data.values_as_f32());
        let pixels = r.zip(g).zip(b).map(|((r, g), b)| [r, g, b]).collect();
        return Ok(Some(RgbImage::from_pixels(width, height, pixels)));
    }
    Ok(None)
}

fn read_hdr(path: &Path) -> Result<RgbImage> {
    let file = open_nonempty(path)?;
    let reader = image::ImageReader::with_format(BufReader::new(file), image::ImageFormat::Hdr);
    let decoded = decode_within_limits(path, reader, (MAX_SIDE_PX, MAX_DECODED_BYTES), |e| {
        Error::invalid(path, format!("not a readable Radiance .hdr file: {e}"))
    })?;
    let rgb = decoded.into_rgb32f();
    let (width, height) = (rgb.width() as usize, rgb.height() as usize);
    let pixels = rgb.pixels().map(|p| p.0).collect();
    Ok(RgbImage::from_pixels(width, height, pixels))
}

/// Reads a PNG mask (8 or 16 bit; grey, grey+alpha, RGB or RGBA): a pixel is inside when its
/// Rec.709 luma is at least half of full scale; alpha is ignored.
pub fn read_mask(path: &Path) -> Result<Mask> {
    let file = open_nonempty(path)?;
    let reader = image::ImageReader::with_format(BufReader::new(file), image::ImageFormat::Png);
    let decoded = decode_within_limits(path, reader, (MAX_SIDE_PX, MAX_DECODED_BYTES), |e| {
        Error::invalid(path, format!("not a readable PNG mask: {e}"))
    })?;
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
