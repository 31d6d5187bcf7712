//! Shape-agnostic BRDF estimation (paper section 3): from a prepared photo and a probe to
//! (rho_d, rho_s, m), by the paper's literal recipe (`paper`) or swatch's robust containment
//! fit (`robust`, the default). Knows nothing of files beyond naming them in errors.

pub mod init;
pub mod paper;
pub mod prepare;
pub mod robust;
pub mod warnings;

use crate::brdf::Brdf;
use crate::error::{Error, Result};
use crate::image::{Mask, RgbImage};
use crate::render::{diffuse_basis, specular_basis, AnalysisSphere, Integrator};
use glam::{Vec3, Vec4};
use prepare::{PrefilterParams, PreparedPhoto};
use rayon::prelude::*;
use robust::{PhotoCloud, RobustParams, SphereSamples};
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
        let (sphere_diameter, roughness_grid, refine, photo_points, anchor_starts) = match speed {
            Speed::Fast => (32, 7, 3, 1000, 2),
            Speed::Default => (44, 9, 5, 1500, 4),
            Speed::Accurate => (80, 16, 8, 4000, 8),
        };
        let robust = RobustParams {
            refine_evaluations: refine,
            max_photo_points: photo_points,
            anchor_starts,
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
    let (fits, highlight) = match settings.method {
        Method::Robust => robust_search(prepared, integrator, &sphere, &base_cd, &grid, diffuse_init, settings, &mut timings),
        Method::Paper => {
            let bases: Vec<_> = grid.par_iter().map(|&m| specular_basis(integrator, &sphere.normals, m)).collect();
            let peaks: Vec<_> = grid.iter().map(|&m| paper::peak_samples(integrator, m, &settings.paper)).collect();
            timings.insert("render".into(), ms_since(t));
            let t = Instant::now();
            let r = paper::estimate_paper(&prepared.pixels, &base_cd, &bases, &peaks, diffuse_init, &settings.paper)
                .map_err(|e| Error::Usage(format!("paper estimator: {e}")))?;
            timings.insert("fit".into(), ms_since(t));
            let fits = r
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
            (fits, true)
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
    let best = fits
        .iter()
        .min_by(|a, b| a.loss.total_cmp(&b.loss))
        .copied()
        .ok_or_else(|| Error::Usage("the roughness search evaluated nothing".into()))?;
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

/// Roughness values (nearest grid value) where several starts are fitted in full.
pub const ANCHOR_ROUGHNESS: [f32; 3] = [0.01, 0.04, 0.15];
/// Specular albedos of the anchor starts.
pub const START_SPECULAR_ANCHOR: [f32; 2] = [0.02, 0.08];
/// Sweeps of restarting fits from their neighbours' solutions, at most.
pub const PROPAGATION_SWEEPS: usize = 12;
/// Diffuse-albedo scales (of the diffuse-only fit) among the starts of each roughness fit.
pub const START_DIFFUSE_SCALES: [f32; 3] = [0.8, 0.9, 1.0];
/// Specular albedos among the starts of each roughness fit.
pub const START_SPECULAR: [f32; 4] = [0.01, 0.03, 0.06, 0.12];

/// Scales of the initial diffuse albedo tried before the diffuse-only fit.
pub const DIFFUSE_SCALE_RANGE: (f32, f32) = (0.2, 2.0);
/// Number of scales tried (log-spaced).
pub const DIFFUSE_SCALE_STEPS: usize = 16;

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
) -> (Vec<FitSample>, bool) {
    let params = &settings.robust;
    let cloud = PhotoCloud::new(&prepared.pixels, prepared.raw_noise_sqrt, params.max_photo_points);
    let init = |rho_d: [f32; 3], rho_s: f32| Vec4::new(rho_d[0], rho_d[1], rho_d[2], rho_s);
    let theta_of = |f: &FitSample| Vec4::new(f.diffuse_albedo[0], f.diffuse_albedo[1], f.diffuse_albedo[2], f.specular_albedo);

    // Model only what the scene needs: a diffuse-only fit first; no specular search unless the
    // photo is brighter than that fit can explain.
    let t = Instant::now();
    let lambert = SphereSamples::lambertian(sphere, base_cd, params);
    // The initialisation's brightness is unreliable (the photo's normals are unknown), and the
    // fit is local: scan the albedo's scale first, keeping its colour.
    let scan_start = (0..DIFFUSE_SCALE_STEPS)
        .map(|i| {
            let s = DIFFUSE_SCALE_RANGE.0 * (DIFFUSE_SCALE_RANGE.1 / DIFFUSE_SCALE_RANGE.0).powf(i as f32 / (DIFFUSE_SCALE_STEPS - 1) as f32);
            init(diffuse_init.map(|x| (x * s).min(1.0)), 0.0)
        })
        .map(|th| (robust::loss_at(&cloud, &lambert, th, params).0, th))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, th)| th)
        .unwrap_or(init(diffuse_init, 0.0));
    let diffuse_fit = robust::fit(&cloud, &lambert, scan_start, 0.0, params);
    let d = diffuse_fit.diffuse_albedo;
    let excess = robust::bright_excess(&cloud, &lambert, Vec4::new(d[0], d[1], d[2], 0.0), HIGHLIGHT_SIGMAS);
    timings.insert("highlight_check".into(), ms_since(t));
    if excess < HIGHLIGHT_FRACTION {
        let fit = FitSample { roughness: ROUGHNESS_RANGE.1, specular_albedo: 0.0, ..diffuse_fit };
        return (vec![fit], false);
    }

    let t = Instant::now();
    // Starts for a fit at one roughness: a small set scored by the loss alone (cheap), the
    // best one kept. The diffuse-only fit absorbed some specular, so its albedo may be high.
    let scored_start = |samples: &SphereSamples| -> Vec4 {
        let mut best = (f32::INFINITY, init(d, 0.04));
        for &scale in &START_DIFFUSE_SCALES {
            for &rho_s in &START_SPECULAR {
                let th = init(d.map(|x| x * scale), rho_s);
                let l = robust::loss_at(&cloud, samples, th, params).0;
                if l < best.0 {
                    best = (l, th);
                }
            }
        }
        best.1
    };
    let render_fit = |m: f32, from: Option<Vec4>| -> FitSample {
        let samples = SphereSamples::render(integrator, sphere, base_cd, m, params);
        let s0 = from.unwrap_or_else(|| scored_start(&samples));
        robust::fit(&cloud, &samples, s0, 1.0, params)
    };
    let grid_samples: Vec<SphereSamples> =
        grid.par_iter().map(|&m| SphereSamples::render(integrator, sphere, base_cd, m, params)).collect();
    let mut fits: Vec<FitSample> =
        grid_samples.par_iter().map(|s| robust::fit(&cloud, s, scored_start(s), 1.0, params)).collect();
    // At a few anchor roughness values, fit from several starts in full (the loss at a start
    // is a poor guide to its basin); the propagation below carries the winners along the grid.
    let anchors: Vec<usize> = ANCHOR_ROUGHNESS
        .iter()
        .map(|&a| (0..grid.len()).min_by(|&i, &j| (grid[i] / a).ln().abs().total_cmp(&(grid[j] / a).ln().abs())).unwrap_or(0))
        .collect();
    let jobs: Vec<(usize, Vec4)> = anchors
        .iter()
        .flat_map(|&k| {
            [d, diffuse_init, d.map(|x| 0.7 * x), diffuse_init.map(|x| 0.7 * x)]
                .into_iter()
                .flat_map(move |rd| START_SPECULAR_ANCHOR.into_iter().map(move |rs| (k, init(rd, rs))))
                .take(params.anchor_starts.max(1))
        })
        .collect();
    let anchor_fits: Vec<(usize, FitSample)> =
        jobs.par_iter().map(|&(k, th)| (k, robust::fit(&cloud, &grid_samples[k], th, 1.0, params))).collect();
    for (k, f) in anchor_fits {
        if f.loss < fits[k].loss {
            fits[k] = FitSample { iterations: fits[k].iterations + f.iterations, ..f };
        } else {
            fits[k].iterations += f.iterations;
        }
    }
    // Neighbouring roughness values have nearby albedos: a fit stuck in a poor basin is
    // restarted from a neighbour's solution when that scores better, until nothing improves.
    for _ in 0..PROPAGATION_SWEEPS {
        let improved: Vec<Option<FitSample>> = (0..fits.len())
            .into_par_iter()
            .map(|k| {
                let own = fits[k].loss;
                let cands = [k.checked_sub(1), (k + 1 < fits.len()).then_some(k + 1)];
                let best = cands
                    .iter()
                    .flatten()
                    .map(|&j| {
                        let th = theta_of(&fits[j]);
                        (robust::loss_at(&cloud, &grid_samples[k], th, params).0, th)
                    })
                    .filter(|(l, _)| *l < own)
                    .min_by(|a, b| a.0.total_cmp(&b.0))?;
                let f = robust::fit(&cloud, &grid_samples[k], best.1, 1.0, params);
                (f.loss < own).then_some(f)
            })
            .collect();
        if improved.iter().all(Option::is_none) {
            break;
        }
        for (k, f) in improved.into_iter().enumerate() {
            if let Some(f) = f {
                fits[k] = FitSample { iterations: fits[k].iterations + f.iterations, ..f };
            }
        }
    }
    timings.insert("grid".into(), ms_since(t));

    // Golden-section refinement on log m between the best grid value's neighbours.
    let t = Instant::now();
    let k = (0..fits.len()).min_by(|&a, &b| fits[a].loss.total_cmp(&fits[b].loss)).unwrap_or(0);
    let lo = grid[k.saturating_sub(1)].ln();
    let hi = grid[(k + 1).min(grid.len() - 1)].ln();
    let warm = theta_of(&fits[k]);
    let phi = 0.618_034f32;
    let (mut a, mut b) = (lo, hi);
    let mut c = b - phi * (b - a);
    let mut dd = a + phi * (b - a);
    let mut fc = render_fit(c.exp(), Some(warm));
    let mut fd = render_fit(dd.exp(), Some(warm));
    fits.push(fc);
    fits.push(fd);
    for _ in 2..params.refine_evaluations {
        if fc.loss < fd.loss {
            b = dd;
            dd = c;
            fd = fc;
            c = b - phi * (b - a);
            fc = render_fit(c.exp(), Some(theta_of(&fd)));
            fits.push(fc);
        } else {
            a = c;
            c = dd;
            fc = fd;
            dd = a + phi * (b - a);
            fd = render_fit(dd.exp(), Some(theta_of(&fc)));
            fits.push(fd);
        }
    }
    timings.insert("refine".into(), ms_since(t));
    (fits, true)
}
