//! The BRDF re-estimated with the mesostructure (issue 12 point 5, first part): the estimator
//! fits a smooth surface, so its roughness is the photo's *apparent* one, the microfacet lobe
//! widened by the mesostructure's slopes. On the flat master tile the mesostructure is known
//! up to its arrangement: the (resampled) exemplar's normals. This fits the microfacet
//! roughness m and the specular albedo rho_s (rho_d kept) so that the distribution of the
//! master tile's compressed luminance (`ln(1 + v / median)`, 64 quantiles) matches that of the
//! exemplar rendered flat, a comparison that does not depend on which pixel copied which.

use glam::Vec3;

use super::exemplar::MesoExemplar;
use super::source::ShadingTable;
use super::synthesis::{fitted_exemplar, synthesize, Mesostructure, SynthesisSettings};
use crate::brdf::Brdf;
use crate::error::{Error, Result};
use crate::image::{luminance, RgbImage};
use crate::render::Integrator;

/// Roughness values tried, the conventions.md range sampled geometrically; the best is refined
/// by a parabola through its neighbours' losses in log m (likewise rho_s).
pub const ROUGHNESS_GRID: [f32; 9] = [0.015, 0.022, 0.032, 0.046, 0.067, 0.097, 0.14, 0.2, 0.29];
/// Specular albedos tried for each roughness, geometric (ratio 1.45).
pub const SPECULAR_GRID: [f32; 11] = [0.004, 0.0058, 0.0084, 0.0122, 0.0177, 0.0257, 0.0372, 0.054, 0.078, 0.113, 0.164];
/// Quantiles compared.
const QUANTILES: usize = 64;

/// The fit and its loss surface.
#[derive(Clone, Debug)]
pub struct JointFit {
    /// The BRDF with the microfacet roughness and specular albedo fitted (rho_d as given).
    pub brdf: Brdf,
    /// `(m, rho_s, loss)` of every grid point: mean squared quantile difference.
    pub losses: Vec<(f32, f32, f32)>,
}

/// `QUANTILES` evenly spaced quantiles (mid-ranks) of `values`.
fn quantiles(mut values: Vec<f32>) -> Vec<f32> {
    values.sort_by(f32::total_cmp);
    (0..QUANTILES).map(|k| values[((k as f32 + 0.5) / QUANTILES as f32 * values.len() as f32) as usize % values.len()]).collect()
}

/// Fits m and rho_s of `brdf` to the `master_tile` (linear radiance, probe units) given the
/// mesostructure `exemplar` already resampled to the photo's scale (see module doc). Every 3rd
/// texel of the exemplar in each direction is rendered (about 50 thousand normals).
pub fn fit_microfacet_brdf(master_tile: &RgbImage, brdf: &Brdf, integrator: &Integrator, exemplar: &MesoExemplar) -> Result<JointFit> {
    let mut lum: Vec<f32> = master_tile.pixels.iter().map(|&p| luminance(p).max(0.0)).collect();
    if lum.is_empty() || lum.iter().any(|v| !v.is_finite()) {
        return Err(Error::Usage("joint BRDF fit: the master tile is empty or not finite".into()));
    }
    lum.sort_by(f32::total_cmp);
    let s = lum[lum.len() / 2];
    if s.is_nan() || s <= 0.0 {
        return Err(Error::Usage("joint BRDF fit: the master tile is black".into()));
    }
    let c = |v: f32| (v.max(0.0) / s).ln_1p();
    let photo = quantiles(master_tile.pixels.iter().map(|&p| c(luminance(p))).collect());
    let picks: Vec<(Vec3, f32)> = (0..exemplar.height)
        .step_by(3)
        .flat_map(|r| (0..exemplar.width).step_by(3).map(move |col| r * exemplar.width + col))
        .map(|i| (exemplar.normals[i], exemplar.occlusion[i]))
        .collect();
    let mut losses = Vec::with_capacity(ROUGHNESS_GRID.len() * SPECULAR_GRID.len());
    for &m in &ROUGHNESS_GRID {
        let table = ShadingTable::for_normals(integrator, m, picks.iter().map(|(n, _)| n));
        let bases: Vec<_> = picks.iter().map(|&(n, o)| (table.basis(n), o)).collect();
        for &rho_s in &SPECULAR_GRID {
            let rendered = quantiles(
                bases.iter().map(|(b, o)| c(luminance(b.radiance(brdf.diffuse_albedo, rho_s * o)))).collect(),
            );
            let loss = photo.iter().zip(&rendered).map(|(a, b)| (a - b).powi(2)).sum::<f32>() / QUANTILES as f32;
            losses.push((m, rho_s, if loss.is_finite() { loss } else { f32::INFINITY }));
        }
    }
    let ns = SPECULAR_GRID.len();
    let at = |i: usize, j: usize| losses[i * ns + j].2;
    let (bi, bj) = (0..losses.len()).map(|k| (k / ns, k % ns)).min_by(|a, b| at(a.0, a.1).total_cmp(&at(b.0, b.1))).unwrap_or((0, 0));
    if !at(bi, bj).is_finite() {
        return Err(Error::Usage("joint BRDF fit: no finite loss".into()));
    }
    // Along m: the best loss over rho_s at each m; along rho_s: at the best m.
    let best_over_s = |i: usize| (0..ns).map(|j| at(i, j)).fold(f32::INFINITY, f32::min);
    let m = refine(&ROUGHNESS_GRID, bi, best_over_s);
    let rho_s = refine(&SPECULAR_GRID, bj, |j| at(bi, j));
    Ok(JointFit { brdf: Brdf { roughness: m, specular_albedo: rho_s, ..*brdf }, losses })
}

/// The minimum of the parabola (in log of the grid value) through the losses at `grid[i - 1]`,
/// `grid[i]`, `grid[i + 1]`; `grid[i]` itself at the grid's ends or when the parabola opens
/// downwards. The grid is geometric, so log spacing is uniform.
fn refine(grid: &[f32], i: usize, loss: impl Fn(usize) -> f32) -> f32 {
    if i == 0 || i + 1 >= grid.len() {
        return grid[i];
    }
    let (a, b, c) = (loss(i - 1), loss(i), loss(i + 1));
    let curvature = a - 2.0 * b + c;
    if !(curvature > 0.0 && curvature.is_finite()) {
        return grid[i];
    }
    // Offset in units of the (local) log step, within half a step either way.
    let t = (0.5 * (a - c) / curvature).clamp(-0.5, 0.5);
    let step = if t < 0.0 { (grid[i] / grid[i - 1]).ln() } else { (grid[i + 1] / grid[i]).ln() };
    grid[i] * (t * step).exp()
}

/// A synthesis with the BRDF fitted together with it: synthesise with the estimator's
/// (apparent) `brdf` to measure the scale, fit the microfacet m and rho_s on the master tile
/// with the exemplar resampled to it ([`fit_microfacet_brdf`]), synthesise again with that BRDF.
/// (A second round changed m by under 1 % on `meso_devset`.) Returns the synthesis and the
/// microfacet BRDF; with `settings.joint_brdf` off, the plain synthesis and `None`.
pub fn synthesize_jointly(
    master_tile: &RgbImage,
    brdf: &Brdf,
    integrator: &Integrator,
    exemplar: &MesoExemplar,
    settings: &SynthesisSettings,
) -> Result<(Mesostructure, Option<Brdf>)> {
    let first = synthesize(master_tile, brdf, integrator, exemplar, settings)?;
    if !settings.joint_brdf {
        return Ok((first, None));
    }
    let fitted = fitted_exemplar(exemplar, &first.quality)?;
    let fit = fit_microfacet_brdf(master_tile, brdf, integrator, &fitted)?;
    let mut m = synthesize(master_tile, &fit.brdf, integrator, exemplar, settings)?;
    let (lo, hi) = (ROUGHNESS_GRID[0], ROUGHNESS_GRID[ROUGHNESS_GRID.len() - 1]);
    if fit.brdf.roughness <= lo || fit.brdf.roughness >= hi {
        m.warnings.push(format!(
            "the microfacet roughness fitted with exemplar '{}' stopped at the end of its range (m = {:.3}, range {lo}..{hi}; \
             the estimator's apparent m is {:.3}): the exemplar's slopes may not be the photo's",
            exemplar.name, fit.brdf.roughness, brdf.roughness
        ));
    }
    m.timings.source_ms += first.timings.source_ms;
    m.timings.matching_ms += first.timings.matching_ms;
    m.timings.candidates_ms += first.timings.candidates_ms;
    m.timings.orientation_ms += first.timings.orientation_ms;
    m.timings.large_ms += first.timings.large_ms;
    m.timings.quality_ms += first.timings.quality_ms;
    Ok((m, Some(fit.brdf)))
}
