//! Where the time of `swatch estimate` goes, per stage, for the `fast` and `default` settings:
//! on a 716x716 capture rendered by swatch (Table 3 row 2 on an ellipsoid under
//! `park_repaired.exr`, 2x2 box-filtered pixels, shot noise of 1000 photons at the median
//! pixel; the bundled sample probe without `../shared`) and on a 400x400 dev capture
//! (`dev_sphere_venice`, when `../shared` is there).
//!
//! `cargo bench --bench estimate_stages [-- [--runs N] [--write-capture DIR]]`: the median of
//! N runs (default 5) per stage, milliseconds of wall clock, files already read.
//! `--write-capture DIR` also writes the 716x716 capture as a capture folder (exemplar.exr,
//! mask.png, probe.exr, capture.toml), for timing the command itself.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;
use swatch::brdf::Brdf;
use swatch::estimate::{estimate, EstimatorSettings, Method, Speed};
use swatch::export::ExportedMaterial;
use swatch::image::{Mask, RgbImage};
use swatch::material::Material;
use swatch::probe::{load_probe, Probe, ProbeLayout};
use swatch::render::shapes::{render_shape, render_shape_supersampled, Shape};
use swatch::render::Integrator;

struct Scene {
    name: String,
    photo: RgbImage,
    mask: Mask,
    probe: Probe,
    /// The probe file and its yaw, for writing the scene as a capture folder.
    probe_file: PathBuf,
    yaw_deg: f32,
}

fn shared() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    p.is_dir().then_some(p)
}

/// Table 3 row 2 (rho_d 0.30/0.05/0.05, rho_s 0.06, m 0.05) on a `size` px ellipsoid.
fn rendered_scene(size: usize) -> Scene {
    let path = match shared() {
        Some(d) => d.join("hdri/park_repaired.exr"),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture/probe.exr"),
    };
    let (raw, _) = load_probe(&path, ProbeLayout::Equirect { yaw_deg: 0.0 }).expect("probe");
    // Sun behind the photographer's right shoulder, so the highlight sits on the front.
    let yaw = swatch::probe::yaw_placing_brightest_at(&raw.image, 150.0);
    let (probe, _) = load_probe(&path, ProbeLayout::Equirect { yaw_deg: yaw }).expect("probe");
    let truth = Brdf { diffuse_albedo: [0.30, 0.05, 0.05], specular_albedo: 0.06, roughness: 0.05 };
    let (mut photo, mask) = render_shape_supersampled(&Integrator::new(&probe), &truth, &Shape::named("ellipsoid").expect("shape"), size, 2);
    swatch::synth::add_shot_noise(&mut photo, &mask, 1000.0, 18);
    Scene { name: format!("rendered ellipsoid {size}x{size}"), photo, mask, probe, probe_file: path, yaw_deg: yaw }
}

fn dev_scene(name: &str) -> Option<Scene> {
    let dir = shared()?.join("devset").join(name);
    let cap = swatch::devset::load(&dir).ok()?;
    let (w, h) = (cap.photo.width, cap.photo.height);
    Some(Scene {
        name: format!("{name} {w}x{h}"),
        photo: cap.photo,
        mask: cap.mask,
        probe: cap.probe,
        probe_file: dir.join("probe.exr"),
        yaw_deg: 0.0,
    })
}

fn write_capture(scene: &Scene, dir: &Path) {
    std::fs::create_dir_all(dir).expect("capture folder");
    swatch::io::write_exr(&dir.join("exemplar.exr"), &scene.photo).expect("exemplar");
    swatch::io::write_mask_png(&dir.join("mask.png"), &scene.mask).expect("mask");
    std::fs::copy(&scene.probe_file, dir.join("probe.exr")).expect("probe");
    let toml = format!("[exemplar]\nroi = \"mask.png\"\n\n[probe]\nkind = \"equirect\"\nyaw_deg = {}\n", scene.yaw_deg);
    std::fs::write(dir.join("capture.toml"), toml).expect("capture.toml");
    println!("wrote the capture {} to {}", scene.name, dir.display());
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        0.0
    } else {
        v[v.len() / 2]
    }
}

/// CPU time of this process so far (all threads, user + system), seconds, from
/// /proc/self/stat (clock ticks of 10 ms); 0 where that file is missing.
fn cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the command name (which may hold spaces) start after the last ')'.
    let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line: 11 and 12 after the name (the state
    // is field 3).
    match (f.get(11).and_then(|x| x.parse::<f64>().ok()), f.get(12).and_then(|x| x.parse::<f64>().ok())) {
        (Some(u), Some(s)) => (u + s) / 100.0,
        _ => 0.0,
    }
}

/// One stage's wall clock and CPU time (all threads), milliseconds.
#[derive(Clone, Copy)]
struct Cost {
    wall_ms: f64,
    cpu_ms: f64,
}

/// A stage timer: wall clock and process CPU time since it started.
struct Timer(Instant, f64);

impl Timer {
    fn start() -> Self {
        Self(Instant::now(), cpu_s())
    }
    fn cost(&self) -> Cost {
        Cost { wall_ms: self.0.elapsed().as_secs_f64() * 1e3, cpu_ms: (cpu_s() - self.1) * 1e3 }
    }
}

/// Times one run of what `swatch estimate` computes after reading its files: the probe
/// prepared, the estimate, the preview sphere and the GGX export's check on that sphere, and
/// the estimate's own steps (wall clock only). Per stage, in milliseconds.
fn run_once(scene: &Scene, speed: Speed) -> (BTreeMap<String, Cost>, BTreeMap<String, f64>, usize) {
    let all = Timer::start();
    let t = Timer::start();
    let integrator = Integrator::new(&scene.probe);
    let mut stages = BTreeMap::new();
    stages.insert("1 probe prepared".to_string(), t.cost());
    let settings = EstimatorSettings::preset(Method::Robust, speed);
    let t = Timer::start();
    let est = estimate(&scene.photo, &scene.mask, None, &integrator, &settings, Path::new(&scene.name)).expect("estimate");
    stages.insert("2 estimate".to_string(), t.cost());
    let t = Timer::start();
    let size = swatch::package::preview_size(&scene.mask, swatch::package::PREVIEW_MAX_PX);
    let (sphere, sphere_mask) = render_shape(&integrator, &est.brdf, &Shape::Sphere { radius: 1.0 }, size);
    stages.insert("3 preview sphere".to_string(), t.cost());
    let t = Timer::start();
    let mut exports = ExportedMaterial::new(&Material::from_estimate(&est));
    exports.measure_on_sphere(&scene.probe, &sphere, &sphere_mask);
    stages.insert("4 GGX check on the sphere".to_string(), t.cost());
    stages.insert("5 all".to_string(), all.cost());
    let steps = est.timings_ms.iter().filter(|(k, _)| k.as_str() != "total").map(|(k, v)| (k.clone(), *v)).collect();
    (stages, steps, est.iterations)
}

fn main() {
    let mut runs = 5usize;
    let mut write_to: Option<PathBuf> = None;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--runs" => runs = it.next().and_then(|s| s.parse().ok()).unwrap_or(runs).max(1),
            "--write-capture" => write_to = it.next().map(PathBuf::from),
            _ => {}
        }
    }
    let big = rendered_scene(716);
    if let Some(dir) = &write_to {
        write_capture(&big, dir);
    }
    let mut scenes = vec![big];
    match dev_scene("dev_sphere_venice") {
        Some(s) => scenes.push(s),
        None => println!("no 400x400 dev capture (../shared/data/devset/dev_sphere_venice): timing the rendered capture only"),
    }
    for scene in &scenes {
        for speed in [Speed::Default, Speed::Fast] {
            let all: Vec<_> = (0..runs).map(|_| run_once(scene, speed)).collect();
            println!(
                "\n## {}, robust/{}, median of {runs} runs (load average {})",
                scene.name,
                format!("{speed:?}").to_lowercase(),
                std::fs::read_to_string("/proc/loadavg").unwrap_or_default().split_whitespace().take(3).collect::<Vec<_>>().join(" ")
            );
            println!("{:<34} {:>9} {:>9}", "stage", "wall ms", "CPU ms");
            for key in all[0].0.keys() {
                let wall = median(all.iter().filter_map(|r| r.0.get(key).map(|c| c.wall_ms)).collect());
                let cpu = median(all.iter().filter_map(|r| r.0.get(key).map(|c| c.cpu_ms)).collect());
                println!("{key:<34} {wall:>9.1} {cpu:>9.0}");
            }
            println!("estimate's steps (wall ms; `timings_ms` of material.json):");
            for key in all[0].1.keys() {
                let wall = median(all.iter().filter_map(|r| r.1.get(key).copied()).collect());
                println!("  {key:<32} {wall:>9.1}");
            }
            println!("  {:<32} {:>9}", "loss evaluations in fits", median(all.iter().map(|r| r.2 as f64).collect()));
        }
    }
}
