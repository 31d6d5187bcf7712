//! EXIF as other tools write it (`swatch::hdr::exif`, through the bracket reader): files tagged
//! by Python's piexif and by exiftool, and hand-made TIFF structures with the faults real
//! writers leave (bad next-IFD pointers, values past the end, tags in the wrong IFD or of the
//! wrong type, a loose APP1 header). Each must give the exposure exiftool reads, and a warning
//! naming the file and what was wrong. piexif and exiftool tests skip when the tool is missing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use swatch::hdr::brackets::read_bracket_files;
use swatch::hdr::exif::read_exif_exposure;
use swatch::synth::camera::write_jpeg;

use crate::util::scratch;

/// An 8-bit 32x24 frame at a brightness of `level`, with some texture.
fn codes(level: u8) -> Vec<u8> {
    (0..32 * 24 * 3).map(|i| level.saturating_add((i % 7) as u8)).collect()
}

/// A JPEG without EXIF whose content is `level`.
fn plain_jpeg(path: &Path, level: u8) {
    write_jpeg(path, 32, 24, &codes(level), None, 90).expect("write JPEG");
}

/// A JPEG carrying the TIFF structure `tiff` as its EXIF.
fn jpeg_with_tiff(path: &Path, level: u8, tiff: Vec<u8>) {
    write_jpeg(path, 32, 24, &codes(level), Some(tiff), 90).expect("write JPEG");
}

/// `exiftool -ExposureTime#` of `path` (seconds), or `None` when exiftool is not installed.
fn exiftool_seconds(path: &Path) -> Option<Option<f64>> {
    let o = Command::new("exiftool").args(["-s", "-s", "-s", "-n", "-ExposureTime"]).arg(path).output().ok()?;
    Some(String::from_utf8_lossy(&o.stdout).trim().parse::<f64>().ok())
}

/// Whether `/usr/bin/python3` has piexif.
fn have_piexif() -> bool {
    Command::new("/usr/bin/python3").args(["-c", "import piexif"]).output().is_ok_and(|o| o.status.success())
}

/// Tags `path` with piexif: ExposureTime `1/den` s, FNumber 8, ISO 200.
fn piexif_tag(path: &Path, den: u32) {
    let script = "import sys, piexif\n\
                  exif = {'0th': {piexif.ImageIFD.Make: b'Test'}, 'Exif': {piexif.ExifIFD.ExposureTime: (1, int(sys.argv[2])),\n\
                  piexif.ExifIFD.FNumber: (8, 1), piexif.ExifIFD.ISOSpeedRatings: 200}}\n\
                  piexif.insert(piexif.dump(exif), sys.argv[1])\n";
    let o = Command::new("/usr/bin/python3").args(["-c", script]).arg(path).arg(den.to_string()).output().expect("python3");
    assert!(o.status.success(), "piexif failed: {}", String::from_utf8_lossy(&o.stderr));
}

fn read(paths: &[PathBuf]) -> swatch::hdr::BracketSet {
    read_bracket_files(paths, &BTreeMap::new()).expect("brackets read")
}

#[test]
fn piexif_tagged_brackets_are_read_with_a_warning() {
    if !have_piexif() {
        eprintln!("skipped: /usr/bin/python3 has no piexif (Debian python3-piexif; `make setup` installs it)");
        return;
    }
    let dir = scratch("exif-piexif");
    let paths: Vec<PathBuf> = [(64, 40), (16, 120)]
        .iter()
        .enumerate()
        .map(|(i, &(den, level))| {
            let p = dir.join(format!("shot{i}.jpg"));
            plain_jpeg(&p, level);
            piexif_tag(&p, den);
            p
        })
        .collect();
    let set = read(&paths);
    let seconds: Vec<f64> = set.brackets().iter().map(|b| b.exposure.seconds).collect();
    assert_eq!(seconds, [1.0 / 64.0, 1.0 / 16.0]);
    assert!(set.brackets().iter().all(|b| b.exposure.f_number == Some(8.0) && b.exposure.iso == Some(200.0)));
    for name in ["shot0.jpg", "shot1.jpg"] {
        assert!(
            set.warnings().iter().any(|w| w.contains(name) && w.contains("next-IFD pointer")),
            "no warning naming {name} and the bad pointer: {:?}",
            set.warnings()
        );
    }
    if let Some(t) = exiftool_seconds(&paths[0]) {
        assert_eq!(t, Some(1.0 / 64.0), "exiftool reads the same file differently");
    }
}

#[test]
fn exiftool_tagged_jpeg_png_and_tiff_are_read_without_warnings() {
    if Command::new("exiftool").arg("-ver").output().is_err() {
        eprintln!("skipped: exiftool is not installed (Debian libimage-exiftool-perl; `make setup` installs it)");
        return;
    }
    let dir = scratch("exif-exiftool");
    let jpeg = dir.join("a.jpg");
    plain_jpeg(&jpeg, 40);
    let png = dir.join("b.png");
    image::RgbImage::from_raw(32, 24, codes(90)).expect("frame").save(&png).expect("png");
    let tiff = dir.join("c.tif");
    image::RgbImage::from_raw(32, 24, codes(160)).expect("frame").save(&tiff).expect("tiff");
    for (path, time) in [(&jpeg, "1/250"), (&png, "1/60"), (&tiff, "1/15")] {
        let o = Command::new("exiftool")
            .args(["-q", "-overwrite_original", &format!("-ExposureTime={time}"), "-FNumber=5.6", "-ISO=100"])
            .arg(path)
            .output()
            .expect("exiftool");
        assert!(o.status.success(), "exiftool failed on {}: {}", path.display(), String::from_utf8_lossy(&o.stderr));
    }
    for (path, seconds) in [(&jpeg, 1.0 / 250.0), (&png, 1.0 / 60.0), (&tiff, 1.0 / 15.0)] {
        let e = read_exif_exposure(&std::fs::read(path).expect("read"));
        assert_eq!(e.exposure_time, Some(seconds), "{}: {e:?}", path.display());
        assert_eq!((e.f_number, e.iso), (Some(5.6), Some(100.0)), "{}: {e:?}", path.display());
        assert!(e.problems.is_empty() && e.absent.is_none(), "{}: {e:?}", path.display());
    }
    let set = read(&[jpeg.clone(), png.clone()]);
    assert_eq!(set.brackets().len(), 2);
    assert!(set.warnings().iter().all(|w| !w.contains("EXIF")), "{:?}", set.warnings());
}

/// Big-endian TIFF: IFD0 (with extra entries `ifd0`) pointing at an Exif IFD of `entries`.
/// Values longer than 4 bytes follow the Exif IFD. Entry: (tag, type, count, value bytes).
struct Tiff {
    ifd0: Vec<(u16, u16, u32, Vec<u8>)>,
    exif: Vec<(u16, u16, u32, Vec<u8>)>,
    ifd0_next: u32,
    exif_next: u32,
}

impl Tiff {
    fn new(exif: Vec<(u16, u16, u32, Vec<u8>)>) -> Self {
        Self { ifd0: Vec::new(), exif, ifd0_next: 0, exif_next: 0 }
    }

    /// The bytes, and the offset of the Exif IFD's first entry.
    fn bytes(&self) -> (Vec<u8>, usize) {
        let n0 = self.ifd0.len() + 1;
        let exif_at = 8 + 2 + 12 * n0 + 4;
        let data_at = exif_at + 2 + 12 * self.exif.len() + 4;
        let mut data = Vec::new();
        let ifd = |entries: &[(u16, u16, u32, Vec<u8>)], next: u32, data: &mut Vec<u8>| {
            let mut b = (entries.len() as u16).to_be_bytes().to_vec();
            for (tag, typ, count, value) in entries {
                b.extend(tag.to_be_bytes());
                b.extend(typ.to_be_bytes());
                b.extend(count.to_be_bytes());
                if value.len() <= 4 {
                    let mut v = value.clone();
                    v.resize(4, 0);
                    b.extend(v);
                } else {
                    b.extend(((data_at + data.len()) as u32).to_be_bytes());
                    data.extend(value);
                }
            }
            b.extend(next.to_be_bytes());
            b
        };
        let mut ifd0_entries = self.ifd0.clone();
        ifd0_entries.push((0x8769, 4, 1, (exif_at as u32).to_be_bytes().to_vec()));
        let exif_ifd = ifd(&self.exif, self.exif_next, &mut data);
        let ifd0 = ifd(&ifd0_entries, self.ifd0_next, &mut data);
        let mut out = b"MM\0\x2a\0\0\0\x08".to_vec();
        out.extend(ifd0);
        out.extend(exif_ifd);
        out.extend(data);
        (out, exif_at + 2)
    }
}

fn rational(num: u32, den: u32) -> Vec<u8> {
    [num.to_be_bytes(), den.to_be_bytes()].concat()
}

fn standard_entries() -> Vec<(u16, u16, u32, Vec<u8>)> {
    vec![(0x829a, 5, 1, rational(1, 64)), (0x829d, 5, 1, rational(8, 1)), (0x8827, 3, 1, 200u16.to_be_bytes().to_vec())]
}

#[test]
fn malformed_exif_still_gives_the_exposure_exiftool_reads_with_a_warning() {
    let dir = scratch("exif-malformed");
    let mut cases: Vec<(&str, Vec<u8>, f64, &str)> = Vec::new();
    let mut bad_next = Tiff::new(standard_entries());
    bad_next.exif_next = 0x3039;
    cases.push(("exif_next_ifd", bad_next.bytes().0, 1.0 / 64.0, "next-IFD pointer"));
    let mut ifd1_out = Tiff::new(standard_entries());
    ifd1_out.ifd0_next = 99_999;
    cases.push(("ifd1_past_end", ifd1_out.bytes().0, 1.0 / 64.0, "past the end"));
    let mut srational = standard_entries();
    srational[0].1 = 10;
    cases.push(("srational", Tiff::new(srational).bytes().0, 1.0 / 64.0, "stored as SRATIONAL"));
    let mut double = standard_entries();
    double[0] = (0x829a, 12, 1, (1.0f64 / 64.0).to_be_bytes().to_vec());
    cases.push(("double", Tiff::new(double).bytes().0, 1.0 / 64.0, "stored as DOUBLE"));
    let mut in_ifd0 = Tiff::new(standard_entries()[1..].to_vec());
    in_ifd0.ifd0 = vec![(0x829a, 5, 1, rational(1, 64))];
    cases.push(("in_ifd0", in_ifd0.bytes().0, 1.0 / 64.0, "is in IFD0"));
    // A maker note whose value lies past the end comes first; the exposure after it survives.
    let mut spoilt = vec![(0x927c, 7, 100, vec![0; 100])];
    spoilt.extend(standard_entries());
    let (mut spoilt_bytes, first_entry) = Tiff::new(spoilt).bytes();
    spoilt_bytes[first_entry + 8..first_entry + 12].copy_from_slice(&1_000_000u32.to_be_bytes());
    cases.push(("value_past_end", spoilt_bytes, 1.0 / 64.0, "past the end"));
    // A 5-byte maker note first puts ExposureTime's value at an odd offset.
    let mut odd = vec![(0x927c, 7, 5, vec![1; 5])];
    odd.extend(standard_entries());
    cases.push(("odd_offset", Tiff::new(odd).bytes().0, 1.0 / 64.0, "odd offset"));
    // A maker note whose value offset points into IFD0.
    let mut overlapping = vec![(0x927c, 7, 16, vec![0; 16])];
    overlapping.extend(standard_entries());
    let (mut overlap_bytes, first_entry) = Tiff::new(overlapping).bytes();
    overlap_bytes[first_entry + 8..first_entry + 12].copy_from_slice(&8u32.to_be_bytes());
    cases.push(("overlaps_ifd0", overlap_bytes, 1.0 / 64.0, "overlaps IFD0"));
    cases.push(("no_exif_version", Tiff::new(standard_entries()).bytes().0, 1.0 / 64.0, "no ExifVersion"));
    // No ExposureTime, only ShutterSpeedValue (APEX Tv = 6: 1/64 s).
    let apex = vec![(0x9201, 10, 1, rational(6, 1)), (0x829d, 5, 1, rational(8, 1))];
    cases.push(("apex_only", Tiff::new(apex).bytes().0, 1.0 / 64.0, "ShutterSpeedValue"));

    for (name, tiff, seconds, words) in &cases {
        let path = dir.join(format!("{name}.jpg"));
        jpeg_with_tiff(&path, 60, tiff.clone());
        let e = read_exif_exposure(&std::fs::read(&path).expect("read"));
        assert!((e.exposure_time.unwrap_or(f64::NAN) - seconds).abs() < 1e-12, "{name}: {e:?}");
        assert_eq!(e.f_number, Some(8.0), "{name}: {e:?}");
        assert!(e.problems.iter().any(|p| p.contains(words)), "{name}: expected a problem saying {words:?}: {e:?}");
        if let Some(t) = exiftool_seconds(&path) {
            if *name != "apex_only" {
                assert_eq!(t, Some(*seconds), "{name}: exiftool reads {t:?}");
            }
        }
    }

    // The same tags with the ExifVersion the standard requires: nothing to report.
    let mut clean = standard_entries();
    clean.push((0x9000, 7, 4, b"0232".to_vec()));
    let path = dir.join("clean.jpg");
    jpeg_with_tiff(&path, 60, Tiff::new(clean).bytes().0);
    let e = read_exif_exposure(&std::fs::read(&path).expect("read"));
    assert_eq!(e.exposure_time, Some(1.0 / 64.0), "{e:?}");
    assert!(e.problems.is_empty(), "a well-formed file: {e:?}");

    // A loose APP1 header ("Exif\0\xff"), which exiftool accepts too.
    let path = dir.join("loose_header.jpg");
    jpeg_with_tiff(&path, 60, Tiff::new(standard_entries()).bytes().0);
    let mut bytes = std::fs::read(&path).expect("read");
    let at = bytes.windows(6).position(|w| w == b"Exif\0\0").expect("APP1 header");
    bytes[at + 5] = 0xff;
    std::fs::write(&path, &bytes).expect("write");
    let e = read_exif_exposure(&bytes);
    assert_eq!(e.exposure_time, Some(1.0 / 64.0), "{e:?}");
    assert!(e.problems.iter().any(|p| p.contains("APP1 header")), "{e:?}");
    if let Some(t) = exiftool_seconds(&path) {
        assert_eq!(t, Some(1.0 / 64.0));
    }

    // Through the bracket reader: the warning names the file.
    let brighter = dir.join("brighter.jpg");
    let mut b = Tiff::new(standard_entries());
    b.exif[0].3 = rational(1, 16);
    jpeg_with_tiff(&brighter, 120, b.bytes().0);
    let set = read(&[dir.join("exif_next_ifd.jpg"), brighter]);
    assert!(set.warnings().iter().any(|w| w.starts_with("exif_next_ifd.jpg: ") && w.contains("next-IFD")), "{:?}", set.warnings());
}

#[test]
fn exposure_spoilt_beyond_repair_is_an_error_saying_what_was_wrong() {
    let dir = scratch("exif-spoilt");
    let (mut bytes, first_entry) = Tiff::new(standard_entries()).bytes();
    // ExposureTime's value offset points past the end: exiftool has no ExposureTime either.
    bytes[first_entry + 8..first_entry + 12].copy_from_slice(&1_000_000u32.to_be_bytes());
    let a = dir.join("spoilt.jpg");
    jpeg_with_tiff(&a, 60, bytes);
    let b = dir.join("fine.jpg");
    let mut fine = Tiff::new(standard_entries());
    fine.exif[0].3 = rational(1, 16);
    jpeg_with_tiff(&b, 120, fine.bytes().0);
    if let Some(t) = exiftool_seconds(&a) {
        assert_eq!(t, None, "exiftool finds an ExposureTime after all");
    }
    let err = read_bracket_files(&[a, b], &BTreeMap::new()).expect_err("no exposure time").to_string();
    assert!(err.contains("spoilt.jpg") && err.contains("past the end") && err.contains("[exposures]"), "{err}");
}
