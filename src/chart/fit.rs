//! Geometry and colour checks shared by every chart candidate: homographies from the patch
//! grid to the image, corner refinement from the patch edges, and a colour-order score that a
//! real illuminant and a camera's rendering do not break.
//!
//! Conventions: grid coordinates count patch pitches with patch `k`'s centre at
//! `(k % 6, k / 6)` (dark skin at the origin, columns along the top row); image pixels, x
//! right, y down, pixel centres at `+0.5`; colours are linear radiance.

use super::{PatchReading, Reference, FIRST_NEUTRAL};
use crate::cv;
use crate::image::{luminance, median_in_place, RgbImage};
use crate::io::srgb_encode;

/// A 3x3 homography (row-major), mapping `(x, y, 1)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Homography(pub [[f64; 3]; 3]);

impl Homography {
    /// The image of point `p`.
    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        cv::project(&self.0, p[0], p[1])
    }

    /// The image of point `p`, single precision.
    pub fn apply32(&self, p: [f32; 2]) -> [f32; 2] {
        self.apply(p.map(f64::from)).map(|v| v as f32)
    }
}

/// Least-squares homography mapping `from` onto `to` (at least four points, not all on a
/// line): direct linear transform with `h33 = 1` on coordinates centred and scaled to unit rms
/// distance. `None` when the system is degenerate.
pub fn fit_homography(from: &[[f64; 2]], to: &[[f64; 2]]) -> Option<Homography> {
    if from.len() < 4 || from.len() != to.len() {
        return None;
    }
    let norm = |pts: &[[f64; 2]]| {
        let n = pts.len() as f64;
        let (mx, my) = pts.iter().fold((0.0, 0.0), |(a, b), p| (a + p[0] / n, b + p[1] / n));
        let rms = (pts.iter().map(|p| (p[0] - mx).powi(2) + (p[1] - my).powi(2)).sum::<f64>() / n).sqrt();
        let s = if rms > 1e-12 { std::f64::consts::SQRT_2 / rms } else { 1.0 };
        [[s, 0.0, -s * mx], [0.0, s, -s * my], [0.0, 0.0, 1.0]]
    };
    let (tf, tt) = (norm(from), norm(to));
    let ap = |t: &[[f64; 3]; 3], p: [f64; 2]| [t[0][0] * p[0] + t[0][2], t[1][1] * p[1] + t[1][2]];
    let mut a = Vec::with_capacity(from.len() * 16);
    let mut b = Vec::with_capacity(from.len() * 2);
    for (f, t) in from.iter().zip(to) {
        let ([x, y], [u, v]) = (ap(&tf, *f), ap(&tt, *t));
        a.extend([x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]);
        b.push(u);
        a.extend([0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]);
        b.push(v);
    }
    let h = cv::least_squares(&a, b.len(), 8, &b).ok()?;
    let hn = [[h[0], h[1], h[2]], [h[3], h[4], h[5]], [h[6], h[7], 1.0]];
    // H = tt^-1 * hn * tf.
    let inv_tt = [[1.0 / tt[0][0], 0.0, -tt[0][2] / tt[0][0]], [0.0, 1.0 / tt[1][1], -tt[1][2] / tt[1][1]], [0.0, 0.0, 1.0]];
    let m = mul(&mul(&inv_tt, &hn), &tf);
    m.iter().flatten().all(|v| v.is_finite()).then_some(Homography(m))
}

fn mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// Half the side of a patch in pitches in OpenCV mcc's chart model (2.5 / 2.75 / 2).
pub fn model_half_side(reference: &Reference) -> f32 {
    reference.patch_units / reference.pitch_units / 2.0
}

/// The grid's corners of the 24-patch area for patch half-side `half` (pitches, per axis), in
/// reference order: dark skin, bluish green, black, white.
pub fn grid_area_corners(half: [f32; 2]) -> [[f32; 2]; 4] {
    let [hx, hy] = half;
    [[-hx, -hy], [5.0 + hx, -hy], [5.0 + hx, 3.0 + hy], [-hx, 3.0 + hy]]
}

/// Signed area of a quadrilateral (shoelace, x right, y down): positive when the corners run
/// clockwise on screen, as a chart's do from dark skin when it faces the camera.
pub fn signed_area(q: [[f32; 2]; 4]) -> f32 {
    (0..4).map(|i| q[i][0] * q[(i + 1) % 4][1] - q[(i + 1) % 4][0] * q[i][1]).sum::<f32>() / 2.0
}

/// Bilinear sample of `img` at continuous pixel position `p` (pixel centres at `+0.5`),
/// `None` outside the image.
fn sample(img: &RgbImage, p: [f32; 2]) -> Option<[f32; 3]> {
    let (x, y) = (p[0] - 0.5, p[1] - 0.5);
    if !(x >= 0.0 && y >= 0.0 && x < (img.width - 1) as f32 && y < (img.height - 1) as f32) {
        return None;
    }
    let (x0, y0) = (x as usize, y as usize);
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let g = |xx, yy| img.get(xx, yy);
    let (a, b, c, d) = (g(x0, y0), g(x0 + 1, y0), g(x0, y0 + 1), g(x0 + 1, y0 + 1));
    let v: [f32; 3] = std::array::from_fn(|k| {
        (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy
    });
    v.iter().all(|c| c.is_finite()).then_some(v)
}

/// The grid-to-image homography refined from the patch edges, and what the edges said.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refined {
    /// Grid coordinates to image pixels.
    pub to_image: Homography,
    /// Patch half-side measured from the edges, pitches (along the rows, along the columns).
    pub half_side: [f32; 2],
    /// Rms offset of the patch centres (from their edges) from the fitted grid, pitches.
    pub rms_pitch: f32,
    /// Patches whose four edges were found.
    pub patches_measured: usize,
}

/// Refines `grid` (grid coordinates to image pixels) from the patch edges in `photo`: along
/// each side of each patch, the profile of the colour distance (sRGB-encoded, white patch
/// level `white` at 1) from the patch's inside is searched for its half-rise crossing towards
/// the gap; the patch centres halfway between opposite edges are refitted by one homography,
/// three times. `None` when fewer than six patches show four edges.
pub fn refine_from_edges(photo: &RgbImage, grid: Homography, white: f32) -> Option<Refined> {
    let mut h = grid;
    let enc = |c: [f32; 3]| c.map(|v| srgb_encode((v / white.max(1e-12)).clamp(0.0, 1.0)));
    let mut last = None;
    for _ in 0..3 {
        let mut from = Vec::new();
        let mut to = Vec::new();
        let mut halves: [Vec<f32>; 2] = Default::default();
        let mut offsets = Vec::new();
        for k in 0..24 {
            let c = [(k % 6) as f32, (k / 6) as f32];
            let pitch_px = {
                let (a, b) = (h.apply32(c), h.apply32([c[0] + 1.0, c[1]]));
                let d = h.apply32([c[0], c[1] + 1.0]);
                (((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt()).min(((d[0] - a[0]).powi(2) + (d[1] - a[1]).powi(2)).sqrt())
            };
            if !(pitch_px.is_finite() && pitch_px > 4.0) {
                continue;
            }
            let dt = (0.2 / pitch_px).max(0.002);
            let mut edge = [None; 4];
            for (side, dir) in [[1.0f32, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]].iter().enumerate() {
                let across = [-dir[1], dir[0]];
                let at = |t: f32| -> Option<[f32; 3]> {
                    let mut acc = [0.0f32; 3];
                    for s in [-0.2f32, -0.1, 0.0, 0.1, 0.2] {
                        let g = [c[0] + t * dir[0] + s * across[0], c[1] + t * dir[1] + s * across[1]];
                        let v = enc(sample(photo, h.apply32(g))?);
                        (0..3).for_each(|i| acc[i] += v[i] / 5.0);
                    }
                    Some(acc)
                };
                let steps = ((0.56 - 0.2) / dt).ceil() as usize;
                let Some(profile) = (0..=steps).map(|i| at(0.2 + i as f32 * dt)).collect::<Option<Vec<_>>>() else { continue };
                let inner_n = ((0.1 / dt) as usize).max(1);
                let mut inside = [0.0f32; 3];
                for p in &profile[..inner_n] {
                    (0..3).for_each(|i| inside[i] += p[i] / inner_n as f32);
                }
                let f: Vec<f32> =
                    profile.iter().map(|p| ((p[0] - inside[0]).powi(2) + (p[1] - inside[1]).powi(2) + (p[2] - inside[2]).powi(2)).sqrt()).collect();
                let t_of = |i: usize| 0.2 + i as f32 * dt;
                let gap = (0..f.len()).filter(|&i| t_of(i) >= 0.40).map(|i| f[i]).fold(0.0, f32::max);
                if gap < 0.05 {
                    continue;
                }
                let half = gap / 2.0;
                if let Some(i) = (1..f.len()).find(|&i| t_of(i) >= 0.3 && f[i] >= half) {
                    let frac = (half - f[i - 1]) / (f[i] - f[i - 1]).max(1e-9);
                    edge[side] = Some(t_of(i - 1) + frac.clamp(0.0, 1.0) * dt);
                }
            }
            if let [Some(px), Some(nx), Some(py), Some(ny)] = edge {
                let d = [(px - nx) / 2.0, (py - ny) / 2.0];
                halves[0].push((px + nx) / 2.0);
                halves[1].push((py + ny) / 2.0);
                offsets.push(d[0] * d[0] + d[1] * d[1]);
                from.push([f64::from(c[0]), f64::from(c[1])]);
                to.push(h.apply([f64::from(c[0] + d[0]), f64::from(c[1] + d[1])]));
            }
        }
        // Patches whose centre moved far more than the typical one (glare, a label, a
        // clipped patch) are left out of the fit.
        let mut sorted = offsets.clone();
        let typical = median_in_place(&mut sorted).unwrap_or(0.0).sqrt();
        let keep: Vec<usize> = (0..offsets.len()).filter(|&i| offsets[i].sqrt() <= (3.0 * typical).max(0.02)).collect();
        if keep.len() < 6 {
            return last;
        }
        let from: Vec<[f64; 2]> = keep.iter().map(|&i| from[i]).collect();
        let to: Vec<[f64; 2]> = keep.iter().map(|&i| to[i]).collect();
        let Some(next) = fit_homography(&from, &to) else { return last };
        let half_side = [median_in_place(&mut halves[0]).unwrap_or(0.45), median_in_place(&mut halves[1]).unwrap_or(0.45)];
        let rms_pitch = (offsets.iter().sum::<f32>() / offsets.len() as f32).sqrt();
        h = next;
        last = Some(Refined { to_image: h, half_side, rms_pitch, patches_measured: from.len() });
    }
    last
}

/// How well a reading follows the ColorChecker's colour order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColourOrder {
    /// Rms relative residual of the best 3x3 matrix taking the reference colours to the
    /// reading (each patch's error over its own brightness plus 3 % of white's): 0 for a
    /// chart seen through any linear camera and illuminant.
    pub residual: f32,
    /// Whether the neutral row's brightness falls from white to black (clipped patches
    /// skipped; each at most 97 % of the one before).
    pub neutrals_in_order: bool,
    /// Patches with a usable reading.
    pub usable: usize,
}

/// The colour-order check of `patches` (reference order) against `reference`; `usable` says
/// which patches count. `None` with fewer than 12 usable patches or a degenerate fit.
pub fn colour_order(patches: &[PatchReading], reference: &Reference, usable: impl Fn(&PatchReading) -> bool) -> Option<ColourOrder> {
    let idx: Vec<usize> = (0..patches.len()).filter(|&i| usable(&patches[i])).collect();
    if idx.len() < 12 {
        return None;
    }
    let white = idx.iter().filter(|&&i| i >= FIRST_NEUTRAL).map(|&i| luminance(patches[i].median)).fold(0.0, f32::max);
    if white.is_nan() || white <= 0.0 {
        return None;
    }
    let weight = |i: usize| 1.0 / f64::from(luminance(patches[i].median) + 0.03 * white);
    let mut a = Vec::with_capacity(idx.len() * 3);
    for &i in &idx {
        let r = reference.patches[i].linear();
        let w = weight(i);
        a.extend(r.map(|v| f64::from(v) * w));
    }
    let mut sq = 0.0f64;
    for c in 0..3 {
        let b: Vec<f64> = idx.iter().map(|&i| f64::from(patches[i].median[c]) * weight(i)).collect();
        let m = cv::least_squares(&a, idx.len(), 3, &b).ok()?;
        for (row, &bi) in a.chunks_exact(3).zip(&b) {
            sq += (row[0] * m[0] + row[1] * m[1] + row[2] * m[2] - bi).powi(2);
        }
    }
    let residual = (sq / (3 * idx.len()) as f64).sqrt() as f32;
    let lums: Vec<f32> = (FIRST_NEUTRAL..24).filter(|i| idx.contains(i)).map(|i| luminance(patches[i].median)).collect();
    let neutrals_in_order = lums.len() >= 4 && lums.windows(2).all(|w| w[1] <= 0.97 * w[0]);
    residual.is_finite().then_some(ColourOrder { residual, neutrals_in_order, usable: idx.len() })
}
