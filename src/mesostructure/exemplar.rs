//! The exemplar library on disk: `manifest.toml` in a calibration folder (normally
//! `calib/mesostructure/` of the crate) naming each exemplar's normal map and specular-occlusion
//! map, and the loader that decodes a named exemplar into unit tangent-space normals and an
//! occlusion scale. Bad files give errors naming the file; nothing here panics.

use std::path::{Path, PathBuf};

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// File name of the manifest inside the calibration folder.
pub const MANIFEST: &str = "manifest.toml";

/// Environment variable naming the calibration folder (the one holding `mesostructure/`).
pub const CALIB_DIR_ENV: &str = "SWATCH_CALIB_DIR";

/// The exemplar folder: the first of `$SWATCH_CALIB_DIR/mesostructure`,
/// `<executable's folder>/../share/swatch/calib/mesostructure` (where `make install` puts
/// it) and the source tree's `calib/mesostructure` (a compile-time path: a binary run from
/// its build folder, or `cargo install`ed while the sources stay) that holds a manifest; when
/// none does, the first of the first two that applies, so the error names where it was looked
/// for.
pub fn default_calib_dir() -> PathBuf {
    let from_env = std::env::var_os(CALIB_DIR_ENV).filter(|v| !v.is_empty()).map(|v| PathBuf::from(v).join("mesostructure"));
    let installed = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().and_then(Path::parent).map(|prefix| prefix.join("share/swatch/calib/mesostructure")));
    let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("calib").join("mesostructure");
    if let Some(dir) = from_env {
        return dir; // asked for explicitly: used (and its errors reported) as it is
    }
    match installed {
        Some(dir) if dir.join(MANIFEST).is_file() => dir,
        _ if source.join(MANIFEST).is_file() => source,
        Some(dir) => dir,
        None => source,
    }
}

/// One mesostructure exemplar, decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct MesoExemplar {
    /// Library name, as in the manifest.
    pub name: String,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Row-major unit normals in tangent space: +x towards increasing column, +y towards
    /// decreasing row (OpenGL convention, whatever the file's), +z out of the surface (z > 0).
    pub normals: Vec<Vec3>,
    /// Row-major specular-occlusion scale in [0, 1] (1 = unoccluded): multiplies the
    /// specular albedo.
    pub occlusion: Vec<f32>,
}

impl MesoExemplar {
    /// Normal at column `x`, row `y`, clamped to the map's edge: the library maps are not
    /// periodic (their wrap-around difference is 1.8-5.4x the interior one), so no lookup
    /// reads across an edge.
    pub fn normal_at(&self, x: i64, y: i64) -> Vec3 {
        self.normals[self.clamped(x, y)]
    }

    /// Occlusion at column `x`, row `y`, clamped to the map's edge.
    pub fn occlusion_at(&self, x: i64, y: i64) -> f32 {
        self.occlusion[self.clamped(x, y)]
    }

    /// The texels `[x0, x0 + w) x [y0, y0 + h)` as row-major normals and occlusion (e.g. the
    /// maps of a flat, front-facing patch of this material); an error when the window is not
    /// inside the map (it would cross the map's non-periodic edge).
    pub fn window(&self, x0: i64, y0: i64, w: usize, h: usize) -> Result<(Vec<Vec3>, Vec<f32>)> {
        let inside = x0 >= 0 && y0 >= 0 && x0 as usize + w <= self.width && y0 as usize + h <= self.height;
        if !inside || w == 0 || h == 0 {
            return Err(Error::Usage(format!(
                "window [{x0}, {y0}, {w}, {h}] is not inside exemplar '{}' ({}x{}): the maps do not tile",
                self.name, self.width, self.height
            )));
        }
        let (mut n, mut o) = (Vec::with_capacity(w * h), Vec::with_capacity(w * h));
        for y in y0 as usize..y0 as usize + h {
            let row = y * self.width;
            n.extend_from_slice(&self.normals[row + x0 as usize..row + x0 as usize + w]);
            o.extend_from_slice(&self.occlusion[row + x0 as usize..row + x0 as usize + w]);
        }
        Ok((n, o))
    }

    /// The exemplar resampled by `scale` (output pixels per exemplar texel; 1.3 makes features
    /// 1.3x larger): `round(scale * width) x round(scale * height)` texels, each the bilinear
    /// blend (clamped at the edges, never wrapping) of the texels around
    /// `((col + 0.5) / scale - 0.5, (row + 0.5) / scale - 0.5)`, normals renormalised. Slopes
    /// are kept (the height field scales with the map).
    pub fn resampled(&self, scale: f32) -> Result<MesoExemplar> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(Error::Usage(format!("exemplar '{}' cannot be resampled by {scale}", self.name)));
        }
        let (w, h) = ((self.width as f32 * scale).round() as usize, (self.height as f32 * scale).round() as usize);
        if w < 4 || h < 4 {
            return Err(Error::Usage(format!(
                "exemplar '{}' resampled by {scale} would be {w}x{h}: too small",
                self.name
            )));
        }
        let coord = |i: usize, n: usize| -> (usize, usize, f32) {
            let t = ((i as f32 + 0.5) / scale - 0.5).clamp(0.0, (n - 1) as f32);
            let i0 = (t.floor() as usize).min(n.saturating_sub(2));
            (i0, (i0 + 1).min(n - 1), t - i0 as f32)
        };
        let cols: Vec<_> = (0..w).map(|c| coord(c, self.width)).collect();
        let mut normals = Vec::with_capacity(w * h);
        let mut occlusion = Vec::with_capacity(w * h);
        for r in 0..h {
            let (r0, r1, fy) = coord(r, self.height);
            for &(c0, c1, fx) in &cols {
                let idx = |rr: usize, cc: usize| rr * self.width + cc;
                let (a, b, c, d) = (idx(r0, c0), idx(r0, c1), idx(r1, c0), idx(r1, c1));
                let wts = [(1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy];
                let n = self.normals[a] * wts[0] + self.normals[b] * wts[1] + self.normals[c] * wts[2] + self.normals[d] * wts[3];
                normals.push(n.normalize_or(Vec3::Z));
                occlusion.push(
                    self.occlusion[a] * wts[0] + self.occlusion[b] * wts[1] + self.occlusion[c] * wts[2] + self.occlusion[d] * wts[3],
                );
            }
        }
        Ok(MesoExemplar { name: self.name.clone(), width: w, height: h, normals, occlusion })
    }

    /// A `w x h` window of the map turned by `deg` degrees counter-clockwise (+x right, +y up
    /// the image) about its centre `(cx, cy)` (column, row of texel centres): output texel
    /// `(i, j)` at offset `(u, v) = (i - (w - 1) / 2, (h - 1) / 2 - j)` from the centre is the
    /// bilinear blend of the map at offset `R(-deg) (u, v)`, with its normal's x, y turned by
    /// `R(deg)` (the normals of the height field turned with it), renormalised. An error when any
    /// sample lies outside the map (the maps do not tile). At `deg = 0`, with `cx - (w - 1) / 2` and
    /// `cy - (h - 1) / 2` whole, it is [`MesoExemplar::window`] (up to rounding).
    pub fn rotated_window(&self, (cx, cy): (f32, f32), w: usize, h: usize, deg: f32) -> Result<(Vec<Vec3>, Vec<f32>)> {
        let (sin, cos) = deg.to_radians().sin_cos();
        let (hw, hh) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
        let (maxc, maxr) = ((self.width - 1) as f32, (self.height - 1) as f32);
        let reach_x = hw * cos.abs() + hh * sin.abs();
        let reach_y = hw * sin.abs() + hh * cos.abs();
        let eps = 1e-3;
        if w == 0 || h == 0 || !(cx - reach_x >= -eps && cx + reach_x <= maxc + eps && cy - reach_y >= -eps && cy + reach_y <= maxr + eps) {
            return Err(Error::Usage(format!(
                "a {w}x{h} window turned by {deg} deg about ({cx}, {cy}) is not inside exemplar '{}' ({}x{}): the maps do not tile",
                self.name, self.width, self.height
            )));
        }
        let (mut normals, mut occlusion) = (Vec::with_capacity(w * h), Vec::with_capacity(w * h));
        for j in 0..h {
            for i in 0..w {
                let (u, v) = (i as f32 - hw, hh - j as f32);
                let col = (cx + u * cos + v * sin).clamp(0.0, maxc);
                let row = (cy - (-u * sin + v * cos)).clamp(0.0, maxr);
                let (c0, r0) = ((col.floor() as usize).min(self.width.saturating_sub(2)), (row.floor() as usize).min(self.height.saturating_sub(2)));
                let (c1, r1) = ((c0 + 1).min(self.width - 1), (r0 + 1).min(self.height - 1));
                let (fx, fy) = (col - c0 as f32, row - r0 as f32);
                let wts = [(1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy];
                let idx = [r0 * self.width + c0, r0 * self.width + c1, r1 * self.width + c0, r1 * self.width + c1];
                let n = idx.iter().zip(wts).fold(Vec3::ZERO, |a, (&k, wt)| a + self.normals[k] * wt);
                let o = idx.iter().zip(wts).fold(0.0, |a, (&k, wt)| a + self.occlusion[k] * wt);
                normals.push(Vec3::new(n.x * cos - n.y * sin, n.x * sin + n.y * cos, n.z).normalize_or(Vec3::Z));
                occlusion.push(o);
            }
        }
        Ok((normals, occlusion))
    }

    /// The map turned by `deg` degrees counter-clockwise about its centre
    /// ([`MesoExemplar::rotated_window`]), cut to the largest square that stays inside it at that
    /// angle: side `floor((min(w, h) - 1) / (|cos| + |sin|)) + 1`.
    pub fn rotated(&self, deg: f32) -> Result<MesoExemplar> {
        if !deg.is_finite() {
            return Err(Error::Usage(format!("exemplar '{}' cannot be rotated by {deg} deg", self.name)));
        }
        let (sin, cos) = deg.to_radians().sin_cos();
        let side = ((self.width.min(self.height) as f32 - 1.0) / (cos.abs() + sin.abs()) + 1e-4).floor() as usize + 1;
        let centre = ((self.width as f32 - 1.0) / 2.0, (self.height as f32 - 1.0) / 2.0);
        let (normals, occlusion) = self.rotated_window(centre, side, side, deg)?;
        Ok(MesoExemplar { name: self.name.clone(), width: side, height: side, normals, occlusion })
    }

    fn clamped(&self, x: i64, y: i64) -> usize {
        let c = x.clamp(0, self.width as i64 - 1) as usize;
        let r = y.clamp(0, self.height as i64 - 1) as usize;
        r * self.width + c
    }
}

/// How a normal map file stores the y component in its green channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Green {
    /// Green = +y, up in the image (OpenGL).
    #[serde(rename = "+y")]
    Up,
    /// Green = -y, i.e. +y is down the image (DirectX).
    #[serde(rename = "-y")]
    Down,
}

/// The integrability check that decided an entry's green convention (see
/// [`super::derive::curl_ratio`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GreenCheck {
    /// Curl ratio with the green channel read as +y (0 = integrable, 1.41 = wrong sign).
    pub curl_ratio_green_up: f64,
    /// Curl ratio with the green channel read as -y.
    pub curl_ratio_green_down: f64,
}

/// One manifest entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestEntry {
    /// Library name, used by [`load`].
    pub name: String,
    /// What the texture looks like (leather-like, fabric-like, ...).
    pub description: String,
    /// Normal map file, relative to the calibration folder (8-bit RGB, n = 2 rgb - 1).
    pub normal_map: String,
    /// Specular-occlusion file, relative to the calibration folder (8-bit grey, linear 0..1).
    pub occlusion_map: String,
    /// Where the normal map came from.
    pub source: String,
    /// Licence of the source (SPDX identifier).
    pub licence: String,
    /// Green-channel convention of `normal_map`.
    pub green: Green,
    /// The numbers that decided `green`.
    pub green_check: GreenCheck,
    /// Columns of both maps.
    pub width: usize,
    /// Rows of both maps.
    pub height: usize,
    /// Feature scale in pixels (see [`super::derive::feature_scale_px`]).
    pub feature_scale_px: f32,
    /// Horizon search radius of the occlusion, pixels.
    pub occlusion_radius_px: f32,
    /// Azimuths of the occlusion's horizon search.
    pub occlusion_directions: usize,
    /// How the occlusion map was derived, in words.
    pub occlusion_method: String,
    /// Mean of the stored occlusion map (after 8-bit quantisation).
    pub occlusion_mean: f32,
    /// Minimum of the stored occlusion map.
    pub occlusion_min: f32,
}

/// The manifest: every exemplar the folder ships.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Entries, in library order.
    pub exemplar: Vec<ManifestEntry>,
}

impl Manifest {
    /// The entry called `name`, if any.
    pub fn get(&self, name: &str) -> Option<&ManifestEntry> {
        self.exemplar.iter().find(|e| e.name == name)
    }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, "reading", e))?;
    if bytes.is_empty() {
        return Err(Error::invalid(path, "file is empty (0 bytes)"));
    }
    Ok(bytes)
}

/// Reads `calib_dir/manifest.toml`.
pub fn read_manifest(calib_dir: &Path) -> Result<Manifest> {
    let path = calib_dir.join(MANIFEST);
    let bytes = read_bytes(&path)?;
    let text = std::str::from_utf8(&bytes)
        .map_err(|e| Error::invalid(&path, format!("not UTF-8 text: {e}")))?;
    let manifest: Manifest = toml::from_str(text)
        .map_err(|e| Error::invalid(&path, format!("not a mesostructure manifest: {e}")))?;
    for (i, e) in manifest.exemplar.iter().enumerate() {
        if manifest.exemplar[..i].iter().any(|o| o.name == e.name) {
            return Err(Error::invalid(&path, format!("exemplar {:?} is listed twice", e.name)));
        }
    }
    Ok(manifest)
}

fn decode(path: &Path) -> Result<image::DynamicImage> {
    let bytes = read_bytes(path)?;
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::io(path, "reading", e))?;
    let limits = (crate::io::MAX_SIDE_PX, crate::io::MAX_DECODED_BYTES);
    crate::io::decode_within_limits(path, reader, limits, |e| Error::invalid(path, format!("not a readable image: {e}")))
}

/// Decodes a tangent-space normal map (n = 2 rgb - 1, any bit depth, alpha ignored) into unit
/// normals in the OpenGL convention, flipping y when the file is `Green::Down`. Returns
/// `(width, height, normals)`; a pixel that is not a plausible outward normal is an error.
pub fn read_normal_map(path: &Path, green: Green) -> Result<(usize, usize, Vec<Vec3>)> {
    let rgb = decode(path)?.into_rgb32f();
    let (width, height) = (rgb.width() as usize, rgb.height() as usize);
    let flip = if green == Green::Down { -1.0 } else { 1.0 };
    let mut normals = Vec::with_capacity(width * height);
    for (i, p) in rgb.pixels().enumerate() {
        let [r, g, b] = p.0;
        let n = Vec3::new(2.0 * r - 1.0, flip * (2.0 * g - 1.0), 2.0 * b - 1.0);
        let len = n.length();
        // Downsampled maps store averaged, hence shortened, normals (lengths down to ~0.3 in
        // the shipped sources): the direction is what counts. Near zero or pointing inwards,
        // the file is not a tangent-space normal map.
        if !(len > 0.1 && n.z > 0.0) {
            return Err(Error::invalid(
                path,
                format!(
                    "pixel ({}, {}) is not an outward tangent-space normal: rgb {:?}",
                    i % width.max(1),
                    i / width.max(1),
                    [r, g, b]
                ),
            ));
        }
        normals.push(n / len);
    }
    if width == 0 || height == 0 {
        return Err(Error::invalid(path, "image has no pixels"));
    }
    Ok((width, height, normals))
}

/// Decodes a specular-occlusion map (grey, or the luma of colour; 0 black .. 1 white, linear).
pub fn read_occlusion_map(path: &Path) -> Result<(usize, usize, Vec<f32>)> {
    let luma = decode(path)?.to_luma32f();
    let (width, height) = (luma.width() as usize, luma.height() as usize);
    let occ: Vec<f32> = luma.into_raw().into_iter().map(|v| v.clamp(0.0, 1.0)).collect();
    if width == 0 || height == 0 {
        return Err(Error::invalid(path, "image has no pixels"));
    }
    Ok((width, height, occ))
}

/// Writes an occlusion map (values clamped to [0, 1]) as an 8-bit linear grey PNG, best
/// compression.
pub fn write_occlusion_png(path: &Path, width: usize, height: usize, occ: &[f32]) -> Result<()> {
    if width.checked_mul(height) != Some(occ.len()) {
        return Err(Error::Usage(format!(
            "write_occlusion_png: {} values do not fill {width}x{height}",
            occ.len()
        )));
    }
    let (w, h) = match (u32::try_from(width), u32::try_from(height)) {
        (Ok(w), Ok(h)) => (w, h),
        _ => return Err(Error::Usage(format!("write_occlusion_png: {width}x{height} too large"))),
    };
    let bytes: Vec<u8> = occ.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, "creating", e))?;
    let mut out = std::io::BufWriter::new(file);
    PngEncoder::new_with_quality(&mut out, CompressionType::Best, FilterType::Adaptive)
        .write_image(&bytes, w, h, image::ExtendedColorType::L8)
        .map_err(|e| Error::invalid(path, format!("cannot write PNG: {e}")))?;
    std::io::Write::flush(&mut out).map_err(|e| Error::io(path, "writing", e))
}

/// Loads exemplar `name` from `calib_dir` (normally [`default_calib_dir`]): reads the
/// manifest, decodes both maps, and checks them against the manifest's size.
pub fn load(calib_dir: &Path, name: &str) -> Result<MesoExemplar> {
    let manifest = read_manifest(calib_dir)?;
    let entry = manifest.get(name).ok_or_else(|| {
        let names: Vec<&str> = manifest.exemplar.iter().map(|e| e.name.as_str()).collect();
        Error::invalid(
            calib_dir.join(MANIFEST),
            format!("no exemplar named {name:?} (the library has {names:?})"),
        )
    })?;
    let normal_path = calib_dir.join(&entry.normal_map);
    let (width, height, normals) = read_normal_map(&normal_path, entry.green)?;
    if (width, height) != (entry.width, entry.height) {
        return Err(Error::invalid(
            &normal_path,
            format!("{width}x{height}, but the manifest says {}x{}", entry.width, entry.height),
        ));
    }
    let occ_path = calib_dir.join(&entry.occlusion_map);
    let (ow, oh, occlusion) = read_occlusion_map(&occ_path)?;
    if (ow, oh) != (width, height) {
        return Err(Error::invalid(
            &occ_path,
            format!("{ow}x{oh}, but the normal map {} is {width}x{height}", normal_path.display()),
        ));
    }
    Ok(MesoExemplar { name: entry.name.clone(), width, height, normals, occlusion })
}
