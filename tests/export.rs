//! The package's exports (material.gltf, material.usda, material.mtlx) checked by their real
//! consumers: the Khronos glTF-Validator, usd-core, MaterialX's Python package and Blender
//! (Cycles render of the glTF under the capture's probe against swatch's own sphere.exr). Each
//! consumer test skips with a message when its tool is missing (`scripts/setup.sh` installs
//! them under /opt/swatch-tools, or `SWATCH_TOOLS`). Also: the GGX fit against brute force,
//! and `swatch render` refusing a model it does not know.

use crate::util::scratch;
use glam::Vec3;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;
use swatch::brdf::{Brdf, Lobe};
use swatch::export::{self, ExportedMaterial};
use swatch::material::{fit_ggx, Material, MesostructureMaps};

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Where setup.sh puts the consumers' packages (npm gltf-validator, a Python venv).
fn tools_dir() -> PathBuf {
    std::env::var_os("SWATCH_TOOLS").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("/opt/swatch-tools"))
}

fn stdout_json(o: &Output, what: &str) -> serde_json::Value {
    assert!(o.status.success(), "{what} failed: {}\n{}", String::from_utf8_lossy(&o.stderr), String::from_utf8_lossy(&o.stdout));
    let text = String::from_utf8_lossy(&o.stdout);
    let line = text.lines().rev().find(|l| l.starts_with('{')).unwrap_or_else(|| panic!("{what} printed no JSON: {text}"));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{what}: {e}: {line}"))
}

fn json_file(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).expect("read")).expect("json")
}

/// The package `swatch process` makes of the bundled sample capture (once per test run).
fn sample_package() -> &'static Path {
    static PKG: OnceLock<PathBuf> = OnceLock::new();
    PKG.get_or_init(|| {
        let outbox = scratch("export_sample_outbox");
        let o = Command::new(env!("CARGO_BIN_EXE_swatch"))
            .args(["process", repo().join("tests/data/sample_capture").to_str().unwrap(), "--out", outbox.to_str().unwrap()])
            .output()
            .expect("run swatch");
        assert!(o.status.success(), "swatch process: {}", String::from_utf8_lossy(&o.stderr));
        outbox.join("sample_capture")
    })
}

/// A package folder holding only exports with mesostructure maps (a made-up normal map and
/// occlusion): the texture paths of every format.
fn textured_package() -> &'static Path {
    static PKG: OnceLock<PathBuf> = OnceLock::new();
    PKG.get_or_init(|| {
        let dir = scratch("export_textured");
        let n = 64u32;
        let normal = image::RgbImage::from_fn(n, n, |x, y| {
            let (sx, sy) = (((x as f32) * 0.3).sin() * 0.3, ((y as f32) * 0.2).cos() * 0.2);
            let v = Vec3::new(sx, sy, 1.0).normalize();
            image::Rgb([v.x, v.y, v.z].map(|c| ((c + 1.0) * 0.5 * 255.0).round() as u8))
        });
        normal.save(dir.join("normal.png")).expect("normal.png");
        let occ = swatch::image::RgbImage::from_pixels(
            n as usize,
            n as usize,
            (0..n * n).map(|i| [0.5 + 0.5 * ((i % n) as f32 / n as f32); 3]).collect(),
        );
        swatch::io::write_exr(&dir.join("specular_occlusion.exr"), &occ).expect("occlusion exr");
        let brdf = Brdf { diffuse_albedo: [0.3, 0.2, 0.1], specular_albedo: 0.05, roughness: 0.08 };
        let micro = Brdf { specular_albedo: 0.06, roughness: 0.06, ..brdf };
        let material = Material { lobe: Lobe::Beckmann, brdf, uncertainty: None, maps: Some(MesostructureMaps::in_package(n as usize, micro)) };
        let exported = ExportedMaterial::new(&material);
        assert_eq!(exported.brdf, micro, "with maps the exports carry the microfacet BRDF");
        export::write_all(&dir, &exported, "textured test").expect("exports");
        std::fs::write(dir.join("exports.json"), serde_json::to_string(&exported).unwrap()).unwrap();
        dir
    })
}

fn exports_of(pkg: &Path) -> serde_json::Value {
    if pkg.join("material.json").is_file() {
        json_file(&pkg.join("material.json"))["exports"].clone()
    } else {
        json_file(&pkg.join("exports.json"))
    }
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

// ---- the GGX fit -------------------------------------------------------------------------

/// Brute-force reference of the fit's objective: `f_spec cos(theta_i)` of the two lobes
/// through `Brdf::specular_scale_with` on a uniform grid of light directions (cos(theta),
/// phi), views at the midpoints of cos^2(theta_o); relative squared L2 distance.
fn brute_force_error(m: f32, rho_s: f32, alpha: f32) -> f64 {
    let (nv, nc, np) = (16, 320, 320);
    let b = Brdf { diffuse_albedo: [0.0; 3], specular_albedo: rho_s, roughness: m };
    let g = Brdf { roughness: alpha, ..b };
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for iv in 0..nv {
        let c = (((iv as f64 + 0.5) / nv as f64).sqrt()) as f32;
        let wo = Vec3::new((1.0 - c * c).sqrt(), 0.0, c);
        for ic in 0..nc {
            let ci = (ic as f32 + 0.5) / nc as f32;
            for ip in 0..np {
                let phi = (ip as f32 + 0.5) / np as f32 * std::f32::consts::TAU;
                let si = (1.0 - ci * ci).sqrt();
                let wi = Vec3::new(si * phi.cos(), si * phi.sin(), ci);
                let fb = b.specular_scale_with(Lobe::Beckmann, wi, wo) as f64 * ci as f64;
                let fg = g.specular_scale_with(Lobe::Ggx, wi, wo) as f64 * ci as f64;
                num += (fg - fb).powi(2);
                den += fb * fb;
            }
        }
    }
    num / den
}

#[test]
fn ggx_fit_is_the_minimum_of_the_brute_force_objective() {
    let (m, rho_s) = (0.15, 0.04);
    let fit = fit_ggx(Lobe::Beckmann, m, rho_s);
    let at_fit = brute_force_error(m, rho_s, fit.alpha);
    eprintln!(
        "m {m}: alpha {:.4} (x{:.3}), relative RMS {:.4} (brute force {:.4}), with alpha = m {:.4} (brute force {:.4})",
        fit.alpha,
        fit.alpha / m,
        fit.relative_rms_error,
        at_fit.sqrt(),
        fit.relative_rms_error_alpha_equals_m,
        brute_force_error(m, rho_s, m).sqrt()
    );
    for k in [0.95f32, 1.05] {
        let e = brute_force_error(m, rho_s, fit.alpha * k);
        assert!(e > at_fit, "brute force: alpha x {k} ({e:.5}) beats the fit ({at_fit:.5})");
    }
    let rel = (fit.relative_rms_error as f64 - at_fit.sqrt()).abs() / at_fit.sqrt();
    assert!(rel < 0.03, "fit's own error {} vs brute force {}", fit.relative_rms_error, at_fit.sqrt());
    assert!(fit.relative_rms_error < fit.relative_rms_error_alpha_equals_m);
    assert!((fit.perceptual_roughness - fit.alpha.sqrt()).abs() < 1e-6);
}

#[test]
fn ggx_fit_over_the_roughness_range_is_finite_and_ggx_is_kept() {
    for m in [0.005f32, 0.02, 0.05, 0.1, 0.3] {
        let fit = fit_ggx(Lobe::Beckmann, m, 0.04);
        eprintln!("m {m}: alpha {:.4} (x{:.3}), relative RMS {:.3} (alpha = m: {:.3})", fit.alpha, fit.alpha / m, fit.relative_rms_error, fit.relative_rms_error_alpha_equals_m);
        assert!(fit.alpha.is_finite() && fit.alpha > m / 4.0 && fit.alpha < 4.0 * m, "{fit:?}");
        assert!(fit.relative_rms_error.is_finite() && fit.relative_rms_error <= fit.relative_rms_error_alpha_equals_m + 1e-6);
    }
    let same = fit_ggx(Lobe::Ggx, 0.1, 0.04);
    assert_eq!((same.alpha, same.relative_rms_error), (0.1, 0.0));
}

// ---- glTF-Validator ------------------------------------------------------------------------

fn gltf_validator() -> Option<PathBuf> {
    let modules = tools_dir().join("node_modules");
    let ok = modules.join("gltf-validator").is_dir() && Command::new("node").arg("--version").output().is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!("skipped: the Khronos glTF-Validator is missing (node and npm gltf-validator under {}; run scripts/setup.sh)", modules.display());
    }
    ok.then_some(modules)
}

fn validate_gltf(modules: &Path, file: &Path) -> serde_json::Value {
    let o = Command::new("node")
        .arg(repo().join("scripts/consumers/gltf_validate.js"))
        .arg(file)
        .env("NODE_PATH", modules)
        .output()
        .expect("run node");
    stdout_json(&o, "gltf-validator")
}

#[test]
fn gltf_passes_the_khronos_validator_without_errors_or_warnings() {
    let Some(modules) = gltf_validator() else { return };
    for pkg in [sample_package(), textured_package()] {
        let report = validate_gltf(&modules, &pkg.join("material.gltf"));
        assert_eq!((f(&report["errors"]), f(&report["warnings"])), (0.0, 0.0), "{}: {}", pkg.display(), report["messages"]);
        assert_eq!(report["info"]["materialCount"], 1);
        let textured = pkg == textured_package();
        assert_eq!(report["info"]["hasTextures"], textured, "{}", report["info"]);
        // The values: F0 = ((ior - 1) / (ior + 1))^2 * specularColor * specular = rho_s.
        let g = json_file(&pkg.join("material.gltf"));
        let e = exports_of(pkg);
        let mat = &g["materials"][0];
        let ior = f(&mat["extensions"]["KHR_materials_ior"]["ior"]);
        let spec = &mat["extensions"]["KHR_materials_specular"];
        let colour = spec.get("specularColorFactor").map(|c| f(&c[0])).unwrap_or(1.0);
        let factor = spec.get("specularFactor").map(f).unwrap_or(1.0);
        let f0 = ((ior - 1.0) / (ior + 1.0)).powi(2) * colour * factor;
        assert!((f0 - f(&e["brdf"]["specular_albedo"])).abs() < 1e-5, "F0 {f0} for {}", e["brdf"]);
        assert_eq!(factor, 1.0, "F90 must stay 1 (Schlick to white)");
        let base = &mat["pbrMetallicRoughness"];
        for k in 0..3 {
            assert!((f(&base["baseColorFactor"][k]) - f(&e["brdf"]["diffuse_albedo"][k])).abs() < 1e-6);
        }
        assert!((f(&base["roughnessFactor"]) - f(&e["ggx"]["alpha"]).sqrt()).abs() < 1e-5);
        assert_eq!(f(&base["metallicFactor"]), 0.0);
        if textured {
            assert_eq!(g["images"].as_array().unwrap().len(), 2);
            assert!(mat["normalTexture"].is_object() && spec["specularColorTexture"].is_object(), "{mat}");
        }
    }
    // The check can fail: a broken accessor is an error.
    let broken = scratch("export_broken_gltf");
    for f in ["material.gltf", "material.bin"] {
        std::fs::copy(sample_package().join(f), broken.join(f)).unwrap();
    }
    let text = std::fs::read_to_string(broken.join("material.gltf")).unwrap().replacen("\"count\": 2145", "\"count\": 9999", 1);
    std::fs::write(broken.join("material.gltf"), text).unwrap();
    assert!(f(&validate_gltf(&modules, &broken.join("material.gltf"))["errors"]) > 0.0);
}

// ---- usd-core and MaterialX ---------------------------------------------------------------

fn tools_python(module: &str) -> Option<PathBuf> {
    let py = tools_dir().join("venv/bin/python");
    let ok = Command::new(&py).args(["-c", &format!("import {module}")]).output().is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!("skipped: Python module {module} is missing ({}; run scripts/setup.sh)", py.display());
    }
    ok.then_some(py)
}

#[test]
fn usd_stage_opens_with_the_material_bound_to_the_sphere() {
    let Some(py) = tools_python("pxr") else { return };
    for pkg in [sample_package(), textured_package()] {
        let o = Command::new(&py).arg(repo().join("scripts/consumers/usd_inspect.py")).arg(pkg.join("material.usda")).output().unwrap();
        let r = stdout_json(&o, "usd_inspect.py");
        let e = exports_of(pkg);
        assert_eq!(r["up_axis"], "Y");
        let mesh = &r["meshes"][0];
        assert_eq!(r["meshes"].as_array().unwrap().len(), 1, "{r}");
        assert!(mesh["faces"].as_u64().unwrap() > 1000, "{mesh}");
        let mat = &mesh["material"];
        assert_eq!(mat["shader_id"], "UsdPreviewSurface", "no material bound: {mesh}");
        let inp = &mat["inputs"];
        assert_eq!(inp["useSpecularWorkflow"], 1);
        for k in 0..3 {
            assert!((f(&inp["diffuseColor"][k]) - f(&e["brdf"]["diffuse_albedo"][k])).abs() < 1e-6, "{inp}");
        }
        assert!((f(&inp["roughness"]) - f(&e["ggx"]["perceptual_roughness"])).abs() < 1e-6);
        let rho_s = f(&e["brdf"]["specular_albedo"]);
        if pkg == textured_package() {
            let spec = &inp["specularColor"];
            assert_eq!(spec["file"], "specular_occlusion.png", "{inp}");
            assert_eq!(spec["sourceColorSpace"], "sRGB");
            assert!((f(&spec["scale"][0]) - rho_s).abs() < 1e-6, "{spec}");
            assert_eq!(inp["normal"]["file"], "normal.png");
            assert_eq!(inp["normal"]["sourceColorSpace"], "raw");
            assert_eq!(f(&inp["normal"]["bias"][0]), -1.0);
        } else {
            assert!((f(&inp["specularColor"][0]) - rho_s).abs() < 1e-6, "{inp}");
        }
    }
}

fn validate_mtlx(py: &Path, file: &Path) -> serde_json::Value {
    let o = Command::new(py).arg(repo().join("scripts/consumers/mtlx_validate.py")).arg(file).output().unwrap();
    stdout_json(&o, "mtlx_validate.py")
}

#[test]
fn materialx_document_validates_against_the_standard_libraries() {
    let Some(py) = tools_python("MaterialX") else { return };
    for pkg in [sample_package(), textured_package()] {
        let r = validate_mtlx(&py, &pkg.join("material.mtlx"));
        assert_eq!(r["valid"], true, "{}: {}", pkg.display(), r["message"]);
        assert_eq!(r["version"], "1.39");
        let shader = &r["shaders"][0];
        assert_eq!(shader["nodedef"], "ND_open_pbr_surface_surfaceshader");
        let e = exports_of(pkg);
        let num = |k: &str| shader["inputs"][k].as_str().unwrap_or_else(|| panic!("{k}: {shader}")).parse::<f64>().unwrap();
        assert!((num("specular_roughness") - f(&e["ggx"]["perceptual_roughness"])).abs() < 1e-6);
        assert!((num("specular_ior") - f(&e["ior"])).abs() < 1e-6);
        let base: Vec<f64> = shader["inputs"]["base_color"].as_str().unwrap().split(',').map(|s| s.trim().parse().unwrap()).collect();
        for k in 0..3 {
            assert!((base[k] - f(&e["brdf"]["diffuse_albedo"][k])).abs() < 1e-6);
        }
        if pkg == textured_package() {
            assert_eq!(shader["inputs"]["geometry_normal"]["node"], "normal_map");
        }
    }
    // The check can fail: an input OpenPBR does not declare.
    let bad = scratch("export_bad_mtlx").join("material.mtlx");
    let text = std::fs::read_to_string(sample_package().join("material.mtlx")).unwrap().replace("specular_ior", "specular_iorr");
    std::fs::write(&bad, text).unwrap();
    assert_eq!(validate_mtlx(&py, &bad)["valid"], false);
}

// ---- Blender ---------------------------------------------------------------------------

/// Relative RMS difference of `a` from `reference` over the pixels of the unit sphere at least
/// 2 px inside its silhouette (the mesh's polygonal outline and Cycles' pixel edges differ).
fn sphere_relative_rms(a: &swatch::image::RgbImage, reference: &swatch::image::RgbImage) -> f64 {
    assert_eq!((a.width, a.height), (reference.width, reference.height));
    let n = reference.width as f32;
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for y in 0..reference.height {
        for x in 0..reference.width {
            let (px, py) = ((x as f32 + 0.5) / n * 2.0 - 1.0, (y as f32 + 0.5) / n * 2.0 - 1.0);
            if (px * px + py * py).sqrt() > 1.0 - 4.0 / n {
                continue;
            }
            for k in 0..3 {
                let (p, q) = (a.get(x, y)[k] as f64, reference.get(x, y)[k] as f64);
                num += (p - q).powi(2);
                den += q * q;
            }
        }
    }
    (num / den).sqrt()
}

/// Cycles samples per pixel of the Blender check (about 15 s for the sample's 84 px sphere).
const BLENDER_SAMPLES: u32 = 256;

/// The bound on Blender's render against sphere.exr (README "Exports"): measured 0.071 on the
/// sample at 256 samples (0.061 at 1024: GGX for Beckmann 0.046, Principled BSDF for Lambert +
/// Schlick; noise 0.03 at 256); F0 twice too large measured 0.26, the probe turned 20 degrees
/// 0.33, alpha 1.6x too large 0.12.
const BLENDER_RELATIVE_RMS_BOUND: f64 = 0.10;

#[test]
fn blender_renders_the_gltf_like_sphere_exr() {
    if !Command::new("blender").arg("--version").output().is_ok_and(|o| o.status.success()) {
        eprintln!("skipped: blender is missing (Debian package blender; run scripts/setup.sh)");
        return;
    }
    let pkg = sample_package();
    let m = json_file(&pkg.join("material.json"));
    let sphere = swatch::io::read_radiance(&pkg.join("sphere.exr")).expect("sphere.exr");
    let yaw = f(&m["inputs"]["probe_hdr"]["yaw_deg"]);
    let out = scratch("export_blender").join("blender_sphere.exr");
    let o = Command::new("blender")
        .args(["-b", "--factory-startup", "--python-exit-code", "1", "--python"])
        .arg(repo().join("scripts/consumers/blender_render.py"))
        .arg("--")
        .arg(pkg.join("material.gltf"))
        .arg(pkg.join("probe_hdr.exr"))
        .arg(yaw.to_string())
        .arg(sphere.width.to_string())
        .arg(BLENDER_SAMPLES.to_string())
        .arg(&out)
        .output()
        .expect("run blender");
    assert!(o.status.success() && out.is_file(), "blender: {}\n{}", String::from_utf8_lossy(&o.stderr), String::from_utf8_lossy(&o.stdout));
    let blender = swatch::io::read_radiance(&out).expect("blender's render");
    let rms = sphere_relative_rms(&blender, &sphere);
    // Swatch's own render of the fitted GGX lobe, to tell the conversion from Blender's model.
    let probe = swatch::probe::load_probe(&pkg.join("probe_hdr.exr"), swatch::probe::ProbeLayout::Equirect { yaw_deg: yaw as f32 })
        .expect("probe")
        .0;
    let b = Material::read(&pkg.join("material.json")).expect("material").brdf;
    let ggx = Brdf { roughness: f(&m["exports"]["ggx"]["alpha"]) as f32, ..b };
    let integ = swatch::render::Integrator::with_lobe(&probe, Lobe::Ggx);
    let (swatch_ggx, sphere_mask) = swatch::render::shapes::render_shape(&integ, &ggx, &swatch::render::shapes::Shape::Sphere { radius: 1.0 }, sphere.width);
    let conversion = sphere_relative_rms(&swatch_ggx, &sphere);
    eprintln!(
        "relative RMS over the sphere: Blender vs sphere.exr {rms:.4}; swatch GGX (fit) vs sphere.exr {conversion:.4}; Blender vs swatch GGX {:.4}",
        sphere_relative_rms(&blender, &swatch_ggx)
    );
    // material.json records the conversion's share over every sphere pixel, rim included,
    // shading part of them (`export::sampled_relative_rms`: within 1 % of the full render's).
    let recorded = f(&m["exports"]["ggx"]["sphere_relative_rms"]);
    let whole = swatch::export::relative_rms(&swatch_ggx, &sphere, &sphere_mask).expect("comparable") as f64;
    eprintln!("swatch GGX (fit) vs sphere.exr over every sphere pixel: {whole:.4} (material.json {recorded:.4})");
    assert!((recorded / whole - 1.0).abs() < 0.01, "recorded {recorded}, measured {whole}");
    assert!(rms < BLENDER_RELATIVE_RMS_BOUND, "Blender's render is {rms:.3} off sphere.exr (bound {BLENDER_RELATIVE_RMS_BOUND})");
}

// ---- the material record ----------------------------------------------------------------

/// material.json of a package reads back into the typed record and is its serialisation byte
/// for byte; the exports redone from the record's material are the ones written; its keys are
/// those main wrote before the record (tests/fixtures/e7e4339), the estimator block apart; the
/// estimator block is the summary.
#[test]
fn material_json_round_trips_through_the_typed_record() {
    use swatch::material::{EstimatorRecord, MaterialRecord};
    let path = sample_package().join("material.json");
    let text = std::fs::read_to_string(&path).expect("material.json");
    let record = MaterialRecord::read(&path).expect("typed record");
    assert_eq!(serde_json::to_string_pretty(&record).expect("serialise") + "\n", text, "material.json is not the record's serialisation");
    let material = record.material(&path).expect("material");
    assert_eq!((material.lobe, material.maps.is_none()), (Lobe::Beckmann, true));
    let mut again = ExportedMaterial::new(&material);
    let written = record.exports.clone().expect("exports");
    again.ggx.sphere_relative_rms = written.ggx.sphere_relative_rms;
    assert_eq!(again, written, "the exports of the record's material differ from those written");
    let EstimatorRecord::Summary(s) = &record.estimator else { panic!("estimator is not the summary: {:?}", record.estimator) };
    assert_eq!((s.method, s.speed), (swatch::estimate::Method::Robust, Some(swatch::estimate::Speed::Default)));
    assert!(s.differs_from_preset.is_empty(), "{:?}", s.differs_from_preset);
    let terms = s.model_terms.as_ref().expect("the robust method's terms");
    assert_eq!(terms.used.is_empty(), !record.model_terms.expect("model_terms").any());
    let old = json_file(&repo().join("tests/fixtures/e7e4339/process_sample_material.json"));
    crate::process::same_keys(&old, &json_file(&path), "sample material.json");
    // A package written before the record still renders.
    let out = scratch("export_render_old").join("old.exr");
    let o = Command::new(env!("CARGO_BIN_EXE_swatch"))
        .args(["render", "--material"])
        .arg(repo().join("tests/fixtures/e7e4339/process_sample_material.json"))
        .arg("--probe")
        .arg(repo().join("tests/data/sample_capture/probe.exr"))
        .args(["--size", "16", "--out"])
        .arg(&out)
        .output()
        .expect("run swatch");
    assert!(o.status.success() && out.is_file(), "{}", String::from_utf8_lossy(&o.stderr));
}

// ---- swatch render reads the material record --------------------------------------------

#[test]
fn render_refuses_a_model_it_does_not_know() {
    let dir = scratch("export_render_model");
    let probe = repo().join("tests/data/sample_capture/probe.exr");
    let run = |material: &Path| {
        Command::new(env!("CARGO_BIN_EXE_swatch"))
            .args(["render", "--material", material.to_str().unwrap(), "--probe", probe.to_str().unwrap(), "--size", "16", "--out"])
            .arg(dir.join("out.exr"))
            .output()
            .expect("run swatch")
    };
    let write = |name: &str, brdf: serde_json::Value| {
        let p = dir.join(name);
        std::fs::write(&p, serde_json::json!({"schema": "swatch.material/1", "brdf": brdf}).to_string()).unwrap();
        p
    };
    let values = |model: Option<&str>| {
        let mut b = serde_json::json!({"diffuse_albedo": [0.5, 0.1, 0.1], "specular_albedo": 0.04, "roughness": 0.05});
        if let Some(m) = model {
            b["model"] = m.into();
        }
        b
    };
    let unknown = write("unknown.json", values(Some("disney-principled")));
    let o = run(&unknown);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "rendered an unknown model");
    assert!(err.contains("unknown.json") && err.contains("disney-principled"), "{err}");
    assert!(!dir.join("out.exr").exists(), "an output was written");
    let missing = write("missing.json", values(None));
    let o = run(&missing);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("brdf.model"), "{}", String::from_utf8_lossy(&o.stderr));
    // Both known models render, each with its own lobe.
    for model in ["cook-torrance-beckmann-schlick", "cook-torrance-ggx-schlick"] {
        let o = run(&write("known.json", values(Some(model))));
        assert!(o.status.success(), "{model}: {}", String::from_utf8_lossy(&o.stderr));
        assert!(String::from_utf8_lossy(&o.stdout).contains(model));
    }
}
