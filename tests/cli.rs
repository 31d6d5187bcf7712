//! The `swatch` binary end to end: packages written whole, bad input rejected with a message
//! naming the file and the problem, never a panic.

use crate::util::scratch;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use swatch::image::{Mask, RgbImage};

fn swatch(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_swatch")).args(args).output().expect("run swatch")
}

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A capture folder `cap` holding copies of these files of the bundled sample capture.
fn sample_copy(cap: &Path, files: &[&str]) {
    std::fs::create_dir_all(cap).unwrap();
    for f in files {
        std::fs::copy(sample().join(f), cap.join(f)).unwrap();
    }
}

fn material(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("material.json")).expect("material.json")).expect("json")
}

fn no_staging_left(parent: &Path) {
    for e in std::fs::read_dir(parent).expect("dir").flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        assert!(!n.contains(".staging-") && !n.contains(".old-"), "left behind: {n}");
    }
}

#[test]
fn estimate_writes_a_whole_package_for_the_bundled_capture() {
    let dir = scratch("cli_package");
    let out = dir.join("pkg");
    let o = swatch(&["estimate", sample().to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = String::from_utf8_lossy(&o.stdout);
    assert!(summary.contains("specular_albedo") && summary.lines().count() == 1, "{summary}");
    let j = material(&out);
    assert_eq!(j["schema"], "swatch.material/1");
    assert_eq!(j["brdf"]["model"], "cook-torrance-beckmann-schlick");
    let rd: Vec<f64> = j["brdf"]["diffuse_albedo"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    // truth.json of the sample: [0.5, 0.1, 0.1], 0.04, 0.05
    assert!((rd[0] - 0.5).abs() < 0.02 && (rd[1] - 0.1).abs() < 0.02, "{rd:?}");
    assert!((j["brdf"]["specular_albedo"].as_f64().unwrap() - 0.04).abs() < 0.01);
    assert!(!j["diagnostics"]["profile_loss"].as_array().unwrap().is_empty());
    assert!(j["diagnostics"]["warnings"].is_array());
    assert!(j["diagnostics"]["iterations"].as_u64().unwrap() > 0);
    assert!(j["timings_ms"]["total"].as_f64().unwrap() > 0.0);
    assert_eq!(j["estimator"]["method"], "robust");
    // Each departure from the convex premise is recorded with its evidence and threshold; the
    // default mode, auto, uses neither on the sample, a convex ellipsoid (it showed 1.2 % shadow
    // evidence when scattered pixels counted; none in connected regions).
    assert_eq!(j["model_terms"]["mode"], "auto");
    for term in ["shadowing", "interreflection"] {
        let t = &j["model_terms"][term];
        assert_eq!(t["used"], false, "{term}: {t}");
        assert!(t["evidence"].as_f64().unwrap() >= 0.0 && t["threshold"].as_f64().unwrap() > 0.0, "{term}: {t}");
    }
    assert_eq!(j["white_balance"]["source"], "none");
    let sphere = swatch::io::read_radiance(&out.join("sphere.exr")).expect("sphere.exr");
    assert!(sphere.pixels.iter().flatten().all(|v| v.is_finite() && *v >= 0.0));
    assert!(sphere.pixels.iter().any(|p| p[0] > 0.0));
    let preview = image::open(out.join("preview.png")).expect("preview.png");
    assert!(preview.width() > preview.height(), "exemplar and sphere side by side");
    no_staging_left(&dir);
    // A second run replaces the package whole.
    let o = swatch(&["estimate", sample().to_str().unwrap(), "--out", out.to_str().unwrap(), "--speed", "fast"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(material(&out)["estimator"]["speed"], "fast");
    no_staging_left(&dir);
}

#[test]
fn paper_method_records_every_open_choice() {
    let dir = scratch("cli_paper");
    let out = dir.join("pkg");
    let s = sample();
    let files = [s.join("exemplar.exr"), s.join("mask.png"), s.join("probe.exr")];
    let o = run_estimate_with(&files, &out, &["--frontal", "120,120,12,12", "--method", "paper"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j = material(&out);
    assert_eq!(j["estimator"]["method"], "paper");
    let p = &j["estimator"]["paper"];
    for key in [
        "sphere_diameter",
        "roughness_values",
        "intensity",
        "top_k",
        "sphere_statistic",
        "peak_lights",
        "peak_half_width",
        "peak_points",
        "target_bins",
        "a_photo",
        "a_sphere",
        "lambda",
        "simplex_rel",
        "simplex_zero",
        "nm_max_iter_per_variable",
        "nm_max_evals_per_variable",
        "nm_tol_x",
        "nm_tol_f",
        "alternation_tol",
        "max_alternations",
    ] {
        assert!(!p[key].is_null(), "paper parameter {key} missing: {p}");
    }
    // The paper method takes no speed preset, and says so.
    assert!(j["estimator"]["speed"].is_null(), "{}", j["estimator"]);
    assert!(j["estimator"]["sphere_diameter"].as_u64().unwrap() > 0);
    assert_eq!(j["diagnostics"]["diffuse_init_strategy"], "frontal");
}

/// Writes a photo, mask and probe into `dir` for the bad-input cases.
fn write_inputs(dir: &Path, photo: &RgbImage, mask: &Mask, probe: &RgbImage) -> [PathBuf; 3] {
    let (p, m, q) = (dir.join("photo.exr"), dir.join("mask.png"), dir.join("probe.exr"));
    swatch::io::write_exr(&p, photo).unwrap();
    swatch::io::write_mask_png(&m, mask).unwrap();
    swatch::io::write_exr(&q, probe).unwrap();
    [p, m, q]
}

fn run_estimate(files: &[PathBuf; 3], out: &Path) -> Output {
    run_estimate_with(files, out, &[])
}

/// `swatch estimate --photo --mask --probe --out` plus `extra` arguments.
fn run_estimate_with(files: &[PathBuf; 3], out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "estimate",
        "--photo",
        files[0].to_str().unwrap(),
        "--mask",
        files[1].to_str().unwrap(),
        "--probe",
        files[2].to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    swatch(&args)
}

fn grey(w: usize, h: usize, v: f32) -> RgbImage {
    RgbImage::from_pixels(w, h, vec![[v; 3]; w * h])
}

fn disc_mask(n: usize) -> Mask {
    let mut m = Mask::filled(n, n, false);
    for y in 0..n {
        for x in 0..n {
            let (dx, dy) = (x as f32 - n as f32 / 2.0, y as f32 - n as f32 / 2.0);
            m.inside[y * n + x] = dx * dx + dy * dy < (n as f32 * 0.4).powi(2);
        }
    }
    m
}

fn assert_fails(o: &Output, needles: &[&str]) {
    assert!(!o.status.success(), "should have failed");
    let e = stderr(o);
    assert!(!e.contains("panicked"), "panicked: {e}");
    for n in needles {
        assert!(e.contains(n), "message {e:?} should mention {n:?}");
    }
}

#[test]
fn bad_inputs_get_clear_errors_and_leave_the_old_package_alone() {
    let dir = scratch("cli_bad");
    let out = dir.join("pkg");
    // A good package first; every failure below must leave it untouched.
    let o = swatch(&["estimate", sample().to_str().unwrap(), "--out", out.to_str().unwrap(), "--speed", "fast"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = std::fs::read(out.join("material.json")).unwrap();
    let probe = grey(64, 32, 1.0);

    let missing = [dir.join("nope.exr"), dir.join("nope.png"), dir.join("nope2.exr")];
    assert_fails(&run_estimate(&missing, &out), &["nope.exr"]);

    let f = write_inputs(&dir, &grey(40, 40, 0.5), &disc_mask(30), &probe);
    assert_fails(&run_estimate(&f, &out), &["mask.png", "30x30", "40x40"]);

    // An all-black mask is the mask file's fault.
    let f = write_inputs(&dir, &grey(40, 40, 0.5), &Mask::filled(40, 40, false), &probe);
    assert_fails(&run_estimate(&f, &out), &["mask.png", "selects no pixel", "black everywhere"]);

    let mut nan = grey(40, 40, 0.5);
    nan.pixels[20 * 40 + 20] = [f32::NAN, 0.5, 0.5];
    let f = write_inputs(&dir, &nan, &disc_mask(40), &probe);
    assert_fails(&run_estimate(&f, &out), &["photo.exr", "NaN"]);

    let f = write_inputs(&dir, &grey(40, 40, 0.0), &disc_mask(40), &probe);
    assert_fails(&run_estimate(&f, &out), &["photo.exr", "black"]);

    let f = write_inputs(&dir, &grey(40, 40, -0.5), &disc_mask(40), &probe);
    assert_fails(&run_estimate(&f, &out), &["photo.exr", "negative radiance"]);

    let f = write_inputs(&dir, &grey(40, 40, 0.5), &disc_mask(40), &grey(60, 40, 1.0));
    assert_fails(&run_estimate(&f, &out), &["probe.exr", "twice as wide", "60x40"]);

    let f = write_inputs(&dir, &grey(40, 40, 0.5), &disc_mask(40), &grey(64, 32, 0.0));
    assert_fails(&run_estimate(&f, &out), &["probe.exr", "black"]);

    std::fs::write(dir.join("photo.exr"), b"not an exr").unwrap();
    assert_fails(&run_estimate(&f, &out), &["photo.exr"]);

    assert_eq!(std::fs::read(out.join("material.json")).unwrap(), before, "old package changed");
    no_staging_left(&dir);
}

#[test]
fn negative_probe_texels_are_clamped_with_a_warning() {
    let dir = scratch("cli_negative_probe");
    let s = sample();
    let mut probe = swatch::io::read_radiance(&s.join("probe.exr")).unwrap();
    probe.pixels[100] = [-3.9e3, 2.0, 2.0];
    let q = dir.join("probe.exr");
    swatch::io::write_exr(&q, &probe).unwrap();
    let out = dir.join("pkg");
    let files = [s.join("exemplar.exr"), s.join("mask.png"), q];
    let o = run_estimate_with(&files, &out, &["--speed", "fast"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let w = material(&out)["diagnostics"]["warnings"].to_string();
    assert!(w.contains("negative values") && w.contains("-3.9"), "{w}");
}

#[test]
fn capture_toml_mistakes_name_the_key_and_line() {
    let dir = scratch("cli_toml");
    let cap = dir.join("cap");
    sample_copy(&cap, &["exemplar.exr", "mask.png", "probe.exr"]);
    std::fs::write(cap.join("capture.toml"), "[exemplar]\nroi = \"mask.png\"\n\n[probe]\nkind = \"equirect\"\nyaw_degs = 10.0\n").unwrap();
    let o = swatch(&["estimate", cap.to_str().unwrap(), "--out", dir.join("pkg").to_str().unwrap()]);
    assert_fails(&o, &["capture.toml", "line 6", "yaw_degs"]);
    std::fs::write(cap.join("capture.toml"), "[probe]\nkind = \"equirect\"\nyaw_deg = \"ten\"\n").unwrap();
    let o = swatch(&["estimate", cap.to_str().unwrap(), "--out", dir.join("pkg").to_str().unwrap()]);
    assert_fails(&o, &["capture.toml", "line 3", "[probe] yaw_deg", "expected f32"]);
    // The issue's case: the key named on line 6, after other tables.
    std::fs::write(cap.join("capture.toml"), "[exemplar]\nroi = \"mask.png\"\n\n[probe]\nkind = \"equirect\"\nyaw_deg = \"zero\"\n").unwrap();
    let o = swatch(&["estimate", cap.to_str().unwrap(), "--out", dir.join("pkg").to_str().unwrap()]);
    assert_fails(&o, &["capture.toml", "line 6: [probe] yaw_deg: invalid type: string \"zero\""]);
    // An array element of the wrong type names the key and the index.
    std::fs::write(cap.join("capture.toml"), "[probe]\nkind = \"mirrorball\"\ncircle = [10.0, \"x\", 5.0]\n").unwrap();
    let o = swatch(&["estimate", cap.to_str().unwrap(), "--out", dir.join("pkg").to_str().unwrap()]);
    assert_fails(&o, &["capture.toml", "line 3", "[probe] circle[1]"]);
    // A NaN circle is a bad `circle` key, not a black probe.
    std::fs::write(cap.join("capture.toml"), "[probe]\nkind = \"mirrorball\"\ncircle = [nan, 100.0, 50.0]\n").unwrap();
    let o = swatch(&["estimate", cap.to_str().unwrap(), "--out", dir.join("pkg").to_str().unwrap()]);
    assert_fails(&o, &["capture.toml", "[probe] circle", "finite"]);
    assert!(!stderr(&o).contains("black"), "{}", stderr(&o));
    // An all-black mask.png is blamed, not capture.toml.
    std::fs::write(cap.join("capture.toml"), "[exemplar]\nroi = \"mask.png\"\n\n[probe]\nkind = \"equirect\"\n").unwrap();
    let (w, h) = { let m = swatch::io::read_mask(&sample().join("mask.png")).unwrap(); (m.width, m.height) };
    swatch::io::write_mask_png(&cap.join("mask.png"), &Mask::filled(w, h, false)).unwrap();
    let o = swatch(&["estimate", cap.to_str().unwrap(), "--out", dir.join("pkg").to_str().unwrap()]);
    assert_fails(&o, &["mask.png: the mask selects no pixel"]);
    assert!(!stderr(&o).contains("capture.toml"), "{}", stderr(&o));
    std::fs::copy(sample().join("mask.png"), cap.join("mask.png")).unwrap();
    std::fs::write(cap.join("capture.toml"), "[exemplar]\nroi = \"mask.png\"\n").unwrap();
    let o = swatch(&["estimate", cap.to_str().unwrap(), "--out", dir.join("pkg").to_str().unwrap()]);
    assert_fails(&o, &["capture.toml", "probe"]);
    assert!(!dir.join("pkg").exists());
}

#[test]
fn render_writes_each_shape_and_rejects_unknown_ones() {
    let dir = scratch("cli_render");
    let mat = dir.join("m.json");
    std::fs::write(&mat, r#"{"brdf": {"model": "cook-torrance-beckmann-schlick", "diffuse_albedo": [0.4, 0.2, 0.1], "specular_albedo": 0.04, "roughness": 0.1}}"#).unwrap();
    let probe = sample().join("probe.exr");
    for shape in ["sphere", "ellipsoid", "box"] {
        let (img, m) = (dir.join(format!("{shape}.exr")), dir.join(format!("{shape}.png")));
        let o = swatch(&[
            "render", "--material", mat.to_str().unwrap(), "--probe", probe.to_str().unwrap(), "--shape", shape,
            "--size", "48", "--out", img.to_str().unwrap(), "--mask", m.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let r = swatch::io::read_radiance(&img).unwrap();
        let mask = swatch::io::read_mask(&m).unwrap();
        assert_eq!((r.width, r.height), (48, 48));
        assert!(mask.count() > 200, "{shape}: {} mask pixels", mask.count());
    }
    let o = swatch(&["render", "--material", mat.to_str().unwrap(), "--probe", probe.to_str().unwrap(), "--shape", "teapot", "--out", "x.exr"]);
    assert_fails(&o, &["teapot"]);
    std::fs::write(&mat, r#"{"brdf": {"model": "cook-torrance-beckmann-schlick", "diffuse_albedo": [1.4, 0.2, 0.1], "specular_albedo": 0.04, "roughness": 0.1}}"#).unwrap();
    let o = swatch(&["render", "--material", mat.to_str().unwrap(), "--probe", probe.to_str().unwrap(), "--out", "x.exr"]);
    assert_fails(&o, &["m.json", "[0, 1]"]);
}

#[test]
fn a_polygon_region_of_interest_works_like_a_mask() {
    let square = swatch::image::Mask::from_polygon(10, 8, &[[2.0, 1.0], [7.0, 1.0], [7.0, 6.0], [2.0, 6.0]]);
    assert_eq!(square.count(), 25, "pixel centres inside a 5x5 square");
    assert!(square.inside[1 * 10 + 2] && !square.inside[1 * 10 + 7] && !square.inside[6 * 10 + 2]);
    let tri = swatch::image::Mask::from_polygon(200, 200, &[[0.0, 0.0], [200.0, 0.0], [0.0, 200.0]]);
    assert!((tri.count() as f64 - 20_000.0).abs() < 250.0, "triangle area {}", tri.count());

    let dir = scratch("cli_polygon");
    // The fast estimate's brdf for the sample's photo and probe with this `[exemplar]` table.
    let brdf_with = |name: &str, exemplar: &str| {
        let cap = dir.join(name);
        sample_copy(&cap, &["exemplar.exr", "probe.exr"]);
        std::fs::write(cap.join("capture.toml"), format!("[exemplar]\n{exemplar}\n\n[probe]\nkind = \"equirect\"\n")).unwrap();
        let out = dir.join(format!("{name}_pkg"));
        let o = swatch(&["estimate", cap.to_str().unwrap(), "--out", out.to_str().unwrap(), "--speed", "fast"]);
        assert!(o.status.success(), "{}", stderr(&o));
        material(&out)["brdf"].clone()
    };
    // The sample ellipsoid's interior, as an octagon well inside its outline; the same region
    // as a mask file must give the same material.
    let octagon = [[80.0, 90.0], [128.0, 70.0], [176.0, 90.0], [196.0, 128.0], [176.0, 166.0], [128.0, 186.0], [80.0, 166.0], [60.0, 128.0]];
    let points: Vec<String> = octagon.iter().map(|[x, y]| format!("[{x}, {y}]")).collect();
    let brdf = brdf_with("cap", &format!("polygon = [{}]", points.join(", ")));
    let masked = dir.join("masked");
    std::fs::create_dir_all(&masked).unwrap();
    swatch::io::write_mask_png(&masked.join("mask.png"), &swatch::image::Mask::from_polygon(256, 256, &octagon)).unwrap();
    let brdf_masked = brdf_with("masked", "roi = \"mask.png\"");
    assert_eq!(brdf, brdf_masked, "polygon and mask file of the same region");
    let rd = brdf["diffuse_albedo"][0].as_f64().unwrap();
    // The octagon leaves the highlight's peak out (rho_s comes out ~0): measured 0.477 for 0.5.
    assert!((rd - 0.5).abs() < 0.06, "rho_d red {rd}");
    let cap = dir.join("cap");
    std::fs::write(cap.join("capture.toml"), "[exemplar]\npolygon = [[1, 2], [3, 4]]\n[probe]\nkind = \"equirect\"\n").unwrap();
    assert_fails(&swatch(&["estimate", cap.to_str().unwrap(), "--out", dir.join("cap_pkg").to_str().unwrap()]), &["capture.toml", "three"]);
}

/// `make demo` / `make test` run the binary cargo built, wherever CARGO_TARGET_DIR puts it
/// (`make -n` prints the recipes without running them).
#[test]
fn makefile_honours_cargo_target_dir() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dry_run = |target_dir: Option<&str>| -> Option<String> {
        let mut cmd = Command::new("make");
        cmd.current_dir(root).args(["-n", "demo", "test"]).env_remove("CARGO_TARGET_DIR").env_remove("MAKEFLAGS");
        if let Some(t) = target_dir {
            cmd.env("CARGO_TARGET_DIR", t);
        }
        let o = cmd.output().ok()?;
        assert!(o.status.success(), "make -n failed: {}", stderr(&o));
        Some(String::from_utf8_lossy(&o.stdout).into_owned())
    };
    let Some(default) = dry_run(None) else {
        eprintln!("skipped: `make` is not installed");
        return;
    };
    assert!(default.contains("target/release/swatch watch --once"), "{default}");
    let elsewhere = dry_run(Some("/tmp/elsewhere-target")).expect("make ran once already");
    assert!(elsewhere.contains("/tmp/elsewhere-target/release/swatch watch --once"), "{elsewhere}");
    assert!(elsewhere.contains("cargo test --release"), "{elsewhere}");
    for line in elsewhere.lines() {
        let stray = line.replace("/tmp/elsewhere-target/", "");
        assert!(!stray.contains("target/"), "recipe line ignores CARGO_TARGET_DIR: {line}");
    }
}

#[test]
fn poison_headers_give_a_clear_error_from_process_and_estimate_not_an_abort() {
    use crate::util::{write_huge_exr, write_huge_jpeg, write_huge_png};
    let dir = scratch("cli_poison");
    let merged = |name: &str| {
        let cap = dir.join(name);
        sample_copy(&cap, &["exemplar.exr", "mask.png", "probe.exr", "capture.toml"]);
        cap
    };
    let exr = merged("poison_exr");
    write_huge_exr(&exr.join("exemplar.exr"), 100_000, 100_000);
    let png = merged("poison_png");
    write_huge_png(&png.join("mask.png"), 100_000, 100_000);
    // A bracketed capture with one JPEG claiming 60000 x 60000.
    let jpg = dir.join("poison_jpg");
    let bracketed = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bracketed_capture");
    assert!(Command::new("cp").arg("-r").arg(&bracketed).arg(&jpg).status().unwrap().success());
    write_huge_jpeg(&bracketed.join("exemplar/IMG_0003.jpg"), &jpg.join("exemplar/IMG_0003.jpg"), 60_000, 60_000);

    let out = dir.join("out");
    // Brackets are read by the merge stage, merged files by the read stage.
    let cases = [(&exr, "exemplar.exr", "100000 x 100000", "read"), (&png, "mask.png", "100000 x 100000", "read"), (&jpg, "IMG_0003.jpg", "60000 x 60000", "merge")];
    for (cap, file, size, stage) in cases {
        let o = swatch(&["process", cap.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(1), "{}: {}", cap.display(), stderr(&o));
        assert!(!stderr(&o).contains("memory allocation"));
        assert_fails(&o, &[file, size, "16384"]);
        let name = cap.file_name().unwrap().to_str().unwrap();
        let e: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join(name).join("error.json")).unwrap()).unwrap();
        assert!(e["message"].as_str().unwrap().contains(size), "{e}");
        assert_eq!(e["stage"], stage, "{e}");
    }
    for cap in [&exr, &png] {
        let o = swatch(&["estimate", cap.to_str().unwrap(), "--out", dir.join("pkg").to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert_fails(&o, &["100000 x 100000"]);
    }
    assert!(!dir.join("pkg").exists());
}

/// A package replaced 200 times while a reader keeps opening its material.json: the reader
/// finds one every time (the new package is exchanged with the old in one rename), the last
/// write wins, and nothing is left beside the package (no staging folder, no set-aside one).
#[test]
fn a_package_being_replaced_is_never_absent() {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    let root = scratch("package-replaced");
    std::fs::create_dir_all(&root).expect("scratch");
    let dest = root.join("capture");
    let write = |k: usize| {
        swatch::package::write_package(&dest, |dir| {
            let path = dir.join("material.json");
            std::fs::write(&path, format!("{{\"write\": {k}}}\n")).map_err(|e| swatch::error::Error::io(&path, "writing", e))
        })
        .expect("package written")
    };
    write(0);
    let (stop, reads, missing) = (AtomicBool::new(false), AtomicUsize::new(0), AtomicUsize::new(0));
    std::thread::scope(|s| {
        s.spawn(|| {
            while !stop.load(Ordering::Relaxed) {
                if std::fs::read_to_string(dest.join("material.json")).is_err() {
                    missing.fetch_add(1, Ordering::Relaxed);
                }
                reads.fetch_add(1, Ordering::Relaxed);
            }
        });
        for k in 1..=200 {
            write(k);
        }
        stop.store(true, Ordering::Relaxed);
    });
    let (reads, missing) = (reads.into_inner(), missing.into_inner());
    println!("{reads} reads while replacing, {missing} found no package");
    assert!(reads > 0);
    assert_eq!(missing, 0, "the package was absent in {missing} of {reads} reads");
    assert_eq!(std::fs::read_to_string(dest.join("material.json")).expect("last package"), "{\"write\": 200}\n");
    let left: Vec<String> = std::fs::read_dir(&root).expect("root").flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(left, vec!["capture".to_string()], "left beside the package");
}
