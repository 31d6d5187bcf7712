//! Statistics that compare normal maps with each other (a synthesised texture with the true
//! normals, a tileable texture with its master tile, a texture with its exemplar): slopes, the
//! 2-D slope histogram and its total-variation distance, RMS slope, mean normal and an edge
//! statistic for seams between copied pieces. Pure functions of row-major unit normals.
//!
//! Slopes follow `truth.json` of `shared/data/meso_devset`: `sx = n.x / n.z`, `sy = n.y / n.z`
//! (+x right, +y up the image), `n.z` floored at 0.05.

use glam::Vec3;

/// Smallest `n.z` used for slopes.
const MIN_NZ: f32 = 0.05;
/// Bins per axis of [`SlopeHistogram`].
pub const HIST_BINS: usize = 16;
/// Slope range `[-HIST_RANGE, HIST_RANGE]` of [`SlopeHistogram`]; outliers go to the end bins.
pub const HIST_RANGE: f32 = 1.0;

/// Slope `(n.x / n.z, n.y / n.z)` of a unit normal (dimensionless; module convention).
pub fn slope(n: Vec3) -> (f32, f32) {
    let z = n.z.max(MIN_NZ);
    (n.x / z, n.y / z)
}

/// RMS slope `sqrt(mean(sx^2 + sy^2))` (dimensionless); 0 for no normals.
pub fn rms_slope(normals: &[Vec3]) -> f32 {
    if normals.is_empty() {
        return 0.0;
    }
    let s: f64 = normals.iter().map(|&n| slope(n)).map(|(a, b)| f64::from(a * a + b * b)).sum();
    (s / normals.len() as f64).sqrt() as f32
}

/// Unit mean normal (direction of the sum of the normals); +z for no normals.
pub fn mean_normal(normals: &[Vec3]) -> Vec3 {
    let sum = normals.iter().fold(glam::DVec3::ZERO, |a, n| a + n.as_dvec3());
    sum.normalize_or(glam::DVec3::Z).as_vec3()
}

/// Angle between two unit vectors, degrees.
pub fn angle_deg(a: Vec3, b: Vec3) -> f32 {
    a.normalize_or(Vec3::Z).dot(b.normalize_or(Vec3::Z)).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Normalised 2-D histogram of the slopes: [`HIST_BINS`]^2 bins over `[-1, 1]^2`, rows = `sy`
/// bins (increasing), columns = `sx` bins, end bins holding the outliers (the layout of
/// `truth.json` `slope_hist2d`).
#[derive(Clone, Debug, PartialEq)]
pub struct SlopeHistogram {
    /// Probabilities, row-major, summing to 1 (all 0 for no normals).
    pub p: Vec<f64>,
}

impl SlopeHistogram {
    /// The histogram of `normals`.
    pub fn of(normals: &[Vec3]) -> Self {
        let mut p = vec![0.0f64; HIST_BINS * HIST_BINS];
        let bin = |v: f32| {
            let t = (v + HIST_RANGE) / (2.0 * HIST_RANGE) * HIST_BINS as f32;
            if t.is_finite() { (t.floor() as i64).clamp(0, HIST_BINS as i64 - 1) as usize } else { 0 }
        };
        let w = 1.0 / normals.len().max(1) as f64;
        for &n in normals {
            let (sx, sy) = slope(n);
            p[bin(sy) * HIST_BINS + bin(sx)] += w;
        }
        SlopeHistogram { p }
    }

    /// Total-variation distance `0.5 sum |p - q|`: 0 = the same, 1 = disjoint.
    pub fn tv_distance(&self, other: &SlopeHistogram) -> f64 {
        0.5 * self.p.iter().zip(&other.p).map(|(a, b)| (a - b).abs()).sum::<f64>()
    }
}

/// Total-variation distance between the 2-D slope histograms of two normal maps.
pub fn slope_tv_distance(a: &[Vec3], b: &[Vec3]) -> f64 {
    SlopeHistogram::of(a).tv_distance(&SlopeHistogram::of(b))
}

/// Neighbour differences `|n(p) - n(p + e)|` (chord length between unit normals) for e = one
/// pixel right and one pixel down, inside a `width x height` map (no wrap-around).
pub fn neighbour_differences(width: usize, height: usize, normals: &[Vec3]) -> Vec<f32> {
    let mut d = Vec::with_capacity(2 * normals.len());
    if width * height != normals.len() {
        return d;
    }
    for y in 0..height {
        for x in 0..width {
            let p = y * width + x;
            if x + 1 < width {
                d.push((normals[p] - normals[p + 1]).length());
            }
            if y + 1 < height {
                d.push((normals[p] - normals[p + width]).length());
            }
        }
    }
    d
}

/// Edge statistic of a normal map, for seams between copied pieces: the 99th percentile of the
/// neighbour differences ([`neighbour_differences`]) divided by their mean. A smooth map (or an
/// unbroken resampled exemplar) has few neighbour jumps much above the mean; staircase seams
/// between pieces add a heavy tail. Compare a texture's value with its exemplar's.
pub fn edge_statistic(width: usize, height: usize, normals: &[Vec3]) -> f32 {
    let mut d = neighbour_differences(width, height, normals);
    if d.is_empty() {
        return 0.0;
    }
    let mean = d.iter().map(|&v| f64::from(v)).sum::<f64>() / d.len() as f64;
    d.sort_by(f32::total_cmp);
    let p99 = d[((d.len() - 1) as f64 * 0.99).round() as usize];
    if mean > 0.0 { (f64::from(p99) / mean) as f32 } else { 0.0 }
}

/// Number of distinct normals (bit-exact) in a map: a patchwork of copied pixels has few.
pub fn distinct_normals(normals: &[Vec3]) -> usize {
    let mut keys: Vec<[u32; 3]> = normals.iter().map(|n| n.to_array().map(f32::to_bits)).collect();
    keys.sort_unstable();
    keys.dedup();
    keys.len()
}
