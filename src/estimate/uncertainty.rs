//! How well the photo determines each parameter: intervals read off the profile of the loss
//! over roughness (albedos refitted at every m).
//!
//! The loss is a mean robust penalty in units of the photo's noise; on real captures model
//! error (interreflection, shadowing, the prefilter) dominates the noise, so the interval is the
//! set of m whose profile loss is within a calibrated fraction of the minimum,
//! `L(m) <= L_min (1 + PROFILE_TOLERANCE)`, the profile read piecewise linearly in log m. The
//! albedos' intervals are the range the refitted albedos take over that m interval, widened by
//! a relative floor. Both constants were calibrated on the tuned half of the dev captures so
//! that the 90 % intervals hold the truth (all five parameters at once) on 85 % of those
//! captures (`scripts/calibrate_uncertainty.py`, README), leaving room for the held-out half.

use super::FitSample;
use serde::{Deserialize, Serialize};

/// Relative rise of the profile loss above its minimum that bounds the 90 % interval of m
/// (calibrated: the true m lies inside on 89 % of the tuned dev captures).
pub const PROFILE_TOLERANCE: f32 = 0.2;
/// Relative half-width added to every albedo interval (the model error the profile does not
/// see: interreflection and shadowing bias rho_d by up to ~10 % on concave shapes).
pub const ALBEDO_FLOOR: f32 = 0.15;
/// Absolute half-width added to the specular albedo's interval.
pub const SPECULAR_FLOOR: f32 = 0.02;
/// An m interval wider than this ratio (high / low) is reported as poorly determined.
pub const MAX_ROUGHNESS_RATIO: f32 = 2.0;

/// A closed interval `[low, high]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Lower end.
    pub low: f32,
    /// Upper end.
    pub high: f32,
}

impl Interval {
    /// Whether `x` lies in the interval.
    pub fn contains(&self, x: f32) -> bool {
        self.low <= x && x <= self.high
    }

    fn widen(self, by: f32, lo: f32, hi: f32) -> Self {
        Self { low: (self.low - by).max(lo), high: (self.high + by).min(hi) }
    }
}

/// 90 % intervals of the estimated parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Uncertainty {
    /// Confidence level the intervals were calibrated for.
    pub level: f32,
    /// Per channel of rho_d.
    pub diffuse_albedo: [Interval; 3],
    /// rho_s.
    pub specular_albedo: Interval,
    /// m.
    pub roughness: Interval,
    /// How the intervals were obtained.
    pub method: String,
}

impl std::fmt::Display for Uncertainty {
    /// One line for the command line: `90 %: rho_d [a..b a..b a..b] rho_s a..b m a..b`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let d = &self.diffuse_albedo;
        write!(
            f,
            "{:.0} %: rho_d [{:.3}..{:.3} {:.3}..{:.3} {:.3}..{:.3}] rho_s {:.4}..{:.4} m {:.4}..{:.4}",
            100.0 * self.level,
            d[0].low, d[0].high, d[1].low, d[1].high, d[2].low, d[2].high,
            self.specular_albedo.low, self.specular_albedo.high, self.roughness.low, self.roughness.high
        )
    }
}

/// Intervals from the profile `fits` (any order; each a fit of the albedos at one m), within
/// the roughness `range`.
pub fn from_profile(fits: &[FitSample], range: (f32, f32)) -> Option<Uncertainty> {
    let mut pts: Vec<FitSample> = fits.iter().copied().filter(|f| f.loss.is_finite()).collect();
    pts.sort_by(|a, b| a.roughness.total_cmp(&b.roughness));
    pts.dedup_by(|a, b| (a.roughness - b.roughness).abs() < 1e-7);
    let k = (0..pts.len()).min_by(|&a, &b| pts[a].loss.total_cmp(&pts[b].loss))?;
    let limit = pts[k].loss.max(0.0) * (1.0 + PROFILE_TOLERANCE) + 1e-6;
    let mut lo = pts[k];
    let mut hi = pts[k];
    let mut inside = vec![pts[k]];
    // Walk outward until the profile crosses the limit; interpolate the crossing in log m.
    let crossing = |a: &FitSample, b: &FitSample| -> FitSample {
        let t = ((limit - a.loss) / (b.loss - a.loss)).clamp(0.0, 1.0);
        let lerp = |x: f32, y: f32| x + t * (y - x);
        FitSample {
            roughness: (lerp(a.roughness.ln(), b.roughness.ln())).exp(),
            diffuse_albedo: std::array::from_fn(|c| lerp(a.diffuse_albedo[c], b.diffuse_albedo[c])),
            specular_albedo: lerp(a.specular_albedo, b.specular_albedo),
            loss: limit,
            iterations: 0,
        }
    };
    let mut open_low = true;
    for j in (0..k).rev() {
        if pts[j].loss > limit {
            lo = crossing(&pts[j + 1], &pts[j]);
            inside.push(lo);
            open_low = false;
            break;
        }
        lo = pts[j];
        inside.push(lo);
    }
    let mut open_high = true;
    for j in k + 1..pts.len() {
        if pts[j].loss > limit {
            hi = crossing(&pts[j - 1], &pts[j]);
            inside.push(hi);
            open_high = false;
            break;
        }
        hi = pts[j];
        inside.push(hi);
    }
    let roughness = Interval {
        low: if open_low { range.0 } else { lo.roughness },
        high: if open_high { range.1 } else { hi.roughness },
    };
    let span = |f: &dyn Fn(&FitSample) -> f32| -> Interval {
        let (mut a, mut b) = (f32::INFINITY, f32::NEG_INFINITY);
        for p in &inside {
            a = a.min(f(p));
            b = b.max(f(p));
        }
        Interval { low: a, high: b }
    };
    let diffuse_albedo = std::array::from_fn(|c| {
        let s = span(&|p: &FitSample| p.diffuse_albedo[c]);
        s.widen(ALBEDO_FLOOR * s.high.max(0.0), 0.0, 1.0)
    });
    let s = span(&|p: &FitSample| p.specular_albedo);
    let specular_albedo = s.widen(ALBEDO_FLOOR * s.high.max(0.0) + SPECULAR_FLOOR, 0.0, 1.0);
    Some(Uncertainty {
        level: 0.9,
        diffuse_albedo,
        specular_albedo,
        roughness,
        method: format!(
            "profile of the loss over m, albedos refitted: m where loss <= min x (1 + {PROFILE_TOLERANCE}); albedos' \
             range over it, widened by {ALBEDO_FLOOR} relative (+{SPECULAR_FLOOR} for rho_s)"
        ),
    })
}

/// Intervals of a diffuse-only estimate (no highlight): the albedo's floor, rho_s at most the
/// floor, m anywhere in `range` (nothing in the photo measures it).
pub fn diffuse_only(fit: &FitSample, range: (f32, f32)) -> Uncertainty {
    let diffuse_albedo = fit.diffuse_albedo.map(|x| Interval { low: x, high: x }.widen(ALBEDO_FLOOR * x.max(0.0), 0.0, 1.0));
    Uncertainty {
        level: 0.9,
        diffuse_albedo,
        specular_albedo: Interval { low: 0.0, high: SPECULAR_FLOOR },
        roughness: Interval { low: range.0, high: range.1 },
        method: "diffuse-only fit: no highlight, so rho_s and m are not measured".into(),
    }
}

/// Warnings for parameters the photo determines poorly, saying why.
pub fn warnings(u: &Uncertainty, range: (f32, f32)) -> Vec<String> {
    let mut w = Vec::new();
    let r = u.roughness;
    if r.high > MAX_ROUGHNESS_RATIO * r.low {
        let why = if r.high >= range.1 * 0.999 && r.low <= range.0 * 1.001 {
            "the photo's colours fit every roughness about equally well (no resolved highlight)"
        } else if r.low <= range.0 * 1.001 {
            "sharp lobes down to the bottom of the range fit as well (a highlight a few pixels wide, averaged by the pixels)"
        } else if r.high >= range.1 * 0.999 {
            "rough lobes up to the top of the range fit as well (the highlight is faint against the diffuse)"
        } else {
            "the loss is nearly flat across that range"
        };
        w.push(format!(
            "roughness poorly determined: the 90 % interval is {:.4}..{:.4} (more than a factor of {MAX_ROUGHNESS_RATIO}) \
             because {why}; photograph the exemplar closer, with the dominant light reflected in a curved part",
            r.low, r.high
        ));
    }
    if u.specular_albedo.low <= 1e-3 {
        w.push(format!(
            "specular albedo poorly determined: its 90 % interval {:.4}..{:.4} reaches 0, so the photo may show no \
             specular reflection at all; photograph the exemplar with the dominant light reflected in it",
            u.specular_albedo.low, u.specular_albedo.high
        ));
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fit(m: f32, loss: f32, rho_s: f32) -> FitSample {
        FitSample { roughness: m, diffuse_albedo: [0.5, 0.4, 0.3], specular_albedo: rho_s, loss, iterations: 0 }
    }

    #[test]
    fn interval_of_a_parabolic_profile_is_where_it_crosses_the_limit() {
        // L = 1 + 4 (ln m - ln 0.05)^2 sampled finely: the crossing of 1 + tol is at
        // ln m = ln 0.05 +- sqrt(tol / 4).
        let fits: Vec<FitSample> = (0..200)
            .map(|i| {
                let m = 0.005f32 * (60.0f32).powf(i as f32 / 199.0);
                fit(m, 1.0 + 4.0 * (m / 0.05).ln().powi(2), 0.04)
            })
            .collect();
        let u = from_profile(&fits, (0.005, 0.3)).expect("profile");
        let half = (PROFILE_TOLERANCE / 4.0).sqrt();
        assert!((u.roughness.low.ln() - (0.05f32.ln() - half)).abs() < 0.01, "{:?}", u.roughness);
        assert!((u.roughness.high.ln() - (0.05f32.ln() + half)).abs() < 0.01, "{:?}", u.roughness);
        assert!(u.specular_albedo.contains(0.04));
        assert!(warnings(&u, (0.005, 0.3)).is_empty());
    }

    #[test]
    fn a_flat_profile_is_open_and_warned_about() {
        let fits: Vec<FitSample> = [0.005f32, 0.01, 0.03, 0.1, 0.3].iter().map(|&m| fit(m, 1.0, 0.0)).collect();
        let u = from_profile(&fits, (0.005, 0.3)).expect("profile");
        assert_eq!((u.roughness.low, u.roughness.high), (0.005, 0.3));
        let w = warnings(&u, (0.005, 0.3));
        assert!(w.iter().any(|s| s.contains("roughness poorly determined")), "{w:?}");
        assert!(w.iter().any(|s| s.contains("specular albedo poorly determined")), "{w:?}");
    }
}
