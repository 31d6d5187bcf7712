//! The operator's pages in a real browser: `swatch watch --once` fills an outbox (a merged
//! capture under an awkward name, the bracketed capture with a chart, a capture that fails),
//! then headless Chromium loads `outbox/index.html` and each `report.html` from the file
//! system, takes a screenshot, and a probe copy of each page reports which images loaded and
//! which values it shows; those must equal material.json's and error.json's. Skips with a
//! message where Chromium is missing (scripts/setup.sh installs Debian's `chromium`). Also:
//! progress bars appear on a terminal and nowhere else.

use crate::util::scratch;
use serde_json::Value;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_swatch")
}

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

fn copy_dir(src: &Path, dst: &Path) {
    fs::create_dir_all(dst).unwrap();
    for e in fs::read_dir(src).unwrap().flatten() {
        let to = dst.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &to);
        } else {
            fs::copy(e.path(), to).unwrap();
        }
    }
}

/// Headless Chromium, when installed.
fn chromium() -> Option<PathBuf> {
    ["chromium", "chromium-browser", "google-chrome"].iter().find_map(|n| {
        let ok = Command::new(n).arg("--version").output().is_ok_and(|o| o.status.success());
        ok.then(|| PathBuf::from(n))
    })
}

/// Runs headless Chromium on `page` (a file) with `args`, under a scratch profile.
fn browse(chrome: &Path, profile: &Path, page: &Path, args: &[&str]) -> Output {
    let path = page.canonicalize().unwrap();
    let segments: Vec<String> = path.iter().skip(1).map(|s| swatch::report::href_segment(&s.to_string_lossy())).collect();
    let url = format!("file:///{}", segments.join("/"));
    Command::new("timeout")
        .arg("90")
        .arg(chrome)
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run", "--allow-file-access-from-files"])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .arg(url)
        .output()
        .expect("run chromium")
}

/// A copy of `page` beside it (same folder, so its relative links resolve the same) with a
/// script that, once everything has loaded, writes what the page shows as JSON into
/// `<pre id="probe">`: every image (loaded or not), every `data-key` value per
/// `data-capture` card and outside cards.
fn probe_copy(page: &Path) -> PathBuf {
    const PROBE: &str = r#"<script>
window.addEventListener('load', () => {
  const out = {images: [], cards: {}, page: {}, injected: document.querySelectorAll('h2 b, h1 b, li b, .card i').length};
  for (const i of document.images) out.images.push({src: i.getAttribute('src'), ok: i.complete && i.naturalWidth > 0, width: i.naturalWidth});
  for (const c of document.querySelectorAll('[data-capture]')) {
    const o = {};
    for (const k of c.querySelectorAll('[data-key]')) o[k.dataset.key] = k.textContent;
    out.cards[c.dataset.capture] = o;
  }
  for (const k of document.querySelectorAll('[data-key]')) if (!k.closest('[data-capture]')) out.page[k.dataset.key] = k.textContent;
  const pre = document.createElement('pre');
  pre.id = 'probe';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"#;
    let html = fs::read_to_string(page).unwrap();
    assert!(!html.contains("<script"), "{}: the delivered page has no script", page.display());
    let probed = html.replace("</body>", &format!("{PROBE}</body>"));
    let out = page.with_file_name(format!(".probe-{}", page.file_name().unwrap().to_string_lossy()));
    fs::write(&out, probed).unwrap();
    out
}

/// What the probe copy of `page` reports after Chromium loaded it.
fn shown(chrome: &Path, profile: &Path, page: &Path) -> Value {
    let probe = probe_copy(page);
    let o = browse(chrome, profile, &probe, &["--virtual-time-budget=10000", "--dump-dom"]);
    let _ = fs::remove_file(&probe);
    let dom = String::from_utf8_lossy(&o.stdout).into_owned();
    let start = dom.find("<pre id=\"probe\">").unwrap_or_else(|| {
        panic!("{}: no probe output (chromium {:?}):\n{}\n{}", page.display(), o.status, String::from_utf8_lossy(&o.stderr), dom)
    });
    let body = &dom[start + "<pre id=\"probe\">".len()..];
    let body = &body[..body.find("</pre>").expect("probe closes")];
    serde_json::from_str(&html_escape::decode_html_entities(body)).expect("probe output is JSON")
}

/// Screenshot of `page` at `width` x `height` CSS px into `png`; checks a PNG of that size came out.
fn screenshot(chrome: &Path, profile: &Path, page: &Path, png: &Path, width: u32, height: u32) {
    let o = browse(chrome, profile, page, &[&format!("--window-size={width},{height}"), &format!("--screenshot={}", png.display())]);
    let img = image::open(png).unwrap_or_else(|e| panic!("no screenshot of {} ({e}): {}", page.display(), String::from_utf8_lossy(&o.stderr)));
    assert_eq!((img.width(), img.height()), (width, height));
    eprintln!("screenshot of {}: {}", page.display(), png.display());
}

fn number(v: &Value, ptr: &str) -> f64 {
    v.pointer(ptr).and_then(Value::as_f64).unwrap_or_else(|| panic!("material.json lacks {ptr}"))
}

/// `text` (as the page shows a value, 4 decimals) equals `want` to its printed precision.
fn same(text: &str, want: f64, what: &str) {
    let got: f64 = text.trim().parse().unwrap_or_else(|_| panic!("{what}: {text:?} is not a number"));
    assert!((got - want).abs() <= 0.5e-4 + 1e-9, "{what}: page shows {got}, material.json has {want}");
}

fn same_triple(text: &str, want: [f64; 3], what: &str) {
    let parts: Vec<&str> = text.split(',').collect();
    assert_eq!(parts.len(), 3, "{what}: {text:?}");
    for (p, w) in parts.iter().zip(want) {
        same(p, w, what);
    }
}

fn triple(v: &Value, ptr: &str) -> [f64; 3] {
    [0, 1, 2].map(|i| number(v, &format!("{ptr}/{i}")))
}

/// A capture name a browser would misread unescaped: markup, quotes, `&`, `#`, `%`, a space.
const ODD: &str = "odd <b>name & \"q\" #1 %20";

#[test]
fn pages_load_in_chromium_and_show_the_package_values() {
    let Some(chrome) = chromium() else {
        eprintln!("skipped: chromium is not installed (scripts/setup.sh installs Debian's chromium)");
        return;
    };
    let root = scratch("report_pages");
    let (inbox, outbox, profile) = (root.join("inbox"), root.join("outbox"), root.join("chromium-profile"));
    copy_dir(&data("sample_capture"), &inbox.join(ODD));
    copy_dir(&data("bracketed_capture"), &inbox.join("bracketed_capture"));
    copy_dir(&data("sample_capture"), &inbox.join("typo"));
    fs::write(inbox.join("typo/capture.toml"), "[exemplar]\nroi = \"mask.png\"\n\n[probe]\nkidn = \"equirect\"\n").unwrap();
    let config = root.join("station.toml");
    fs::write(&config, "workers = 2\nsettle_ms = 200\npoll_interval_ms = 200\nspeed = \"fast\"\n").unwrap();

    // stderr is a pipe here: the daemon's log must carry no progress output.
    let o = Command::new(bin())
        .args(["watch", "--once", "--config"])
        .arg(&config)
        .arg("--inbox")
        .arg(&inbox)
        .arg("--outbox")
        .arg(&outbox)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "the typo capture fails, the others do not\n{log}");
    assert_no_progress(&log, "swatch watch --once");

    // The contact sheet.
    let index = outbox.join("index.html");
    screenshot(&chrome, &profile, &index, &root.join("index.png"), 1200, 900);
    let page = shown(&chrome, &profile, &index);
    let images = page["images"].as_array().unwrap();
    assert_eq!(images.len(), 2, "one thumbnail per package: {page}");
    for i in images {
        assert_eq!(i["ok"], true, "image did not load: {i}");
        assert!(i["width"].as_u64().unwrap() >= 512, "preview narrower than 512 px: {i}");
    }
    assert_eq!(page["injected"], 0, "a capture name became markup: {page}");
    assert_eq!((page["page"]["done"].as_str(), page["page"]["failed"].as_str()), (Some("2"), Some("1")), "{page}");
    let cards = page["cards"].as_object().unwrap();
    assert_eq!(cards.len(), 3, "{page}");
    for name in [ODD, "bracketed_capture"] {
        let card = &cards[name];
        let m: Value = serde_json::from_str(&fs::read_to_string(outbox.join(name).join("material.json")).unwrap()).unwrap();
        assert_eq!(card["capture"], name);
        assert_eq!(card["state"], "done");
        same_triple(card["diffuse_albedo"].as_str().unwrap(), triple(&m, "/brdf/diffuse_albedo"), "index rho_d");
        same(card["specular_albedo"].as_str().unwrap(), number(&m, "/brdf/specular_albedo"), "index rho_s");
        same(card["roughness"].as_str().unwrap(), number(&m, "/brdf/roughness"), "index m");
        let nw = m["diagnostics"]["warnings"].as_array().unwrap().len();
        assert_eq!(card["warnings"], nw.to_string(), "{name}");
        assert!(!card["took"].as_str().unwrap_or("").is_empty(), "time taken shown: {card}");
    }
    let err: Value = serde_json::from_str(&fs::read_to_string(outbox.join("typo/error.json")).unwrap()).unwrap();
    assert_eq!(cards["typo"]["state"], "failed");
    assert_eq!(cards["typo"]["stage"], err["stage"]);
    assert_eq!(cards["typo"]["message"], err["message"]);

    // Each package's report.
    for (name, with_chart) in [(ODD, false), ("bracketed_capture", true)] {
        let dir = outbox.join(name);
        let report = dir.join("report.html");
        let png = root.join(format!("report_{}.png", if with_chart { "chart" } else { "odd" }));
        screenshot(&chrome, &profile, &report, &png, 1000, 2400);
        let page = shown(&chrome, &profile, &report);
        let m: Value = serde_json::from_str(&fs::read_to_string(dir.join("material.json")).unwrap()).unwrap();
        let srcs: Vec<&str> = page["images"].as_array().unwrap().iter().map(|i| i["src"].as_str().unwrap()).collect();
        let want: &[&str] = if with_chart { &["preview.png", "chart.png"] } else { &["preview.png"] };
        assert_eq!(srcs, want, "{name}: {page}");
        for i in page["images"].as_array().unwrap() {
            assert_eq!(i["ok"], true, "{name}: image did not load: {i}");
        }
        assert_eq!(page["injected"], 0, "{name}: {page}");
        let v = &page["page"];
        assert_eq!(v["capture"], name);
        same_triple(v["diffuse_albedo"].as_str().unwrap(), triple(&m, "/brdf/diffuse_albedo"), "report rho_d");
        same(v["specular_albedo"].as_str().unwrap(), number(&m, "/brdf/specular_albedo"), "report rho_s");
        same(v["roughness"].as_str().unwrap(), number(&m, "/brdf/roughness"), "report m");
        same_triple(v["gains"].as_str().unwrap(), triple(&m, "/white_balance/gains"), "report gains");
        assert_eq!(v["white_balance_source"], m["white_balance"]["source"]);
        assert_eq!(v["warnings"], m["diagnostics"]["warnings"].as_array().unwrap().len().to_string());
        assert_eq!(v["profile_points"], m["diagnostics"]["profile_loss"].as_array().unwrap().len().to_string());
        let html = fs::read_to_string(&report).unwrap();
        assert_eq!(html.matches("<circle").count(), m["diagnostics"]["profile_loss"].as_array().unwrap().len(), "one plotted point per profile sample");
        assert_eq!(html.matches("<polygon").count(), if with_chart { 24 } else { 0 }, "the 24 patch squares on the chart");
    }
    // No probe copy left beside the pages.
    for dir in [outbox.clone(), outbox.join(ODD), outbox.join("bracketed_capture")] {
        for e in fs::read_dir(&dir).unwrap().flatten() {
            assert!(!e.file_name().to_string_lossy().starts_with(".probe-"), "{}", e.path().display());
        }
    }

    // `swatch status` prints the same summary: one row per capture, the failure's advice.
    let s = Command::new(bin()).arg("status").arg(&outbox).output().unwrap();
    let text = String::from_utf8_lossy(&s.stdout).into_owned();
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    assert!(text.contains("running 0, done 2, failed 1"), "{text}");
    let m: Value = serde_json::from_str(&fs::read_to_string(outbox.join("bracketed_capture/material.json")).unwrap()).unwrap();
    let row = text.lines().find(|l| l.trim_start().starts_with("bracketed_capture ")).expect("a row for bracketed_capture");
    for ptr in ["/brdf/specular_albedo", "/brdf/roughness"] {
        assert!(row.contains(&format!("{:.4}", number(&m, ptr))), "{ptr} not in {row:?}");
    }
    assert!(text.contains(&format!("failed at {}: {}", err["stage"].as_str().unwrap(), err["message"].as_str().unwrap())), "{text}");
    assert!(text.contains("what to do: "), "{text}");
}

/// No progress drawing in `text` (output to a pipe or a file): no carriage return, no
/// terminal escape sequence, no bar.
fn assert_no_progress(text: &str, what: &str) {
    assert!(!text.contains('\r'), "{what}: carriage return in non-terminal output:\n{text:?}");
    assert!(!text.contains('\u{1b}'), "{what}: terminal escape in non-terminal output:\n{text:?}");
    assert!(!text.contains("=>") && !text.contains("eta "), "{what}: a progress bar in non-terminal output:\n{text}");
}

#[test]
fn progress_shows_on_a_terminal_only() {
    let root = scratch("report_progress");
    let brackets = data("bracketed_capture/exemplar");
    let toml = data("bracketed_capture/capture.toml");
    let merge = |out: &str| {
        vec![
            "merge".to_string(),
            brackets.display().to_string(),
            "--capture-toml".into(),
            toml.display().to_string(),
            "--out".into(),
            root.join(out).display().to_string(),
        ]
    };
    // stderr to a pipe: no progress.
    let o = Command::new(bin()).args(merge("piped.exr")).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_no_progress(&String::from_utf8_lossy(&o.stderr), "swatch merge");
    assert_no_progress(&String::from_utf8_lossy(&o.stdout), "swatch merge (stdout)");

    // On a terminal (util-linux `script` gives the command a pseudo-terminal): the bar is drawn.
    let cmdline = std::iter::once(bin().to_string())
        .chain(merge("tty.exr"))
        .map(|a| format!("'{}'", a.replace('\'', "'\\''")))
        .collect::<Vec<_>>()
        .join(" ");
    let Ok(o) = Command::new("script").args(["-q", "-e", "-c", &cmdline, "/dev/null"]).output() else {
        eprintln!("skipped (terminal half): util-linux `script` is not installed");
        return;
    };
    let tty = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{tty}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(tty.contains("merge [") && tty.contains("/5"), "no progress bar on a terminal:\n{tty:?}");
    assert!(root.join("tty.exr").is_file() && root.join("piped.exr").is_file());
}
