//! swatch's own chart detector: uniform, square-ish patches segmented from a tone-mapped 8-bit
//! copy of the photo (connected regions of low gradient), grouped into a lattice by their
//! neighbours one pitch away, and a homography from lattice coordinates to the image fitted to
//! the patch centres.
//!
//! Conventions: image pixels, x right, y down, pixel centres at `+0.5` (a segment's centre is
//! the mean of its pixel centres); lattice coordinates count patch pitches, neighbouring patch
//! centres 1 apart, integer at patch centres.

use super::fit::{fit_homography, Homography};

/// One uniform, square-ish region.
#[derive(Clone, Debug, PartialEq)]
pub struct Segment {
    /// Mean of the pixel centres, pixels.
    pub centre: [f32; 2],
    /// Pixel count.
    pub area: f32,
    /// The largest quadrilateral inscribed in the region's convex hull (hull order).
    pub quad: [[f32; 2]; 4],
}

/// Patches grouped into a lattice: each member's integer lattice cell and image centre, and
/// the homography from lattice coordinates to the image fitted to them.
#[derive(Clone, Debug)]
pub struct Lattice {
    /// `(cell, centre)` of each member; cells start at 0 on both axes.
    pub cells: Vec<([i32; 2], [f32; 2])>,
    /// Lattice coordinates to image pixels.
    pub to_image: Homography,
    /// Rms distance of the member centres from the fitted lattice, in pitches.
    pub rms_pitch: f32,
}

impl Lattice {
    /// Number of cells along each lattice axis.
    pub fn span(&self) -> [i32; 2] {
        let m = |a: usize| self.cells.iter().map(|(c, _)| c[a]).max().unwrap_or(0) + 1;
        [m(0), m(1)]
    }
}

/// The 3x3-smoothed gradient of `rgb` (8-bit R, G, B bytes, `width x height`): per pixel
/// the largest over channels and axes of half the central difference, in 8-bit levels per
/// pixel; infinite on the image border.
pub fn gradient(rgb: &[u8], width: usize, height: usize) -> Vec<f32> {
    let (w, h) = (width, height);
    let mut grad = vec![f32::INFINITY; w * h];
    if w < 8 || h < 8 || rgb.len() != w * h * 3 {
        return grad;
    }
    // 3x3 box-smoothed channels (rows then columns), borders left as they are.
    let mut rows = vec![0.0f32; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let v = |xx: usize| f32::from(rgb[(y * w + xx) * 3 + c]);
                rows[(y * w + x) * 3 + c] = if x == 0 || x + 1 == w { v(x) } else { (v(x - 1) + v(x) + v(x + 1)) / 3.0 };
            }
        }
    }
    let mut smooth = vec![0.0f32; w * h * 3];
    for y in 1..h - 1 {
        for i in y * w * 3..(y + 1) * w * 3 {
            smooth[i] = (rows[i - w * 3] + rows[i] + rows[i + w * 3]) / 3.0;
        }
    }
    drop(rows);
    for y in 2..h - 2 {
        for x in 2..w - 2 {
            let i = y * w + x;
            grad[i] = (0..3)
                .map(|c| {
                    let gx = (smooth[(i + 1) * 3 + c] - smooth[(i - 1) * 3 + c]).abs();
                    let gy = (smooth[(i + w) * 3 + c] - smooth[(i - w) * 3 + c]).abs();
                    gx.max(gy) / 2.0
                })
                .fold(0.0, f32::max);
        }
    }
    grad
}

/// Segments of an image whose [`gradient`] is `grad` (`width x height`): 4-connected regions
/// where it is below `flat_below`, of at least `min_area` pixels and at most 1/30 of the
/// image, off the image border, whose convex hull is nearly filled by the region and nearly
/// filled by a quadrilateral of reasonable angles.
pub fn segments(grad: &[f32], width: usize, height: usize, flat_below: f32, min_area: usize) -> Vec<Segment> {
    let (w, h) = (width, height);
    if w < 8 || h < 8 || grad.len() != w * h {
        return Vec::new();
    }
    let flat: Vec<bool> = grad.iter().map(|&g| g < flat_below).collect();
    let max_area = w * h / 30;
    let mut seen = vec![false; w * h];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    let mut pixels: Vec<(u32, u32)> = Vec::new();
    for start in 0..w * h {
        if !flat[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        pixels.clear();
        let mut touches_border = false;
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            if pixels.len() <= max_area {
                pixels.push((x as u32, y as u32));
            }
            touches_border |= x <= 1 || y <= 1 || x + 2 >= w || y + 2 >= h;
            for j in [i.wrapping_sub(1), i + 1, i.wrapping_sub(w), i + w] {
                if j < w * h && flat[j] && !seen[j] && (j % w).abs_diff(x) <= 1 {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        if touches_border || pixels.len() < min_area || pixels.len() > max_area {
            continue;
        }
        if let Some(s) = square_ish(&pixels) {
            out.push(s);
        }
    }
    out
}

/// The region of `pixels` as a [`Segment`] when it is a filled, convex quadrilateral.
fn square_ish(pixels: &[(u32, u32)]) -> Option<Segment> {
    let n = pixels.len() as f64;
    let (sx, sy) = pixels.iter().fold((0.0f64, 0.0f64), |(a, b), &(x, y)| (a + f64::from(x), b + f64::from(y)));
    let centre = [(sx / n + 0.5) as f32, (sy / n + 0.5) as f32];
    // Per-row extents: the hull of the pixel squares' corners on each row's ends.
    let y0 = pixels.iter().map(|p| p.1).min()?;
    let y1 = pixels.iter().map(|p| p.1).max()?;
    let mut ext = vec![(u32::MAX, 0u32); (y1 - y0 + 1) as usize];
    for &(x, y) in pixels {
        let e = &mut ext[(y - y0) as usize];
        *e = (e.0.min(x), e.1.max(x));
    }
    let mut pts: Vec<[f64; 2]> = Vec::with_capacity(ext.len() * 4);
    for (k, &(a, b)) in ext.iter().enumerate() {
        if a == u32::MAX {
            continue;
        }
        let y = f64::from(y0) + k as f64;
        pts.extend([[f64::from(a), y], [f64::from(a), y + 1.0], [f64::from(b) + 1.0, y], [f64::from(b) + 1.0, y + 1.0]]);
    }
    let hull = convex_hull(pts);
    let hull_area = polygon_area(&hull);
    if hull.len() < 4 || hull_area <= 0.0 || n / hull_area < 0.8 {
        return None;
    }
    // Largest quadrilateral from the hull's extreme points in four perpendicular directions,
    // the frame turned in 5-degree steps.
    let mut best: Option<([[f64; 2]; 4], f64)> = None;
    for step in 0..18 {
        let a = (step as f64 * 5.0).to_radians();
        let dirs = [[a.cos(), a.sin()], [-a.sin(), a.cos()], [-a.cos(), -a.sin()], [a.sin(), -a.cos()]];
        let quad = dirs.map(|d| *hull.iter().max_by(|p, q| (p[0] * d[0] + p[1] * d[1]).total_cmp(&(q[0] * d[0] + q[1] * d[1]))).expect("hull"));
        let area = polygon_area(&quad);
        if best.is_none_or(|b| area > b.1) {
            best = Some((quad, area));
        }
    }
    let (quad, area) = best?;
    if area / hull_area < 0.85 {
        return None;
    }
    let side = |i: usize| {
        let (p, q) = (quad[i], quad[(i + 1) % 4]);
        ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2)).sqrt()
    };
    let sides = [side(0), side(1), side(2), side(3)];
    let (lo, hi) = (sides.iter().cloned().fold(f64::MAX, f64::min), sides.iter().cloned().fold(0.0, f64::max));
    if lo < 0.3 * hi {
        return None;
    }
    for i in 0..4 {
        let (p, q, r) = (quad[(i + 3) % 4], quad[i], quad[(i + 1) % 4]);
        let (u, v) = ([p[0] - q[0], p[1] - q[1]], [r[0] - q[0], r[1] - q[1]]);
        let cos = (u[0] * v[0] + u[1] * v[1]) / (side((i + 3) % 4) * side(i)).max(1e-9);
        // Interior angles between 35 and 145 degrees.
        if cos.abs() > 0.82 {
            return None;
        }
    }
    Some(Segment { centre, area: n as f32, quad: quad.map(|p| p.map(|v| v as f32)) })
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in x-right / y-up terms.
fn convex_hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 { Box::new(pts.iter()) } else { Box::new(pts.iter().rev()) };
        for &p in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// Area of a simple polygon (shoelace, absolute value).
fn polygon_area(p: &[[f64; 2]]) -> f64 {
    let n = p.len();
    (0..n).map(|i| p[i][0] * p[(i + 1) % n][1] - p[(i + 1) % n][0] * p[i][1]).sum::<f64>().abs() / 2.0
}

/// Lattices of at least `min_cells` segments found by growing from each segment not yet in
/// one: neighbours are looked for one and two pitches away along the local lattice axes
/// (within a quarter pitch, of similar area), the axes updated from each neighbour found.
/// Lattices never grow wider than `max_span` (in either orientation); those off one
/// homography by more than 0.05 pitch rms are dropped.
pub fn lattices(segs: &[Segment], min_cells: usize, max_span: [i32; 2]) -> Vec<Lattice> {
    let mut used = vec![false; segs.len()];
    let mut out = Vec::new();
    let sub = |a: [f32; 2], b: [f32; 2]| [a[0] - b[0], a[1] - b[1]];
    let norm = |a: [f32; 2]| (a[0] * a[0] + a[1] * a[1]).sqrt();
    for seed in 0..segs.len() {
        if used[seed] {
            continue;
        }
        let s = &segs[seed];
        let q = s.quad;
        let e1 = [(q[1][0] - q[0][0] + q[2][0] - q[3][0]) / 2.0, (q[1][1] - q[0][1] + q[2][1] - q[3][1]) / 2.0];
        let e2 = [(q[3][0] - q[0][0] + q[2][0] - q[1][0]) / 2.0, (q[3][1] - q[0][1] + q[2][1] - q[1][1]) / 2.0];
        let similar = |j: usize| (0.4..2.5).contains(&(segs[j].area / s.area));
        // The nearest similar segment along `e` (1 to 2 sides away, within a quarter side across).
        let along = |e: [f32; 2], other: [f32; 2]| -> Option<[f32; 2]> {
            let det = e[0] * other[1] - e[1] * other[0];
            if det.abs() < 1e-6 {
                return None;
            }
            let mut best: Option<([f32; 2], f32)> = None;
            for (j, t) in segs.iter().enumerate() {
                if j == seed || !similar(j) {
                    continue;
                }
                let d = sub(t.centre, s.centre);
                let a = (d[0] * other[1] - d[1] * other[0]) / det;
                let b = (e[0] * d[1] - e[1] * d[0]) / det;
                if (0.9..2.0).contains(&a.abs()) && b.abs() < 0.25 * a.abs() && best.is_none_or(|x| a.abs() < x.1) {
                    best = Some((if a > 0.0 { d } else { [-d[0], -d[1]] }, a.abs()));
                }
            }
            best.map(|b| b.0)
        };
        let (u, v) = match (along(e1, e2), along(e2, e1)) {
            (Some(u), Some(v)) => (u, v),
            (Some(u), None) => (u, [e2[0] * norm(u) / norm(e1).max(1e-6), e2[1] * norm(u) / norm(e1).max(1e-6)]),
            (None, Some(v)) => ([e1[0] * norm(v) / norm(e2).max(1e-6), e1[1] * norm(v) / norm(e2).max(1e-6)], v),
            (None, None) => continue,
        };
        // Grow: (segment, cell, local axes).
        let mut members: Vec<(usize, [i32; 2])> = vec![(seed, [0, 0])];
        let mut queue = std::collections::VecDeque::from([(seed, [0i32, 0i32], u, v)]);
        let mut taken = vec![false; segs.len()];
        taken[seed] = true;
        let (mut lo, mut hi) = ([0i32; 2], [0i32; 2]);
        while let Some((i, cell, u, v)) = queue.pop_front() {
            let c = segs[i].centre;
            for (du, dv) in [(1, 0), (-1, 0), (0, 1), (0, -1), (2, 0), (-2, 0), (0, 2), (0, -2)] {
                let want = [cell[0] + du, cell[1] + dv];
                // Never wider than the chart: 6 cells one way, 4 the other.
                let (nlo, nhi) = ([lo[0].min(want[0]), lo[1].min(want[1])], [hi[0].max(want[0]), hi[1].max(want[1])]);
                let (sa, sb) = (nhi[0] - nlo[0] + 1, nhi[1] - nlo[1] + 1);
                let fits = |a: i32, b: i32| a <= max_span[0] && b <= max_span[1];
                if members.iter().any(|m| m.1 == want) || !(fits(sa, sb) || fits(sb, sa)) {
                    continue;
                }
                let pred = [c[0] + du as f32 * u[0] + dv as f32 * v[0], c[1] + du as f32 * u[1] + dv as f32 * v[1]];
                let tol = 0.25 * norm(u).min(norm(v));
                let found = (0..segs.len())
                    .filter(|&j| !taken[j] && !used[j] && (0.4..2.5).contains(&(segs[j].area / segs[i].area)))
                    .map(|j| (j, norm(sub(segs[j].centre, pred))))
                    .filter(|&(_, d)| d < tol)
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                if let Some((j, _)) = found {
                    let d = sub(segs[j].centre, c);
                    let (nu, nv) = if du != 0 { ([d[0] / du as f32, d[1] / du as f32], v) } else { (u, [d[0] / dv as f32, d[1] / dv as f32]) };
                    taken[j] = true;
                    members.push((j, want));
                    (lo, hi) = (nlo, nhi);
                    queue.push_back((j, want, nu, nv));
                }
            }
        }
        if members.len() < min_cells {
            continue;
        }
        let (mi, mj) = (members.iter().map(|m| m.1[0]).min().unwrap_or(0), members.iter().map(|m| m.1[1]).min().unwrap_or(0));
        let cells: Vec<([i32; 2], [f32; 2])> = members.iter().map(|&(j, c)| ([c[0] - mi, c[1] - mj], segs[j].centre)).collect();
        let span = [cells.iter().map(|c| c.0[0]).max().unwrap_or(0) + 1, cells.iter().map(|c| c.0[1]).max().unwrap_or(0) + 1];
        let fits = |a: i32, b: i32| a <= max_span[0] && b <= max_span[1];
        if !(fits(span[0], span[1]) || fits(span[1], span[0])) || span[0] < 2 || span[1] < 2 {
            continue;
        }
        let from: Vec<[f64; 2]> = cells.iter().map(|c| [f64::from(c.0[0]), f64::from(c.0[1])]).collect();
        let to: Vec<[f64; 2]> = cells.iter().map(|c| c.1.map(f64::from)).collect();
        let Some(h) = fit_homography(&from, &to) else { continue };
        let pitch = f64::from(norm(u).min(norm(v))).max(1e-6);
        let rms = (from.iter().zip(&to).map(|(f, t)| {
            let p = h.apply(*f);
            (p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)
        })
        .sum::<f64>()
            / from.len() as f64)
            .sqrt()
            / pitch;
        // A lattice of patches lies on one homography to a few hundredths of a pitch; one that
        // does not is a chance alignment, and its segments stay free for other seeds.
        if rms > 0.05 {
            continue;
        }
        for m in &members {
            used[m.0] = true;
        }
        out.push(Lattice { cells, to_image: h, rms_pitch: rms as f32 });
    }
    out
}
