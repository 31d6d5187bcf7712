//! Shading of one surface normal under the probe, seen by the orthographic camera
//! (view wo = +z, conventions.md): the diffuse convolution Cd and the two Schlick parts of the
//! specular convolution, so that radiance = rho_d * Cd + rho_s * Cs_A + Cs_B exactly.
//!
//! Bright texels are integrated at native resolution, supersampled when the lobe is narrower
//! than a texel; the smooth residual at the coarsest pyramid level that still resolves the
//! lobe. Each sample's weight is the BRDF times the cosine times its solid angle. The
//! microfacet lobe (D, G1 and how far it reaches) is the integrator's [`Lobe`]; when its tail
//! is heavy (GGX) the bright texels beyond the cut are added too, one sample each, and the
//! residual is integrated over the whole hemisphere, band by band ([`TAIL_SPACING`]): texels
//! coarser the farther their half vector lies from the normal, the core at the level that
//! resolves the lobe.

use super::envmap::{band_solid_angle, Environment, Level};
use crate::brdf::{schlick_parts, Lobe, MODEL_LOBE};
use crate::probe::{azimuth_sin_cos, direction_from, polar_sin_cos, Probe};
use glam::Vec3;
use std::f32::consts::PI;

/// Sample spacing for bright texels in incident direction, as a fraction of the lobe's core
/// slope (`Lobe::core_slope`, m for Beckmann: about 3 samples per lobe standard deviation,
/// which is sqrt(2) m in incident direction).
pub const SAMPLE_SPACING: f32 = 0.5;
/// Texel width for the smooth residual, as a fraction of the lobe's core slope
/// (`Lobe::core_slope`: m for Beckmann, about 1.4 samples per standard deviation: enough for a
/// band-limited integrand, checked against brute force in the tests).
pub const RESIDUAL_SPACING: f32 = 1.0;
/// Upper bound on per-axis supersampling of one texel.
pub const MAX_SUPERSAMPLE: usize = 16;
/// The diffuse convolution uses the coarsest level whose texels are at most this wide, radians.
pub const DIFFUSE_TEXEL_ANGLE: f32 = 0.1;
/// Heavy-tailed lobes (GGX): a residual texel is taken as one sample when its width in
/// half-vector angle (its width in incident direction, radians, over `2 wi . h`) is at most this
/// fraction of its half vector's angle from the normal; otherwise its four texels of the next
/// finer level are, down to the level that resolves the core. Where `D ~ tan^-4` (beyond a few
/// alpha) one sample at the centre of such a texel is off by at most (2/3) x 0.25^2 = 4 % of
/// its weight (the midpoint rule on `theta^-4`), in a tail that holds 1 / (1 + 16) of the lobe.
pub const TAIL_SPACING: f32 = 0.25;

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
    /// The residual of a heavy-tailed lobe, band by band over the whole hemisphere (`None` for
    /// Beckmann, whose residual is cut at `cos_cut` and summed at `level`).
    tail: Option<TailPlan>,
}

/// The residual pyramid from the plan's level (index 0 here) up to the coarsest level no wider
/// than [`DIFFUSE_TEXEL_ANGLE`], each texel with what deciding between it and its four finer
/// texels needs. Level `k` here is the environment's level `plan.level + k`, whose texel
/// `(c, r)` is the box filter of texels `(2c..2c+2, 2r..2r+2)` of level `k - 1`.
#[derive(Clone, Debug)]
struct TailPlan {
    levels: Vec<TailLevel>,
    /// The coarsest level's texels as coordinate arrays, for its batched lobe weights (every
    /// texel of it is visited for each normal).
    top_axes: TexelAxes,
}

#[derive(Clone, Debug)]
struct TailLevel {
    cols: usize,
    /// Each texel as one sample at its centre.
    texels: Vec<Sample>,
    /// Per texel: the texel is one sample for normals with `n . h <= accept_cos` (its half
    /// vector at least `half-vector width / TAIL_SPACING` from the normal).
    accept_cos: Vec<f32>,
    /// Sine of the texel's angular radius (half its diagonal): its whole area is below the
    /// horizon of `n` when `n . wi < -sin_radius`.
    sin_radius: f32,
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
        let residual_spacing = RESIDUAL_SPACING * core;
        // Coarsest residual level whose texels resolve the lobe; supersample when even the
        // native level is too coarse.
        // Never coarser than the diffuse level: wide lobes reach the horizon, where coarse texels
        // straddling it are integrated poorly.
        let level = self.env.levels.iter().rposition(|l| l.texel_angle <= residual_spacing.min(DIFFUSE_TEXEL_ANGLE)).unwrap_or(0);
        let lv = &self.env.levels[level];
        let supersample = ((lv.texel_angle / residual_spacing).ceil() as usize).clamp(1, MAX_SUPERSAMPLE);
        let tail = lobe.heavy_tail().then(|| self.tail_plan(level));
        let texels = if supersample == 1 && tail.is_none() {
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
            tail,
        }
    }

    /// The residual pyramid from level `finest` up to the coarsest level no wider than
    /// [`DIFFUSE_TEXEL_ANGLE`] (at least `finest`), prepared for [`SpecularPlan::tail_sum`].
    fn tail_plan(&self, finest: usize) -> TailPlan {
        let top = self.env.levels.iter().rposition(|l| l.texel_angle <= DIFFUSE_TEXEL_ANGLE).unwrap_or(0).max(finest);
        let levels: Vec<TailLevel> = self.env.levels[finest..=top]
            .iter()
            .map(|lv| {
                let mut texels = Vec::with_capacity(lv.dir.len());
                let mut accept_cos = Vec::with_capacity(lv.dir.len());
                for i in 0..lv.dir.len() {
                    let (h, fa, fb) = half_and_fresnel(lv.dir[i]);
                    texels.push(Sample { wi: lv.dir[i], h, power: (Vec3::from(lv.radiance[i]) * lv.solid_angle[i]).to_array(), fa, fb });
                    // |dh| <= |dwi| / (2 wi . h) for h = normalize(wi + wo).
                    let width_h = lv.texel_angle / (2.0 * lv.dir[i].dot(h)).max(1e-3);
                    accept_cos.push((width_h / TAIL_SPACING).min(PI).cos());
                }
                let sin_radius = (lv.texel_angle * std::f32::consts::FRAC_1_SQRT_2).min(0.5 * PI).sin();
                TailLevel { cols: lv.cols, texels, accept_cos, sin_radius }
            })
            .collect();
        let top_axes = levels.last().map(|l| TexelAxes::of(&l.texels)).unwrap_or_default();
        TailPlan { levels, top_axes }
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
    /// power gets, computed exactly as texel by texel. `lobe` is a constant at each call, so
    /// each lobe gets its own loop: without branches where [`Lobe::branchless_weights`] (the
    /// loop vectorises), else D only for the texels kept (`exp` does not vectorise, and most
    /// texels of the visited box lie beyond the cut, where it underflows on its slow path; the
    /// weights are the same).
    #[inline(always)]
    fn weights(&self, lobe: Lobe, n: Vec3, first: usize, cos_cut: f32, m: f32, out: &mut [f32]) {
        let len = out.len();
        let (hx, hy, hz) = (&self.hx[first..first + len], &self.hy[first..first + len], &self.hz[first..first + len]);
        let (wx, wy, wz) = (&self.wx[first..first + len], &self.wy[first..first + len], &self.wz[first..first + len]);
        for k in 0..len {
            // The same products and sums as Vec3::dot.
            let ndh = (n.x * hx[k]) + (n.y * hy[k]) + (n.z * hz[k]);
            let ndl = (n.x * wx[k]) + (n.y * wy[k]) + (n.z * wz[k]);
            let keep = ndh > cos_cut && ndl > 0.0;
            out[k] = if lobe.branchless_weights() {
                let w = lobe.d(ndh, m) * lobe.g1(ndl, m);
                if keep {
                    w
                } else {
                    0.0
                }
            } else if keep {
                lobe.d(ndh, m) * lobe.g1(ndl, m)
            } else {
                0.0
            };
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
/// `w x h` panorama, row by row (`s` at most [`MAX_SUPERSAMPLE`]). The sines and cosines of
/// each sub-row and sub-column are computed once (the same values as [`crate::probe::direction_of`] per
/// sample): on sharp lobes, where every shaded normal sub-samples the texels near its
/// mirror direction, they were a sixth of a render.
fn sub_samples(col: usize, row: usize, w: usize, h: usize, s: usize, yaw: f32) -> impl Iterator<Item = (Vec3, f32)> {
    let s = s.clamp(1, MAX_SUPERSAMPLE);
    let du = 1.0 / (w * s) as f32;
    let dv = 1.0 / (h * s) as f32;
    let mut azimuth = [(0.0f32, 0.0f32); MAX_SUPERSAMPLE];
    let mut polar = [((0.0f32, 0.0f32), 0.0f32); MAX_SUPERSAMPLE];
    for i in 0..s {
        azimuth[i] = azimuth_sin_cos(col as f32 / w as f32 + (i as f32 + 0.5) * du, yaw);
        let v0 = row as f32 / h as f32 + i as f32 * dv;
        polar[i] = (polar_sin_cos(v0 + 0.5 * dv), band_solid_angle(v0, v0 + dv, du));
    }
    (0..s * s).map(move |k| {
        let (i, j) = (k % s, k / s);
        (direction_from(polar[j].0, azimuth[i]), polar[j].1)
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
        if let Some(tail) = &self.tail {
            rest = self.tail_sum(tail, n);
        } else if self.supersample == 1 {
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

    /// The residual's part of the specular sum at normal `n` for a heavy-tailed lobe, over every
    /// texel above the horizon of `n`: from the coarsest level of `tail` down, each texel is one
    /// sample `power x D(n . h) G1(n . wi) x (fa, fb)` where its half vector lies far enough from
    /// `n` ([`TAIL_SPACING`]), else its four finer texels are visited; at the plan's level a
    /// texel that is still too near is split into `supersample^2` sub-samples. Each part of the
    /// sphere is counted once (the levels are exact box filters of one another).
    fn tail_sum(&self, tail: &TailPlan, n: Vec3) -> (Vec3, Vec3) {
        let mut rest = (Vec3::ZERO, Vec3::ZERO);
        let k_top = tail.levels.len() - 1;
        let count = tail.levels[k_top].texels.len();
        let mut weights = [0.0f32; WEIGHT_BATCH];
        let mut i0 = 0;
        while i0 < count {
            let i1 = (i0 + WEIGHT_BATCH).min(count);
            let w = &mut weights[..i1 - i0];
            match self.lobe {
                Lobe::Beckmann => tail.top_axes.weights(Lobe::Beckmann, n, i0, 0.0, self.m, w),
                Lobe::Ggx => tail.top_axes.weights(Lobe::Ggx, n, i0, 0.0, self.m, w),
            }
            for (i, &wk) in (i0..i1).zip(w.iter()) {
                self.tail_visit(tail, k_top, i, n, Some(wk), &mut rest);
            }
            i0 = i1;
        }
        rest
    }

    /// Adds texel `i` of level `k` of `tail` (or its finer texels) to `acc`, for normal `n`;
    /// `weight` is the texel's `D(n . h) G1(n . wi)` when already computed.
    fn tail_visit(&self, tail: &TailPlan, k: usize, i: usize, n: Vec3, weight: Option<f32>, acc: &mut (Vec3, Vec3)) {
        let tl = &tail.levels[k];
        let s = &tl.texels[i];
        if s.power == [0.0; 3] {
            // The probe is non-negative: the finer texels of a black texel are black.
            return;
        }
        let ndl = n.dot(s.wi);
        if ndl < -tl.sin_radius {
            return;
        }
        let ndh = n.dot(s.h);
        // The lobe weight, 0 where n . h <= 0 or n . wi <= 0 (as `TexelAxes::weights`).
        let lobe_weight = |ndh: f32, ndl: f32| if ndh > 0.0 && ndl > 0.0 { self.lobe.d(ndh, self.m) * self.lobe.g1(ndl, self.m) } else { 0.0 };
        let add = |acc: &mut (Vec3, Vec3), w: f32, power: Vec3, fa: f32, fb: f32| {
            if w != 0.0 {
                acc.0 += power * (w * fa);
                acc.1 += power * (w * fb);
            }
        };
        if ndh <= tl.accept_cos[i] || (k == 0 && self.supersample == 1) {
            add(acc, weight.unwrap_or_else(|| lobe_weight(ndh, ndl)), Vec3::from(s.power), s.fa, s.fb);
        } else if k == 0 {
            let env = &self.integrator.env;
            let lv = &env.levels[self.level];
            let l = Vec3::from(lv.radiance[i]);
            for (wi, sa) in sub_samples(i % lv.cols, i / lv.cols, lv.cols, lv.rows, self.supersample, env.yaw) {
                let (h, fa, fb) = half_and_fresnel(wi);
                add(acc, lobe_weight(n.dot(h), n.dot(wi)), l * sa, fa, fb);
            }
        } else {
            let (c, r) = (i % tl.cols, i / tl.cols);
            let fine = tail.levels[k - 1].cols;
            for j in [(2 * r) * fine + 2 * c, (2 * r) * fine + 2 * c + 1, (2 * r + 1) * fine + 2 * c, (2 * r + 1) * fine + 2 * c + 1] {
                self.tail_visit(tail, k - 1, j, n, None, acc);
            }
        }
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
    use crate::probe::direction_of;
    use std::path::Path;

    /// Bit for bit the samples of one `direction_of` and one `band_solid_angle` per sub-sample,
    /// row by row, for every supersampling factor, with a yaw and at the poles' rows.
    #[test]
    fn sub_samples_are_the_per_sample_directions_and_solid_angles() {
        let (w, h, yaw) = (64, 32, 0.7);
        for s in 1..=MAX_SUPERSAMPLE {
            for (col, row) in [(0, 0), (17, 9), (63, 31)] {
                let (du, dv) = (1.0 / (w * s) as f32, 1.0 / (h * s) as f32);
                let expected: Vec<(Vec3, f32)> = (0..s * s)
                    .map(|k| {
                        let (i, j) = (k % s, k / s);
                        let u = col as f32 / w as f32 + (i as f32 + 0.5) * du;
                        let v0 = row as f32 / h as f32 + j as f32 * dv;
                        (direction_of(u, v0 + 0.5 * dv, yaw), band_solid_angle(v0, v0 + dv, du))
                    })
                    .collect();
                let got: Vec<(Vec3, f32)> = sub_samples(col, row, w, h, s, yaw).collect();
                assert_eq!(got, expected, "s {s}, texel ({col}, {row})");
            }
        }
    }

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
    /// culling): the culling drops nothing the cut keeps, and the sum is the same. (A
    /// heavy-tailed lobe's residual is the banded [`SpecularPlan::tail_sum`] instead, tested
    /// against brute force in `tail_sum_matches_brute_force_over_the_native_probe`.)
    #[test]
    fn residual_sum_agrees_with_every_texel_summed_one_by_one() {
        let p = probe();
        for lobe in [Lobe::Beckmann] {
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

    /// A 256x128 sky (brighter towards the zenith, a ground half as bright, coloured wall bands
    /// with sharp edges) and a 5x5-texel "sun" at 15 times the sky in direction `sun`, dim
    /// enough to stay in the residual (no bright texels): what the banded tail integrates.
    fn residual_only_probe(sun: Vec3) -> Probe {
        crate::render::test_probes::banded_sky(sun, 5, [15.0, 14.0, 12.0])
    }

    /// Brute force: every native texel of `probe` split into `s x s` sub-samples, the full BRDF
    /// (`Brdf::specular_scale_with`, in the frame of `n`) times the cosine times the sub-sample's
    /// solid angle, summed in f64. Returns (Cs_A, Cs_B).
    fn brute_force_specular(probe: &Probe, lobe: Lobe, n: Vec3, m: f32, s: usize) -> ([f64; 3], [f64; 3]) {
        use rayon::prelude::*;
        let (w, h) = (probe.width(), probe.height());
        let inv = glam::Quat::from_rotation_arc(Vec3::Z, n).inverse();
        let wo_local = inv * WO;
        let f0 = crate::brdf::Brdf { diffuse_albedo: [0.0; 3], specular_albedo: 0.0, roughness: m };
        let f1 = crate::brdf::Brdf { specular_albedo: 1.0, ..f0 };
        (0..h)
            .into_par_iter()
            .map(|row| {
                let (mut a, mut b) = ([0f64; 3], [0f64; 3]);
                for col in 0..w {
                    let l = probe.image.get(col, row);
                    for j in 0..s {
                        let dv = 1.0 / (h * s) as f32;
                        let v0 = row as f32 / h as f32 + j as f32 * dv;
                        let sa = band_solid_angle(v0, v0 + dv, 1.0 / (w * s) as f32) as f64;
                        for i in 0..s {
                            let wi = direction_of((col as f32 + (i as f32 + 0.5) / s as f32) / w as f32, v0 + 0.5 * dv, probe.yaw);
                            let cos = n.dot(wi);
                            if cos <= 0.0 {
                                continue;
                            }
                            let wl = inv * wi;
                            let (s0, s1) = (f0.specular_scale_with(lobe, wl, wo_local) as f64, f1.specular_scale_with(lobe, wl, wo_local) as f64);
                            for k in 0..3 {
                                let e = l[k] as f64 * sa * cos as f64;
                                a[k] += e * (s1 - s0);
                                b[k] += e * s0;
                            }
                        }
                    }
                }
                (a, b)
            })
            .reduce(|| ([0f64; 3], [0f64; 3]), |x, y| (std::array::from_fn(|k| x.0[k] + y.0[k]), std::array::from_fn(|k| x.1[k] + y.1[k])))
    }

    /// GGX's banded residual ([`SpecularPlan::tail_sum`], the whole hemisphere) against the
    /// brute force over the native probe, at alpha 0.01, 0.05 and 0.2 and normals on the sun's
    /// highlight, beside it (1 and 2 alpha) and 60 and 80 degrees from it: Cs_A within 1 % of the
    /// normal's specular radiance and Cs_B within 2 %, the bounds of the Beckmann brute-force
    /// test (`tests/render.rs`).
    #[test]
    fn tail_sum_matches_brute_force_over_the_native_probe() {
        let sun = Vec3::new(0.6, 0.5, 0.62).normalize();
        let p = residual_only_probe(sun);
        let integ = Integrator::with_lobe(&p, Lobe::Ggx);
        assert!(integ.environment().bright.is_empty(), "the sun must stay in the residual");
        let h_sun = (sun + WO).normalize();
        let side = h_sun.cross(Vec3::Y).normalize();
        let towards_view = (WO - h_sun * h_sun.z).normalize();
        let (mut worst, mut failures) = (0.0f64, Vec::new());
        for (m, s) in [(0.01f32, 12usize), (0.05, 4), (0.2, 2)] {
            let plan = integ.specular_plan(m);
            assert!(plan.tail.is_some());
            let far = [60.0f32, 80.0].map(|d| {
                let (sn, cs) = d.to_radians().sin_cos();
                h_sun * cs + towards_view * sn
            });
            for n in [h_sun, (h_sun + side * m).normalize(), (h_sun + side * 2.0 * m).normalize(), far[0], far[1]] {
                assert!(n.z > 0.2, "{n} faces away from the view");
                let (a, b) = brute_force_specular(&p, Lobe::Ggx, n, m, s);
                let (ga, gb) = plan.eval(n);
                let total = (a[1] + b[1]).max(1e-3);
                let rel = |got: [f32; 3], want: [f64; 3], floor: f64| (0..3).map(|k| (got[k] as f64 - want[k]).abs() / want[k].abs().max(floor)).fold(0.0, f64::max);
                let (e_a, e_b) = (rel(ga, a, total), rel(gb, b, 0.05 * total));
                eprintln!("GGX m={m} n={n}: rel err Cs_A {e_a:.2e} Cs_B {e_b:.2e} (A={:.3e}, {:.0} deg from the highlight)", a[1], n.dot(h_sun).clamp(-1.0, 1.0).acos().to_degrees());
                if e_a >= 0.01 || e_b >= 0.02 {
                    failures.push(format!("m={m} n={n}: Cs_A {ga:?} against {a:?} ({e_a:.2e}), Cs_B {gb:?} against {b:?} ({e_b:.2e})"));
                }
                worst = worst.max(e_a);
            }
        }
        eprintln!("GGX banded residual: worst Cs_A relative error {worst:.2e}");
        assert!(failures.is_empty(), "{}", failures.join("\n"));
    }

    /// The same on the venice probe of the dev set (a sky with no texel 20 times its median:
    /// everything is residual), at normals of a 256 px sphere's pixels near its top, where the
    /// tail beyond 14 alpha (cut before the banded tail) sees the bright sky.
    #[test]
    fn tail_sum_matches_brute_force_on_the_venice_probe() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/devset/dev_sphere_venice/probe.exr");
        if !path.is_file() {
            eprintln!("skipped: {} is absent (../shared)", path.display());
            return;
        }
        let p = crate::probe::load_probe(&path, crate::probe::ProbeLayout::Equirect { yaw_deg: 0.0 }).expect("probe").0;
        let integ = Integrator::with_lobe(&p, Lobe::Ggx);
        let mut failures = Vec::new();
        for m in [0.03f32, 0.1] {
            let plan = integ.specular_plan(m);
            for (col, row) in [(123usize, 14usize), (106, 15), (128, 128), (60, 200)] {
                let (x, y) = ((col as f32 + 0.5) / 128.0 - 1.0, 1.0 - (row as f32 + 0.5) / 128.0);
                let n = Vec3::new(x, y, (1.0 - x * x - y * y).sqrt());
                let (a, b) = brute_force_specular(&p, Lobe::Ggx, n, m, 4);
                let (ga, gb) = plan.eval(n);
                let total = (a[1] + b[1]).max(1e-3);
                let rel = |got: [f32; 3], want: [f64; 3], floor: f64| (0..3).map(|k| (got[k] as f64 - want[k]).abs() / want[k].abs().max(floor)).fold(0.0, f64::max);
                let (e_a, e_b) = (rel(ga, a, total), rel(gb, b, 0.05 * total));
                eprintln!("venice GGX m={m} n={n}: rel err Cs_A {e_a:.2e} Cs_B {e_b:.2e} (A={:.3e})", a[1]);
                if e_a >= 0.01 || e_b >= 0.02 {
                    failures.push(format!("m={m} n={n}: Cs_A {ga:?} against {a:?} ({e_a:.2e}), Cs_B {gb:?} against {b:?} ({e_b:.2e})"));
                }
            }
        }
        assert!(failures.is_empty(), "{}", failures.join("\n"));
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
