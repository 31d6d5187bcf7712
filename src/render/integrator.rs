//! Shading of one surface normal under the probe, seen by the orthographic camera
//! (view wo = +z, conventions.md): the diffuse convolution Cd and the two Schlick parts of the
//! specular convolution, so that radiance = rho_d * Cd + rho_s * Cs_A + Cs_B exactly.
//!
//! Bright texels are integrated at native resolution, supersampled when the lobe is narrower
//! than a texel; the smooth residual at the coarsest pyramid level that still resolves the
//! lobe. Each sample's weight is the BRDF times the cosine times its solid angle. The
//! microfacet lobe (D, G1 and how far it reaches) is the integrator's [`Lobe`]; when its tail
//! is heavy (GGX) the bright texels beyond the cut are added too, one sample each.

use super::envmap::{band_solid_angle, Environment, Level};
use crate::brdf::{schlick_parts, Lobe, MODEL_LOBE};
use crate::probe::{direction_of, Probe};
use glam::Vec3;
use std::f32::consts::PI;

/// Sample spacing for bright texels in incident direction, as a fraction of the lobe's core
/// slope (`Lobe::core_slope`, m for Beckmann: about 3 samples per lobe standard deviation,
/// which is sqrt(2) m in incident direction).
pub const SAMPLE_SPACING: f32 = 0.5;
/// Texel width for the smooth residual, as a fraction of m (about 1.4 samples per standard
/// deviation: enough for a band-limited integrand, checked against brute force in the tests).
pub const RESIDUAL_SPACING: f32 = 1.0;
/// Upper bound on per-axis supersampling of one texel.
pub const MAX_SUPERSAMPLE: usize = 16;
/// The diffuse convolution uses the coarsest level whose texels are at most this wide, radians.
pub const DIFFUSE_TEXEL_ANGLE: f32 = 0.1;

const WO: Vec3 = Vec3::Z;

/// Radiance of one normal for unit parameters: `Cd` (rho_d = 1), `Cs_A` and `Cs_B` (Schlick's
/// affine parts), each linear RGB in the probe's units.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ShadingBasis {
    /// Diffuse convolution, per unit diffuse albedo.
    pub cd: [f32; 3],
    /// Specular part proportional to rho_s.
    pub cs_a: [f32; 3],
    /// Specular part independent of rho_s (the Fresnel tail).
    pub cs_b: [f32; 3],
}

impl ShadingBasis {
    /// Radiance `rho_d * Cd + rho_s * Cs_A + Cs_B`, linear RGB.
    #[inline]
    pub fn radiance(&self, rho_d: [f32; 3], rho_s: f32) -> [f32; 3] {
        std::array::from_fn(|k| rho_d[k] * self.cd[k] + rho_s * self.cs_a[k] + self.cs_b[k])
    }
}

/// Specular parts of one normal, with the bright texels' share of each.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SpecularSplit {
    /// Cs_A, all texels.
    pub cs_a: [f32; 3],
    /// Cs_B, all texels.
    pub cs_b: [f32; 3],
    /// The part of Cs_A due to the bright texels.
    pub bright_a: [f32; 3],
    /// The part of Cs_B due to the bright texels.
    pub bright_b: [f32; 3],
}

/// The probe prepared for shading normals; build once per probe, share across threads.
#[derive(Clone, Debug)]
pub struct Integrator {
    env: Environment,
    lobe: Lobe,
    native_cols: usize,
    native_rows: usize,
}

/// Everything that depends only on m, prepared once per roughness.
#[derive(Clone, Debug)]
pub struct SpecularPlan<'a> {
    integrator: &'a Integrator,
    m: f32,
    lobe: Lobe,
    cos_cut: f32,
    /// Maximum angle between incident direction and mirror direction that can contribute.
    wi_radius: f32,
    level: usize,
    supersample: usize,
    /// Per-texel sample of the chosen level (direction, half vector, solid angle x radiance,
    /// Schlick parts) when it is not supersampled: one record per texel, read in visiting order.
    texels: Vec<Sample>,
    /// The same texels' half vectors and directions as separate coordinate arrays, for the
    /// batched lobe weights ([`TexelAxes`]).
    axes: TexelAxes,
    /// Sub-samples of the bright texels: (direction, half vector, solid angle x radiance, fa, fb),
    /// grouped per texel with the texel's half vector and angular radius for culling.
    bright: Vec<BrightGroup>,
}

#[derive(Clone, Debug)]
struct BrightGroup {
    h: Vec3,
    cos_margin: f32,
    samples: Vec<Sample>,
    /// The whole texel as one sample at its centre, for normals beyond the margin when the
    /// lobe's tail is heavy (`Lobe::heavy_tail`).
    far: Sample,
}

#[derive(Clone, Copy, Debug)]
struct Sample {
    wi: Vec3,
    h: Vec3,
    /// Solid angle times radiance.
    power: [f32; 3],
    fa: f32,
    fb: f32,
}

impl Integrator {
    /// Prepares `probe` for shading with the model's lobe, [`MODEL_LOBE`].
    pub fn new(probe: &Probe) -> Self {
        Self::with_lobe(probe, MODEL_LOBE)
    }

    /// Prepares `probe` for shading with microfacet lobe `lobe`.
    pub fn with_lobe(probe: &Probe, lobe: Lobe) -> Self {
        Self { env: Environment::new(probe), lobe, native_cols: probe.width(), native_rows: probe.height() }
    }

    /// The microfacet lobe every specular plan of this integrator uses.
    pub fn lobe(&self) -> Lobe {
        self.lobe
    }

    /// The split probe (bright texels and residual pyramid).
    pub fn environment(&self) -> &Environment {
        &self.env
    }

    /// Diffuse convolution `Cd(n) = (1/pi) * integral L(wi) max(0, n . wi) dwi`, linear RGB.
    pub fn diffuse(&self, n: Vec3) -> [f32; 3] {
        let level = self
            .env
            .levels
            .iter()
            .rev()
            .find(|l| l.texel_angle <= DIFFUSE_TEXEL_ANGLE)
            .unwrap_or(&self.env.levels[0]);
        let mut acc = Vec3::ZERO;
        for i in 0..level.dir.len() {
            let c = n.dot(level.dir[i]);
            if c > 0.0 {
                acc += Vec3::from(level.radiance[i]) * (c * level.solid_angle[i]);
            }
        }
        for b in &self.env.bright {
            let c = n.dot(b.dir);
            if c > 0.0 {
                acc += Vec3::from(b.radiance) * (c * b.solid_angle);
            }
        }
        (acc / PI).to_array()
    }

    /// Prepares the specular convolution for roughness `m` of the integrator's lobe.
    pub fn specular_plan(&self, m: f32) -> SpecularPlan<'_> {
        let m = m.max(crate::brdf::MIN_ROUGHNESS);
        let lobe = self.lobe;
        let theta_cut = lobe.cut_tan(m).atan();
        let core = lobe.core_slope(m);
        let spacing = SAMPLE_SPACING * core;
        let residual_spacing = RESIDUAL_SPACING * m;
        // Coarsest residual level whose texels resolve the lobe; supersample when even the
        // native level is too coarse.
        // Never coarser than the diffuse level: wide lobes reach the horizon, where coarse texels
        // straddling it are integrated poorly.
        let level = self.env.levels.iter().rposition(|l| l.texel_angle <= residual_spacing.min(DIFFUSE_TEXEL_ANGLE)).unwrap_or(0);
        let lv = &self.env.levels[level];
        let supersample = ((lv.texel_angle / residual_spacing).ceil() as usize).clamp(1, MAX_SUPERSAMPLE);
        let texels = if supersample == 1 {
            (0..lv.dir.len())
                .map(|i| {
                    let (h, fa, fb) = half_and_fresnel(lv.dir[i]);
                    Sample { wi: lv.dir[i], h, power: (Vec3::from(lv.radiance[i]) * lv.solid_angle[i]).to_array(), fa, fb }
                })
                .collect()
        } else {
            Vec::new()
        };
        let (w, h) = (self.native_cols, self.native_rows);
        let native_angle = 2.0 * PI / w as f32;
        let s_bright = ((native_angle / spacing).ceil() as usize).clamp(1, MAX_SUPERSAMPLE);
        let bright = self
            .env
            .bright
            .iter()
            .map(|b| {
                let samples = sub_samples(b.col, b.row, w, h, s_bright, self.env.yaw)
                    .map(|(wi, sa)| {
                        let (hv, fa, fb) = half_and_fresnel(wi);
                        Sample { wi, h: hv, power: (Vec3::from(b.radiance) * sa).to_array(), fa, fb }
                    })
                    .collect::<Vec<_>>();
                let (hc, fa, fb) = half_and_fresnel(b.dir);
                // Largest angle between the texel's centre half vector and any sub-sample's.
                let spread = samples.iter().map(|s| s.h.dot(hc).clamp(-1.0, 1.0).acos()).fold(0.0f32, f32::max);
                let margin = (theta_cut + spread * 1.05 + 1e-4).min(PI);
                let power = samples.iter().fold(Vec3::ZERO, |acc, s| acc + Vec3::from(s.power)).to_array();
                let far = Sample { wi: b.dir, h: hc, power, fa, fb };
                BrightGroup { h: hc, cos_margin: margin.cos(), samples, far }
            })
            .collect();
        SpecularPlan {
            integrator: self,
            m,
            lobe,
            cos_cut: theta_cut.cos(),
            wi_radius: (2.2 * theta_cut).min(PI),
            level,
            supersample,
            axes: TexelAxes::of(&texels),
            texels,
            bright,
        }
    }
}

/// Texels whose lobe weights [`TexelAxes::weights`] computes at once.
const WEIGHT_BATCH: usize = 64;

/// Half vectors and directions of a level's texels, one array per coordinate.
#[derive(Clone, Debug, Default)]
struct TexelAxes {
    hx: Vec<f32>,
    hy: Vec<f32>,
    hz: Vec<f32>,
    wx: Vec<f32>,
    wy: Vec<f32>,
    wz: Vec<f32>,
}

impl TexelAxes {
    fn of(texels: &[Sample]) -> Self {
        Self {
            hx: texels.iter().map(|s| s.h.x).collect(),
            hy: texels.iter().map(|s| s.h.y).collect(),
            hz: texels.iter().map(|s| s.h.z).collect(),
            wx: texels.iter().map(|s| s.wi.x).collect(),
            wy: texels.iter().map(|s| s.wi.y).collect(),
            wz: texels.iter().map(|s| s.wi.z).collect(),
        }
    }

    /// `D(n . h) G1(n . wi)` of texels `first..first + out.len()` for normal `n` (0 where
    /// `n . h <= cos_cut` or the texel is below the horizon of `n`): the weight each texel's
    /// power gets, computed exactly as texel by texel, without branches. `lobe` is a constant at
    /// each call, so each lobe gets its own loop.
    #[inline(always)]
    fn weights(&self, lobe: Lobe, n: Vec3, first: usize, cos_cut: f32, m: f32, out: &mut [f32]) {
        let len = out.len();
        let (hx, hy, hz) = (&self.hx[first..first + len], &self.hy[first..first + len], &self.hz[first..first + len]);
        let (wx, wy, wz) = (&self.wx[first..first + len], &self.wy[first..first + len], &self.wz[first..first + len]);
        for k in 0..len {
            // The same products and sums as Vec3::dot.
            let ndh = (n.x * hx[k]) + (n.y * hy[k]) + (n.z * hz[k]);
            let ndl = (n.x * wx[k]) + (n.y * wy[k]) + (n.z * wz[k]);
            let w = lobe.d(ndh, m) * lobe.g1(ndl, m);
            out[k] = if ndh > cos_cut && ndl > 0.0 { w } else { 0.0 };
        }
    }
}

/// Half vector between `wi` and the view +z, and the Schlick parts at `wi . h`.
#[inline]
fn half_and_fresnel(wi: Vec3) -> (Vec3, f32, f32) {
    let h = (wi + WO).normalize_or_zero();
    let (fa, fb) = schlick_parts(wi.dot(h));
    (h, fa, fb)
}

/// Directions and solid angles of an s x s grid of sub-samples of texel (col, row) of a
/// `w x h` panorama.
fn sub_samples(col: usize, row: usize, w: usize, h: usize, s: usize, yaw: f32) -> impl Iterator<Item = (Vec3, f32)> {
    let du = 1.0 / (w * s) as f32;
    let dv = 1.0 / (h * s) as f32;
    (0..s * s).map(move |k| {
        let (i, j) = (k % s, k / s);
        let u = col as f32 / w as f32 + (i as f32 + 0.5) * du;
        let v0 = row as f32 / h as f32 + j as f32 * dv;
        (direction_of(u, v0 + 0.5 * dv, yaw), band_solid_angle(v0, v0 + dv, du))
    })
}

impl SpecularPlan<'_> {
    /// Roughness this plan integrates.
    pub fn roughness(&self) -> f32 {
        self.m
    }

    /// Specular parts `(Cs_A, Cs_B)` for unit normal `n` (camera frame), linear RGB.
    pub fn eval(&self, n: Vec3) -> ([f32; 3], [f32; 3]) {
        let s = self.eval_split(n);
        (s.cs_a, s.cs_b)
    }

    /// Specular parts for unit normal `n`, with the share of the bright texels (the dominant
    /// light) reported apart.
    pub fn eval_split(&self, n: Vec3) -> SpecularSplit {
        let ndv = n.z;
        if ndv <= 1e-4 {
            return SpecularSplit::default();
        }
        let g1v = self.lobe.g1(ndv, self.m);
        let scale = g1v / (4.0 * ndv);
        // Bright texels are not cut when the lobe's tail is heavy: near ones are sub-sampled,
        // far ones (beyond the margin) taken as one sample each.
        let heavy = self.lobe.heavy_tail();
        let bright_cut = if heavy { -1.0 } else { self.cos_cut };
        let add = |acc: &mut (Vec3, Vec3), cos_cut: f32, wi: Vec3, h: Vec3, power: Vec3, fa: f32, fb: f32| {
            let ndh = n.dot(h);
            if ndh <= cos_cut {
                return;
            }
            let ndl = n.dot(wi);
            if ndl <= 0.0 {
                return;
            }
            let w = self.lobe.d(ndh, self.m) * self.lobe.g1(ndl, self.m);
            acc.0 += power * (w * fa);
            acc.1 += power * (w * fb);
        };
        let mut bright = (Vec3::ZERO, Vec3::ZERO);
        let mut rest = (Vec3::ZERO, Vec3::ZERO);
        for g in &self.bright {
            if n.dot(g.h) <= g.cos_margin {
                if heavy {
                    let s = &g.far;
                    add(&mut bright, bright_cut, s.wi, s.h, Vec3::from(s.power), s.fa, s.fb);
                }
                continue;
            }
            for s in &g.samples {
                add(&mut bright, bright_cut, s.wi, s.h, Vec3::from(s.power), s.fa, s.fb);
            }
        }
        let env = &self.integrator.env;
        let lv: &Level = &env.levels[self.level];
        let mirror = 2.0 * ndv * n - WO;
        if self.supersample == 1 {
            rest = self.residual_sum(n, mirror);
        } else {
            let s = self.supersample;
            env.for_texels_near(lv, mirror, self.wi_radius, |i| {
                let l = Vec3::from(lv.radiance[i]);
                if l == Vec3::ZERO {
                    return;
                }
                let (col, row) = (i % lv.cols, i / lv.cols);
                for (wi, sa) in sub_samples(col, row, lv.cols, lv.rows, s, env.yaw) {
                    let (h, fa, fb) = half_and_fresnel(wi);
                    add(&mut rest, self.cos_cut, wi, h, l * sa, fa, fb);
                }
            });
        }
        SpecularSplit {
            cs_a: ((bright.0 + rest.0) * scale).to_array(),
            cs_b: ((bright.1 + rest.1) * scale).to_array(),
            bright_a: (bright.0 * scale).to_array(),
            bright_b: (bright.1 * scale).to_array(),
        }
    }

    /// The smooth residual's part of the specular sum at normal `n` (mirror direction `mirror`)
    /// when the level is not supersampled: the texels near the mirror direction, each
    /// `power x D(n . h) G1(n . wi) x (fa, fb)`, added in the order they are visited. The lobe
    /// weights of a run of texels are computed at once (a loop the compiler vectorises), then
    /// added in the texels' order: the same sum as texel by texel.
    fn residual_sum(&self, n: Vec3, mirror: Vec3) -> (Vec3, Vec3) {
        let env = &self.integrator.env;
        let lv: &Level = &env.levels[self.level];
        let mut rest = (Vec3::ZERO, Vec3::ZERO);
        let mut weights = [0.0f32; WEIGHT_BATCH];
        env.for_texel_runs_near(lv, mirror, self.wi_radius, |run| {
            let mut i0 = run.start;
            while i0 < run.end {
                let i1 = (i0 + WEIGHT_BATCH).min(run.end);
                let w = &mut weights[..i1 - i0];
                match self.lobe {
                    Lobe::Beckmann => self.axes.weights(Lobe::Beckmann, n, i0, self.cos_cut, self.m, w),
                    Lobe::Ggx => self.axes.weights(Lobe::Ggx, n, i0, self.cos_cut, self.m, w),
                }
                for (s, &wk) in self.texels[i0..i1].iter().zip(w.iter()) {
                    if wk != 0.0 {
                        let power = Vec3::from(s.power);
                        rest.0 += power * (wk * s.fa);
                        rest.1 += power * (wk * s.fb);
                    }
                }
                i0 = i1;
            }
        });
        rest
    }

    /// Full shading basis of normal `n`: the diffuse convolution plus this plan's specular parts.
    pub fn shade(&self, n: Vec3) -> ShadingBasis {
        let (cs_a, cs_b) = self.eval(n);
        ShadingBasis { cd: self.integrator.diffuse(n), cs_a, cs_b }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::RgbImage;
    use std::path::Path;

    /// A sky brighter towards the zenith, a coloured band and a small sun.
    fn probe() -> Probe {
        let (w, h) = (256usize, 128usize);
        let mut img = RgbImage::new(w, h);
        for row in 0..h {
            for col in 0..w {
                let d = direction_of((col as f32 + 0.5) / w as f32, (row as f32 + 0.5) / h as f32, 0.0);
                let band = if (col / 16) % 3 == 0 { 0.7 } else { 0.0 };
                *img.get_mut(col, row) = [0.4 + 0.5 * d.y.max(0.0) + band, 0.5 + 0.3 * d.y.abs(), 0.8 - 0.2 * d.x];
            }
        }
        *img.get_mut(150, 40) = [5e3, 4e3, 3e3];
        Probe::from_equirect(img, 0.3, Path::new("test")).expect("probe").0
    }

    /// The batched residual sum against every texel of the level, one by one in f64 (no
    /// culling): the culling drops nothing the cut keeps, and the sum is the same.
    #[test]
    fn residual_sum_agrees_with_every_texel_summed_one_by_one() {
        let p = probe();
        for lobe in [Lobe::Beckmann, Lobe::Ggx] {
            let integ = Integrator::with_lobe(&p, lobe);
            for m in [0.03f32, 0.08, 0.2] {
                let plan = integ.specular_plan(m);
                assert_eq!(plan.supersample, 1, "m = {m}: this test needs a level that is not supersampled");
                for n in [Vec3::Z, Vec3::new(0.3, -0.4, 0.866), Vec3::new(-0.7, 0.1, 0.5), Vec3::new(0.05, 0.95, 0.3), Vec3::new(0.9, 0.0, 0.2)] {
                    let n = n.normalize();
                    let mirror = 2.0 * n.z * n - WO;
                    let (a, b) = plan.residual_sum(n, mirror);
                    let (mut ra, mut rb) = ([0f64; 3], [0f64; 3]);
                    for s in &plan.texels {
                        let (ndh, ndl) = (n.dot(s.h), n.dot(s.wi));
                        if ndh <= plan.cos_cut || ndl <= 0.0 {
                            continue;
                        }
                        let w = (lobe.d(ndh, plan.m) * lobe.g1(ndl, plan.m)) as f64;
                        for k in 0..3 {
                            ra[k] += s.power[k] as f64 * w * s.fa as f64;
                            rb[k] += s.power[k] as f64 * w * s.fb as f64;
                        }
                    }
                    // f32 sums of thousands of terms against f64: 1e-4 of the specular part.
                    for k in 0..3 {
                        let tol = 1e-4 * (ra[k].abs() + rb[k].abs()) + 1e-9;
                        assert!((a[k] as f64 - ra[k]).abs() <= tol, "{lobe:?} m={m} n={n}: Cs_A part {} against {}", a[k], ra[k]);
                        assert!((b[k] as f64 - rb[k]).abs() <= tol, "{lobe:?} m={m} n={n}: Cs_B part {} against {}", b[k], rb[k]);
                    }
                }
            }
        }
    }

    /// Every texel within the radius of a direction is in one of the runs, each once; near the
    /// poles, across the panorama's seam and for radii wider than a row.
    #[test]
    fn texel_runs_cover_every_texel_near_a_direction_once() {
        let p = probe();
        let env = Environment::new(&p);
        for level in &env.levels[..3] {
            for centre in [Vec3::Z, Vec3::new(0.1, 0.99, 0.0), Vec3::new(0.0, -0.98, 0.2), Vec3::new(-0.6, 0.2, -0.77), Vec3::new(0.7, -0.3, 0.65)] {
                let centre = centre.normalize();
                for radius in [0.02f32, 0.2, 1.0] {
                    let mut seen = vec![0u32; level.dir.len()];
                    env.for_texel_runs_near(level, centre, radius, |run| {
                        assert!(run.start <= run.end && run.end <= level.dir.len());
                        assert_eq!(run.start / level.cols, (run.end - 1) / level.cols, "a run stays within a row");
                        run.for_each(|i| seen[i] += 1);
                    });
                    for (i, d) in level.dir.iter().enumerate() {
                        assert!(seen[i] <= 1, "texel {i} visited {} times", seen[i]);
                        if d.dot(centre).clamp(-1.0, 1.0).acos() <= radius {
                            assert_eq!(seen[i], 1, "texel {i} ({d}) within {radius} of {centre} not visited ({} x {})", level.cols, level.rows);
                        }
                    }
                }
            }
        }
    }
}
