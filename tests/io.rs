//! Image file reading and writing (`swatch::io`), cross-checked against OpenImageIO's `oiiotool`.

use std::path::{Path, PathBuf};

use swatch::image::{Mask, RgbImage};
use swatch::io::{
    read_mask, read_radiance, srgb_decode, srgb_encode, write_exr, write_mask_png, write_png_srgb,
};

/// A fresh, empty scratch folder for one test (see `util::scratch`).
use crate::util::oiiotool;

fn scratch(test: &str) -> PathBuf {
    crate::util::scratch(&format!("io-{test}"))
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("scratch paths are UTF-8")
}

/// A smooth gradient over 0.01 .. 1000 (inside half-float's normal range), distinct per channel.
fn gradient(width: usize, height: usize) -> RgbImage {
    let mut img = RgbImage::new(width, height);
    for y in 0..height {
        for x in 0..width {
            let u = x as f32 / (width - 1) as f32;
            let v = y as f32 / (height - 1) as f32;
            *img.get_mut(x, y) =
                [0.01 * 1e5_f32.powf(u), 0.5 + 4.0 * v, 0.05 + 2.0 * u * v + 0.3 * (1.0 - u)];
        }
    }
    img
}

/// Asserts `got` matches `want` per sample within `rel * |want| + abs`; returns how many
/// samples differ at all.
fn assert_close(got: &RgbImage, want: &RgbImage, rel: f32, abs: f32, what: &str) -> usize {
    assert_eq!((got.width, got.height), (want.width, want.height), "{what}: size");
    let mut worst = (0.0_f32, 0, 0);
    let mut differing = 0;
    for (i, (g, w)) in got.pixels.iter().zip(&want.pixels).enumerate() {
        for c in 0..3 {
            let err = (g[c] - w[c]).abs();
            let tol = rel * w[c].abs() + abs;
            assert!(
                err <= tol,
                "{what}: pixel {i} channel {c}: got {} want {} (err {err}, tol {tol})",
                g[c],
                w[c]
            );
            differing += usize::from(err > 0.0);
            let relative = err / w[c].abs().max(f32::MIN_POSITIVE);
            if relative > worst.0 {
                worst = (relative, i, c);
            }
        }
    }
    let (r, i, c) = worst;
    eprintln!(
        "{what}: {differing} of {} samples differ, worst relative error {r:e} at pixel {i} \
         channel {c} (value {})",
        3 * want.pixels.len(),
        want.pixels[i][c]
    );
    differing
}

/// How closely an oiiotool-written variant must match.
struct Tolerance {
    /// Against the source image: relative, and an absolute floor for dark values.
    source_rel: f32,
    source_abs: f32,
    /// Against OpenEXR's own decode of the same file (relative), and the largest fraction of
    /// samples allowed to differ from it at all.
    decoder_rel: f32,
    decoder_fraction: f64,
}

/// Lossless storage: the source to storage precision, OpenEXR's decode exactly.
const fn lossless(source_rel: f32) -> Tolerance {
    Tolerance { source_rel, source_abs: 0.0, decoder_rel: 0.0, decoder_fraction: 0.0 }
}

/// Half-float relative precision: 10 mantissa bits, round to nearest, so 2^-11; a little slack.
const HALF_REL: f32 = 1.0 / 2000.0;

/// DWAA/DWAB (see `reads_oiiotool_half_dwaa`).
const DWA: Tolerance =
    Tolerance { source_rel: 0.02, source_abs: 1e-3, decoder_rel: 0.005, decoder_fraction: 0.001 };

/// Writes a smooth gradient with `write_exr`, converts it with `oiiotool SRC {args} -o OUT`,
/// reads OUT back and compares it with the source and with OpenEXR's decode of OUT (oiiotool
/// rewriting it as uncompressed float).
fn check_oiiotool_variant(test: &str, args: &[&str], tol: Tolerance) {
    let dir = scratch(test);
    let (src, out, decoded) = (dir.join("src.exr"), dir.join("out.exr"), dir.join("decoded.exr"));
    // 203x61: partial blocks and tiles at the right and bottom edges for every codec.
    let img = gradient(203, 61);
    write_exr(&src, &img).expect("write source");
    let mut cmd = vec![path_str(&src)];
    cmd.extend_from_slice(args);
    cmd.extend_from_slice(&["-o", path_str(&out)]);
    oiiotool(&cmd);
    let got = read_radiance(&out).expect("read oiiotool output");
    assert_close(&got, &img, tol.source_rel, tol.source_abs, test);

    oiiotool(&[path_str(&out), "-d", "float", "--compression", "none", "-o", path_str(&decoded)]);
    let reference = read_radiance(&decoded).expect("read OpenEXR's decode");
    let differing =
        assert_close(&got, &reference, tol.decoder_rel, 0.0, &format!("{test} vs OpenEXR"));
    let allowed = (tol.decoder_fraction * 3.0 * got.pixels.len() as f64).floor() as usize;
    assert!(
        differing <= allowed,
        "{test}: {differing} samples differ from OpenEXR's decode (allowed {allowed})"
    );
}

#[test]
fn exr_round_trip_is_exact() {
    let dir = scratch("roundtrip");
    let path = dir.join("a.exr");
    let mut img = gradient(13, 7);
    *img.get_mut(0, 0) = [1e4, 1e-6, 0.0];
    *img.get_mut(1, 0) = [f32::MIN_POSITIVE, 3.0e-39, -2.5]; // subnormal and negative kept too
    *img.get_mut(2, 0) = [65504.0, 1e30, 0.1];
    write_exr(&path, &img).expect("write");
    let back = read_radiance(&path).expect("read");
    assert_eq!(back, img);
    // The atomic write leaves no temporary sibling behind.
    let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("a.exr")]);
}

#[test]
fn exr_write_replaces_existing_file_and_uppercase_extension_reads() {
    let dir = scratch("replace");
    let path = dir.join("B.EXR");
    write_exr(&path, &RgbImage::new(4, 4)).expect("first write");
    let img = gradient(5, 3);
    write_exr(&path, &img).expect("second write");
    assert_eq!(read_radiance(&path).expect("read"), img);
}

#[test]
fn exr_write_into_missing_folder_fails_naming_it() {
    let dir = scratch("missingdir");
    let path = dir.join("no-such-folder").join("c.exr");
    let err = write_exr(&path, &gradient(4, 4)).expect_err("must fail").to_string();
    assert!(err.contains("no-such-folder"), "{err}");
    assert!(!dir.join("no-such-folder").exists());
}

#[test]
fn exr_stats_match_oiiotool() {
    let dir = scratch("stats");
    let path = dir.join("stats.exr");
    let mut img = gradient(37, 29);
    *img.get_mut(5, 5) = [1e4, 2e-4, 7.5];
    write_exr(&path, &img).expect("write");
    let text = oiiotool(&["--info", "-v", "--stats", path_str(&path)]);

    assert!(text.contains("37 x   29, 3 channel, float openexr"), "{text}");
    assert!(text.contains("channel list: R, G, B"), "{text}");
    assert!(text.contains("compression: \"zip\""), "{text}");

    crate::util::assert_oiiotool_stats(&text, &img);
}

#[test]
fn reads_oiiotool_half_zip() {
    check_oiiotool_variant("half-zip", &["-d", "half", "--compression", "zip"], lossless(HALF_REL));
}

#[test]
fn reads_oiiotool_float_piz() {
    check_oiiotool_variant("float-piz", &["-d", "float", "--compression", "piz"], lossless(0.0));
}

#[test]
fn reads_oiiotool_half_dwaa() {
    // DWAA quantises 8x8 DCT blocks of R, G, B in a perceptual space (about gamma 2.2 below 1,
    // logarithmic above), default level 45. On this smooth gradient the loss measures 1.3% at
    // worst above 1 and up to 2.8% in the darks (0.05 to 0.13), where the perceptual curve spends
    // fewer steps: 2% relative plus 1e-3 absolute allows the codec's loss while a wrong
    // block, channel or dequantisation would be off by far more. Against OpenEXR's decode the
    // exr crate agrees on all but ~0.04% of samples, which are one step of the perceptual
    // half-float apart (up to 0.45% linear near 500): the two inverse DCTs round differently.
    check_oiiotool_variant("half-dwaa", &["-d", "half", "--compression", "dwaa"], DWA);
}

#[test]
fn reads_oiiotool_half_dwab() {
    check_oiiotool_variant("half-dwab", &["-d", "half", "--compression", "dwab"], DWA);
}

#[test]
fn reads_oiiotool_half_b44() {
    // B44 stores 4x4 half blocks as a base plus 6-bit differences in a log-like space: lossy
    // (1.5% worst here), but its decode is exactly OpenEXR's.
    let b44 = Tolerance { source_rel: 0.02, source_abs: 1e-3, ..lossless(0.0) };
    check_oiiotool_variant("half-b44", &["-d", "half", "--compression", "b44"], b44);
}

#[test]
fn reads_oiiotool_float_zip_tiled() {
    let args = ["-d", "float", "--compression", "zip", "--tile", "64", "64"];
    check_oiiotool_variant("float-zip-tiled", &args, lossless(0.0));
}

#[test]
fn reads_oiiotool_half_piz_small_tiles() {
    let args = ["-d", "half", "--compression", "piz", "--tile", "16", "16"];
    check_oiiotool_variant("half-piz-tiles", &args, lossless(HALF_REL));
}

#[test]
fn reads_largest_mipmap_level() {
    let dir = scratch("mipmap");
    let (src, out) = (dir.join("src.exr"), dir.join("tex.exr"));
    let img = gradient(37, 29);
    write_exr(&src, &img).expect("write");
    oiiotool(&[path_str(&src), "-otex", path_str(&out)]);
    assert!(oiiotool(&["--info", "-v", path_str(&out)]).contains("MIP-map levels: 37x29 18x14"));
    assert_eq!(read_radiance(&out).expect("read"), img);
}

#[test]
fn reads_luminance_only_and_rgba_exr() {
    let dir = scratch("channels");
    let src = dir.join("src.exr");
    let img = gradient(9, 6);
    write_exr(&src, &img).expect("write");

    let y = dir.join("y.exr");
    oiiotool(&[path_str(&src), "--ch", "Y=R", "-o", path_str(&y)]);
    let grey = read_radiance(&y).expect("read Y");
    for (g, p) in grey.pixels.iter().zip(&img.pixels) {
        assert_eq!(*g, [p[0]; 3]);
    }

    let rgba = dir.join("rgba.exr");
    oiiotool(&[path_str(&src), "--ch", "R,G,B,A=0.25", "-d", "half", "-o", path_str(&rgba)]);
    assert_close(&read_radiance(&rgba).expect("read RGBA"), &img, HALF_REL, 1e-6, "rgba");

    let other = dir.join("depth.exr");
    oiiotool(&[path_str(&src), "--ch", "Z=R", "-o", path_str(&other)]);
    let err = read_radiance(&other).expect_err("no RGB").to_string();
    assert!(err.contains("depth.exr") && err.contains("no R,G,B"), "{err}");
    assert!(err.contains('Z'), "lists the channels found: {err}");
}

#[test]
fn reads_radiance_hdr() {
    let dir = scratch("hdr");
    let (src, out) = (dir.join("src.exr"), dir.join("x.hdr"));
    let img = gradient(31, 17);
    write_exr(&src, &img).expect("write");
    oiiotool(&[path_str(&src), "-o", path_str(&out)]);
    let got = read_radiance(&out).expect("read .hdr");
    // RGBE: 8-bit mantissas sharing the largest channel's exponent, so each channel is within
    // 2^-8 (~0.4%) of the largest one in its pixel; 1% of the pixel's max is a safe bound.
    for (i, (g, w)) in got.pixels.iter().zip(&img.pixels).enumerate() {
        let scale = w.iter().cloned().fold(0.0, f32::max);
        for c in 0..3 {
            assert!(
                (g[c] - w[c]).abs() <= 0.01 * scale,
                "pixel {i} channel {c}: {} vs {}",
                g[c],
                w[c]
            );
        }
    }
}

/// Asserts the error message names the file.
fn assert_names(err: swatch::Error, name: &str) -> String {
    let msg = err.to_string();
    assert!(msg.contains(name), "error does not name {name}: {msg}");
    msg
}

#[test]
fn error_missing_file() {
    let dir = scratch("err-missing");
    let err = read_radiance(&dir.join("absent-photo.exr")).expect_err("missing");
    assert!(matches!(err, swatch::Error::Io { .. }), "{err:?}");
    assert_names(err, "absent-photo.exr");
    assert_names(read_mask(&dir.join("absent-mask.png")).expect_err("missing"), "absent-mask.png");
}

#[test]
fn error_empty_exr() {
    let dir = scratch("err-empty");
    let path = dir.join("empty.exr");
    std::fs::write(&path, b"").unwrap();
    let msg = assert_names(read_radiance(&path).expect_err("empty"), "empty.exr");
    assert!(msg.contains("empty"), "{msg}");
}

#[test]
fn error_truncated_exr() {
    let dir = scratch("err-truncated");
    let (full, cut) = (dir.join("full.exr"), dir.join("truncated.exr"));
    write_exr(&full, &gradient(64, 48)).unwrap();
    let bytes = std::fs::read(&full).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert_names(read_radiance(&cut).expect_err("truncated"), "truncated.exr");
    // Cut inside the header, too.
    std::fs::write(&cut, &bytes[..40]).unwrap();
    assert_names(read_radiance(&cut).expect_err("truncated header"), "truncated.exr");
    // Every byte-length prefix is an error, none a panic.
    for len in (0..bytes.len()).step_by(97) {
        std::fs::write(&cut, &bytes[..len]).unwrap();
        assert!(read_radiance(&cut).is_err(), "prefix of {len} bytes read as an image");
    }
}

#[test]
fn error_text_file_named_exr() {
    let dir = scratch("err-text");
    let path = dir.join("notes.exr");
    std::fs::write(&path, "this is not an image\n").unwrap();
    let msg = assert_names(read_radiance(&path).expect_err("text"), "notes.exr");
    assert!(msg.contains("not an OpenEXR"), "{msg}");
}

#[test]
fn error_unsupported_extension() {
    let dir = scratch("err-ext");
    let path = dir.join("photo.tif");
    std::fs::write(&path, b"II*\0").unwrap();
    let msg = assert_names(read_radiance(&path).expect_err("tif"), "photo.tif");
    assert!(msg.contains(".exr") && msg.contains(".hdr"), "lists supported types: {msg}");
    assert_names(read_radiance(&dir.join("no_extension")).expect_err("none"), "no_extension");
}

#[test]
fn error_corrupt_hdr() {
    let dir = scratch("err-hdr");
    let path = dir.join("bad.hdr");
    std::fs::write(&path, "#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 4 +X 4\n\x01\x02").unwrap();
    assert_names(read_radiance(&path).expect_err("corrupt hdr"), "bad.hdr");
}

#[test]
fn error_mask_not_png() {
    let dir = scratch("err-mask");
    let path = dir.join("mask.png");
    std::fs::write(&path, "GIF89a definitely not a png").unwrap();
    assert_names(read_mask(&path).expect_err("not png"), "mask.png");
    std::fs::write(&path, b"").unwrap();
    assert_names(read_mask(&path).expect_err("empty png"), "mask.png");
}

#[test]
fn read_mask_grey_threshold() {
    let dir = scratch("mask-grey");
    let path = dir.join("grey.png");
    let grey = image::GrayImage::from_raw(4, 1, vec![0, 127, 128, 255]).unwrap();
    grey.save(&path).unwrap();
    let mask = read_mask(&path).expect("read");
    assert_eq!((mask.width, mask.height), (4, 1));
    assert_eq!(mask.inside, vec![false, false, true, true]);

    // 16-bit: half of 65535 is 32767.5.
    let path16 = dir.join("grey16.png");
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(3, 1, vec![32767u16, 32768, 65535])
        .unwrap()
        .save(&path16)
        .unwrap();
    assert_eq!(read_mask(&path16).expect("read 16").inside, vec![false, true, true]);

    // Grey + alpha: alpha is ignored.
    let path_la = dir.join("grey-alpha.png");
    image::ImageBuffer::<image::LumaA<u8>, _>::from_raw(2, 1, vec![200u8, 0, 20, 255])
        .unwrap()
        .save(&path_la)
        .unwrap();
    assert_eq!(read_mask(&path_la).expect("read LA").inside, vec![true, false]);
}

#[test]
fn read_mask_rgb_and_rgba() {
    let dir = scratch("mask-rgb");
    // Luma (Rec.709): white, pure green (0.7152: in), pure red (0.2126: out), grey 128, grey 127.
    let rgb_values = [
        [255u8, 255, 255],
        [0, 255, 0],
        [255, 0, 0],
        [128, 128, 128],
        [127, 127, 127],
        [0, 0, 255],
    ];
    let want = vec![true, true, false, true, false, false];
    let rgb = image::RgbImage::from_raw(6, 1, rgb_values.concat()).unwrap();
    let path = dir.join("rgb.png");
    rgb.save(&path).unwrap();
    assert_eq!(read_mask(&path).expect("read rgb").inside, want);

    // RGBA with alpha opposite to the colour: alpha must not matter.
    let rgba_values: Vec<u8> = rgb_values
        .iter()
        .zip(&want)
        .flat_map(|(p, &inside)| [p[0], p[1], p[2], if inside { 0 } else { 255 }])
        .collect();
    let path = dir.join("rgba.png");
    image::RgbaImage::from_raw(6, 1, rgba_values).unwrap().save(&path).unwrap();
    assert_eq!(read_mask(&path).expect("read rgba").inside, want);

    let path = dir.join("rgb16.png");
    let rgb16: Vec<u16> = rgb_values.concat().iter().map(|&v| u16::from(v) * 257).collect();
    image::ImageBuffer::<image::Rgb<u16>, _>::from_raw(6, 1, rgb16).unwrap().save(&path).unwrap();
    assert_eq!(read_mask(&path).expect("read rgb16").inside, want);
}

#[test]
fn mask_png_round_trip() {
    let dir = scratch("mask-roundtrip");
    let path = dir.join("m.png");
    let mut mask = Mask::filled(7, 5, false);
    for i in [0, 3, 8, 20, 34] {
        mask.inside[i] = true;
    }
    write_mask_png(&path, &mask).expect("write");
    assert_eq!(read_mask(&path).expect("read"), mask);
    let raw = image::open(&path).unwrap();
    assert_eq!(raw.color(), image::ColorType::L8);
}

#[test]
fn png_srgb_preview_values() {
    let dir = scratch("png-srgb");
    let path = dir.join("preview.png");
    let img = RgbImage::from_pixels(
        4,
        1,
        vec![[0.0, 0.5, 1.0], [f32::NAN, -1.0, 4.0], [0.25, 0.001, f32::INFINITY], [0.1, 0.2, 0.3]],
    );
    write_png_srgb(&path, &img, 2.0).expect("write");
    let png = image::open(&path).unwrap();
    assert_eq!(png.color(), image::ColorType::Rgb8);
    let bytes = png.into_rgb8().into_raw();
    let expect = |linear: f32| (srgb_encode(linear * 2.0).clamp(0.0, 1.0) * 255.0).round() as u8;
    assert_eq!(&bytes[0..3], &[0, 255, 255]); // 0, 1.0 (0.5*2), clamped
    assert_eq!(&bytes[3..6], &[0, 0, 255]); // NaN, negative -> black
    assert_eq!(&bytes[6..9], &[188, expect(0.001), 255]); // srgb(0.5) = 0.7354 -> 188
    assert_eq!(&bytes[9..12], &[expect(0.1), expect(0.2), expect(0.3)]);
}

#[test]
fn srgb_closed_form() {
    assert_eq!(srgb_encode(0.0), 0.0);
    assert_eq!(srgb_decode(0.0), 0.0);
    assert!((srgb_encode(1.0) - 1.0).abs() < 1e-6);
    assert!((srgb_decode(1.0) - 1.0).abs() < 1e-6);
    // The break point: 12.92 * 0.0031308 = 0.040450; the power branch agrees to ~1e-7.
    assert!((srgb_encode(0.003_130_8) - 0.040_45).abs() < 1e-5);
    assert!((srgb_decode(0.040_45) - 0.003_130_8).abs() < 1e-6);
    // Linear segment and a mid-tone: 18% grey encodes to 0.4614.
    assert!((srgb_encode(0.001) - 0.012_92).abs() < 1e-7);
    assert!((srgb_encode(0.18) - 0.461_356).abs() < 1e-5);
    assert!((srgb_decode(0.5) - 0.214_041).abs() < 1e-5);
    // Monotonic and inverse over a sweep of [0, 1].
    let mut prev = -1.0;
    for i in 0..=10_000 {
        let x = i as f32 / 10_000.0;
        let e = srgb_encode(x);
        assert!(e > prev, "not increasing at {x}");
        prev = e;
        assert!((srgb_decode(e) - x).abs() <= 1e-6, "decode(encode({x})) = {}", srgb_decode(e));
    }
}

/// Several 64 x 64 tiles, partial edge tiles, extremes, and one tile of bit noise that deflate
/// cannot shrink (stored raw, as OpenEXR's ZIP allows).
fn tiles_with_noise(width: usize, height: usize) -> RgbImage {
    let mut img = gradient(width, height);
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    for y in 0..64.min(height) {
        for x in 0..64.min(width) {
            let mut sample = || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                // Random sign and mantissa, exponent 2^-20 .. 2^43: finite, every bit in use.
                let bits = (state as u32 & 0x807f_ffff) | ((107 + (state >> 40) as u32 % 64) << 23);
                f32::from_bits(bits)
            };
            *img.get_mut(x, y) = [sample(), sample(), sample()];
        }
    }
    *img.get_mut(width - 1, height - 1) = [f32::MAX, f32::MIN_POSITIVE, 0.0];
    img
}

#[test]
fn written_exr_reads_bit_exact_in_oiiotool() {
    let dir = scratch("tiles-oiio");
    let path = dir.join("tiles.exr");
    let img = tiles_with_noise(150, 70);
    write_exr(&path, &img).expect("write");
    // oiiotool decodes our tiles and stores them uncompressed, which the exr crate reads back.
    let decoded = dir.join("decoded.exr");
    oiiotool(&[path_str(&path), "-d", "float", "--compression", "none", "-o", path_str(&decoded)]);
    assert_eq!(read_radiance(&decoded).expect("read oiiotool's copy"), img);
    assert_eq!(read_radiance(&path).expect("read ours"), img);
}

#[test]
fn written_exr_reads_bit_exact_in_opencv() {
    let dir = scratch("tiles-opencv");
    let path = dir.join("tiles.exr");
    let img = tiles_with_noise(150, 70);
    write_exr(&path, &img).expect("write");
    let raw = dir.join("opencv.f32");
    let script = "import sys\ntry:\n    import cv2, numpy as np\nexcept ImportError as e:\n    sys.exit('MISSING: ' + str(e))\n\
                  img = cv2.imread(sys.argv[1], cv2.IMREAD_UNCHANGED)\nassert img is not None, 'cv2.imread returned None'\n\
                  assert img.dtype == np.float32, img.dtype\nnp.ascontiguousarray(img[:, :, ::-1], dtype='<f4').tofile(sys.argv[2])\n";
    let run = match std::process::Command::new("/usr/bin/python3")
        .env("OPENCV_IO_ENABLE_OPENEXR", "1")
        .args(["-c", script, path_str(&path), path_str(&raw)])
        .output()
    {
        Ok(run) => run,
        Err(e) => {
            eprintln!("skipped: cannot run /usr/bin/python3 ({e}); `make setup` installs python3-opencv");
            return;
        }
    };
    let stderr = String::from_utf8_lossy(&run.stderr);
    if stderr.contains("MISSING:") {
        eprintln!("skipped: /usr/bin/python3 lacks cv2/numpy ({stderr}); `make setup` installs python3-opencv");
        return;
    }
    assert!(run.status.success(), "OpenCV could not read {}: {stderr}", path.display());
    let bytes = std::fs::read(&raw).expect("OpenCV's samples");
    assert_eq!(bytes.len(), img.width * img.height * 12, "OpenCV read a different size");
    let got: Vec<f32> = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let want: Vec<f32> = img.pixels.iter().flatten().copied().collect();
    let differing = got.iter().zip(&want).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
    assert_eq!(differing, 0, "{differing} samples differ from what was written");
}

#[test]
fn headers_declaring_huge_images_are_refused_before_allocating() {
    use crate::util::{write_huge_exr, write_huge_jpeg, write_huge_png};
    let dir = scratch("io_poison");
    // Each file is a few hundred bytes claiming tens of gigabytes: decoding would abort the
    // process on the allocation, so the error must come from the header alone.
    let exr = dir.join("huge.exr");
    write_huge_exr(&exr, 100_000, 100_000);
    assert!(std::fs::metadata(&exr).unwrap().len() < 4096);
    let e = read_radiance(&exr).expect_err("huge EXR").to_string();
    assert!(e.contains("huge.exr") && e.contains("100000 x 100000") && e.contains("16384"), "{e}");
    // A small area on one side beyond the limit is refused too.
    write_huge_exr(&exr, 20_000, 10);
    let e = read_radiance(&exr).expect_err("too wide").to_string();
    assert!(e.contains("20000 x 10"), "{e}");

    let png = dir.join("huge.png");
    write_huge_png(&png, 100_000, 100_000);
    let e = read_mask(&png).expect_err("huge PNG mask").to_string();
    assert!(e.contains("huge.png") && e.contains("100000 x 100000"), "{e}");

    let hdr = dir.join("huge.hdr");
    std::fs::write(&hdr, b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 100000 +X 100000\n\x02\x02\x00\x10").unwrap();
    let e = read_radiance(&hdr).expect_err("huge .hdr").to_string();
    assert!(e.contains("huge.hdr") && e.contains("100000 x 100000"), "{e}");

    let jpg = dir.join("huge.jpg");
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bracketed_capture/exemplar/IMG_0003.jpg");
    write_huge_jpeg(&src, &jpg, 60_000, 60_000);
    let e = swatch::hdr::brackets::read_bracket(&jpg, None).expect_err("huge JPEG").to_string();
    assert!(e.contains("huge.jpg") && e.contains("60000 x 60000"), "{e}");

    // A small file read through the same checks still reads.
    write_mask_png(&png, &Mask::filled(8, 8, true)).unwrap();
    assert_eq!(read_mask(&png).unwrap().width, 8);
}
