//! The material package (specs/capture-format.md): `material.json` (schema
//! "swatch.material/1", [`crate::material::MaterialRecord`]), `sphere.exr` and `preview.png`,
//! written into a staging folder that is renamed into place only when complete, so a package
//! appears whole or not at all; or, for a capture that could not be processed, `error.json`
//! ([`ErrorRecord`]) alone.

use crate::error::{Error, Result};
use crate::image::{luminance, Mask, RgbImage};
use crate::io;
use crate::material::Software;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Schema identifier of error.json.
pub const ERROR_SCHEMA: &str = "swatch.error/1";

/// error.json (schema "swatch.error/1"): why a capture could not be processed, in words a
/// photographer can act on. Keys are written in alphabetical order, as since its first version.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorRecord {
    /// Capture name.
    pub capture: String,
    /// The file the message is about, when there is one.
    pub file: Option<String>,
    /// What went wrong, naming the file and what to do.
    pub message: String,
    /// Always [`ERROR_SCHEMA`].
    pub schema: String,
    /// Which program wrote this.
    pub software: Software,
    /// Stage that failed (`read`, `merge`, `chart`, `denoise`, `probe`, `estimate`,
    /// `mesostructure`, `write`; the station adds `internal`, `crashed`, `timeout`).
    pub stage: String,
}

/// File name of the error record in a failed capture's outbox folder.
pub const ERROR_FILE: &str = "error.json";

impl ErrorRecord {
    /// The record of a failure of `capture` at `stage`.
    pub fn new(capture: &str, stage: &str, message: String, file: Option<String>) -> Self {
        Self { capture: capture.into(), file, message, schema: ERROR_SCHEMA.into(), software: Software::this(), stage: stage.into() }
    }

    /// Writes `dest/error.json` alone, through a staging folder (it takes the place of a
    /// package there).
    pub fn write(&self, dest: &Path) -> Result<()> {
        write_package(dest, |dir| write_json(dir, ERROR_FILE, self))
    }

    /// Reads an error.json; errors name the file and the key.
    pub fn read(path: &Path) -> Result<Self> {
        let record: Self = crate::material::record::read_typed(path, "reading the error record")?;
        if record.schema != ERROR_SCHEMA {
            return Err(Error::invalid(path, format!("schema \"{}\" is not {ERROR_SCHEMA}", record.schema)));
        }
        Ok(record)
    }
}

/// Largest side of the preview sphere (sphere.exr, preview.png), pixels: rendering it costs as
/// much as the estimate beyond this.
pub const PREVIEW_MAX_PX: usize = 256;

/// Side of the preview sphere: the mask's bounding-box height, within `[64, max]` pixels.
pub fn preview_size(mask: &Mask, max: usize) -> usize {
    mask.bounding_box().map(|(_, _, _, h)| h).unwrap_or(256).clamp(64, max.max(64))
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

/// Writes `value` as the JSON file `name` into `dir`. A non-finite number in it is an error
/// naming its key (serde_json would write it as null), and nothing is written.
pub fn write_json(dir: &Path, name: &str, value: &impl Serialize) -> Result<()> {
    let path = dir.join(name);
    if let Some(key) = non_finite_key(value).map_err(|e| Error::invalid(&path, format!("serialising: {e}")))? {
        return Err(Error::invalid(
            &path,
            format!("{key} is not a finite number; {name} was not written (swatch failed to measure it: please report it with the capture)"),
        ));
    }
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

/// The key path (`a.b.3.c`) of the first non-finite f32 / f64 in `value`, if any.
pub fn non_finite_key(value: &impl Serialize) -> std::result::Result<Option<String>, serde_value::SerializerError> {
    fn walk(v: &serde_value::Value, path: &mut Vec<String>) -> Option<String> {
        use serde_value::Value;
        let here = |path: &[String], x: f64| Some(format!("{} ({x})", if path.is_empty() { "the value".to_string() } else { path.join(".") }));
        match v {
            Value::F32(x) if !x.is_finite() => here(path, f64::from(*x)),
            Value::F64(x) if !x.is_finite() => here(path, *x),
            Value::Option(Some(inner)) | Value::Newtype(inner) => walk(inner, path),
            Value::Seq(items) => items.iter().enumerate().find_map(|(i, item)| {
                path.push(i.to_string());
                let found = walk(item, path);
                path.pop();
                found
            }),
            Value::Map(m) => m.iter().find_map(|(k, item)| {
                path.push(match k {
                    Value::String(s) => s.clone(),
                    other => format!("{other:?}"),
                });
                let found = walk(item, path);
                path.pop();
                found
            }),
            _ => None,
        }
    }
    Ok(walk(&serde_value::to_value(value)?, &mut Vec::new()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        crate::test_support::scratch_dir("package", name)
    }

    /// error.json as main wrote it at e7e4339 reads into the record and is written again byte
    /// for byte (same keys, same order).
    #[test]
    fn error_json_written_before_the_record_reads_and_writes_the_same() {
        let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/e7e4339");
        for name in ["process_read_error.json", "process_mesostructure_error.json"] {
            let path = fixtures.join(name);
            let record = ErrorRecord::read(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
            let old = std::fs::read_to_string(&path).unwrap();
            let dir = scratch("error");
            let dest = dir.join(&record.capture);
            record.write(&dest).expect("write");
            assert_eq!(std::fs::read_to_string(dest.join(ERROR_FILE)).unwrap(), old, "{name}");
            let _ = std::fs::remove_dir_all(&dir);
        }
        let dir = scratch("error-bad");
        std::fs::write(dir.join(ERROR_FILE), r#"{"capture": "c", "stage": "read"}"#).unwrap();
        let e = ErrorRecord::read(&dir.join(ERROR_FILE)).unwrap_err().to_string();
        assert!(e.contains(ERROR_FILE) && e.contains("message"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A NaN anywhere is an error naming its key, and no file is written (serde_json would
    /// have written null there).
    #[test]
    fn a_non_finite_number_is_never_written() {
        #[derive(Serialize)]
        struct Inner {
            values: Vec<f32>,
        }
        #[derive(Serialize)]
        struct Doc {
            name: &'static str,
            inner: Option<Inner>,
            total: f64,
        }
        let ok = Doc { name: "a", inner: Some(Inner { values: vec![1.0, 2.0] }), total: 3.0 };
        assert_eq!(non_finite_key(&ok).unwrap(), None);
        let bad = Doc { name: "a", inner: Some(Inner { values: vec![1.0, f32::NAN] }), total: 3.0 };
        assert_eq!(non_finite_key(&bad).unwrap().as_deref(), Some("inner.values.1 (NaN)"));
        let inf = Doc { name: "a", inner: None, total: f64::INFINITY };
        assert_eq!(non_finite_key(&inf).unwrap().as_deref(), Some("total (inf)"));
        let dir = scratch("nan");
        let e = write_json(&dir, "material.json", &bad).unwrap_err().to_string();
        assert!(e.contains("material.json") && e.contains("inner.values.1"), "{e}");
        assert!(!dir.join("material.json").exists(), "a file was written");
        write_json(&dir, "material.json", &ok).expect("finite values are written");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
