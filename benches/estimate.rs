//! Speed against error of the estimator, per scene and speed setting, beside the paper's
//! Table 3. `cargo bench --bench estimate [-- FILTER]`; scenes that need `../shared` are
//! skipped without it (the bundled sample probe stands in for the Table 3 grid).
//!
//! Scenes: the paper's Table 3 parameter grid rendered by swatch on an ellipsoid (shot noise,
//! 1000 photons at the median pixel), the dev set (an independent path tracer), and a
//! 716x716 exemplar for the timing target. Times are wall-clock on this machine, estimate
//! only (files already read), one run each after the probe is prepared.

use std::path::{Path, PathBuf};
use std::time::Instant;
use swatch::brdf::Brdf;
use swatch::estimate::{estimate, EstimatorSettings, Method, Speed};
use swatch::image::{Mask, RgbImage};
use swatch::probe::{load_probe, Probe, ProbeLayout};
use swatch::render::shapes::{render_shape_supersampled, Shape};
use swatch::render::Integrator;

/// Table 3 of the paper: ground truth and the paper's estimate, per row.
const TABLE3: [([f32; 3], f32, f32, [f32; 3], f32, f32); 9] = [
    ([0.30, 0.05, 0.05], 0.060, 0.01, [0.3019, 0.0535, 0.0522], 0.061, 0.01),
    ([0.30, 0.05, 0.05], 0.060, 0.05, [0.3070, 0.0549, 0.0539], 0.060, 0.05),
    ([0.30, 0.05, 0.05], 0.060, 0.10, [0.2886, 0.0407, 0.0386], 0.064, 0.10),
    ([0.50, 0.10, 0.10], 0.040, 0.01, [0.5061, 0.1026, 0.1032], 0.041, 0.01),
    ([0.50, 0.10, 0.10], 0.040, 0.05, [0.5110, 0.1059, 0.1062], 0.040, 0.05),
    ([0.50, 0.10, 0.10], 0.040, 0.10, [0.5260, 0.1185, 0.1180], 0.030, 0.07),
    ([0.70, 0.20, 0.20], 0.020, 0.01, [0.7204, 0.2128, 0.2117], 0.019, 0.01),
    ([0.70, 0.20, 0.20], 0.020, 0.05, [0.7152, 0.2086, 0.2081], 0.014, 0.015),
    ([0.70, 0.20, 0.20], 0.020, 0.10, [0.7265, 0.2137, 0.2148], 0.016, 0.07),
];

struct Scene {
    name: String,
    photo: RgbImage,
    mask: Mask,
    probe: Probe,
    truth: Brdf,
    /// The paper's own estimate for this row, when the scene is a Table 3 row.
    paper: Option<Brdf>,
}

fn shared() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    p.is_dir().then_some(p)
}

fn table3_scenes(size: usize, rows: usize) -> Vec<Scene> {
    let (path, label) = match shared() {
        Some(d) => (d.join("hdri/park_repaired.exr"), "park_repaired"),
        None => (Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture/probe.exr"), "sunset"),
    };
    let (raw, _) = load_probe(&path, ProbeLayout::Equirect { yaw_deg: 0.0 }).expect("probe");
    // Sun behind the photographer's right shoulder, so the highlight sits on the front.
    let yaw = swatch::probe::yaw_placing_brightest_at(&raw.image, 150.0);
    let (probe, _) = load_probe(&path, ProbeLayout::Equirect { yaw_deg: yaw }).expect("probe");
    let integ = Integrator::new(&probe);
    let shape = Shape::named("ellipsoid").expect("shape");
    TABLE3
        .iter()
        .take(rows)
        .enumerate()
        .map(|(i, &(rd, rs, m, prd, prs, pm))| {
            let truth = Brdf { diffuse_albedo: rd, specular_albedo: rs, roughness: m };
            // 2x2 samples per pixel: a box pixel filter, as a camera integrates.
            let (mut photo, mask) = render_shape_supersampled(&integ, &truth, &shape, size, 2);
            swatch::synth::add_shot_noise(&mut photo, &mask, 1000.0, 17 + i as u64);
            Scene {
                name: format!("table3 row {} ({label}, ellipsoid {size}px)", i + 1),
                photo,
                mask,
                probe: probe.clone(),
                truth,
                paper: Some(Brdf { diffuse_albedo: prd, specular_albedo: prs, roughness: pm }),
            }
        })
        .collect()
}

fn devset_scenes() -> Vec<Scene> {
    let Some(d) = shared() else { return Vec::new() };
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(d.join("devset"))
        .map(|r| r.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.join("truth.json").is_file()).collect())
        .unwrap_or_default();
    dirs.sort();
    dirs.iter()
        .map(|dir| {
            let t: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).expect("truth")).expect("json");
            let f = |v: &serde_json::Value| v.as_f64().unwrap_or(0.0) as f32;
            let rd = t["diffuse_albedo"].as_array().map(|a| [f(&a[0]), f(&a[1]), f(&a[2])]).unwrap_or([0.0; 3]);
            let truth = Brdf { diffuse_albedo: rd, specular_albedo: f(&t["specular_albedo"]), roughness: f(&t["roughness"]) };
            let (probe, _) = load_probe(&dir.join("probe.exr"), ProbeLayout::Equirect { yaw_deg: 0.0 }).expect("probe");
            Scene {
                name: dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
                photo: swatch::io::read_radiance(&dir.join("exemplar.exr")).expect("exemplar"),
                mask: swatch::io::read_mask(&dir.join("mask.png")).expect("mask"),
                probe,
                truth,
                paper: None,
            }
        })
        .collect()
}

/// Absolute errors: per-channel rho_d, rho_s, m.
fn errors(est: &Brdf, truth: &Brdf) -> ([f32; 3], f32, f32) {
    (
        std::array::from_fn(|k| (est.diffuse_albedo[k] - truth.diffuse_albedo[k]).abs()),
        (est.specular_albedo - truth.specular_albedo).abs(),
        (est.roughness - truth.roughness).abs(),
    )
}

fn fmt_err(e: &([f32; 3], f32, f32)) -> String {
    format!("{:.4} {:.4} {:.4} | {:.4} | {:.4}", e.0[0], e.0[1], e.0[2], e.1, e.2)
}

fn main() {
    let filter: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let settings = [
        (Method::Robust, Speed::Fast),
        (Method::Robust, Speed::Default),
        (Method::Robust, Speed::Accurate),
        (Method::Paper, Speed::Default),
    ];
    let mut scenes = table3_scenes(384, TABLE3.len());
    scenes.extend(devset_scenes());
    {
        let mut big = table3_scenes(716, 2);
        for s in &mut big {
            s.name = s.name.replace("table3", "timing 716x716,");
        }
        scenes.extend(big);
    }
    // Mean absolute errors per setting: (max-channel rho_d, rho_s, m, time, count), over the
    // Table 3 rows and over the dev set.
    let mut table3_sum = vec![(0f64, 0f64, 0f64, 0f64, 0usize); settings.len()];
    let mut devset_sum = vec![(0f64, 0f64, 0f64, 0f64, 0usize); settings.len()];
    let mut paper_sum = (0f64, 0f64, 0f64, 0usize);
    // On a terminal, a bar over the scenes x settings (stderr; the tables go to stdout).
    let chosen = scenes.iter().filter(|s| filter.as_ref().is_none_or(|f| s.name.contains(f.as_str()))).count();
    let pb = swatch::progress::bar((chosen * settings.len()) as u64, "scenes");
    for scene in &scenes {
        if filter.as_ref().is_some_and(|f| !scene.name.contains(f.as_str())) {
            continue;
        }
        let t = &scene.truth;
        pb.suspend(|| println!(
            "\n## {}  truth rho_d [{:.3} {:.3} {:.3}] rho_s {:.3} m {:.3}",
            scene.name, t.diffuse_albedo[0], t.diffuse_albedo[1], t.diffuse_albedo[2], t.specular_albedo, t.roughness
        ));
        pb.suspend(|| println!("{:<18} {:>8}  |d rho_d| r g b        | |d rho_s| | |d m|   estimate", "setting", "ms"));
        let integ = Integrator::new(&scene.probe);
        for (si, &(method, speed)) in settings.iter().enumerate() {
            pb.set_message(format!("{} {method:?}/{speed:?}", scene.name));
            let s = EstimatorSettings::preset(method, speed);
            let t0 = Instant::now();
            let r = estimate(&scene.photo, &scene.mask, None, &integ, &s, Path::new(&scene.name));
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            match r {
                Ok(est) => {
                    let e = errors(&est.brdf, t);
                    let b = &est.brdf;
                    pb.suspend(|| println!(
                        "{:<18} {:>8.0}  {}   [{:.3} {:.3} {:.3}] {:.4} {:.4}",
                        format!("{method:?}/{speed:?}").to_lowercase(),
                        ms,
                        fmt_err(&e),
                        b.diffuse_albedo[0],
                        b.diffuse_albedo[1],
                        b.diffuse_albedo[2],
                        b.specular_albedo,
                        b.roughness
                    ));
                    let bucket = if scene.name.starts_with("table3") {
                        Some(&mut table3_sum[si])
                    } else if scene.name.starts_with("dev_") {
                        Some(&mut devset_sum[si])
                    } else {
                        None
                    };
                    if let Some(a) = bucket {
                        a.0 += e.0.iter().cloned().fold(0.0, f32::max) as f64;
                        a.1 += e.1 as f64;
                        a.2 += e.2 as f64;
                        a.3 += ms;
                        a.4 += 1;
                    }
                }
                Err(err) => pb.suspend(|| println!("{:<18} failed: {err}", format!("{method:?}/{speed:?}"))),
            }
            pb.inc(1);
        }
        if let Some(p) = &scene.paper {
            let e = errors(p, t);
            pb.suspend(|| println!("{:<18} {:>8}  {}", "paper Table 3", "-", fmt_err(&e)));
            if !scene.name.starts_with("table3") {
                continue;
            }
            paper_sum.0 += e.0.iter().cloned().fold(0.0, f32::max) as f64;
            paper_sum.1 += e.1 as f64;
            paper_sum.2 += e.2 as f64;
            paper_sum.3 += 1;
        }
    }
    pb.finish_and_clear();
    let summary = |title: &str, sums: &[(f64, f64, f64, f64, usize)]| {
        if sums.iter().all(|a| a.4 == 0) {
            return;
        }
        println!("\n## {title}, mean absolute error");
        println!("{:<18} {:>8}  {:>14} {:>9} {:>9}", "setting", "mean ms", "max-ch rho_d", "rho_s", "m");
        for (si, &(method, speed)) in settings.iter().enumerate() {
            let a = sums[si];
            if a.4 > 0 {
                let n = a.4 as f64;
                println!(
                    "{:<18} {:>8.0}  {:>14.4} {:>9.4} {:>9.4}",
                    format!("{method:?}/{speed:?}").to_lowercase(),
                    a.3 / n,
                    a.0 / n,
                    a.1 / n,
                    a.2 / n
                );
            }
        }
    };
    summary("Dev set (independent path tracer)", &devset_sum);
    summary("Table 3 grid (swatch's renders)", &table3_sum);
    if paper_sum.3 > 0 {
        let n = paper_sum.3 as f64;
        println!("{:<18} {:>8}  {:>14.4} {:>9.4} {:>9.4}", "paper (its data)", "-", paper_sum.0 / n, paper_sum.1 / n, paper_sum.2 / n);
    }
}
