//! A complete synthetic capture folder (specs/capture-format.md) with known truth: an object of
//! a known material and a ColorChecker Classic card beside it on a grey backdrop, both lit by
//! an equirect probe and shot by the synthetic [`Camera`] (colour cast, tone curve, noise, JPEG
//! with EXIF) as exemplar brackets; the probe panorama shot by the same camera as probe
//! brackets; `mask.png`, `truth.json` and, last, `capture.toml`.
//!
//! Radiometry: the card and backdrop are front-facing Lambertian planes (normal +z), radiance
//! `albedo * Cd(+z)`; the object is rendered by the model (`render_shape_supersampled`, 2x2).
//! Exemplar and probe go through one camera with EXIF exposure times, so merged with one
//! response they come out in the same units.

use std::path::Path;

use glam::Vec3;
use serde::Serialize;

use crate::brdf::Brdf;
use crate::chart::Reference;
use crate::cv;
use crate::error::{Error, Result};
use crate::image::{Mask, RgbImage};
use crate::io;
use crate::probe::Probe;
use crate::render::shapes::{render_shape_supersampled, Shape};
use crate::render::Integrator;
use crate::synth::camera::{Camera, Shot};

/// Albedo of the chart card around the patches.
const CARD_ALBEDO: f32 = 0.03;
/// Albedo of the grey backdrop.
const BACKDROP_ALBEDO: f32 = 0.25;

/// What to render and how to shoot it.
#[derive(Clone, Debug)]
pub struct SyntheticCapture {
    /// The object's material.
    pub brdf: Brdf,
    /// The object's shape.
    pub shape: Shape,
    /// Exemplar photo size, pixels.
    pub width: usize,
    /// Exemplar photo height, pixels.
    pub height: usize,
    /// The scene is rendered at `1 / render_scale` of the photo size and upsampled
    /// (nearest), to make very large test photos quickly; 1 renders every pixel.
    pub render_scale: usize,
    /// Equirect panorama lighting the scene (also what the probe brackets show).
    pub panorama: RgbImage,
    /// Probe yaw, degrees (conventions.md), written to capture.toml.
    pub yaw_deg: f32,
    /// The camera (its `cast` is the colour cast the chart must undo).
    pub camera: Camera,
    /// Fraction of full scale the darkest exemplar bracket gives the brightest pixel (below 1:
    /// nothing is clipped in every bracket; above 1 the brightest pixels are).
    pub exemplar_headroom: f64,
    /// Number of exemplar brackets (two stops apart, the darkest at `exemplar_headroom`).
    pub exemplar_brackets: usize,
    /// Number of probe brackets (three stops apart, the darkest keeps the probe unclipped).
    pub probe_brackets: usize,
    /// Draw the chart.
    pub chart: bool,
    /// Noise seed.
    pub seed: u64,
}

impl SyntheticCapture {
    /// A 640x400 capture of the standard ellipsoid with `brdf` under `panorama`, a camera with a
    /// warm colour cast, five exemplar and six probe brackets, chart in view.
    pub fn new(brdf: Brdf, panorama: RgbImage, yaw_deg: f32) -> Self {
        Self {
            brdf,
            shape: Shape::named("ellipsoid").expect("standard shape"),
            width: 640,
            height: 400,
            render_scale: 1,
            panorama,
            yaw_deg,
            camera: Camera { cast: [1.3, 1.0, 0.7], ..Camera::default() },
            exemplar_headroom: 0.8,
            exemplar_brackets: 5,
            probe_brackets: 6,
            chart: true,
            seed: 1,
        }
    }
}

/// What a synthetic capture holds, for checking `swatch process` against.
#[derive(Clone, Debug, Serialize)]
pub struct SyntheticTruth {
    /// The object's material.
    pub brdf: Brdf,
    /// The camera's colour cast.
    pub cast: [f64; 3],
    /// Chart box corners in exemplar pixels, dark-skin first, clockwise (when drawn).
    pub chart_corners: Option<[[f32; 2]; 4]>,
    /// Relative exposures of the exemplar brackets, seconds.
    pub exemplar_exposures: Vec<f64>,
    /// Relative exposures of the probe brackets, seconds.
    pub probe_exposures: Vec<f64>,
}

/// The rendered scene: linear radiance, the object's mask (eroded by one pixel) and the
/// chart's corners.
#[derive(Clone, Debug)]
pub struct SyntheticScene {
    /// Linear radiance, probe units.
    pub radiance: RgbImage,
    /// The object's pixels.
    pub mask: Mask,
    /// Chart box corners, pixels.
    pub chart_corners: Option<[[f32; 2]; 4]>,
}

/// Renders the exemplar scene of `cap`.
pub fn render_scene(cap: &SyntheticCapture) -> Result<SyntheticScene> {
    let k = cap.render_scale.max(1);
    let (w, h) = (cap.width.div_ceil(k), cap.height.div_ceil(k));
    let (probe, _) = Probe::from_equirect(cap.panorama.clone(), cap.yaw_deg, Path::new("synthetic panorama"))?;
    let integrator = Integrator::new(&probe);
    let flat = integrator.diffuse(Vec3::Z);
    let mut img = RgbImage::from_pixels(w, h, vec![flat.map(|c| c * BACKDROP_ALBEDO); w * h]);
    let mut mask = Mask::filled(w, h, false);
    // The object on the left, 90 % of the height.
    let size = (h * 9 / 10).max(8);
    let (ox, oy) = (h / 20, h / 20);
    let (obj, obj_mask) = render_shape_supersampled(&integrator, &cap.brdf, &cap.shape, size, 2);
    for y in 0..size.min(h - oy) {
        for x in 0..size.min(w.saturating_sub(ox)) {
            let i = y * size + x;
            if obj_mask.inside[i] || obj.pixels[i] != [0.0; 3] {
                *img.get_mut(ox + x, oy + y) = obj.pixels[i];
            }
            let eroded = obj_mask.inside[i]
                && x > 0
                && y > 0
                && x + 1 < size
                && y + 1 < size
                && [i - 1, i + 1, i - size, i + size].iter().all(|&j| obj_mask.inside[j]);
            mask.inside[(oy + y) * w + ox + x] = eroded;
        }
    }
    let chart_corners = if cap.chart {
        let reference = Reference::classic()?;
        let left = (ox + size + h / 20) as f32;
        let avail = w as f32 - left - (h / 20) as f32;
        let [bw, bh] = reference.box_units;
        let cw = avail.min(0.8 * h as f32 * bw / bh);
        if cw < 60.0 {
            return Err(Error::Usage(format!("a {}x{} synthetic photo leaves no room for the chart", cap.width, cap.height)));
        }
        let ch = cw * bh / bw;
        let top = (h as f32 - ch) / 2.0;
        // A slight perspective: the right edge a little shorter.
        let lean = 0.03 * ch;
        let corners = [[left, top], [left + cw, top + lean], [left + cw, top + ch - lean], [left, top + ch]];
        draw_chart(&mut img, corners, &reference, flat)?;
        // `[chart] corners` are the 24-patch area's, inside the card's box.
        let to_image = cv::perspective_transform(reference.box_corners(), corners)?;
        let area = reference.patch_area_corners().map(|[u, v]| cv::project(&to_image, u.into(), v.into()).map(|c| c as f32));
        Some(area.map(|[x, y]| [x * k as f32, y * k as f32]))
    } else {
        None
    };
    let (radiance, mask) = if k > 1 { (upsample(&img, k, cap.width, cap.height), upsample_mask(&mask, k, cap.width, cap.height)) } else { (img, mask) };
    Ok(SyntheticScene { radiance, mask, chart_corners })
}

/// Draws the chart card at `corners` (2x2 samples per pixel), Lambertian under irradiance
/// `flat` = `Cd(+z)`; `corners` are the card box's (`Reference::box_corners` order).
pub fn draw_chart(img: &mut RgbImage, corners: [[f32; 2]; 4], reference: &Reference, flat: [f32; 3]) -> Result<()> {
    let to_chart = cv::perspective_transform(corners, reference.box_corners())?;
    let map = |x: f32, y: f32| cv::project(&to_chart, x.into(), y.into()).map(|v| v as f32);
    let [bw, bh] = reference.box_units;
    let albedo_at = |u: f32, v: f32| -> Option<[f32; 3]> {
        if !(0.0..bw).contains(&u) || !(0.0..bh).contains(&v) {
            return None;
        }
        for i in 0..reference.patches.len() {
            let (x0, y0, s) = reference.patch_square(i);
            if (x0..x0 + s).contains(&u) && (y0..y0 + s).contains(&v) {
                return Some(reference.patches[i].linear());
            }
        }
        Some([CARD_ALBEDO; 3])
    };
    let xs = corners.iter().map(|c| c[0]);
    let ys = corners.iter().map(|c| c[1]);
    let (x0, x1) = (xs.clone().fold(f32::MAX, f32::min).floor().max(0.0) as usize, xs.fold(0.0, f32::max).ceil() as usize);
    let (y0, y1) = (ys.clone().fold(f32::MAX, f32::min).floor().max(0.0) as usize, ys.fold(0.0, f32::max).ceil() as usize);
    for y in y0..y1.min(img.height) {
        for x in x0..x1.min(img.width) {
            let before = img.get(x, y);
            let mut acc = [0.0f32; 3];
            for (dx, dy) in [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)] {
                let [u, v] = map(x as f32 + dx, y as f32 + dy);
                let c = match albedo_at(u, v) {
                    Some(a) => std::array::from_fn(|k| a[k] * flat[k]),
                    None => before,
                };
                (0..3).for_each(|k| acc[k] += c[k] / 4.0);
            }
            *img.get_mut(x, y) = acc;
        }
    }
    Ok(())
}

fn upsample(img: &RgbImage, k: usize, w: usize, h: usize) -> RgbImage {
    let px = (0..w * h).map(|i| img.get(((i % w) / k).min(img.width - 1), ((i / w) / k).min(img.height - 1))).collect();
    RgbImage::from_pixels(w, h, px)
}

fn upsample_mask(mask: &Mask, k: usize, w: usize, h: usize) -> Mask {
    let mut out = Mask::filled(w, h, false);
    for (i, v) in out.inside.iter_mut().enumerate() {
        *v = mask.inside[((i / w) / k).min(mask.height - 1) * mask.width + ((i % w) / k).min(mask.width - 1)];
    }
    out
}

/// Shots `stops` apart whose darkest puts the brightest (cast) channel of `scene` at
/// `headroom` of full scale.
fn shots_for(camera: &Camera, scene: &RgbImage, count: usize, stops: f64, headroom: f64) -> Vec<Shot> {
    let peak = scene
        .pixels
        .iter()
        .map(|p| (0..3).map(|c| f64::from(p[c]) * camera.cast[c]).fold(0.0, f64::max))
        .fold(1e-9, f64::max);
    Shot::series(headroom / (peak * camera.sensitivity), stops, count)
}

/// Writes the capture folder `dir` (created; an existing one is replaced) and returns its
/// truth. `capture.toml` is written last, as a capture station would.
pub fn write_capture(dir: &Path, cap: &SyntheticCapture) -> Result<SyntheticTruth> {
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, "creating the capture folder", e))?;
    let scene = render_scene(cap)?;
    let ex_shots = shots_for(&cap.camera, &scene.radiance, cap.exemplar_brackets, 2.0, cap.exemplar_headroom);
    cap.camera.write_brackets(&dir.join("exemplar"), &scene.radiance, &ex_shots, cap.seed)?;
    let pr_shots = shots_for(&cap.camera, &cap.panorama, cap.probe_brackets, 3.0, 0.8);
    cap.camera.write_brackets(&dir.join("probe"), &cap.panorama, &pr_shots, cap.seed.wrapping_add(1000))?;
    io::write_mask_png(&dir.join("mask.png"), &scene.mask)?;
    let truth = SyntheticTruth {
        brdf: cap.brdf,
        cast: cap.camera.cast,
        chart_corners: scene.chart_corners,
        exemplar_exposures: ex_shots.iter().map(Shot::relative).collect(),
        probe_exposures: pr_shots.iter().map(Shot::relative).collect(),
    };
    let json = serde_json::to_string_pretty(&truth).map_err(|e| Error::Usage(format!("serialising truth: {e}")))?;
    std::fs::write(dir.join("truth.json"), json + "\n").map_err(|e| Error::io(dir.join("truth.json"), "writing", e))?;
    let toml = format!(
        "# Synthetic capture written by swatch::synth::capture (truth in truth.json).\n[exemplar]\nroi = \"mask.png\"\n\n[probe]\nkind = \"equirect\"\nyaw_deg = {:.3}\n\n[chart]\ndetect = {}\n",
        cap.yaw_deg, cap.chart
    );
    std::fs::write(dir.join("capture.toml"), toml).map_err(|e| Error::io(dir.join("capture.toml"), "writing", e))?;
    Ok(truth)
}
