//! The robust estimator's search: the profile of the containment loss over roughness.
//!
//! For each m of a fixed log grid the albedos minimise the loss by a derivative-free pattern
//! search in log albedo (the loss is piecewise smooth in the albedos: nearest-colour
//! assignments switch, so Gauss-Newton steps stall), warm-started along the grid outward
//! from anchor fits that start from a coarse (scale, rho_s) scan. The estimate of m is
//! the vertex of a parabola in log m through the profile's lowest grid point and its
//! neighbours, so it moves continuously with the photo; the albedos are refitted there.

use super::robust::{loss_at, PhotoCloud, RobustParams, SphereSamples};
use glam::Vec4;

/// Smallest albedo the search represents (it works in log albedo).
pub const MIN_ALBEDO: f32 = 1e-4;
/// Coarse scan at the anchors: diffuse scales of the diffuse-only fit's albedo.
pub const SCAN_DIFFUSE_SCALES: [f32; 6] = [0.55, 0.7, 0.8, 0.9, 1.0, 1.15];
/// Coarse scan at the anchors: specular albedos relative to the diffuse-only fit's mean
/// albedo (so that the scan, like the loss, scales with the photo's exposure).
pub const SCAN_SPECULAR: [f32; 6] = [0.012, 0.035, 0.1, 0.3, 0.8, 2.2];

/// Result of minimising the loss over the albedos at one roughness.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlbedoFit {
    /// (rho_d r, g, b, rho_s).
    pub theta: Vec4,
    /// Loss there.
    pub loss: f32,
    /// Loss evaluations spent.
    pub evaluations: usize,
}

/// Pattern-search settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatternSearch {
    /// First step, natural-log units of the albedos.
    pub initial_step: f32,
    /// Stop when the step falls below this (log units: relative change of the albedos).
    pub final_step: f32,
    /// Evaluation budget.
    pub max_evaluations: usize,
}

/// Poll directions in (ln rho_r, ln rho_g, ln rho_b, ln rho_s): each albedo alone, the diffuse
/// scale, and the scale traded against the specular albedo (the loss's long valleys).
const DIRECTIONS: [[f32; 4]; 6] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
    [0.577, 0.577, 0.577, 0.0],
    [0.5, 0.5, 0.5, -0.5],
];

fn clamp_theta(t: Vec4, max_rho_s: f32) -> Vec4 {
    Vec4::new(
        t.x.clamp(MIN_ALBEDO, 1.0),
        t.y.clamp(MIN_ALBEDO, 1.0),
        t.z.clamp(MIN_ALBEDO, 1.0),
        if max_rho_s > 0.0 { t.w.clamp(MIN_ALBEDO, max_rho_s) } else { 0.0 },
    )
}

/// Minimises the loss over the albedos at the roughness of `samples`, from `start`, by a
/// compass search in log albedo (`max_rho_s` 0 keeps rho_s at 0: a diffuse-only fit).
pub fn fit_albedos(
    cloud: &PhotoCloud,
    samples: &SphereSamples,
    start: Vec4,
    max_rho_s: f32,
    search: &PatternSearch,
    params: &RobustParams,
) -> AlbedoFit {
    fit_albedos_from(cloud, samples, (start, None), max_rho_s, search, params)
}

/// [`fit_albedos`] from `start.0` whose loss `start.1`, when given, the caller has evaluated
/// already (at the same `cloud`, `samples` and `params`): that evaluation is not repeated, so
/// the fit is the same, one evaluation cheaper (still counted in its `evaluations`).
pub fn fit_albedos_from(
    cloud: &PhotoCloud,
    samples: &SphereSamples,
    start: (Vec4, Option<f32>),
    max_rho_s: f32,
    search: &PatternSearch,
    params: &RobustParams,
) -> AlbedoFit {
    let specular = max_rho_s > 0.0;
    let to_x = |t: Vec4| Vec4::new(t.x.ln(), t.y.ln(), t.z.ln(), if specular { t.w.ln() } else { 0.0 });
    let to_theta = |x: Vec4| clamp_theta(Vec4::new(x.x.exp(), x.y.exp(), x.z.exp(), if specular { x.w.exp() } else { 0.0 }), max_rho_s);
    let mut theta = clamp_theta(start.0, max_rho_s);
    let mut x = to_x(theta);
    // The start's evaluation counts (in the budget too) whoever made it.
    let mut loss = match start.1 {
        // Only where clamping left the start as it was (the caller's loss is of that point).
        Some(l) if theta == start.0 => l,
        _ => loss_at(cloud, samples, theta, params).0,
    };
    let mut evaluations = 1;
    let mut step = search.initial_step;
    let dirs: Vec<Vec4> = DIRECTIONS
        .iter()
        .map(|d| Vec4::from_array(*d))
        .filter(|d| specular || d.w == 0.0)
        .flat_map(|d| [d, -d])
        .collect();
    let mut first = 0usize;
    while step >= search.final_step && evaluations < search.max_evaluations {
        let mut improved = false;
        for k in 0..dirs.len() {
            let i = (first + k) % dirs.len();
            let cand_theta = to_theta(x + dirs[i] * step);
            if cand_theta == theta {
                continue;
            }
            let l = loss_at(cloud, samples, cand_theta, params).0;
            evaluations += 1;
            if l < loss {
                (loss, theta, x) = (l, cand_theta, to_x(cand_theta));
                first = i;
                improved = true;
                break;
            }
            if evaluations >= search.max_evaluations {
                break;
            }
        }
        if improved {
            // A success along the same direction often repeats: try a longer step next.
            step = (step * 1.5).min(search.initial_step * 2.0);
        } else {
            step *= 0.5;
        }
    }
    AlbedoFit { theta, loss, evaluations }
}

/// The coarse (diffuse scale x rho_s) scan around `diffuse`, best start first (`keep` of them).
pub fn scan_starts(cloud: &PhotoCloud, samples: &SphereSamples, diffuse: [f32; 3], keep: usize, params: &RobustParams) -> Vec<(f32, Vec4)> {
    let mean = (diffuse[0] + diffuse[1] + diffuse[2]) / 3.0;
    let mut scored: Vec<(f32, Vec4)> = SCAN_DIFFUSE_SCALES
        .iter()
        .flat_map(|&s| {
            SCAN_SPECULAR.iter().map(move |&r| clamp_theta(Vec4::new(diffuse[0] * s, diffuse[1] * s, diffuse[2] * s, r * mean), 1.0))
        })
        .map(|th| (loss_at(cloud, samples, th, params).0, th))
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    scored.truncate(keep.max(1));
    scored
}

/// Vertex of the parabola through `(x[i], y[i])`, i = 0..3 (x increasing), clamped to
/// `[x0, x2]`; the middle point when the three are not convex.
pub fn parabola_vertex(x: [f32; 3], y: [f32; 3]) -> f32 {
    let (d1, d2) = (x[1] - x[0], x[2] - x[1]);
    let s1 = (y[1] - y[0]) / d1;
    let s2 = (y[2] - y[1]) / d2;
    let curvature = (s2 - s1) / (x[2] - x[0]);
    if curvature.is_nan() || curvature <= 0.0 || curvature.is_infinite() {
        return x[1];
    }
    // y' = s1 + 2 c (t - (x0 + x1)/2) = 0.
    let v = 0.5 * (x[0] + x[1]) - s1 / (2.0 * curvature);
    v.clamp(x[0], x[2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::AnalysisSphere;

    /// A start loss handed in by the caller saves its evaluation and changes nothing else; one
    /// given for a start that clamping moves is not used.
    #[test]
    fn a_start_loss_from_the_caller_gives_the_same_fit() {
        let params = RobustParams::default();
        let sphere = AnalysisSphere::new(24);
        // A made-up diffuse shading that varies over the sphere in colour and brightness.
        let base_cd: Vec<[f32; 3]> = sphere.normals.iter().map(|n| [0.2 + n.z, 0.3 + 0.5 * n.x.abs(), 0.1 + 0.8 * n.y.abs()]).collect();
        let samples = SphereSamples::lambertian(&sphere, &base_cd, &params);
        let truth = [0.4f32, 0.25, 0.1];
        let pixels: Vec<[f32; 3]> = base_cd.iter().map(|c| std::array::from_fn(|k| c[k] * truth[k])).collect();
        let cloud = PhotoCloud::new(&pixels, 0.01, 500);
        let search = PatternSearch { initial_step: 0.1, final_step: 0.004, max_evaluations: 400 };
        let start = Vec4::new(0.6, 0.5, 0.5, 0.0);
        let plain = fit_albedos(&cloud, &samples, start, 0.0, &search, &params);
        let given = fit_albedos_from(&cloud, &samples, (start, Some(loss_at(&cloud, &samples, start, &params).0)), 0.0, &search, &params);
        assert_eq!(plain, given);
        for (k, &t) in truth.iter().enumerate() {
            assert!((plain.theta[k] / t - 1.0).abs() < 0.02, "albedo {k}: {} for {t}", plain.theta[k]);
        }
        // Clamped to 1: the caller's (here wrong) loss is of another point and is ignored.
        let outside = Vec4::new(2.0, 0.5, 0.5, 0.0);
        assert_eq!(fit_albedos_from(&cloud, &samples, (outside, Some(-1.0)), 0.0, &search, &params), fit_albedos(&cloud, &samples, outside, 0.0, &search, &params));
    }

    #[test]
    fn parabola_vertex_is_exact_for_a_parabola() {
        let f = |t: f32| 3.0 * (t - 0.37) * (t - 0.37) + 1.0;
        let x = [0.0, 0.5, 1.2];
        let v = parabola_vertex(x, x.map(f));
        assert!((v - 0.37).abs() < 1e-5, "{v}");
        // Concave: the middle point.
        assert_eq!(parabola_vertex(x, x.map(|t| -f(t))), 0.5);
        // Vertex outside the bracket: clamped.
        let g = |t: f32| (t - 5.0) * (t - 5.0);
        assert_eq!(parabola_vertex(x, x.map(g)), 1.2);
    }
}
