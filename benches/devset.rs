//! Speed against error of the estimator on the independent dev captures (`../shared/data/devset`
//! and `devset2`, path-traced by Mitsuba 3), per half of the fixed split (tuned / held out).
//!
//! `cargo bench --bench devset [-- [--settings robust/fast,robust/default,...] [--filter NAME]
//! [--scale K] [--plot out/devset_speed_error.png]]`; `-- --help` lists every option. Without
//! ../shared it says so and exits 0.

use std::path::{Path, PathBuf};
use std::time::Instant;
use swatch::brdf::Brdf;
use swatch::devset::{self, ErrorSummary, Half};
use swatch::estimate::{estimate, EstimatorSettings, Method, Speed};
use swatch::render::Integrator;

struct Args {
    settings: Vec<(Method, Speed)>,
    filter: Option<String>,
    scale: f32,
    plot: Option<PathBuf>,
    per_capture: bool,
    /// `path.to.key=json` overrides of the preset's settings (experiments without a rebuild).
    overrides: Vec<(String, serde_json::Value)>,
    /// Print only the tuned half (while tuning: the held-out half stays unseen).
    tuned_only: bool,
    /// Also print the loss at the truth and at the estimate (search failure or biased loss?).
    diagnose: bool,
    /// Folder holding `devset` and `devset2` (default `../shared/data`).
    data: PathBuf,
}

const USAGE: &str = "usage: cargo bench --bench devset -- [options]
  --settings LIST   comma-separated method/speed pairs (robust/fast, robust/default,
                    robust/accurate, paper/default; default: all four)
  --filter NAMES    only captures whose folder name contains one of these (comma-separated)
  --tuned-only      only the tuned half (the held-out half stays unseen while tuning)
  --set KEY=JSON    override a setting by key path, e.g. robust.reverse_weight=0.3
  --scale K         multiply every photo by K (albedos are reported divided by K)
  --diagnose        also print the loss at the truth against the loss at the estimate
  --quiet           no per-capture lines, only the summaries
  --plot FILE       speed-against-error plot (default target/devset_speed_error.png)
  --no-plot         no plot
  --data DIR        folder holding devset/ and devset2/ with truth.json per capture
                    (default ../shared/data)
environment: DEVSET_DUMP=FILE appends one JSON line per capture and setting";

/// Prints `message` and the usage, and exits 2: a mistyped command line measures nothing.
fn usage_error(message: &str) -> ! {
    eprintln!("{message}\n{USAGE}");
    std::process::exit(2)
}

fn parse_args() -> Args {
    let mut a = Args {
        settings: vec![
            (Method::Robust, Speed::Fast),
            (Method::Robust, Speed::Default),
            (Method::Robust, Speed::Accurate),
            (Method::Paper, Speed::Default),
        ],
        filter: None,
        scale: 1.0,
        plot: Some(PathBuf::from("target/devset_speed_error.png")),
        per_capture: true,
        overrides: Vec::new(),
        tuned_only: false,
        diagnose: false,
        data: Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
    };
    // A value an option needs, or the usage and exit 2.
    let value = |it: &mut dyn Iterator<Item = String>, opt: &str| -> String {
        it.next().unwrap_or_else(|| usage_error(&format!("{opt} needs a value")))
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        match arg.as_str() {
            "--settings" => {
                let parse = |s: &str| -> Option<(Method, Speed)> {
                    let (m, sp) = s.split_once('/')?;
                    let m = match m { "robust" => Method::Robust, "paper" => Method::Paper, _ => return None };
                    let sp = match sp { "fast" => Speed::Fast, "default" => Speed::Default, "accurate" => Speed::Accurate, _ => return None };
                    Some((m, sp))
                };
                a.settings = value(&mut it, "--settings")
                    .split(',')
                    .map(|s| parse(s).unwrap_or_else(|| usage_error(&format!("--settings: {s} is not METHOD/SPEED"))))
                    .collect()
            }
            "--filter" => a.filter = Some(value(&mut it, "--filter")),
            "--scale" => {
                let v = value(&mut it, "--scale");
                a.scale = v.parse().unwrap_or_else(|_| usage_error(&format!("--scale {v}: not a number")))
            }
            "--plot" => a.plot = Some(PathBuf::from(value(&mut it, "--plot"))),
            "--data" => a.data = PathBuf::from(value(&mut it, "--data")),
            "--no-plot" => a.plot = None,
            "--quiet" => a.per_capture = false,
            "--tuned-only" => a.tuned_only = true,
            "--diagnose" => a.diagnose = true,
            "--set" => {
                let kv = value(&mut it, "--set");
                let Some((k, v)) = kv.split_once('=') else { usage_error(&format!("--set {kv}: expected KEY=VALUE")) };
                let v = serde_json::from_str(v).unwrap_or(serde_json::Value::String(v.to_string()));
                a.overrides.push((k.to_string(), v));
            }
            "--help" | "-h" => {
                println!("{USAGE}");
                std::process::exit(0)
            }
            // cargo bench passes --bench to every harness-less bench.
            "--bench" => {}
            other => usage_error(&format!("unknown option {other}")),
        }
    }
    a
}

/// The preset with `overrides` applied by key path (`robust.reverse_weight=0.3`); a path the
/// preset does not have is an error (a misspelt or removed key would otherwise change nothing).
fn settings_for(method: Method, speed: Speed, overrides: &[(String, serde_json::Value)]) -> EstimatorSettings {
    let preset = EstimatorSettings::preset(method, speed);
    if overrides.is_empty() {
        return preset;
    }
    let mut v = serde_json::to_value(&preset).expect("settings serialise");
    for (path, value) in overrides {
        let mut node = &mut v;
        for key in path.split('.') {
            node = match node.get_mut(key) {
                Some(n) => n,
                None => {
                    eprintln!("--set {path}: the {} settings have no `{key}`", label(method, speed));
                    std::process::exit(2)
                }
            };
        }
        *node = value.clone();
    }
    serde_json::from_value(v).unwrap_or_else(|e| panic!("bad --set override: {e}"))
}

/// Loss of the robust fit at the truth (albedos as true and refitted at the true m) against
/// the loss at the estimate: a lower loss at the estimate means the loss, not the search, errs.
fn diagnose(cap: &devset::DevCapture, integ: &Integrator, s: &EstimatorSettings, est: &Brdf, terms: Option<&swatch::estimate::robust::ModelTerms>) {
    use swatch::estimate::robust::{loss_at, PhotoCloud, SphereSamples};
    use swatch::estimate::search::{fit_albedos, PatternSearch};
    let Ok(prepared) = swatch::estimate::prepare::prepare(&cap.photo, &cap.mask, &s.prefilter, &cap.dir) else { return };
    // A cloud of `pixels` with the same loss as the estimate's final fit: its departures and its
    // colour surface.
    let cloud_of = |pixels: &[[f32; 3]]| {
        let mut c = PhotoCloud::new(pixels, prepared.raw_noise_sqrt, s.robust.max_photo_points);
        if let Some(t) = terms {
            c.set_terms(t.terms());
            c.set_surface(t.surface());
        }
        c
    };
    let cloud = cloud_of(&prepared.pixels);
    let sphere = swatch::render::AnalysisSphere::new(s.sphere_diameter);
    let cd = swatch::render::diffuse_basis(integ, &sphere.normals);
    let theta = |b: &Brdf| glam::Vec4::new(b.diffuse_albedo[0], b.diffuse_albedo[1], b.diffuse_albedo[2], b.specular_albedo);
    let at_truth = SphereSamples::render(integ, &sphere, &cd, cap.truth.roughness, &s.robust);
    let at_est = SphereSamples::render(integ, &sphere, &cd, est.roughness, &s.robust);
    let lt = loss_at(&cloud, &at_truth, theta(&cap.truth), &s.robust);
    let search = PatternSearch { initial_step: 0.03, final_step: s.robust.final_step, max_evaluations: s.robust.max_evaluations };
    let refit = fit_albedos(&cloud, &at_truth, theta(&cap.truth), 1.0, &search, &s.robust);
    let r = refit.theta;
    let le = loss_at(&cloud, &at_est, theta(est), &s.robust);
    println!(
        "    loss at truth {:.4} (fwd {:.4}), truth m refit {:.4} -> rho_d [{:.3} {:.3} {:.3}] rho_s {:.4}; at estimate {:.4} (fwd {:.4}) => {}",
        lt.0, lt.1, refit.loss, r.x, r.y, r.z, r.w,
        le.0, le.1, if le.0 < refit.loss { "loss biased" } else { "search failure" }
    );
    // Which pixels make the difference: the forward term over bands of the photo's pixels by
    // brightness (brightest first), each weighted by its share of the pixels.
    let mut by_luminance: Vec<[f32; 3]> = prepared.pixels.clone();
    by_luminance.sort_by(|a, b| swatch::image::luminance(*b).total_cmp(&swatch::image::luminance(*a)));
    let forward_only = swatch::estimate::robust::RobustParams { reverse_weight: 0.0, ..s.robust.clone() };
    let n = by_luminance.len();
    let mut line = String::from("    forward term by brightness band (truth / truth m refit / estimate):");
    for (lo, hi) in [(0.0, 0.005), (0.005, 0.02), (0.02, 0.1), (0.1, 0.5), (0.5, 1.0)] {
        let (a, b) = ((lo * n as f32) as usize, ((hi * n as f32) as usize).min(n));
        if b <= a {
            continue;
        }
        let band = cloud_of(&by_luminance[a..b]);
        let w = (b - a) as f32 / n as f32;
        let f = |samples: &SphereSamples, th: glam::Vec4| loss_at(&band, samples, th, &forward_only).1 * w;
        line += &format!(
            " top {:.1}-{:.1} %: {:.4} / {:.4} / {:.4};",
            lo * 100.0, hi * 100.0, f(&at_truth, theta(&cap.truth)), f(&at_truth, r), f(&at_est, theta(est))
        );
    }
    println!("{line}");
}

/// Relative rise of the profile loss above its minimum at roughness `m` (piecewise linear in
/// log m): the tolerance an interval would need to hold `m`.
fn profile_rise_at(fits: &[swatch::estimate::FitSample], m: f32) -> f32 {
    let mut p: Vec<(f32, f32)> = fits.iter().map(|f| (f.roughness.ln(), f.loss)).collect();
    p.sort_by(|a, b| a.0.total_cmp(&b.0));
    let min = p.iter().map(|q| q.1).fold(f32::INFINITY, f32::min);
    let x = m.ln();
    let l = match p.iter().position(|q| q.0 >= x) {
        Some(0) => p[0].1,
        Some(i) => {
            let (a, b) = (p[i - 1], p[i]);
            a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0).max(1e-9)
        }
        None => p.last().map(|q| q.1).unwrap_or(min),
    };
    l / min.max(1e-12) - 1.0
}

/// One capture's result under one setting: estimate, truth, half, ms, whether the estimate
/// warned that it is poorly determined.
type Outcome = (Brdf, Brdf, Half, f64, bool);

fn label(m: Method, s: Speed) -> String {
    format!("{m:?}/{s:?}").to_lowercase()
}

fn main() {
    let args = parse_args();
    let dirs = devset::capture_dirs(&args.data);
    if dirs.is_empty() {
        println!("skipped: no dev captures under {} (the dev set lives in ../shared)", args.data.display());
        return;
    }
    // Per setting, per capture.
    let mut results: Vec<Vec<Outcome>> = vec![Vec::new(); args.settings.len()];
    // Per setting: (half, truth inside the 90 % intervals, profile rise needed to reach the true m).
    let mut coverage: Vec<Vec<(Half, bool, f32)>> = vec![Vec::new(); args.settings.len()];
    // On a terminal, a bar over the captures x settings (stderr; the table goes to stdout).
    let chosen = |name: &str| {
        args.filter.as_ref().is_none_or(|f| f.split(',').any(|p| name.contains(p))) && !(args.tuned_only && devset::half_of(name) == Half::HeldOut)
    };
    let dir_name = |dir: &PathBuf| dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let pb = swatch::progress::bar((dirs.iter().filter(|d| chosen(&dir_name(d))).count() * args.settings.len()) as u64, "dev captures");
    for dir in &dirs {
        let name = dir_name(dir);
        if !chosen(&name) {
            continue;
        }
        let mut cap = match devset::load(dir) {
            Ok(c) => c,
            Err(e) => {
                pb.suspend(|| println!("{name}: cannot read: {e}"));
                continue;
            }
        };
        if args.scale != 1.0 {
            for p in &mut cap.photo.pixels {
                *p = p.map(|x| x * args.scale);
            }
        }
        let t = cap.truth;
        let integ = Integrator::new(&cap.probe);
        for (si, &(method, speed)) in args.settings.iter().enumerate() {
            pb.set_message(format!("{name} {}", label(method, speed)));
            let s = settings_for(method, speed, &args.overrides);
            let t0 = Instant::now();
            let r = estimate(&cap.photo, &cap.mask, None, &integ, &s, &cap.dir);
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            match r {
                Ok(est) => {
                    let warned = devset::warns_poorly_determined(&est);
                    let mut b = est.brdf;
                    // Report against the truth of the unscaled capture, albedos rescaled.
                    b.diffuse_albedo = b.diffuse_albedo.map(|x| x / args.scale);
                    b.specular_albedo /= args.scale;
                    if args.per_capture {
                        pb.suspend(|| println!(
                            "{name:<34} {:<16} {ms:>7.0} ms  rho_d [{:.3} {:.3} {:.3}] ({:.3} {:.3} {:.3})  rho_s {:.4} ({:.4})  m {:.4} ({:.4}) {:+.0}%",
                            label(method, speed),
                            b.diffuse_albedo[0], b.diffuse_albedo[1], b.diffuse_albedo[2],
                            t.diffuse_albedo[0], t.diffuse_albedo[1], t.diffuse_albedo[2],
                            b.specular_albedo, t.specular_albedo, b.roughness, t.roughness,
                            100.0 * (b.roughness / t.roughness - 1.0),
                        ));
                    }
                    if let Ok(path) = std::env::var("DEVSET_DUMP") {
                        use std::io::Write;
                        let line = serde_json::json!({
                            "name": name, "setting": label(method, speed), "half": format!("{:?}", cap.half),
                            "truth": cap.truth, "estimate": est.brdf, "fits": est.fits, "model_terms": est.model_terms,
                            "uncertainty": est.uncertainty, "warned": warned,
                        });
                        if let Ok(mut f) = std::fs::OpenOptions::new().create(true).append(true).open(path) {
                            let _ = writeln!(f, "{line}");
                        }
                    }
                    if let Some(u) = &est.uncertainty {
                        let inside = (0..3).all(|c| u.diffuse_albedo[c].contains(t.diffuse_albedo[c] * args.scale))
                            && u.specular_albedo.contains(t.specular_albedo * args.scale)
                            && u.roughness.contains(t.roughness);
                        let rise = profile_rise_at(&est.fits, t.roughness);
                        if args.per_capture {
                            pb.suspend(|| println!("    {u}; truth inside: {inside}; profile rise at the true m {rise:.3}"));
                        }
                        coverage[si].push((cap.half, inside, rise));
                    }
                    if args.diagnose {
                        diagnose(&cap, &integ, &s, &est.brdf, est.model_terms.as_ref());
                    }
                    results[si].push((b, t, cap.half, ms, warned));
                }
                Err(e) => pb.suspend(|| println!("{name:<34} {:<16} failed: {e}", label(method, speed))),
            }
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    let mut points: Vec<PlotPoint> = Vec::new();
    println!("\n## Dev captures (independent path tracer), scale {}", args.scale);
    println!("{:<16} {:<9} {:>8}  summary", "setting", "half", "mean ms");
    for (si, &(method, speed)) in args.settings.iter().enumerate() {
        for (half, name) in [(None, "all"), (Some(Half::Tuned), "tuned"), (Some(Half::HeldOut), "held-out")] {
            if args.tuned_only && half == Some(Half::HeldOut) {
                continue;
            }
            let rows: Vec<_> = results[si].iter().filter(|r| half.is_none_or(|h| r.2 == h)).collect();
            if rows.is_empty() {
                continue;
            }
            let pairs: Vec<(Brdf, Brdf)> = rows.iter().map(|r| (r.0, r.1)).collect();
            let ms = rows.iter().map(|r| r.3).sum::<f64>() / rows.len() as f64;
            let cov: Vec<&(Half, bool, f32)> = coverage[si].iter().filter(|c| half.is_none_or(|h| c.0 == h)).collect();
            let covered = if cov.is_empty() { String::new() } else {
                let mut rises: Vec<f32> = cov.iter().map(|c| c.2).collect();
                rises.sort_by(|a, b| a.total_cmp(b));
                format!(
                    "  90 % intervals hold the truth {:>3.0} %  (profile rise at true m: median {:.3}, 80th pct {:.3}, 90th {:.3})",
                    100.0 * cov.iter().filter(|c| c.1).count() as f32 / cov.len() as f32,
                    rises[rises.len() / 2], rises[(rises.len() * 8 / 10).min(rises.len() - 1)], rises[(rises.len() * 9 / 10).min(rises.len() - 1)]
                )
            };
            let summary = ErrorSummary::of(&pairs);
            println!("{:<16} {:<9} {:>8.0}  {summary}{covered}", label(method, speed), name, ms);
            // What a user who heeds the estimator's warnings gets, and what the warnings caught.
            for (warned, which) in [(false, "no warning"), (true, "warned")] {
                let part: Vec<(Brdf, Brdf)> = rows.iter().filter(|r| r.4 == warned).map(|r| (r.0, r.1)).collect();
                if !part.is_empty() {
                    println!("{:<16} {:<9} {:>8}    {which}: {}", "", "", "", ErrorSummary::of(&part));
                }
            }
            if half.is_some() {
                points.push(PlotPoint { setting: label(method, speed), held_out: half == Some(Half::HeldOut), ms, summary });
            }
        }
    }
    if let Some(path) = &args.plot {
        match plot(&points, path) {
            Ok(()) => println!("\nspeed against error plot: {}", path.display()),
            Err(e) => println!("\nno plot written ({}): {e}", path.display()),
        }
    }
}

/// One setting on one half of the dev captures, for the plot.
struct PlotPoint {
    setting: String,
    held_out: bool,
    ms: f64,
    summary: ErrorSummary,
}

/// Reads one error figure out of a summary.
type Metric = fn(&ErrorSummary) -> f32;

/// DejaVu Sans, the font the plot's text is drawn with (Debian fonts-dejavu-core).
const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Writes a PNG of mean time per capture (log axis) against the RMSE of rho_d, rho_s and m:
/// one panel per parameter, one colour per setting, filled = tuned half, open = held out.
fn plot(points: &[PlotPoint], path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    if points.is_empty() {
        return Err("nothing to plot".into());
    }
    let font = std::fs::read(FONT).map_err(|e| format!("{FONT}: {e}"))?;
    plotters::style::register_font("sans-serif", FontStyle::Normal, Box::leak(font.into_boxed_slice()))
        .map_err(|_| "the font could not be registered")?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let root = BitMapBackend::new(path, (1500, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let (title, body) = root.split_vertically(40);
    title.titled("swatch estimator on the 46 dev captures: time per capture against RMSE (filled: tuned half, open: held out)", ("sans-serif", 20))?;
    let panels = body.split_evenly((1, 3));
    let settings: Vec<String> = {
        let mut v: Vec<String> = points.iter().map(|p| p.setting.clone()).collect();
        v.dedup();
        v
    };
    let colour = |s: &str| Palette99::pick(settings.iter().position(|x| x == s).unwrap_or(0)).to_rgba();
    let (t_lo, t_hi) = points.iter().fold((f64::INFINITY, 0.0f64), |(a, b), p| (a.min(p.ms), b.max(p.ms)));
    let metrics: [(&str, Metric); 3] =
        [("RMSE rho_d", |s| s.rmse_diffuse), ("RMSE rho_s", |s| s.rmse_specular), ("RMSE m", |s| s.rmse_roughness)];
    for (panel, (name, get)) in panels.iter().zip(metrics) {
        let y_hi = points.iter().map(|p| get(&p.summary)).fold(0.0f32, f32::max) * 1.15 + 1e-4;
        let mut chart = ChartBuilder::on(panel)
            .margin(12)
            .caption(name, ("sans-serif", 18))
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d((t_lo * 0.7..t_hi * 1.4).log_scale(), 0f32..y_hi)?;
        chart.configure_mesh().x_desc("mean ms per capture").y_desc(name).label_style(("sans-serif", 13)).draw()?;
        for s in &settings {
            let c = colour(s);
            let mine: Vec<&PlotPoint> = points.iter().filter(|p| &p.setting == s).collect();
            chart
                .draw_series(mine.iter().map(|p| {
                    let style = if p.held_out { c.stroke_width(2) } else { c.filled() };
                    Circle::new((p.ms, get(&p.summary)), 6, style)
                }))?
                .label(s.as_str())
                .legend(move |(x, y)| Circle::new((x, y), 5, c.filled()));
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).label_font(("sans-serif", 13)).draw()?;
    }
    root.present()?;
    Ok(())
}
