//! Shape-agnostic BRDF estimation (paper section 3): from a prepared photo and a probe to
//! (rho_d, rho_s, m), by the paper's literal recipe (`paper`) or swatch's robust containment
//! fit (`robust`, the default). Knows nothing of files beyond naming them in errors.

pub mod init;
pub mod paper;
pub mod prepare;
pub mod robust;
pub mod search;
pub mod uncertainty;
pub mod warnings;

use crate::brdf::Brdf;
use crate::error::{Error, Result};
use crate::image::{Mask, RgbImage};
use crate::render::{diffuse_basis, specular_basis, AnalysisSphere, Integrator};
use glam::{Vec3, Vec4};
use prepare::{PrefilterParams, PreparedPhoto};
use rayon::prelude::*;
use robust::{DepartureMode, ModelTerms, PhotoCloud, RobustParams, SphereSamples, Surface, SurfaceMode, EVIDENCE_SIGMAS};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// The roughness search range of the paper and conventions.md (Beckmann RMS slope).
pub const ROUGHNESS_RANGE: (f32, f32) = (0.005, 0.3);

/// Which estimator runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// swatch's containment fit (default).
    Robust,
    /// The paper's recipe read literally, for comparison.
    Paper,
}

/// Named speed settings trading time against error (see the benchmark).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Speed {
    /// Small analysis sphere, coarse roughness grid.
    Fast,
    /// The default balance.
    Default,
    /// Large analysis sphere, fine grid, more refinement.
    Accurate,
}

/// Everything that steers an estimate; serialised into material.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EstimatorSettings {
    /// Estimator.
    pub method: Method,
    /// Speed preset these values came from; none for `paper`, which ignores `--speed`.
    pub speed: Option<Speed>,
    /// Analysis-sphere diameter in pixels (its pixel count is about 0.785 d^2); `paper` reads
    /// `paper.sphere_diameter` (its preset copies it here).
    pub sphere_diameter: usize,
    /// Number of log-spaced roughness values over [0.005, 0.3]; `paper` reads
    /// `paper.roughness_values` (its preset copies it here).
    pub roughness_grid: usize,
    /// Photo prefilter.
    pub prefilter: PrefilterParams,
    /// Robust estimator tuning.
    pub robust: RobustParams,
    /// Literal recipe's open choices.
    pub paper: paper::PaperParams,
}

impl EstimatorSettings {
    /// Settings of a speed preset for `method`; `paper` takes everything from
    /// [`paper::PaperParams`] whatever `speed` says.
    pub fn preset(method: Method, speed: Speed) -> Self {
        if method == Method::Paper {
            let paper = paper::PaperParams::default();
            return Self {
                method,
                speed: None,
                sphere_diameter: paper.sphere_diameter,
                roughness_grid: paper.roughness_values,
                prefilter: PrefilterParams::default(),
                robust: RobustParams::default(),
                paper,
            };
        }
        let (sphere_diameter, roughness_grid, final_step, photo_points, anchor_starts) = match speed {
            Speed::Fast => (32, 9, 0.008, 600, 1),
            Speed::Default => (44, 13, 0.004, 1500, 2),
            Speed::Accurate => (80, 21, 0.002, 4000, 3),
        };
        // The triangle surface needs a sphere that resolves the lobe: on fast's 32 px one it
        // took m to 0.0144 for 0.05 (tests/estimate.rs, resolution) and rho_d 10 % low on the
        // sample; fast keeps the plane, and its single profile search.
        let surface = if speed == Speed::Fast { SurfaceMode::Plane } else { SurfaceMode::Auto };
        // Fast keeps the Huber threshold of 2 noise levels: at 1 its tuned-half m RMSE went
        // 0.0295 -> 0.0358 and its intervals held the truth on 75 % instead of 86 % (README).
        let huber_delta = if speed == Speed::Fast { 2.0 } else { RobustParams::default().huber_delta };
        let robust = RobustParams {
            final_step,
            max_photo_points: photo_points,
            anchor_starts,
            surface,
            huber_delta,
            ..RobustParams::default()
        };
        Self {
            method,
            speed: Some(speed),
            sphere_diameter,
            roughness_grid,
            prefilter: PrefilterParams::default(),
            robust,
            paper: paper::PaperParams::default(),
        }
    }
}

/// One fitted point of the roughness search.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitSample {
    /// Roughness m.
    pub roughness: f32,
    /// Fitted rho_d.
    pub diffuse_albedo: [f32; 3],
    /// Fitted rho_s.
    pub specular_albedo: f32,
    /// Loss at the fit (the method's own units).
    pub loss: f32,
    /// Iterations the fit took.
    pub iterations: usize,
}

/// Where the photo pixels for the diffuse initialisation came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Frontal {
    /// Left column, input pixels.
    pub x: usize,
    /// Top row.
    pub y: usize,
    /// Width.
    pub w: usize,
    /// Height.
    pub h: usize,
}

/// An estimate and everything a photographer or a test wants to know about it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Estimate {
    /// The estimated material.
    pub brdf: Brdf,
    /// The microfacet lobe it was estimated with (the integrator's).
    pub lobe: crate::brdf::Lobe,
    /// Loss per roughness value evaluated, sorted by roughness: `[m, loss]`.
    pub profile_loss: Vec<[f32; 2]>,
    /// Every fitted sample, in evaluation order.
    pub fits: Vec<FitSample>,
    /// Total optimiser iterations over all fits.
    pub iterations: usize,
    /// Problems a photographer can act on.
    pub warnings: Vec<String>,
    /// Whether the photo shows a highlight the diffuse model cannot explain.
    pub highlight_observed: bool,
    /// Starting diffuse albedo and how it was found.
    pub diffuse_init: [f32; 3],
    /// `"frontal"` or `"automatic"`.
    pub diffuse_init_strategy: String,
    /// Photo noise level after prefiltering (sqrt-radiance units).
    pub noise_sqrt: f32,
    /// Pixels the estimator used (after halving).
    pub photo_pixels: usize,
    /// Milliseconds per step.
    pub timings_ms: BTreeMap<String, f64>,
    /// 90 % intervals of the parameters (robust method only: calibrated for its loss).
    pub uncertainty: Option<uncertainty::Uncertainty>,
    /// Departures from the convex premise the fit modelled and why (robust method only).
    pub model_terms: Option<ModelTerms>,
}

/// `n` log-spaced roughness values covering [0.005, 0.3].
pub fn roughness_grid(n: usize) -> Vec<f32> {
    let (a, b) = (ROUGHNESS_RANGE.0.ln(), ROUGHNESS_RANGE.1.ln());
    let n = n.max(2);
    (0..n).map(|i| (a + (b - a) * i as f32 / (n - 1) as f32).exp()).collect()
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Estimates the material of the exemplar in `photo` (inside `mask`) lit by the probe behind
/// `integrator`. `photo_path` names the photo in errors.
pub fn estimate(
    photo: &RgbImage,
    mask: &Mask,
    frontal: Option<Frontal>,
    integrator: &Integrator,
    settings: &EstimatorSettings,
    photo_path: &Path,
) -> Result<Estimate> {
    let t0 = Instant::now();
    if let Some(f) = frontal {
        if f.w == 0 || f.h == 0 || f.x + f.w > photo.width || f.y + f.h > photo.height {
            return Err(Error::Usage(format!(
                "frontal window {},{},{},{} does not fit inside the {}x{} photo",
                f.x, f.y, f.w, f.h, photo.width, photo.height
            )));
        }
    }
    let prepared = prepare::prepare(photo, mask, &settings.prefilter, photo_path)?;
    let prefilter_ms = ms_since(t0);
    let mut est = estimate_prepared(&prepared, frontal, integrator, settings)?;
    est.timings_ms.insert("prefilter".into(), prefilter_ms);
    est.timings_ms.insert("total".into(), ms_since(t0));
    Ok(est)
}

/// Estimates the material from a photo already prepared by [`prepare::prepare`] (`frontal` in
/// the input photo's pixels, already checked against it).
pub fn estimate_prepared(
    prepared: &PreparedPhoto,
    frontal: Option<Frontal>,
    integrator: &Integrator,
    settings: &EstimatorSettings,
) -> Result<Estimate> {
    let mut timings = BTreeMap::new();
    let t0 = Instant::now();
    let t = Instant::now();
    let (diameter, grid) = match settings.method {
        Method::Robust => (settings.sphere_diameter, roughness_grid(settings.roughness_grid)),
        Method::Paper => (settings.paper.sphere_diameter, settings.paper.roughness_grid()),
    };
    let sphere = AnalysisSphere::new(diameter.max(8));
    let base_cd = diffuse_basis(integrator, &sphere.normals);
    let (diffuse_init, strategy) = match frontal {
        Some(f) => (init::from_frontal(&frontal_pixels(prepared, f), integrator.diffuse(Vec3::Z)), "frontal"),
        None => (init::automatic(&prepared.pixels, &base_cd), "automatic"),
    };
    timings.insert("diffuse".into(), ms_since(t));

    let mut warnings = warnings::photo_warnings(prepared);
    warnings.extend(warnings::probe_warnings(integrator));
    let t = Instant::now();
    let (fits, highlight, chosen, model_terms) = match settings.method {
        Method::Robust => {
            let (fits, highlight, chosen, terms) =
                robust_search(prepared, integrator, &sphere, &base_cd, &grid, diffuse_init, settings, &mut timings)?;
            (fits, highlight, chosen, Some(terms))
        }
        Method::Paper => {
            let bases: Vec<_> = grid.par_iter().map(|&m| specular_basis(integrator, &sphere.normals, m)).collect();
            let peaks: Vec<_> = grid.iter().map(|&m| paper::peak_samples(integrator, m, &settings.paper)).collect();
            timings.insert("render".into(), ms_since(t));
            let t = Instant::now();
            let r = paper::estimate_paper(&prepared.pixels, &base_cd, &bases, &peaks, diffuse_init, &settings.paper)
                .map_err(|e| Error::Usage(format!("paper estimator: {e}")))?;
            timings.insert("fit".into(), ms_since(t));
            let fits: Vec<FitSample> = r
                .per_roughness
                .iter()
                .map(|f| FitSample {
                    roughness: f.roughness,
                    diffuse_albedo: f.diffuse_albedo,
                    specular_albedo: f.specular_albedo,
                    loss: f.profile_loss,
                    iterations: f.alternations,
                })
                .collect();
            let chosen = (0..fits.len()).min_by(|&a, &b| fits[a].loss.total_cmp(&fits[b].loss)).unwrap_or(0);
            (fits, true, chosen, None)
        }
    };
    timings.insert("search".into(), ms_since(t));
    if !highlight {
        warnings.push(
            "no highlight in the region of interest: the photo shows no reflection of a bright light, so specular \
             albedo and roughness cannot be measured; swatch fitted a diffuse-only material (specular_albedo 0, \
             roughness set to the top of the range). Photograph the exemplar with the dominant light reflected in it."
                .into(),
        );
    }
    let best = fits.get(chosen).copied().ok_or_else(|| Error::Usage("the roughness search evaluated nothing".into()))?;
    let uncertainty = match (settings.method, highlight) {
        (Method::Robust, true) => uncertainty::from_profile(&fits, ROUGHNESS_RANGE),
        (Method::Robust, false) => Some(uncertainty::diffuse_only(&best, ROUGHNESS_RANGE)),
        (Method::Paper, _) => None,
    };
    if let (Some(u), true) = (&uncertainty, highlight) {
        warnings.extend(uncertainty::warnings(u, ROUGHNESS_RANGE));
    }
    let mut profile_loss: Vec<[f32; 2]> = fits.iter().map(|f| [f.roughness, f.loss]).collect();
    profile_loss.sort_by(|a, b| a[0].total_cmp(&b[0]));
    let brdf = Brdf {
        diffuse_albedo: best.diffuse_albedo.map(|x| x.clamp(0.0, 1.0)),
        specular_albedo: best.specular_albedo.clamp(0.0, 1.0),
        roughness: best.roughness.clamp(ROUGHNESS_RANGE.0, ROUGHNESS_RANGE.1),
    };
    timings.insert("total".into(), ms_since(t0));
    Ok(Estimate {
        brdf,
        lobe: integrator.lobe(),
        profile_loss,
        iterations: fits.iter().map(|f| f.iterations).sum(),
        fits,
        warnings,
        highlight_observed: highlight,
        diffuse_init,
        diffuse_init_strategy: strategy.into(),
        noise_sqrt: prepared.noise_sqrt,
        photo_pixels: prepared.pixels.len(),
        timings_ms: timings,
        uncertainty,
        model_terms,
    })
}

/// In-mask prepared pixels inside the frontal window (given in input pixels); all prepared
/// pixels of the window when the mask excludes it.
fn frontal_pixels(p: &PreparedPhoto, f: Frontal) -> Vec<[f32; 3]> {
    let s = p.scale;
    let (x0, y0) = (f.x / s, f.y / s);
    let (x1, y1) = (((f.x + f.w).div_ceil(s)).min(p.image.width), ((f.y + f.h).div_ceil(s)).min(p.image.height));
    let mut inside = Vec::new();
    let mut all = Vec::new();
    for y in y0..y1.max(y0 + 1).min(p.image.height) {
        for x in x0..x1.max(x0 + 1).min(p.image.width) {
            let i = y * p.image.width + x;
            all.push(p.image.pixels[i]);
            if p.mask.inside[i] {
                inside.push(p.image.pixels[i]);
            }
        }
    }
    if inside.is_empty() {
        all
    } else {
        inside
    }
}

/// Fraction of photo pixels a diffuse-only fit must leave unexplained, more than
/// `HIGHLIGHT_SIGMAS` noise levels too bright, before swatch believes there is a highlight.
pub const HIGHLIGHT_FRACTION: f32 = 0.002;
/// See [`HIGHLIGHT_FRACTION`].
pub const HIGHLIGHT_SIGMAS: f32 = 4.0;
/// Scales of the diffuse-only fit's albedo among which the least unexplained excess counts.
pub const HIGHLIGHT_SCALES: [f32; 4] = [1.0, 1.04, 1.08, 1.12];

/// Roughness values (nearest grid value) where the search starts from a coarse albedo scan.
pub const ANCHOR_ROUGHNESS: [f32; 3] = [0.01, 0.04, 0.15];
/// Scales of the initial diffuse albedo tried before the diffuse-only fit.
pub const DIFFUSE_SCALE_RANGE: (f32, f32) = (0.2, 2.0);
/// Number of scales tried (log-spaced).
pub const DIFFUSE_SCALE_STEPS: usize = 16;
/// First pattern-search step (log albedo) of a fit warm-started from a neighbour's solution.
pub const WARM_STEP: f32 = 0.03;
/// Final pattern-search step (log albedo) of the sweep along the grid, before polishing.
pub const SWEEP_FINAL_STEP: f32 = 0.02;
/// Rounds of restarting grid fits from their neighbours' solutions, at most.
pub const PROPAGATION_SWEEPS: usize = 3;
/// Grid points either side of the profile's minimum that propagation revisits.
pub const PROPAGATION_WINDOW: usize = 3;
/// First pattern-search step of the refit at the profile's vertex.
pub const REFINE_STEP: f32 = 0.02;
/// First pattern-search step of a fit from a coarse scan or the diffuse initialisation.
pub const COLD_STEP: f32 = 0.1;

/// Index of the lowest-loss fit among the grid's (0 when none).
fn lowest(fits: &[Option<search::AlbedoFit>]) -> usize {
    let loss_of = |k: usize| fits[k].map_or(f32::INFINITY, |f| f.loss);
    (0..fits.len()).min_by(|&a, &b| loss_of(a).total_cmp(&loss_of(b))).unwrap_or(0)
}

/// The albedo search of `params` starting with steps of `initial_step` (log units).
fn pattern_search(params: &RobustParams, initial_step: f32) -> search::PatternSearch {
    search::PatternSearch { initial_step, final_step: params.final_step, max_evaluations: params.max_evaluations }
}

/// The profile point of an albedo fit at roughness `m`.
fn fit_sample(m: f32, f: &search::AlbedoFit) -> FitSample {
    FitSample {
        roughness: m,
        diffuse_albedo: [f.theta.x, f.theta.y, f.theta.z],
        specular_albedo: f.theta.w,
        loss: f.loss,
        iterations: f.evaluations,
    }
}

#[allow(clippy::too_many_arguments)]
fn robust_search(
    prepared: &PreparedPhoto,
    integrator: &Integrator,
    sphere: &AnalysisSphere,
    base_cd: &[[f32; 3]],
    grid: &[f32],
    diffuse_init: [f32; 3],
    settings: &EstimatorSettings,
    timings: &mut BTreeMap<String, f64>,
) -> Result<(Vec<FitSample>, bool, usize, ModelTerms)> {
    use search::fit_albedos_from;
    let params = &settings.robust;
    let mut cloud = PhotoCloud::new(&prepared.pixels, prepared.raw_noise_sqrt, params.max_photo_points);
    let pattern = |initial_step: f32| pattern_search(params, initial_step);
    let sample = fit_sample;

    // Model only what the scene needs: a diffuse-only fit first; no specular search unless the
    // photo is brighter than that fit can explain.
    let t = Instant::now();
    let lambert = SphereSamples::lambertian(sphere, base_cd, params);
    // The initialisation's brightness is unreliable (the photo's normals are unknown): scan the
    // albedo's scale first, keeping its colour.
    let scan_start = (0..DIFFUSE_SCALE_STEPS)
        .map(|i| {
            let s = DIFFUSE_SCALE_RANGE.0 * (DIFFUSE_SCALE_RANGE.1 / DIFFUSE_SCALE_RANGE.0).powf(i as f32 / (DIFFUSE_SCALE_STEPS - 1) as f32);
            Vec4::new(diffuse_init[0] * s, diffuse_init[1] * s, diffuse_init[2] * s, 0.0).min(Vec4::ONE)
        })
        .map(|th| (robust::loss_at(&cloud, &lambert, th, params).0, th))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(l, th)| (th, Some(l)))
        .unwrap_or((Vec4::new(diffuse_init[0], diffuse_init[1], diffuse_init[2], 0.0), None));
    let diffuse_fit = fit_albedos_from(&cloud, &lambert, scan_start, 0.0, &pattern(COLD_STEP), params);
    let d = [diffuse_fit.theta.x, diffuse_fit.theta.y, diffuse_fit.theta.z];
    // A highlight is what no diffuse albedo explains: the least excess over slightly brighter
    // albedos than the fit (whose overall scale the photo pins only loosely).
    let excess = HIGHLIGHT_SCALES
        .iter()
        .map(|&k| robust::bright_excess(&cloud, &lambert, Vec4::new(d[0] * k, d[1] * k, d[2] * k, 0.0), HIGHLIGHT_SIGMAS))
        .fold(f32::INFINITY, f32::min);
    timings.insert("highlight_check".into(), ms_since(t));
    if excess < HIGHLIGHT_FRACTION {
        // Diffuse only; refitted with the departures its residuals show.
        let mut terms = ModelTerms::from_evidence(robust::departure_evidence(&cloud, &lambert, diffuse_fit.theta, EVIDENCE_SIGMAS, prepared)?, params.departures, params.evidence_fraction, params.surface);
        // A diffuse-only sphere's colours vary slowly: its fit keeps the plane.
        terms.surface = Some(Surface::Plane);
        let mut fit = diffuse_fit;
        if terms.any() {
            cloud.set_terms(terms.terms());
            fit = fit_albedos_from(&cloud, &lambert, (diffuse_fit.theta, None), 0.0, &pattern(WARM_STEP), params);
        }
        let fit = FitSample { specular_albedo: 0.0, ..sample(ROUGHNESS_RANGE.1, &fit) };
        return Ok((vec![fit], false, 0, terms));
    }

    let t = Instant::now();
    let grid_samples: Vec<SphereSamples> =
        grid.par_iter().map(|&m| SphereSamples::render(integrator, sphere, base_cd, m, params)).collect();
    timings.insert("render".into(), ms_since(t));
    // The evidence for a departure was calibrated on the best fit of a plane-surface search
    // without departures; the estimate, where the evidence shows none, is the search on the
    // surface the settings give the convex premise. That search comes first, and its own
    // evidence decides where it is clear: no departing region at all, or past the threshold.
    // Only in between is the plane search run for the evidence. On the 46 dev captures this
    // decided as the plane fit's evidence did (31 captures showed no region, 7 passed the
    // threshold; their plane evidence was at most 0.0045, at least 0.0127, threshold 0.008)
    // and every estimate was bit-identical to the plane-evidence-first search's.
    let evidence_of = |cloud: &PhotoCloud, p: &Profile| -> Result<(f32, f32)> {
        let best = p.fits[p.chosen];
        // The sphere at the estimate's m was rendered by the search already: the refitted
        // vertex's, or a grid point's.
        let rendered;
        let at_best = match (&p.vertex_samples, grid.iter().position(|&m| m == best.roughness)) {
            (Some(v), _) => v,
            (None, Some(j)) => &grid_samples[j],
            (None, None) => {
                rendered = SphereSamples::render(integrator, sphere, base_cd, best.roughness, params);
                &rendered
            }
        };
        let theta = Vec4::new(best.diffuse_albedo[0], best.diffuse_albedo[1], best.diffuse_albedo[2], best.specular_albedo);
        robust::departure_evidence(cloud, at_best, theta, EVIDENCE_SIGMAS, prepared)
    };
    let search = |cloud: &PhotoCloud| profile_search(cloud, &grid_samples, grid, d, integrator, sphere, base_cd, params);
    let t = Instant::now();
    let convex_surface = params.surface.surface(robust::Terms::default());
    // Every fit forgives departures in `always` mode: the convex search would be thrown away.
    let convex = if params.departures == DepartureMode::Always {
        None
    } else {
        cloud.set_surface(convex_surface);
        let p = search(&cloud);
        let evidence = evidence_of(&cloud, &p)?;
        Some((p, evidence))
    };
    timings.insert("grid".into(), ms_since(t));
    // Model only what the scene needs: the departures from the convex premise that the
    // evidence shows are forgiven, and the profile searched again.
    let t = Instant::now();
    let clear = |e: (f32, f32)| e == (0.0, 0.0) || e.0.max(e.1) > params.evidence_fraction;
    let (convex, evidence) = match convex {
        Some((p, e)) if convex_surface == Surface::Plane || params.departures == DepartureMode::Never || clear(e) => (Some(p), e),
        convex => {
            cloud.set_surface(Surface::Plane);
            let e = evidence_of(&cloud, &search(&cloud))?;
            (convex.map(|c| c.0), e)
        }
    };
    let terms = ModelTerms::from_evidence(evidence, params.departures, params.evidence_fraction, params.surface);
    let result = match convex {
        Some(p) if !terms.any() => p,
        _ => {
            cloud.set_terms(terms.terms());
            cloud.set_surface(terms.surface());
            search(&cloud)
        }
    };
    let (fits, chosen) = (result.fits, result.chosen);
    timings.insert("departures".into(), ms_since(t));
    Ok((fits, true, chosen, terms))
}

/// One profile search's result.
struct Profile {
    /// The fits over the grid and the refitted vertex.
    fits: Vec<FitSample>,
    /// Index of the estimate in `fits`.
    chosen: usize,
    /// The sphere rendered at the estimate's m when the estimate is the vertex.
    vertex_samples: Option<SphereSamples>,
}

/// The profile of the loss over the roughness grid, the albedos fitted at each m (starting
/// from the diffuse fit `d`), and the refitted parabola vertex.
#[allow(clippy::too_many_arguments)]
fn profile_search(
    cloud: &PhotoCloud,
    grid_samples: &[SphereSamples],
    grid: &[f32],
    d: [f32; 3],
    integrator: &Integrator,
    sphere: &AnalysisSphere,
    base_cd: &[[f32; 3]],
    params: &RobustParams,
) -> Profile {
    use search::{fit_albedos, fit_albedos_from, parabola_vertex, scan_starts, AlbedoFit, PatternSearch};
    let pattern = |initial_step: f32| pattern_search(params, initial_step);
    let sample = fit_sample;
    // Anchors: a coarse (diffuse scale, rho_s) scan, its best starts fitted in full.
    let mut anchors: Vec<usize> = ANCHOR_ROUGHNESS
        .iter()
        .map(|&a| (0..grid.len()).min_by(|&i, &j| (grid[i] / a).ln().abs().total_cmp(&(grid[j] / a).ln().abs())).unwrap_or(0))
        .collect();
    anchors.dedup();
    let anchor_fits: Vec<AlbedoFit> = anchors
        .par_iter()
        .map(|&k| {
            scan_starts(cloud, &grid_samples[k], d, params.anchor_starts, params)
                .into_iter()
                .map(|(l, th)| fit_albedos_from(cloud, &grid_samples[k], (th, Some(l)), 1.0, &pattern(COLD_STEP), params))
                .min_by(|a, b| a.loss.total_cmp(&b.loss))
                .expect("at least one start")
        })
        .collect();
    // Continuation along the grid outward from the best anchor, both ways: each roughness
    // starts from the best of its neighbour's solution and the anchors' solutions, at a coarse
    // tolerance; the lowest points of the profile are then polished.
    let coarse = PatternSearch { final_step: SWEEP_FINAL_STEP.max(params.final_step), ..pattern(WARM_STEP) };
    // The start and its loss (evaluated here, not again by the fit).
    let start_for = |k: usize, previous: Option<Vec4>| -> (Vec4, Option<f32>) {
        anchor_fits
            .iter()
            .map(|f| f.theta)
            .chain(previous)
            .map(|th| (robust::loss_at(cloud, &grid_samples[k], th, params).0, th))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(l, th)| (th, Some(l)))
            .unwrap_or((Vec4::new(d[0], d[1], d[2], 0.04), None))
    };
    let sweep = |order: Vec<usize>| -> Vec<(usize, AlbedoFit)> {
        let mut out = Vec::with_capacity(order.len());
        let mut previous: Option<Vec4> = None;
        for k in order {
            let f = fit_albedos_from(cloud, &grid_samples[k], start_for(k, previous), 1.0, &coarse, params);
            previous = Some(f.theta);
            out.push((k, f));
        }
        out
    };
    let n = grid.len();
    let a0 = (0..anchors.len()).min_by(|&i, &j| anchor_fits[i].loss.total_cmp(&anchor_fits[j].loss)).map(|i| anchors[i]).unwrap_or(0);
    let (up, down) = rayon::join(|| sweep((a0..n).collect()), || sweep((0..a0).rev().collect()));
    let mut best: Vec<Option<AlbedoFit>> = vec![None; n];
    let mut spent = vec![0usize; n];
    for (k, f) in up.into_iter().chain(down) {
        spent[k] += f.evaluations;
        best[k] = Some(f);
    }
    // A fit stuck in a poorer basin than its neighbour's is restarted from the neighbour's
    // solution, until no neighbour helps: the profile becomes the lower envelope of the basins,
    // whichever anchor the sweep came from.
    for _ in 0..PROPAGATION_SWEEPS {
        // Only around the profile's minimum, where the estimate and its interval are read.
        let k0 = lowest(&best);
        let window = k0.saturating_sub(PROPAGATION_WINDOW)..(k0 + PROPAGATION_WINDOW + 1).min(n);
        let improved: Vec<(usize, AlbedoFit)> = window
            .into_par_iter()
            .filter_map(|k| {
                let own = best[k]?;
                let (l, th) = [k.checked_sub(1), (k + 1 < n).then_some(k + 1)]
                    .into_iter()
                    .flatten()
                    .filter_map(|j| best[j])
                    .map(|f| (robust::loss_at(cloud, &grid_samples[k], f.theta, params).0, f.theta))
                    .min_by(|a, b| a.0.total_cmp(&b.0))?;
                if l >= own.loss {
                    return None;
                }
                let f = fit_albedos_from(cloud, &grid_samples[k], (th, Some(l)), 1.0, &coarse, params);
                (f.loss < own.loss).then_some((k, f))
            })
            .collect();
        if improved.is_empty() {
            break;
        }
        for (k, f) in improved {
            spent[k] += f.evaluations;
            best[k] = Some(f);
        }
    }
    // Polish the lowest point and its neighbours at full tolerance.
    let k0 = lowest(&best);
    let polish: Vec<usize> = (k0.saturating_sub(1)..=(k0 + 1).min(n - 1)).collect();
    let polished: Vec<(usize, AlbedoFit)> = polish
        .par_iter()
        .filter_map(|&k| best[k].map(|f| (k, fit_albedos_from(cloud, &grid_samples[k], (f.theta, Some(f.loss)), 1.0, &pattern(WARM_STEP * 0.5), params))))
        .collect();
    for (k, f) in polished {
        spent[k] += f.evaluations;
        if best[k].is_none_or(|b| f.loss < b.loss) {
            best[k] = Some(f);
        }
    }
    let mut fits: Vec<FitSample> = (0..n)
        .filter_map(|k| best[k].map(|f| FitSample { iterations: spent[k], ..sample(grid[k], &f) }))
        .collect();

    // m: the vertex of the parabola in log m through the lowest grid point and its neighbours,
    // with the albedos refitted there (the sphere rendered at that m).
    // The estimate is that refitted point even where its loss is a little above a grid
    // point's: choosing between them would make m jump.
    let k = (0..fits.len()).min_by(|&a, &b| fits[a].loss.total_cmp(&fits[b].loss)).unwrap_or(0);
    let mut chosen = k;
    let mut vertex_samples = None;
    if k > 0 && k + 1 < fits.len() {
        let x = [grid[k - 1].ln(), grid[k].ln(), grid[k + 1].ln()];
        let v = parabola_vertex(x, [fits[k - 1].loss, fits[k].loss, fits[k + 1].loss]);
        let m = v.exp();
        // Start from the albedos interpolated in log m between the bracketing grid fits.
        let (a, b) = if v < x[1] { (k - 1, k) } else { (k, k + 1) };
        let w = ((v - grid[a].ln()) / (grid[b].ln() - grid[a].ln())).clamp(0.0, 1.0);
        let theta = |f: &FitSample| Vec4::new(f.diffuse_albedo[0], f.diffuse_albedo[1], f.diffuse_albedo[2], f.specular_albedo);
        let from = theta(&fits[a]) * (1.0 - w) + theta(&fits[b]) * w;
        let samples = SphereSamples::render(integrator, sphere, base_cd, m, params);
        let f = fit_albedos(cloud, &samples, from, 1.0, &PatternSearch { final_step: params.final_step * 0.25, ..pattern(REFINE_STEP) }, params);
        fits.push(sample(m, &f));
        chosen = fits.len() - 1;
        vertex_samples = Some(samples);
    }
    Profile { fits, chosen, vertex_samples }
}
