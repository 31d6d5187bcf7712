//! Synthetic photographs of a ColorChecker Classic for the chart detectors' tests and
//! benchmark: the card turned in the image plane, tilted away from the camera (a pinhole
//! camera, so with perspective), patches of a chosen size, on a plain or busy background,
//! under a coloured light, with a little noise. Linear radiance; the truth is the 24-patch
//! area's corners (dark skin, bluish green, black, white; pixels, pixel centres at `+0.5`).

use crate::chart::Reference;
use crate::cv;
use crate::error::Result;
use crate::image::RgbImage;
use crate::synth::capture::draw_chart;
use crate::synth::SplitMix64;

/// What to draw.
#[derive(Clone, Debug, PartialEq)]
pub struct ChartShot {
    /// Image size, pixels.
    pub width: usize,
    /// Image size, pixels.
    pub height: usize,
    /// Patch pitch at the chart's centre, pixels (a patch is 2.5 / 2.75 of it).
    pub pitch_px: f32,
    /// Turn in the image plane, degrees (clockwise on screen).
    pub rotation_deg: f32,
    /// Tilt about the chart's horizontal axis, top away from the camera, degrees.
    pub tilt_deg: f32,
    /// Chart centre in the image, fractions of width and height.
    pub centre: [f32; 2],
    /// Random coloured rectangles behind the chart (seeded) instead of a plain grey wall.
    pub busy: Option<u64>,
    /// The light's colour (multiplies every reflectance).
    pub light: [f32; 3],
    /// Standard deviation of the added noise, fraction of the value (seeded by `busy` or 1).
    pub noise: f32,
    /// Draw the Classic page of a ColorChecker Passport: thinner gaps and margin, in a dark
    /// grey case, instead of the Classic card.
    pub passport: bool,
}

impl Default for ChartShot {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            pitch_px: 40.0,
            rotation_deg: 0.0,
            tilt_deg: 0.0,
            centre: [0.5, 0.5],
            busy: None,
            light: [1.0; 3],
            noise: 0.01,
            passport: false,
        }
    }
}

/// The Passport's Classic page geometry (same patches; gaps and margin 0.15 units).
fn passport_reference() -> Result<Reference> {
    let mut r = Reference::classic()?;
    r.pitch_units = 2.65;
    r.margin_units = 0.15;
    r.box_units = [6.0 * 2.5 + 5.0 * 0.15 + 0.3, 4.0 * 2.5 + 3.0 * 0.15 + 0.3];
    Ok(r)
}

/// Draws `shot`: the linear photo and the 24-patch area's corners.
pub fn chart_photo(shot: &ChartShot) -> Result<(RgbImage, [[f32; 2]; 4])> {
    let reference = if shot.passport { passport_reference()? } else { Reference::classic()? };
    let (w, h) = (shot.width, shot.height);
    let mut rng = SplitMix64(shot.busy.unwrap_or(1));
    let light = shot.light;
    let mut img = RgbImage::from_pixels(w, h, vec![[0.3 * light[0], 0.3 * light[1], 0.3 * light[2]]; w * h]);
    if shot.busy.is_some() {
        // Rectangles of half a pitch to four pitches, some square, of any colour.
        for _ in 0..(w * h) as f32 as usize / 900 {
            let side = shot.pitch_px * (0.5 + 3.5 * rng.uniform() as f32);
            let aspect = if rng.uniform() < 0.5 { 1.0 } else { 0.3 + 1.4 * rng.uniform() as f32 };
            let (rw, rh) = (side, side * aspect);
            let (x0, y0) = (rng.uniform() as f32 * w as f32 - rw / 2.0, rng.uniform() as f32 * h as f32 - rh / 2.0);
            let c: [f32; 3] = std::array::from_fn(|k| (0.02 + 0.88 * rng.uniform() as f32) * light[k]);
            for y in (y0.max(0.0) as usize)..((y0 + rh).min(h as f32) as usize) {
                for x in (x0.max(0.0) as usize)..((x0 + rw).min(w as f32) as usize) {
                    *img.get_mut(x, y) = c;
                }
            }
        }
    }
    // The card in its own plane (chart units, centred), tilted, seen by a pinhole camera at
    // four card widths, scaled so the pitch at the centre is `pitch_px`, then turned.
    let [bw, bh] = reference.box_units;
    let scale = shot.pitch_px / reference.pitch_units;
    let distance = 4.0 * bw;
    let (tilt, rot) = (shot.tilt_deg.to_radians(), shot.rotation_deg.to_radians());
    let centre = [shot.centre[0] * w as f32, shot.centre[1] * h as f32];
    let to_image = |[u, v]: [f32; 2]| -> [f32; 2] {
        let (x, y) = (u - bw / 2.0, v - bh / 2.0);
        let (yy, z) = (y * tilt.cos(), -y * tilt.sin());
        let k = scale * distance / (distance + z);
        let (px, py) = (x * k, yy * k);
        [centre[0] + px * rot.cos() - py * rot.sin(), centre[1] + px * rot.sin() + py * rot.cos()]
    };
    let box_px = reference.box_corners().map(to_image);
    if shot.passport {
        // The case: a dark grey band of 1.5 units around the page.
        let case = [[-1.5, -1.5], [bw + 1.5, -1.5], [bw + 1.5, bh + 1.5], [-1.5, bh + 1.5]].map(to_image);
        let grey = [0.08; 3];
        let to_case = cv::perspective_transform(case, [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])?;
        for y in 0..h {
            for x in 0..w {
                let [u, v] = cv::project(&to_case, x as f64 + 0.5, y as f64 + 0.5);
                if (0.0..1.0).contains(&u) && (0.0..1.0).contains(&v) {
                    *img.get_mut(x, y) = std::array::from_fn(|k| grey[k] * light[k]);
                }
            }
        }
    }
    draw_chart(&mut img, box_px, &reference, light)?;
    if shot.noise > 0.0 {
        for p in &mut img.pixels {
            for c in p.iter_mut() {
                *c = (*c * (1.0 + shot.noise * rng.normal() as f32)).max(0.0);
            }
        }
    }
    Ok((img, reference.patch_area_corners().map(to_image)))
}
