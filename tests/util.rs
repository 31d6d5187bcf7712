//! Shared helpers for the integration tests: synthetic probes, seeded noise, scratch folders.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use swatch::image::RgbImage;
use swatch::probe::{direction_of, Probe};

/// `../shared` beside the checkout, when present (CI and developer machines have it; a fresh
/// clone does not, and tests that need it skip with a message).
pub fn shared_dir() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
    p.join("data").is_dir().then_some(p)
}

/// Skips the calling test (returns early) when `../shared` is absent.
#[macro_export]
macro_rules! need_shared {
    () => {
        match $crate::util::shared_dir() {
            Some(p) => p,
            None => {
                eprintln!("skipped: ../shared is not beside the checkout");
                return;
            }
        }
    };
}

/// A fresh scratch folder for one test, under the target directory.
pub fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("swatch-tests").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

/// A synthetic 512x256 outdoor-like probe: blue-to-white sky, warm ground, a coloured wall
/// band and a 1.2e4 sun of a few texels at the given panorama position.
pub fn synthetic_probe(sun_u: f32, sun_v: f32) -> Probe {
    let (w, h) = (512usize, 256usize);
    let mut img = RgbImage::new(w, h);
    for row in 0..h {
        for col in 0..w {
            let (u, v) = ((col as f32 + 0.5) / w as f32, (row as f32 + 0.5) / h as f32);
            let d = direction_of(u, v, 0.0);
            let c = if d.y > 0.0 {
                let t = d.y;
                [0.6 + 0.4 * (1.0 - t), 0.8 + 0.2 * (1.0 - t), 1.2]
            } else {
                [0.35, 0.22, 0.1]
            };
            let wall = if (u * 8.0).fract() < 0.3 && d.y.abs() < 0.3 { [0.2, 0.9, 0.3] } else { [0.0; 3] };
            *img.get_mut(col, row) = [c[0] + wall[0], c[1] + wall[1], c[2] + wall[2]];
        }
    }
    let (sc, sr) = ((sun_u * w as f32) as usize, (sun_v * h as f32) as usize);
    for (dc, dr, k) in [(0, 0, 1.0), (1, 0, 0.5), (0, 1, 0.5), (1, 1, 0.25)] {
        *img.get_mut(sc + dc, sr + dr) = [1.2e4 * k * 1.1, 1.2e4 * k * 1.05, 1.2e4 * k];
    }
    Probe::from_equirect(img, 0.0, Path::new("synthetic")).expect("valid probe").0
}

/// Runs `oiiotool` with `args`, panicking with its stderr on failure; returns stdout.
pub fn oiiotool(args: &[&str]) -> String {
    let out = std::process::Command::new("oiiotool")
        .args(args)
        .output()
        .expect("oiiotool not found: install openimageio-tools (make setup)");
    assert!(out.status.success(), "oiiotool {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Checks the `Stats Min/Max/Avg` lines of `oiiotool --stats` output `text` against `img`'s
/// own per-channel statistics (three channels). oiiotool prints values as %f (6 decimals,
/// 5e-7 absolute) and averages in float (relative ~1e-6).
pub fn assert_oiiotool_stats(text: &str, img: &RgbImage) {
    let stat = |label: &str| -> Vec<f64> {
        let line = text
            .lines()
            .find_map(|l| l.trim().strip_prefix(label))
            .unwrap_or_else(|| panic!("no `{label}` line in:\n{text}"));
        let values: Vec<f64> =
            line.split_whitespace().take_while(|w| !w.starts_with('(')).map(|w| w.parse().expect("stat value")).collect();
        assert_eq!(values.len(), 3, "`{label}` line: {line}");
        values
    };
    let (min, max, avg) = (stat("Stats Min:"), stat("Stats Max:"), stat("Stats Avg:"));
    for c in 0..3 {
        let channel = img.pixels.iter().map(|p| f64::from(p[c]));
        let lo = channel.clone().fold(f64::INFINITY, f64::min);
        let hi = channel.clone().fold(f64::NEG_INFINITY, f64::max);
        let mean = channel.sum::<f64>() / img.pixels.len() as f64;
        let close = |a: f64, b: f64| (a - b).abs() <= 6e-7 + 2e-6 * b.abs();
        assert!(close(min[c], lo), "channel {c} min: oiiotool {} swatch {lo}", min[c]);
        assert!(close(max[c], hi), "channel {c} max: oiiotool {} swatch {hi}", max[c]);
        assert!(close(avg[c], mean), "channel {c} avg: oiiotool {} swatch {mean}", avg[c]);
    }
}

/// Where the 4-byte little-endian `box2i` of attribute `name` starts in the OpenEXR `bytes`.
fn exr_box2i_at(bytes: &[u8], name: &str) -> usize {
    let key = format!("{name}\0box2i\0");
    let at = bytes.windows(key.len()).position(|w| w == key.as_bytes()).unwrap_or_else(|| panic!("no {name} in the EXR"));
    at + key.len() + 4 // the attribute's size field
}

/// A poison OpenEXR file at `path`: a valid 4x4 image whose header is patched to declare
/// `width` x `height` float pixels (a few hundred bytes claiming gigabytes).
pub fn write_huge_exr(path: &Path, width: i32, height: i32) {
    swatch::io::write_exr(path, &RgbImage::new(4, 4)).expect("write a small EXR");
    let mut bytes = std::fs::read(path).unwrap();
    for name in ["dataWindow", "displayWindow"] {
        let at = exr_box2i_at(&bytes, name);
        for (i, v) in [0, 0, width - 1, height - 1].into_iter().enumerate() {
            bytes[at + 4 * i..at + 4 * i + 4].copy_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(path, bytes).unwrap();
}

/// A poison PNG at `path`: a valid 8x8 grey image whose IHDR (CRC fixed) declares `width` x
/// `height` pixels.
pub fn write_huge_png(path: &Path, width: u32, height: u32) {
    image::GrayImage::from_pixel(8, 8, image::Luma([255])).save(path).expect("write a small PNG");
    let mut bytes = std::fs::read(path).unwrap();
    // signature (8), length (4), "IHDR" (4), then width and height, big-endian; the CRC covers
    // the type and the 13 data bytes.
    assert_eq!(&bytes[12..16], b"IHDR");
    bytes[16..20].copy_from_slice(&width.to_be_bytes());
    bytes[20..24].copy_from_slice(&height.to_be_bytes());
    let crc = crc32fast::hash(&bytes[12..29]);
    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
    std::fs::write(path, bytes).unwrap();
}

/// A poison JPEG at `dst`: the JPEG `src` with its frame header (SOF0/SOF1/SOF2) patched to
/// declare `width` x `height` pixels; the rest (EXIF, scans, end marker) unchanged.
pub fn write_huge_jpeg(src: &Path, dst: &Path, width: u16, height: u16) {
    let mut bytes = std::fs::read(src).unwrap();
    let mut i = 2;
    loop {
        assert!(i + 4 < bytes.len() && bytes[i] == 0xFF, "no frame header in {}", src.display());
        let marker = bytes[i + 1];
        let len = usize::from(u16::from_be_bytes([bytes[i + 2], bytes[i + 3]]));
        if matches!(marker, 0xC0..=0xC2) {
            // length (2), precision (1), then height and width, big-endian.
            bytes[i + 5..i + 7].copy_from_slice(&height.to_be_bytes());
            bytes[i + 7..i + 9].copy_from_slice(&width.to_be_bytes());
            break;
        }
        i += 2 + len;
    }
    std::fs::write(dst, bytes).unwrap();
}

/// (relative path -> size, mtime in ns, FNV-1a hash of the bytes) of every file under `dir`:
/// equal before and after means the folder was not touched.
pub fn tree_hash(dir: &Path) -> std::collections::BTreeMap<String, (u64, u128, u64)> {
    fn walk(root: &Path, dir: &Path, out: &mut std::collections::BTreeMap<String, (u64, u128, u64)>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let bytes = std::fs::read(&p).unwrap();
                let h = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
                let m = std::fs::metadata(&p).unwrap();
                let mtime = m.modified().unwrap().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
                out.insert(p.strip_prefix(root).unwrap().display().to_string(), (m.len(), mtime, h));
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}
