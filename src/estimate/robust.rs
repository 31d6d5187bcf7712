//! swatch's default estimator. It keeps the paper's premise (one photo, the shape never
//! recovered, the photo's colours compared only with the colours of analysis spheres rendered
//! under the probe) and replaces the fragile parts of the literal recipe
//! (estimator-findings.md) with a containment fit:
//!
//! * Every photo colour of a convex object is produced by some normal, so the photo's colours
//!   lie on the sphere's 2-D colour surface. The forward term is a Huber penalty on the distance
//!   from each photo colour to that surface (a soft minimum, over the nearest sphere colour and
//!   its grid neighbours, of point-to-plane plus a little point-to-point), in sqrt-radiance
//!   space, where shot noise is uniform, and in units of the photo's own noise level.
//! * A convex object also shows every front-facing normal, so the reverse term penalises sphere
//!   colours (normals within `reverse_max_angle_deg` of the view) that no photo colour is near.
//!   It stops the fit from preferring a surface that merely sweeps more volume (the upward
//!   rho_s bias of a one-sided fit with weak specular).
//! * This module is the loss; `search.rs` minimises it over the albedos at each m and
//!   `robust_search` (mod.rs) over m, as a profile.

use crate::image::luminance;
use crate::render::{diffuse_basis, specular_basis, AnalysisSphere, Integrator};
use crate::render::sphere::patch_normals;
use glam::{Vec3, Vec4};
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use kiddo::SquaredEuclidean;

/// k-d tree over sqrt-radiance colours, items are u32 indices.
type KdTree3 = ImmutableKdTree<f32, u32, 3, 16>;
use serde::{Deserialize, Serialize};

/// Tuning of the robust estimator; recorded in material.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobustParams {
    /// Huber threshold, in units of the photo's noise level.
    pub huber_delta: f32,
    /// Weight of the point-to-point residual beside the point-to-plane one.
    pub point_to_point: f32,
    /// Weight of the reverse (coverage) term relative to the forward term.
    pub reverse_weight: f32,
    /// Sphere normals further than this from the view direction are left out of the reverse term.
    pub reverse_max_angle_deg: f32,
    /// The photo's colours are merged in sqrt-radiance cells until at most this many remain.
    pub max_photo_points: usize,
    /// Pattern search over the albedos stops when its step (log units) falls below this.
    pub final_step: f32,
    /// Loss evaluations of one albedo fit, at most.
    pub max_evaluations: usize,
    /// Samples of the highlight refinement patch per m along each axis (0 = none).
    pub highlight_patch: usize,
    /// Best starts of the coarse (scale, rho_s) scan fitted in full at each anchor roughness.
    pub anchor_starts: usize,
}

impl Default for RobustParams {
    fn default() -> Self {
        Self {
            huber_delta: 2.0,
            point_to_point: 0.05,
            reverse_weight: 0.5,
            reverse_max_angle_deg: 70.0,
            max_photo_points: 3000,
            final_step: 0.004,
            max_evaluations: 400,
            highlight_patch: 17,
            anchor_starts: 2,
        }
    }
}

/// The photo in the fit's space: merged sqrt-radiance points with pixel counts, a k-d tree
/// over them, the sqrt offset and the noise level.
#[derive(Debug)]
pub struct PhotoCloud {
    points: Vec<[f32; 3]>,
    weights: Vec<f32>,
    tree: KdTree3,
    eps: f32,
    sigma: f32,
    top_luminance: f32,
}

/// sqrt-radiance transform `T(c) = sqrt(max(c, 0) + eps)` per channel.
#[inline]
fn t_of(c: [f32; 3], eps: f32) -> [f32; 3] {
    c.map(|x| (x.max(0.0) + eps).sqrt())
}

impl PhotoCloud {
    /// Builds the cloud from prepared in-mask pixels and their noise level (sqrt units).
    pub fn new(pixels: &[[f32; 3]], noise_sqrt: f32, max_points: usize) -> Self {
        let mut lum: Vec<f32> = pixels.iter().map(|p| luminance(*p)).collect();
        lum.sort_by(|a, b| a.total_cmp(b));
        let median = lum.get(lum.len() / 2).copied().unwrap_or(1.0).max(1e-12);
        let top_k = 15.min(lum.len()).max(1);
        let top_luminance = lum[lum.len() - top_k..].iter().sum::<f32>() / top_k as f32;
        let eps = 1e-3 * median;
        let sigma = noise_sqrt.max(0.004 * median.sqrt());
        let t: Vec<[f32; 3]> = pixels.iter().map(|&p| t_of(p, eps)).collect();
        let mut cell = sigma;
        let (points, weights) = loop {
            let mut map: std::collections::HashMap<[i32; 3], (Vec3, f32)> = std::collections::HashMap::new();
            for p in &t {
                let key = p.map(|x| (x / cell).floor() as i32);
                let e = map.entry(key).or_insert((Vec3::ZERO, 0.0));
                e.0 += Vec3::from(*p);
                e.1 += 1.0;
            }
            if map.len() <= max_points.max(1) {
                let mut cells: Vec<_> = map.into_iter().collect();
                cells.sort_by_key(|c| c.0);
                break cells.into_iter().map(|(_, (s, n))| ((s / n).to_array(), n)).unzip::<_, _, Vec<_>, Vec<_>>();
            }
            cell *= 1.25;
        };
        let tree = ImmutableKdTree::new_from_slice(&points);
        Self { points, weights, tree, eps, sigma, top_luminance }
    }

    /// Noise level used as the loss unit (sqrt-radiance).
    pub fn sigma(&self) -> f32 {
        self.sigma
    }

    /// Number of merged points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the cloud has no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Mean luminance of the 15 brightest prepared pixels (the paper's Eq. 2 statistic).
    pub fn top_luminance(&self) -> f32 {
        self.top_luminance
    }
}

/// Analysis-sphere samples for one roughness: normals, shading bases, two grid neighbours of
/// each sample (for the colour surface's tangent plane) and whether it enters the reverse term.
#[derive(Debug)]
pub struct SphereSamples {
    /// Roughness.
    pub m: f32,
    cd: Vec<[f32; 3]>,
    cs_a: Vec<[f32; 3]>,
    cs_b: Vec<[f32; 3]>,
    /// Grid neighbours right, down, left and up (the opposite one, or itself, at an edge).
    neighbours: Vec<[u32; 4]>,
    reverse: Vec<bool>,
}

/// The analysis sphere's normals, each with its right and lower grid neighbour (or the
/// opposite one at the rim), and whether it enters the reverse term.
fn base_samples(sphere: &AnalysisSphere, params: &RobustParams) -> (Vec<Vec3>, Vec<[u32; 4]>, Vec<bool>) {
        let d = sphere.diameter;
        let mut index = vec![u32::MAX; d * d];
        for (i, &(x, y)) in sphere.pixels.iter().enumerate() {
            index[y * d + x] = i as u32;
        }
        let cos_rev = params.reverse_max_angle_deg.to_radians().cos();
    let normals = sphere.normals.clone();
    let neighbours: Vec<[u32; 4]> = sphere
            .pixels
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| {
                let pick = |a: Option<usize>, b: Option<usize>| -> u32 {
                    let at = |p: Option<usize>| p.map(|p| index[p]).filter(|&v| v != u32::MAX);
                    at(a).or(at(b)).unwrap_or(i as u32)
                };
                let right = pick((x + 1 < d).then(|| y * d + x + 1), x.checked_sub(1).map(|xm| y * d + xm));
                let down = pick((y + 1 < d).then(|| (y + 1) * d + x), y.checked_sub(1).map(|ym| ym * d + x));
                let left = pick(x.checked_sub(1).map(|xm| y * d + xm), (x + 1 < d).then(|| y * d + x + 1));
                let up = pick(y.checked_sub(1).map(|ym| ym * d + x), (y + 1 < d).then(|| (y + 1) * d + x));
                [right, down, left, up]
            })
            .collect();
    let reverse = normals.iter().map(|n| n.z >= cos_rev).collect();
    (normals, neighbours, reverse)
}

impl SphereSamples {
    /// Renders the analysis sphere (and a refinement patch around the dominant highlight)
    /// for roughness `m`. `base_cd` is the diffuse convolution of `sphere.normals`.
    pub fn render(
        integrator: &Integrator,
        sphere: &AnalysisSphere,
        base_cd: &[[f32; 3]],
        m: f32,
        params: &RobustParams,
    ) -> Self {
        let (mut normals, mut neighbours, mut reverse) = base_samples(sphere, params);
        // Highlight patch around the brightest texel's half vector, where a pixel grid would
        // undersample a sharp lobe (at every m, so that the colour surface changes smoothly).
        let k = params.highlight_patch;
        if k >= 3 {
            if let Some(sun) = integrator.environment().bright.first() {
                let h = (sun.dir + Vec3::Z).normalize_or_zero();
                if h.z > 0.1 {
                    let base = normals.len() as u32;
                    let patch = patch_normals(h, PATCH_CORE_WIDTHS * integrator.lobe().core_slope(m), k);
                    for j in 0..k {
                        for i in 0..k {
                            let me = base + (j * k + i) as u32;
                            let right = if i + 1 < k { me + 1 } else { me - 1 };
                            let down = if j + 1 < k { me + k as u32 } else { me - k as u32 };
                            let left = if i > 0 { me - 1 } else { me + 1 };
                            let up = if j > 0 { me - k as u32 } else { me + k as u32 };
                            neighbours.push([right, down, left, up]);
                            reverse.push(false);
                        }
                    }
                    normals.extend(patch);
                }
            }
        }
        let mut cd = base_cd.to_vec();
        cd.extend(diffuse_basis(integrator, &normals[base_cd.len()..]));
        let spec = specular_basis(integrator, &normals, m);
        Self { m, cd, cs_a: spec.cs_a, cs_b: spec.cs_b, neighbours, reverse }
    }

    /// Radiance of every sample for albedos `rho_d`, `rho_s`.
    pub fn radiance(&self, rho_d: [f32; 3], rho_s: f32) -> Vec<[f32; 3]> {
        (0..self.cd.len())
            .map(|i| std::array::from_fn(|k| rho_d[k] * self.cd[i][k] + rho_s * self.cs_a[i][k] + self.cs_b[i][k]))
            .collect()
    }
}

/// Half-width of the highlight patch, in core widths of the lobe (`Lobe::core_slope`).
pub const PATCH_CORE_WIDTHS: f32 = 3.0;

/// Temperature of the soft minimum over a photo colour's candidate residuals, noise units.
pub const SOFT_MIN_NOISE: f32 = 1.0;

/// Huber penalty of a residual `r` (noise units).
#[inline]
fn huber(r: f32, delta: f32) -> f32 {
    let a = r.abs();
    if a <= delta {
        0.5 * a * a
    } else {
        delta * (a - 0.5 * delta)
    }
}

/// The loss at `theta = (rho_d, rho_s)`, split into (total, forward term).
fn evaluate(cloud: &PhotoCloud, s: &SphereSamples, theta: Vec4, params: &RobustParams) -> (f32, f32) {
    let rho_d = [theta.x, theta.y, theta.z];
    let rho_s = theta.w;
    let colours = s.radiance(rho_d, rho_s);
    let t: Vec<[f32; 3]> = colours.iter().map(|&c| t_of(c, cloud.eps)).collect();
    let tree: KdTree3 = ImmutableKdTree::new_from_slice(&t);
    let inv_sigma = 1.0 / cloud.sigma;
    let mu = params.point_to_point;
    let mut forward = 0.0f64;
    let wsum: f64 = cloud.weights.iter().map(|&w| w as f64).sum();
    for (i, p) in cloud.points.iter().enumerate() {
        // The residual is a soft minimum of the (plane + point) residuals over the nearest
        // sphere colour and its grid neighbours: continuous in theta, so the loss barely moves
        // when the nearest colour changes.
        let nearest = tree.nearest_one::<SquaredEuclidean>(p).item as usize;
        let adj = s.neighbours[nearest];
        let mut cands = [nearest, adj[0] as usize, adj[1] as usize, adj[2] as usize, adj[3] as usize];
        cands.sort_unstable();
        let mut r2s = [f32::INFINITY; 5];
        for (slot, &jc) in cands.iter().enumerate() {
            if slot > 0 && cands[slot - 1] == jc {
                continue;
            }
            let ec = Vec3::from(*p) - Vec3::from(t[jc]);
            let [na, nb, _, _] = s.neighbours[jc];
            let du = Vec3::from(t[na as usize]) - Vec3::from(t[jc]);
            let dv = Vec3::from(t[nb as usize]) - Vec3::from(t[jc]);
            let nc = du.cross(dv).normalize_or_zero();
            let rpc = nc.dot(ec);
            let rc = (rpc * rpc + mu * ec.length_squared()).sqrt() * inv_sigma;
            r2s[slot] = rc * rc;
        }
        // Soft minimum over the candidates (temperature SOFT_MIN_NOISE noise units): smooth in
        // theta where two candidates are about equally near, equal to the minimum elsewhere.
        let t2 = 2.0 * SOFT_MIN_NOISE * SOFT_MIN_NOISE;
        let r2min = r2s.iter().copied().fold(f32::INFINITY, f32::min);
        let sum: f32 = r2s.iter().filter(|x| x.is_finite()).map(|&x| (-(x - r2min) / t2).exp()).sum();
        let r = (r2min - t2 * sum.max(1.0).ln()).max(0.0).sqrt();
        let rho = huber(r, params.huber_delta);
        let w = cloud.weights[i] as f64 / wsum;
        forward += w * rho as f64;
    }
    let mut reverse = 0.0f64;
    if params.reverse_weight > 0.0 {
        let rev: Vec<usize> = (0..t.len()).filter(|&j| s.reverse[j]).collect();
        let n = rev.len().max(1) as f64;
        for &j in &rev {
            let i = cloud.tree.nearest_one::<SquaredEuclidean>(&t[j]).item as usize;
            let e = Vec3::from(t[j]) - Vec3::from(cloud.points[i]);
            let r = e.length() * inv_sigma;
            let w = params.reverse_weight as f64 / n;
            reverse += w * huber(r, params.huber_delta) as f64;
        }
    }
    ((forward + reverse) as f32, forward as f32)
}

/// Weighted fraction of photo pixels more than `k` noise levels brighter (in every channel's
/// sum) than the nearest colour of `samples` at `theta`: the evidence for a highlight the
/// model at `theta` does not explain.
pub fn bright_excess(cloud: &PhotoCloud, samples: &SphereSamples, theta: Vec4, k: f32) -> f32 {
    let colours = samples.radiance([theta.x, theta.y, theta.z], theta.w);
    let t: Vec<[f32; 3]> = colours.iter().map(|&c| t_of(c, cloud.eps)).collect();
    let tree: KdTree3 = ImmutableKdTree::new_from_slice(&t);
    let (mut above, mut total) = (0.0f64, 0.0f64);
    for (p, &w) in cloud.points.iter().zip(&cloud.weights) {
        let j = tree.nearest_one::<SquaredEuclidean>(p).item as usize;
        let e = Vec3::from(*p) - Vec3::from(t[j]);
        if e.x + e.y + e.z > 0.0 && e.length() > k * cloud.sigma {
            above += w as f64;
        }
        total += w as f64;
    }
    (above / total.max(1.0)) as f32
}

impl SphereSamples {
    /// A Lambertian analysis sphere (no specular parts), for the diffuse-only fit.
    pub fn lambertian(sphere: &AnalysisSphere, base_cd: &[[f32; 3]], params: &RobustParams) -> Self {
        let (_, neighbours, reverse) = base_samples(sphere, params);
        let zero = vec![[0.0; 3]; base_cd.len()];
        Self { m: super::ROUGHNESS_RANGE.1, cd: base_cd.to_vec(), cs_a: zero.clone(), cs_b: zero, neighbours, reverse }
    }
}

/// Loss at `theta` split into (total, forward term); for diagnostics and tests.
pub fn loss_at(cloud: &PhotoCloud, samples: &SphereSamples, theta: Vec4, params: &RobustParams) -> (f32, f32) {
    evaluate(cloud, samples, theta, params)
}
