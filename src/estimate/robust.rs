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

use crate::cv;
use crate::error::Result;
use crate::image::luminance;
use super::prepare::PreparedPhoto;
use crate::render::{diffuse_basis, specular_basis, AnalysisSphere, Integrator};
use crate::render::sphere::patch_normals;
use glam::{Vec3, Vec4};
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use kiddo::SquaredEuclidean;
use rayon::prelude::*;

/// k-d tree over sqrt-radiance colours, items are u32 indices.
type KdTree3 = ImmutableKdTree<f32, u32, 3, 16>;
use serde::{Deserialize, Serialize};

/// Tuning of the robust estimator; recorded in material.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobustParams {
    /// Huber threshold, in units of the photo's noise level: residuals past it cost linearly.
    pub huber_delta: f32,
    /// Weight of the point-to-point residual beside the point-to-plane one (the `plane`
    /// surface).
    pub point_to_point: f32,
    /// How a photo colour's distance to the colour surface is measured (see [`SurfaceMode`]).
    #[serde(default)]
    pub surface: SurfaceMode,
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
    /// Distinct bright lights of the probe that each get a highlight patch (the brightest
    /// first; see [`highlight_lights`]).
    #[serde(default = "default_highlight_lights")]
    pub highlight_lights: usize,
    /// Best starts of the coarse (scale, rho_s) scan fitted in full at each anchor roughness.
    pub anchor_starts: usize,
    /// When shadowing and interreflection are forgiven.
    pub departures: DepartureMode,
    /// A departure counts as evident when more than this share of the photo's pixels lies more
    /// than [`EVIDENCE_SIGMAS`] noise levels along it from the colour surface of a fit without it.
    pub evidence_fraction: f32,
}

impl Default for RobustParams {
    fn default() -> Self {
        Self {
            // 1 on the tuned dev half (0.5, 1, 1.5, 2, 4 measured; README "Accuracy and speed"):
            // rho_d a quarter better than 2, m the same; the held-out half better too.
            huber_delta: 1.0,
            point_to_point: 0.05,
            surface: SurfaceMode::Auto,
            reverse_weight: 0.5,
            reverse_max_angle_deg: 70.0,
            max_photo_points: 3000,
            final_step: 0.004,
            max_evaluations: 400,
            highlight_patch: 17,
            highlight_lights: default_highlight_lights(),
            anchor_starts: 2,
            // Chosen per capture from connected regions of departing pixels (the README's dev-set
            // table). Counting scattered pixels instead, the merge noise of a bracketed convex
            // capture (tests/process.rs, highlight clipped in every bracket) passed the threshold
            // and the refit collapsed m to 0.005.
            departures: DepartureMode::Auto,
            evidence_fraction: 0.008,
        }
    }
}

fn default_highlight_lights() -> usize {
    1
}

/// Smallest angle between two lights that get separate highlight patches, radians.
pub const HIGHLIGHT_LIGHT_SEPARATION: f32 = 0.14;

/// A light gets a highlight patch when its radiance is at least this share of the brightest's.
pub const HIGHLIGHT_LIGHT_SHARE: f32 = 0.05;

/// Directions of up to `count` distinct bright lights of the probe (camera frame, unit, towards
/// the light), brightest first: bright texels at least [`HIGHLIGHT_LIGHT_SEPARATION`] from every
/// light already taken and at least [`HIGHLIGHT_LIGHT_SHARE`] of the brightest's luminance. The
/// choice does not depend on m, so the colour surface changes smoothly with it.
pub fn highlight_lights(integrator: &Integrator, count: usize) -> Vec<Vec3> {
    let bright = &integrator.environment().bright;
    let Some(first) = bright.first() else { return Vec::new() };
    let floor = HIGHLIGHT_LIGHT_SHARE * luminance(first.radiance);
    let cos_sep = HIGHLIGHT_LIGHT_SEPARATION.cos();
    let mut lights: Vec<Vec3> = Vec::new();
    for t in bright.iter().take_while(|t| luminance(t.radiance) >= floor) {
        if lights.len() >= count {
            break;
        }
        if lights.iter().all(|l| l.dot(t.dir) < cos_sep) {
            lights.push(t.dir);
        }
    }
    lights
}

/// Departures from the convex-object premise that the forward term forgives, beyond
/// [`ALLOWANCE_MARGIN`] noise levels; chosen per capture from the evidence of a fit without them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Terms {
    /// Photo colours darker than the colour surface along the line to black (self-shadowing,
    /// occlusion of part of the probe).
    pub shadowing: bool,
    /// Photo colours brighter than the colour surface along rho_d^2 E (light the object's own
    /// diffuse surface reflects onto it; E the sphere's mean diffuse colour).
    pub interreflection: bool,
}

/// When the loss forgives departures from the convex premise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepartureMode {
    /// Each departure where the evidence of a fit without it passes `evidence_fraction` (the
    /// default).
    Auto,
    /// Never (the plain convex premise).
    Never,
    /// Both departures on every capture (for measuring what they cost where absent).
    Always,
}

/// How the forward term measures a photo colour's distance to the colour surface.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SurfaceMode {
    /// [`Surface::Triangles`] where no departure from the convex premise is modelled (the
    /// premise holds and the exact distance is right), [`Surface::Plane`] where one is (the
    /// plane's extent past the sampled colours also absorbs what the departure terms do not
    /// model); the default. One decision with the terms', so that the surface changes only where
    /// they do (a switch at any evidence at all moved m by 26 % for a photo 10 % darker).
    #[default]
    Auto,
    /// Always [`Surface::Plane`].
    Plane,
    /// Always [`Surface::Triangles`].
    Triangles,
}

/// The colour-surface distance one fit used.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Surface {
    /// A soft minimum over the nearest sphere colour and its grid neighbours of the distance to
    /// each one's tangent plane plus `point_to_point` of the distance to the colour itself. The
    /// sampling of the sphere biases it towards rough lobes, whose colours lie denser.
    #[default]
    Plane,
    /// The exact distance to the piecewise-linear surface through the sphere's colours (the
    /// four grid triangles around the nearest colour).
    Triangles,
}

impl SurfaceMode {
    /// The surface used when the evidence chose the departures `terms`.
    pub fn surface(self, terms: Terms) -> Surface {
        match self {
            SurfaceMode::Plane => Surface::Plane,
            SurfaceMode::Triangles => Surface::Triangles,
            SurfaceMode::Auto if terms.shadowing || terms.interreflection => Surface::Plane,
            SurfaceMode::Auto => Surface::Triangles,
        }
    }
}

/// Noise levels beyond which a pixel's residual is evidence of a departure.
pub const EVIDENCE_SIGMAS: f32 = 3.0;

/// Smallest connected region of departing pixels that counts as evidence, as a share of the
/// mask's pixels (at least [`EVIDENCE_MIN_REGION_PX`]): 16 of the ~16 000 prepared pixels of a
/// dev capture. Measured on the classification maps of six captures: a merged bracketed
/// convex capture's scattered departures form regions of at most 24 pixels (0.2 % of its mask
/// in regions this large), a vase's shadowed foot one of 1055, a teapot's shadow lines 17-73.
pub const EVIDENCE_MIN_REGION: f32 = 0.001;

/// Lower bound of [`EVIDENCE_MIN_REGION`] in pixels, for small photos.
pub const EVIDENCE_MIN_REGION_PX: usize = 8;

/// One departure's decision, as material.json records it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TermChoice {
    /// Whether the loss forgave it.
    pub used: bool,
    /// Share of the photo's pixels (weighted) that lay along it at the fit without it.
    pub evidence: f32,
    /// The share above which it is used in `auto` mode.
    pub threshold: f32,
}

/// Which departures from the convex-object premise the estimate modelled, and why.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelTerms {
    /// How they were chosen.
    pub mode: DepartureMode,
    /// Self-shadowing and occlusion (colours towards black).
    pub shadowing: TermChoice,
    /// Interreflection (colours brighter along rho_d^2 E).
    pub interreflection: TermChoice,
    /// The colour-surface distance of the estimate's fit (`robust.surface`: by default triangles
    /// where no departure is modelled); absent in packages written before it was a choice, whose
    /// fits all used the plane (see [`ModelTerms::surface`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surface: Option<Surface>,
}

impl ModelTerms {
    /// The choice of `mode` given the (shadowing, interreflection) evidence of a fit without them.
    pub fn from_evidence(evidence: (f32, f32), mode: DepartureMode, threshold: f32, surface: SurfaceMode) -> Self {
        let choose = |e: f32| TermChoice {
            used: match mode {
                DepartureMode::Auto => e > threshold,
                DepartureMode::Never => false,
                DepartureMode::Always => true,
            },
            evidence: e,
            threshold,
        };
        let (shadowing, interreflection) = (choose(evidence.0), choose(evidence.1));
        let surface = surface.surface(Terms { shadowing: shadowing.used, interreflection: interreflection.used });
        Self { mode, shadowing, interreflection, surface: Some(surface) }
    }

    /// The departures the loss forgives.
    pub fn terms(&self) -> Terms {
        Terms { shadowing: self.shadowing.used, interreflection: self.interreflection.used }
    }

    /// The colour-surface distance of the estimate's fit (the plane where none is recorded).
    pub fn surface(&self) -> Surface {
        self.surface.unwrap_or(Surface::Plane)
    }

    /// Whether any departure is forgiven.
    pub fn any(&self) -> bool {
        self.shadowing.used || self.interreflection.used
    }
}

/// Amounts k of interreflected light (in units of rho_d^2 E, the most a surface lit by a
/// hemisphere of itself receives) tried for each photo colour; in between, the residual's part
/// along the departure is forgiven.
pub const INTERREFLECTION_STEPS: [f32; 4] = [0.125, 0.25, 0.5, 1.0];

/// Residuals up to this many noise levels along an allowed departure still cost as usual, so
/// that noise alone is not forgiven on one side.
pub const ALLOWANCE_MARGIN: f32 = 2.0;

/// The photo in the fit's space: merged sqrt-radiance points with pixel counts, a k-d tree
/// over them, the sqrt offset, the noise level and the departures the fit forgives.
#[derive(Debug)]
pub struct PhotoCloud {
    points: Vec<[f32; 3]>,
    weights: Vec<f32>,
    /// Sum of `weights` (f64, in their order).
    weight_sum: f64,
    tree: KdTree3,
    eps: f32,
    sigma: f32,
    top_luminance: f32,
    terms: Terms,
    surface: Surface,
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
        let weight_sum = weights.iter().map(|&w| w as f64).sum();
        Self { points, weights, weight_sum, tree, eps, sigma, top_luminance, terms: Terms::default(), surface: Surface::Plane }
    }

    /// The same cloud with the loss forgiving `terms`.
    pub fn set_terms(&mut self, terms: Terms) {
        self.terms = terms;
    }

    /// The departures the loss forgives.
    pub fn terms(&self) -> Terms {
        self.terms
    }

    /// The same cloud with the loss measuring distances to `surface`.
    pub fn set_surface(&mut self, surface: Surface) {
        self.surface = surface;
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
    /// Indices of the samples that enter the reverse term, ascending.
    reverse_indices: Vec<usize>,
    /// Mean diffuse colour (albedo 1) over the reverse term's normals: the colour E of the
    /// light a diffuse surface of the object passes on, for the interreflection term.
    mean_cd: [f32; 3],
}

/// Indices of the `true` entries of `flags`, ascending.
fn indices_of(flags: &[bool]) -> Vec<usize> {
    flags.iter().enumerate().filter(|(_, &f)| f).map(|(j, _)| j).collect()
}

/// Mean of `cd` over the samples flagged in `reverse`.
fn mean_over(cd: &[[f32; 3]], reverse: &[bool]) -> [f32; 3] {
    let (mut sum, mut n) = (Vec3::ZERO, 0usize);
    for (c, _) in cd.iter().zip(reverse).filter(|(_, &r)| r) {
        sum += Vec3::from(*c);
        n += 1;
    }
    (sum / n.max(1) as f32).to_array()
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
        // Highlight patches around the half vectors of the brightest lights, where a pixel grid
        // would undersample a sharp lobe (at every m, so that the colour surface changes smoothly).
        let k = params.highlight_patch;
        if k >= 3 {
            for light in highlight_lights(integrator, params.highlight_lights) {
                let h = (light + Vec3::Z).normalize_or_zero();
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
        let mean_cd = mean_over(&cd, &reverse);
        let reverse_indices = indices_of(&reverse);
        Self { m, cd, cs_a: spec.cs_a, cs_b: spec.cs_b, neighbours, reverse_indices, mean_cd }
    }

    /// Radiance of every sample for albedos `rho_d`, `rho_s`.
    pub fn radiance(&self, rho_d: [f32; 3], rho_s: f32) -> Vec<[f32; 3]> {
        (0..self.cd.len()).map(|i| self.radiance_of(i, rho_d, rho_s)).collect()
    }

    /// Radiance of sample `i` for albedos `rho_d`, `rho_s`.
    #[inline]
    fn radiance_of(&self, i: usize, rho_d: [f32; 3], rho_s: f32) -> [f32; 3] {
        std::array::from_fn(|k| rho_d[k] * self.cd[i][k] + rho_s * self.cs_a[i][k] + self.cs_b[i][k])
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

/// Closest point to `p` on the segment `a`-`b`.
#[inline]
fn closest_on_segment(p: Vec3, a: Vec3, b: Vec3) -> Vec3 {
    let ab = b - a;
    let t = ((p - a).dot(ab) / ab.length_squared().max(1e-30)).clamp(0.0, 1.0);
    a + t * ab
}

/// Closest point to `p` on the triangle `a b c` (its interior when the projection falls
/// inside, else the nearest of its edges; a degenerate triangle is its edges).
#[inline]
pub fn closest_on_triangle(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> Vec3 {
    let (v0, v1) = (b - a, c - a);
    let n = v0.cross(v1);
    let nn = n.length_squared();
    if nn > 1e-30 {
        let q = p - n * ((p - a).dot(n) / nn);
        let v2 = q - a;
        let (d00, d01, d11, d20, d21) = (v0.dot(v0), v0.dot(v1), v1.dot(v1), v2.dot(v0), v2.dot(v1));
        let denom = d00 * d11 - d01 * d01;
        if denom > 0.0 {
            let v = (d11 * d20 - d01 * d21) / denom;
            let w = (d00 * d21 - d01 * d20) / denom;
            if v >= 0.0 && w >= 0.0 && v + w <= 1.0 {
                return q;
            }
        }
    }
    let candidates = [closest_on_segment(p, a, b), closest_on_segment(p, b, c), closest_on_segment(p, c, a)];
    candidates.into_iter().min_by(|x, y| (p - *x).length_squared().total_cmp(&(p - *y).length_squared())).unwrap_or(a)
}

/// The sphere's colours at `theta = (rho_d, rho_s)` in the cloud's sqrt space, and a k-d tree
/// over them.
fn colour_surface(cloud: &PhotoCloud, s: &SphereSamples, theta: Vec4) -> (Vec<[f32; 3]>, KdTree3) {
    let rho_d = [theta.x, theta.y, theta.z];
    let t: Vec<[f32; 3]> = (0..s.cd.len()).map(|i| t_of(s.radiance_of(i, rho_d, theta.w), cloud.eps)).collect();
    let tree = ImmutableKdTree::new_from_slice(&t);
    (t, tree)
}

/// The loss at `theta = (rho_d, rho_s)`, split into (total, forward term).
fn evaluate(cloud: &PhotoCloud, s: &SphereSamples, theta: Vec4, params: &RobustParams) -> (f32, f32) {
    let rho_d = [theta.x, theta.y, theta.z];
    let (t, tree) = colour_surface(cloud, s, theta);
    let inv_sigma = 1.0 / cloud.sigma;
    let mu = params.point_to_point;
    let departures = Departures::new(cloud, s, rho_d);
    // Shadowing: a photo colour may be any surface colour darkened, so anything in the cone
    // under the colour surface (sqrt space, apex at black) is explained; its rays are found by
    // direction.
    let rays: Option<(Vec<[f32; 3]>, KdTree3)> = cloud.terms.shadowing.then(|| {
        let dirs: Vec<[f32; 3]> = t.iter().map(|c| Vec3::from(*c).normalize_or_zero().to_array()).collect();
        let tree = ImmutableKdTree::new_from_slice(&dirs);
        (dirs, tree)
    });
    let wsum = cloud.weight_sum;
    // Each photo colour's penalty is computed in parallel and summed in order below (the sum,
    // and so the loss, is the same whatever the threads).
    let penalties: Vec<f32> = cloud.points.par_iter().map(|p| {
        // The residual is a soft minimum of the (plane + point) residuals over the nearest
        // sphere colour and its grid neighbours: continuous in theta, so the loss barely moves
        // when the nearest colour changes.
        let mut r2s = [f32::INFINITY; 5 * (1 + INTERREFLECTION_STEPS.len()) + 1];
        let mut slot = 0;
        // The point itself, then (interreflection) the point less k rho_d^2 E for each step k,
        // each against its nearest sphere colour and that colour's grid neighbours.
        let mut against_surface = |q: [f32; 3], r2s: &mut [f32]| {
            let nearest = tree.nearest_one::<SquaredEuclidean>(&q).item as usize;
            let adj = s.neighbours[nearest];
            if cloud.surface == Surface::Triangles {
                let (qv, tj) = (Vec3::from(q), Vec3::from(t[nearest]));
                for k in 0..4 {
                    let (a, b) = (Vec3::from(t[adj[k] as usize]), Vec3::from(t[adj[(k + 1) % 4] as usize]));
                    let c = closest_on_triangle(qv, tj, a, b);
                    let ec = departures.forgive(qv - c, c);
                    r2s[slot + k] = ec.length_squared() * inv_sigma * inv_sigma;
                }
                slot += 5;
                return;
            }
            let mut cands = [nearest, adj[0] as usize, adj[1] as usize, adj[2] as usize, adj[3] as usize];
            cands.sort_unstable();
            for (k, &jc) in cands.iter().enumerate() {
                if k > 0 && cands[k - 1] == jc {
                    continue;
                }
                let ec = departures.forgive(Vec3::from(q) - Vec3::from(t[jc]), Vec3::from(t[jc]));
                let [na, nb, _, _] = s.neighbours[jc];
                let du = Vec3::from(t[na as usize]) - Vec3::from(t[jc]);
                let dv = Vec3::from(t[nb as usize]) - Vec3::from(t[jc]);
                let nc = du.cross(dv).normalize_or_zero();
                let rpc = nc.dot(ec);
                let rc = (rpc * rpc + mu * ec.length_squared()).sqrt() * inv_sigma;
                r2s[slot + k] = rc * rc;
            }
            slot += 5;
        };
        against_surface(*p, &mut r2s);
        if cloud.terms.interreflection {
            let linear = Vec3::from(*p) * Vec3::from(*p) - Vec3::splat(cloud.eps);
            for &k in &INTERREFLECTION_STEPS {
                let q = t_of((linear - k * departures.interreflected).to_array(), cloud.eps);
                against_surface(q, &mut r2s);
            }
        }
        if let Some((dirs, ray_tree)) = &rays {
            r2s[r2s.len() - 1] = under_surface_residual(Vec3::from(*p), &t, dirs, ray_tree, &s.neighbours, departures.margin) * inv_sigma * inv_sigma;
        }
        // Soft minimum over the candidates (temperature SOFT_MIN_NOISE noise units): smooth in
        // theta where two candidates are about equally near, equal to the minimum elsewhere.
        let t2 = 2.0 * SOFT_MIN_NOISE * SOFT_MIN_NOISE;
        let r2min = r2s.iter().copied().fold(f32::INFINITY, f32::min);
        let sum: f32 = r2s.iter().filter(|x| x.is_finite()).map(|&x| (-(x - r2min) / t2).exp()).sum();
        let r = (r2min - t2 * sum.max(1.0).ln()).max(0.0).sqrt();
        huber(r, params.huber_delta)
    }).collect();
    let mut forward = 0.0f64;
    for (i, rho) in penalties.into_iter().enumerate() {
        let w = cloud.weights[i] as f64 / wsum;
        forward += w * rho as f64;
    }
    let mut reverse = 0.0f64;
    if params.reverse_weight > 0.0 {
        let rev = &s.reverse_indices;
        let n = rev.len().max(1) as f64;
        let penalties: Vec<f32> = rev.par_iter().map(|&j| {
            let i = cloud.tree.nearest_one::<SquaredEuclidean>(&t[j]).item as usize;
            let e = Vec3::from(t[j]) - Vec3::from(cloud.points[i]);
            let r = e.length() * inv_sigma;
            huber(r, params.huber_delta)
        }).collect();
        for rho in penalties {
            let w = params.reverse_weight as f64 / n;
            reverse += w * rho as f64;
        }
    }
    ((forward + reverse) as f32, forward as f32)
}

/// Squared distance (sqrt-radiance units) from `p` to the cone under the colour surface `t`:
/// zero when `p` lies between the rays of a grid triangle around its nearest ray (by direction)
/// and no further out than the surface plus `margin`; otherwise its distance to that ray, or
/// infinite when it lies above the surface (the ordinary residual covers that side).
fn under_surface_residual(p: Vec3, t: &[[f32; 3]], dirs: &[[f32; 3]], ray_tree: &KdTree3, neighbours: &[[u32; 4]], margin: f32) -> f32 {
    let len = p.length();
    if len <= 0.0 {
        return 0.0;
    }
    let j = ray_tree.nearest_one::<SquaredEuclidean>(&(p / len).to_array()).item as usize;
    let tj = Vec3::from(t[j]);
    let adj = neighbours[j];
    for k in 0..4 {
        let (a, b) = (Vec3::from(t[adj[k] as usize]), Vec3::from(t[adj[(k + 1) % 4] as usize]));
        let m = glam::Mat3::from_cols(tj, a, b);
        let det = m.determinant();
        if det.abs() < 1e-12 {
            continue;
        }
        let w = m.inverse() * p;
        if w.min_element() >= 0.0 {
            // p = lambda x (a point of the triangle), lambda = sum of w: under it when <= 1.
            let lambda = w.x + w.y + w.z;
            let surface = p / lambda.max(1e-12);
            return if (lambda - 1.0) * surface.length() <= margin { 0.0 } else { f32::INFINITY };
        }
    }
    let u = Vec3::from(dirs[j]);
    let along = p.dot(u);
    if along > tj.length() + margin {
        return f32::INFINITY;
    }
    (p - along * u).length_squared()
}

/// The allowed departures of one evaluation (see [`Terms`]), in sqrt-radiance space.
struct Departures {
    terms: Terms,
    /// Linear-RGB direction of interreflected light, rho_d^2 E.
    interreflected: Vec3,
    margin: f32,
}

impl Departures {
    fn new(cloud: &PhotoCloud, s: &SphereSamples, rho_d: [f32; 3]) -> Self {
        let rho = Vec3::from(rho_d).max(Vec3::ZERO);
        Self { terms: cloud.terms, interreflected: rho * rho * Vec3::from(s.mean_cd), margin: ALLOWANCE_MARGIN * cloud.sigma }
    }

    /// Directions (unit, sqrt space) of the departures at the sphere colour `ts`: towards black
    /// (T(v c) = sqrt(v) T(c) up to eps) and along interreflected light (dT = dc / 2T).
    fn directions(&self, ts: Vec3) -> [Option<Vec3>; 2] {
        let shadow = self.terms.shadowing.then(|| -ts.normalize_or_zero());
        let inter = self.terms.interreflection.then(|| (self.interreflected / ts.max(Vec3::splat(1e-6))).normalize_or_zero());
        [shadow, inter]
    }

    /// The residual `e` (photo minus sphere colour `ts`, sqrt space) less its parts along the
    /// allowed departures beyond the noise margin.
    #[inline]
    fn forgive(&self, mut e: Vec3, ts: Vec3) -> Vec3 {
        if !self.terms.interreflection {
            return e;
        }
        // Shadowing is the cone under the surface (`under_surface_residual`), not a direction here.
        if let [_, Some(d)] = self.directions(ts) {
            let along = e.dot(d) - self.margin;
            if along > 0.0 {
                e -= along * d;
            }
        }
        e
    }
}

/// Which departures each photo colour `pixels[i]` (linear RGB) shows at `theta`: bit 0 shadowing,
/// bit 1 interreflection, set where its residual to the nearest sphere colour is more than `k`
/// noise levels along the departure and mostly along it (its remainder smaller than that part).
pub fn departure_classes(cloud: &PhotoCloud, samples: &SphereSamples, theta: Vec4, k: f32, pixels: &[[f32; 3]]) -> Vec<u8> {
    let (t, tree) = colour_surface(cloud, samples, theta);
    let all = Departures { terms: Terms { shadowing: true, interreflection: true }, ..Departures::new(cloud, samples, [theta.x, theta.y, theta.z]) };
    pixels.iter().map(|&c| departure_class(cloud, &all, k, &t, &tree, t_of(c, cloud.eps))).collect()
}

/// [`departure_classes`] of one colour `p` (sqrt space) against the colour surface `t`.
fn departure_class(cloud: &PhotoCloud, all: &Departures, k: f32, t: &[[f32; 3]], tree: &KdTree3, p: [f32; 3]) -> u8 {
    let j = tree.nearest_one::<SquaredEuclidean>(&p).item as usize;
    let ts = Vec3::from(t[j]);
    let e = Vec3::from(p) - ts;
    let [ds, di] = all.directions(ts);
    let evident = |d: Option<Vec3>| {
        d.is_some_and(|d| {
            let along = e.dot(d);
            along > k * cloud.sigma && (e - along * d).length() < along
        })
    };
    evident(ds) as u8 | (evident(di) as u8) << 1
}

/// Evidence for each departure at `theta`: the share of the prepared photo's in-mask pixels
/// that show it ([`departure_classes`]) in 8-connected regions of at least
/// [`EVIDENCE_MIN_REGION`] of the mask. A shadowed or interreflecting part of an object is a
/// region; scattered pixels (a merge's colour noise, JPEG blocks) are not evidence. Returns
/// (shadowing, interreflection).
pub fn departure_evidence(cloud: &PhotoCloud, samples: &SphereSamples, theta: Vec4, k: f32, photo: &PreparedPhoto) -> Result<(f32, f32)> {
    let classes = departure_classes(cloud, samples, theta, k, &photo.pixels);
    let (w, h) = (photo.mask.width, photo.mask.height);
    let n = classes.len().max(1);
    let min_region = ((EVIDENCE_MIN_REGION * n as f32).ceil() as usize).max(EVIDENCE_MIN_REGION_PX);
    let share = |bit: u8| -> Result<f32> {
        let mut binary = vec![false; w * h];
        let mut class = classes.iter();
        for (b, &inside) in binary.iter_mut().zip(&photo.mask.inside) {
            if inside {
                *b = class.next().is_some_and(|c| c & bit != 0);
            }
        }
        let sizes = cv::region_sizes(&binary, w, h)?;
        Ok(sizes.iter().filter(|&&s| s >= min_region).sum::<usize>() as f32 / n as f32)
    };
    Ok((share(1)?, share(2)?))
}

/// Weighted fraction of photo pixels more than `k` noise levels brighter (in every channel's
/// sum) than the nearest colour of `samples` at `theta`: the evidence for a highlight the
/// model at `theta` does not explain.
pub fn bright_excess(cloud: &PhotoCloud, samples: &SphereSamples, theta: Vec4, k: f32) -> f32 {
    let (t, tree) = colour_surface(cloud, samples, theta);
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
        let mean_cd = mean_over(base_cd, &reverse);
        let reverse_indices = indices_of(&reverse);
        Self { m: super::ROUGHNESS_RANGE.1, cd: base_cd.to_vec(), cs_a: zero.clone(), cs_b: zero, neighbours, reverse_indices, mean_cd }
    }
}

/// Loss at `theta` split into (total, forward term); for diagnostics and tests.
pub fn loss_at(cloud: &PhotoCloud, samples: &SphereSamples, theta: Vec4, params: &RobustParams) -> (f32, f32) {
    evaluate(cloud, samples, theta, params)
}

#[cfg(test)]
mod tests {
    use super::closest_on_triangle;
    use glam::Vec3;

    /// Against brute force: the nearest of a dense barycentric sampling of the triangle.
    #[test]
    fn closest_point_on_a_triangle_agrees_with_dense_sampling() {
        let tris = [
            (Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)),
            (Vec3::new(0.2, -0.3, 0.5), Vec3::new(1.1, 0.4, -0.2), Vec3::new(-0.4, 0.9, 0.3)),
            // Degenerate: a segment.
            (Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 1.0, 0.0), Vec3::new(1.0, 1.0, 0.0)),
        ];
        let points = [Vec3::new(0.3, 0.3, 0.7), Vec3::new(2.0, -1.0, 0.2), Vec3::new(-0.5, -0.5, -0.5), Vec3::new(0.5, 0.6, 0.0), Vec3::new(0.1, 2.0, -1.0)];
        let n = 400;
        for &(a, b, c) in &tris {
            for &p in &points {
                let got = (p - closest_on_triangle(p, a, b, c)).length();
                let mut best = f32::INFINITY;
                for i in 0..=n {
                    for j in 0..=(n - i) {
                        let (u, v) = (i as f32 / n as f32, j as f32 / n as f32);
                        best = best.min((p - (a + u * (b - a) + v * (c - a))).length());
                    }
                }
                assert!(got <= best + 1e-5 && got >= best - 4e-3, "triangle {a} {b} {c}, point {p}: {got} against brute force {best}");
            }
        }
    }
}
