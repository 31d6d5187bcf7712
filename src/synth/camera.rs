//! A synthetic camera for test captures: linear scene radiance in, 8-bit JPEG brackets with
//! EXIF out, through a sensor with Poisson shot noise and Gaussian read noise, a per-channel
//! colour cast (a mis-set white balance), a gamma-1/2.2 tone curve with a toe and a shoulder,
//! 8-bit quantisation and JPEG compression. Its true response is known, so merges can be
//! checked against the radiance that went in.

use std::io::Cursor;
use std::path::Path;

use image::ImageEncoder as _;

use crate::error::{Error, Result};
use crate::hdr::response::Response;
use crate::image::RgbImage;
use crate::synth::SplitMix64;

/// One bracket's settings: exposure time as a rational number of seconds, f-number, ISO.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shot {
    /// Exposure time, seconds, as `(numerator, denominator)` (EXIF stores a rational).
    pub t: (u32, u32),
    /// f-number.
    pub n: f64,
    /// ISO speed.
    pub iso: u16,
}

impl Shot {
    /// Relative exposure `t * ISO / 100 / N^2`, seconds (the merge's unit).
    pub fn relative(&self) -> f64 {
        self.t.0 as f64 / self.t.1 as f64 * self.iso as f64 / 100.0 / (self.n * self.n)
    }

    /// `count` shots at f/8, ISO 100, `stops` apart, the first with relative exposure `first`
    /// seconds (times rounded to whole microseconds).
    pub fn series(first: f64, stops: f64, count: usize) -> Vec<Shot> {
        (0..count)
            .map(|i| {
                let rel = first * 2f64.powf(stops * i as f64);
                let t = (rel * 64.0 * 1e6).round().clamp(1.0, u32::MAX as f64) as u32;
                Shot { t: (t, 1_000_000), n: 8.0, iso: 100 }
            })
            .collect()
    }
}

/// The synthetic camera's sensor, colour and encoding.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// Electrons at sensor saturation.
    pub full_well: f64,
    /// Read noise, electrons rms.
    pub read_noise: f64,
    /// Sensor exposure (fraction of full well) per unit radiance per unit relative exposure.
    pub sensitivity: f64,
    /// Per-channel multiplier applied before the tone curve (a colour cast; 1 = none).
    pub cast: [f64; 3],
    /// Toe offset of the tone curve.
    pub toe: f64,
    /// Shoulder strength of the tone curve.
    pub shoulder: f64,
    /// JPEG quality, 1..=100.
    pub jpeg_quality: u8,
}

impl Default for Camera {
    fn default() -> Self {
        Self { full_well: 8000.0, read_noise: 3.0, sensitivity: 128.0, cast: [1.0; 3], toe: 0.002, shoulder: 1.5, jpeg_quality: 90 }
    }
}

impl Camera {
    /// The tone curve: sensor exposure `e` in [0, 1] (1 = saturation) to encoded [0, 1].
    pub fn tone(&self, e: f64) -> f64 {
        let g = 1.0 / 2.2;
        let e = e.clamp(0.0, 1.0);
        let v0 = ((e + self.toe).powf(g) - self.toe.powf(g)) / ((1.0 + self.toe).powf(g) - self.toe.powf(g));
        v0 * (1.0 + self.shoulder) / (v0 + self.shoulder)
    }

    /// Inverse of [`Camera::tone`]: encoded [0, 1] to sensor exposure.
    pub fn tone_inverse(&self, v: f64) -> f64 {
        let g = 1.0 / 2.2;
        let v0 = self.shoulder * v / (1.0 + self.shoulder - v);
        (v0 * ((1.0 + self.toe).powf(g) - self.toe.powf(g)) + self.toe.powf(g)).powf(2.2) - self.toe
    }

    /// The true response (linear sensor exposure per 8-bit code, the same for every channel;
    /// code 0 gets half of code 1's value so it stays positive).
    pub fn true_response(&self) -> Response {
        let mut v: Vec<[f32; 3]> = (0..256).map(|z| [self.tone_inverse(z as f64 / 255.0).max(0.0) as f32; 3]).collect();
        v[0] = v[1].map(|x| x / 2.0);
        Response::from_linear(v, "synthetic camera").expect("the synthetic response is increasing and positive")
    }

    /// 8-bit code of one sample: linear radiance `radiance` of channel `c` at relative
    /// exposure `rel` seconds, with noise drawn from `rng`.
    pub fn code(&self, radiance: f64, c: usize, rel: f64, rng: &mut SplitMix64) -> u8 {
        let mean = radiance.max(0.0) * self.cast[c] * rel * self.sensitivity * self.full_well;
        let electrons = rng.poisson(mean) + self.read_noise * rng.normal();
        (self.tone(electrons / self.full_well) * 255.0).round().clamp(0.0, 255.0) as u8
    }

    /// The 8-bit RGB codes of `scene` (linear radiance) shot with `shot`; seeded noise.
    pub fn expose(&self, scene: &RgbImage, shot: &Shot, seed: u64) -> Vec<u8> {
        let rel = shot.relative();
        let mut rng = SplitMix64(seed);
        let mut out = Vec::with_capacity(scene.pixels.len() * 3);
        for p in &scene.pixels {
            for (c, &v) in p.iter().enumerate() {
                out.push(self.code(f64::from(v), c, rel, &mut rng));
            }
        }
        out
    }

    /// Shoots `scene` once per shot and writes `IMG_0001.jpg`, ... with EXIF into `dir`.
    pub fn write_brackets(&self, dir: &Path, scene: &RgbImage, shots: &[Shot], seed: u64) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, "creating the bracket folder", e))?;
        for (i, shot) in shots.iter().enumerate() {
            let codes = self.expose(scene, shot, seed.wrapping_add(i as u64));
            let path = dir.join(format!("IMG_{:04}.jpg", i + 1));
            write_jpeg(&path, scene.width, scene.height, &codes, Some(exif_for(shot)?), self.jpeg_quality)?;
        }
        Ok(())
    }
}

/// EXIF (TIFF structure) recording `shot`: ExposureTime, FNumber, ISO, WhiteBalance manual,
/// and the ExifVersion the standard requires.
pub fn exif_for(shot: &Shot) -> Result<Vec<u8>> {
    use exif::{Field, In, Rational, Tag, Value};
    let n = (shot.n * 10.0).round() as u32;
    let fields = [
        Field { tag: Tag::ExposureTime, ifd_num: In::PRIMARY, value: Value::Rational(vec![Rational { num: shot.t.0, denom: shot.t.1 }]) },
        Field { tag: Tag::FNumber, ifd_num: In::PRIMARY, value: Value::Rational(vec![Rational { num: n, denom: 10 }]) },
        Field { tag: Tag::PhotographicSensitivity, ifd_num: In::PRIMARY, value: Value::Short(vec![shot.iso]) },
        Field { tag: Tag::WhiteBalance, ifd_num: In::PRIMARY, value: Value::Short(vec![1]) },
        Field { tag: Tag::ExifVersion, ifd_num: In::PRIMARY, value: Value::Undefined(b"0232".to_vec(), 0) },
    ];
    let mut writer = exif::experimental::Writer::new();
    for f in &fields {
        writer.push_field(f);
    }
    let mut buf = Cursor::new(Vec::new());
    writer.write(&mut buf, false).map_err(|e| Error::Usage(format!("encoding EXIF: {e}")))?;
    Ok(buf.into_inner())
}

/// Writes 8-bit RGB `codes` (`w x h`) as a JPEG of `quality`, with `exif` when given.
pub fn write_jpeg(path: &Path, w: usize, h: usize, codes: &[u8], exif: Option<Vec<u8>>, quality: u8) -> Result<()> {
    let mut bytes = Vec::new();
    let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality);
    if let Some(e) = exif {
        enc.set_exif_metadata(e).map_err(|e| Error::invalid(path, format!("attaching EXIF: {e}")))?;
    }
    enc.write_image(codes, w as u32, h as u32, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::invalid(path, format!("encoding JPEG: {e}")))?;
    std::fs::write(path, bytes).map_err(|e| Error::io(path, "writing", e))
}
