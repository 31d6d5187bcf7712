//! The estimator's yardstick: captures path-traced by an independent renderer with known
//! material (`../shared/data/devset`, `devset2`), split once into a tuning half and a held-out
//! half, and the error figures the issue tracker and README quote (RMSE, share within 20 %).

use crate::brdf::Brdf;
use crate::error::{Error, Result};
use crate::estimate::{uncertainty, Estimate, ROUGHNESS_RANGE};
use crate::image::{Mask, RgbImage};
use crate::probe::{load_probe, Probe, ProbeLayout};
use std::path::{Path, PathBuf};

/// Which half of the dev captures a capture belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Half {
    /// Used while tuning the estimator: all of `devset` and the even draws of `devset2`.
    Tuned,
    /// Never looked at while tuning: the odd draws of `devset2`.
    HeldOut,
}

/// The split, fixed before tuning began: `devset2` draw NN is held out when NN is odd.
pub fn half_of(name: &str) -> Half {
    let draw = name.strip_prefix("dev2_").and_then(|r| r.get(..2)).and_then(|n| n.parse::<u32>().ok());
    match draw {
        Some(n) if n % 2 == 1 => Half::HeldOut,
        _ => Half::Tuned,
    }
}

/// One dev capture, read whole.
#[derive(Debug)]
pub struct DevCapture {
    /// Folder name, e.g. `dev2_07_torus_forest`.
    pub name: String,
    /// Folder.
    pub dir: PathBuf,
    /// Linear HDR exemplar.
    pub photo: RgbImage,
    /// Object mask.
    pub mask: Mask,
    /// Equirectangular probe, conventions.md orientation (yaw 0).
    pub probe: Probe,
    /// The material it was rendered with.
    pub truth: Brdf,
    /// Tuning or held-out half.
    pub half: Half,
}

/// Reads `truth.json` of a dev capture into the model's parameters.
pub fn read_truth(path: &Path) -> Result<Brdf> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::Io { path: path.to_path_buf(), what: "reading", source: e })?;
    let bad = |problem: String| Error::InvalidInput { path: path.to_path_buf(), problem };
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let num = |key: &str, x: &serde_json::Value| x.as_f64().map(|f| f as f32).ok_or_else(|| bad(format!("`{key}` is not a number")));
    let rd = v["diffuse_albedo"]
        .as_array()
        .filter(|a| a.len() == 3)
        .ok_or_else(|| bad("`diffuse_albedo` is not three numbers".into()))?;
    Ok(Brdf {
        diffuse_albedo: [num("diffuse_albedo", &rd[0])?, num("diffuse_albedo", &rd[1])?, num("diffuse_albedo", &rd[2])?],
        specular_albedo: num("specular_albedo", &v["specular_albedo"])?,
        roughness: num("roughness", &v["roughness"])?,
    })
}

/// Folders of `data/devset` and `data/devset2` under `shared` holding a `truth.json`, sorted.
pub fn capture_dirs(shared_data: &Path) -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = ["devset", "devset2"]
        .iter()
        .filter_map(|d| std::fs::read_dir(shared_data.join(d)).ok())
        .flat_map(|r| r.filter_map(|e| e.ok().map(|e| e.path())))
        .filter(|p| p.join("truth.json").is_file())
        .collect();
    dirs.sort();
    dirs
}

/// Reads one dev capture folder.
pub fn load(dir: &Path) -> Result<DevCapture> {
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let (probe, _) = load_probe(&dir.join("probe.exr"), ProbeLayout::Equirect { yaw_deg: 0.0 })?;
    Ok(DevCapture {
        photo: crate::io::read_radiance(&dir.join("exemplar.exr"))?,
        mask: crate::io::read_mask(&dir.join("mask.png"))?,
        probe,
        truth: read_truth(&dir.join("truth.json"))?,
        half: half_of(&name),
        dir: dir.to_path_buf(),
        name,
    })
}

/// Whether the estimate tells its user not to trust it: a parameter its 90 % interval leaves
/// poorly determined (`uncertainty::warnings`: an m interval wider than a factor of two, a rho_s
/// interval reaching 0) or no highlight seen; an estimate without intervals (the paper
/// method's) never does. The dev-set figures are also reported over the captures without such
/// a warning: what a user who heeds the warnings gets.
pub fn warns_poorly_determined(est: &Estimate) -> bool {
    !est.highlight_observed || est.uncertainty.as_ref().is_some_and(|u| !uncertainty::warnings(u, ROUGHNESS_RANGE).is_empty())
}

/// Error figures over a set of (estimate, truth) pairs: RMSE of rho_d (all channels pooled),
/// rho_s and m (absolute), and the share of captures whose m is within 20 % of the truth.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ErrorSummary {
    /// Captures counted.
    pub count: usize,
    /// RMSE of rho_d over every channel of every capture.
    pub rmse_diffuse: f32,
    /// RMSE of rho_s.
    pub rmse_specular: f32,
    /// RMSE of m.
    pub rmse_roughness: f32,
    /// Share of captures with |m - m_true| <= 0.2 m_true.
    pub roughness_within_20: f32,
}

impl ErrorSummary {
    /// Summarises `(estimate, truth)` pairs.
    pub fn of(pairs: &[(Brdf, Brdf)]) -> Self {
        if pairs.is_empty() {
            return Self::default();
        }
        let n = pairs.len() as f64;
        let (mut d, mut s, mut m, mut within) = (0f64, 0f64, 0f64, 0usize);
        for (e, t) in pairs {
            for k in 0..3 {
                d += ((e.diffuse_albedo[k] - t.diffuse_albedo[k]) as f64).powi(2);
            }
            s += ((e.specular_albedo - t.specular_albedo) as f64).powi(2);
            m += ((e.roughness - t.roughness) as f64).powi(2);
            within += usize::from((e.roughness - t.roughness).abs() <= 0.2 * t.roughness);
        }
        Self {
            count: pairs.len(),
            rmse_diffuse: (d / (3.0 * n)).sqrt() as f32,
            rmse_specular: (s / n).sqrt() as f32,
            rmse_roughness: (m / n).sqrt() as f32,
            roughness_within_20: within as f32 / pairs.len() as f32,
        }
    }
}

impl std::fmt::Display for ErrorSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "n {:>2}  RMSE rho_d {:.4}  rho_s {:.4}  m {:.4}  m within 20 % {:>3.0} %",
            self.count,
            self.rmse_diffuse,
            self.rmse_specular,
            self.rmse_roughness,
            100.0 * self.roughness_within_20
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_holds_out_the_odd_random_draws_only() {
        assert_eq!(half_of("dev_teapot_forest"), Half::Tuned);
        assert_eq!(half_of("dev2_00_teapot_apartment"), Half::Tuned);
        assert_eq!(half_of("dev2_35_blob2_hall"), Half::HeldOut);
        assert_eq!(half_of("dev2_07_torus_forest"), Half::HeldOut);
    }

    #[test]
    fn summary_matches_hand_computed_rmse() {
        let t = Brdf { diffuse_albedo: [0.5, 0.5, 0.5], specular_albedo: 0.04, roughness: 0.1 };
        let e1 = Brdf { diffuse_albedo: [0.53, 0.5, 0.5], specular_albedo: 0.05, roughness: 0.11 };
        let e2 = Brdf { diffuse_albedo: [0.5, 0.5, 0.5], specular_albedo: 0.04, roughness: 0.15 };
        let s = ErrorSummary::of(&[(e1, t), (e2, t)]);
        assert!((s.rmse_diffuse - (0.03f32 * 0.03 / 6.0).sqrt()).abs() < 1e-6);
        assert!((s.rmse_specular - (0.01f32 * 0.01 / 2.0).sqrt()).abs() < 1e-6);
        assert!((s.rmse_roughness - ((0.01f32 * 0.01 + 0.05 * 0.05) / 2.0).sqrt()).abs() < 1e-5);
        assert_eq!(s.roughness_within_20, 0.5);
    }
}
