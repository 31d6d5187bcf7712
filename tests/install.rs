//! `make install PREFIX=...` (issue 9 point 9): the installed binary, run from an unrelated
//! folder, finds the calibration library installed beside it and turns a `[mesostructure]`
//! capture into its package.

use crate::util::scratch;
use std::fs;
use std::path::Path;
use std::process::{Command, Output};

/// The bundled merged-HDR capture at `dst`, asking for mesostructure on a 48 px master tile
/// around the exemplar's brightest masked pixel.
fn mesostructure_capture(dst: &Path) {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture");
    fs::create_dir_all(dst).unwrap();
    for f in ["exemplar.exr", "probe.exr", "mask.png", "capture.toml"] {
        fs::copy(src.join(f), dst.join(f)).unwrap();
    }
    let photo = swatch::io::read_radiance(&dst.join("exemplar.exr")).expect("exemplar");
    let mask = swatch::io::read_mask(&dst.join("mask.png")).expect("mask");
    let w = photo.width;
    let brightest = (0..photo.pixels.len())
        .filter(|&i| mask.inside.get(i).copied().unwrap_or(false))
        .max_by(|&a, &b| photo.pixels[a].iter().sum::<f32>().total_cmp(&photo.pixels[b].iter().sum::<f32>()))
        .expect("masked pixels");
    let (x, y) = ((brightest % w).saturating_sub(24).min(w - 48), (brightest / w).saturating_sub(24).min(photo.height - 48));
    let toml = fs::read_to_string(dst.join("capture.toml")).unwrap()
        + &format!("\n[mesostructure]\nmaster_tile = [{x}, {y}, 48, 48]\nexemplar = \"leather_pebble\"\n");
    fs::write(dst.join("capture.toml"), toml).unwrap();
}

fn run_installed(swatch: &Path, cwd: &Path, capture: &Path, outbox: &Path) -> Output {
    Command::new(swatch)
        .current_dir(cwd)
        .env_remove(swatch::mesostructure::exemplar::CALIB_DIR_ENV)
        .args(["process", "--speed", "fast", "--out"])
        .arg(outbox)
        .arg(capture)
        .output()
        .expect("run the installed swatch")
}

#[test]
fn an_installed_station_runs_a_mesostructure_capture_from_another_folder() {
    if Command::new("make").arg("--version").output().is_err() {
        eprintln!("skipped: make is not installed");
        return;
    }
    let root = scratch("install");
    let prefix = root.join("prefix");
    // The Makefile's own copying step, with the binary this test run built (`make install`
    // would rebuild it first, under the other tests' feet).
    let o = Command::new("make")
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["-s", "install-files"])
        .arg(format!("PREFIX={}", prefix.display()))
        .arg(format!("SWATCH={}", env!("CARGO_BIN_EXE_swatch")))
        .output()
        .expect("run make");
    assert!(o.status.success(), "make install-files: {}", String::from_utf8_lossy(&o.stderr));
    let installed = prefix.join("bin/swatch");
    let library = prefix.join("share/swatch/calib/mesostructure");
    assert!(installed.is_file() && library.join("manifest.toml").is_file());
    let capture = root.join("captures/textured");
    mesostructure_capture(&capture);
    let elsewhere = root.join("elsewhere");
    fs::create_dir_all(&elsewhere).unwrap();

    // The installed library is the one read: spoil its manifest and the error names it.
    let manifest = fs::read(library.join("manifest.toml")).unwrap();
    fs::write(library.join("manifest.toml"), "[[exemplar]\n").unwrap();
    let o = run_installed(&installed, &elsewhere, &capture, &root.join("outbox-broken"));
    assert!(!o.status.success());
    let said = String::from_utf8_lossy(&o.stderr).into_owned()
        + &fs::read_to_string(root.join("outbox-broken/textured/error.json")).unwrap_or_default();
    assert!(said.contains(&library.join("manifest.toml").display().to_string()), "the installed manifest is not named: {said}");

    fs::write(library.join("manifest.toml"), manifest).unwrap();
    let outbox = root.join("outbox");
    let o = run_installed(&installed, &elsewhere, &capture, &outbox);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let pkg = outbox.join("textured");
    for f in ["material.json", "normal.exr", "normal.png", "specular_occlusion.exr"] {
        assert!(pkg.join(f).is_file(), "package lacks {f}");
    }
    let m: serde_json::Value = serde_json::from_str(&fs::read_to_string(pkg.join("material.json")).unwrap()).unwrap();
    assert_eq!(m["mesostructure"]["exemplar"], "leather_pebble");
}
