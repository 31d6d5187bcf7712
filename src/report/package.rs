//! `report.html` in each package: the photo crop beside the estimate rendered at the same
//! exposure (preview.png), the profile loss over roughness, the chart with the patches read
//! (chart.png with the sampled squares outlined, and each patch's reading beside its reference
//! colour), the white-balance gains, warnings and timings. Every value is read back from the
//! package's own material.json (through the typed record, [`MaterialRecord`]), so the page
//! shows what the package says.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use super::{esc, num, srgb_hex, STYLE};
use crate::chart::{ChartReading, Reference, FIRST_NEUTRAL};
use crate::error::{Error, Result};
use crate::image::{luminance, RgbImage};
use crate::material::MaterialRecord;

/// File name of the package report.
pub const REPORT_FILE: &str = "report.html";

/// File name of the chart figure in the package.
pub const CHART_FILE: &str = "chart.png";

/// Longest side of chart.png, pixels.
pub const CHART_MAX_PX: usize = 480;

/// The chart as photographed, white-balanced, with the squares its patches were read from:
/// what chart.png shows and report.html outlines. Built while the full photo is in memory.
#[derive(Clone, Debug)]
pub struct ChartFigure {
    /// Linear RGB, white-balanced, at `1 / scale` of the photo's resolution.
    pub image: RgbImage,
    /// Exposure that puts the white patch at 0.85 (linear) in chart.png.
    pub exposure: f32,
    /// The sampled square of each patch (reference order) in `image` pixels, four corners.
    pub patches: Vec<[[f32; 2]; 4]>,
}

impl ChartFigure {
    /// The figure of `reading` in `photo` (not yet white-balanced; `gains` are applied here),
    /// the patch squares inset by `inset` of their side as the reading sampled them.
    pub fn new(photo: &RgbImage, reading: &ChartReading, inset: f32) -> Result<Self> {
        let reference = Reference::classic()?;
        let xs = reading.corners.map(|c| c[0]);
        let ys = reading.corners.map(|c| c[1]);
        let (x0, x1) = (xs.iter().copied().fold(f32::INFINITY, f32::min), xs.iter().copied().fold(f32::NEG_INFINITY, f32::max));
        let (y0, y1) = (ys.iter().copied().fold(f32::INFINITY, f32::min), ys.iter().copied().fold(f32::NEG_INFINITY, f32::max));
        if !(x0.is_finite() && y0.is_finite() && x1 > x0 && y1 > y0) {
            return Err(Error::Usage(format!("the chart corners {:?} enclose no area", reading.corners)));
        }
        let margin = 0.08 * (x1 - x0).max(y1 - y0);
        let clamp_x = |v: f32| (v.max(0.0) as usize).min(photo.width);
        let clamp_y = |v: f32| (v.max(0.0) as usize).min(photo.height);
        let (cx0, cx1) = (clamp_x(x0 - margin), clamp_x(x1 + margin + 1.0));
        let (cy0, cy1) = (clamp_y(y0 - margin), clamp_y(y1 + margin + 1.0));
        let (w, h) = (cx1.saturating_sub(cx0), cy1.saturating_sub(cy0));
        if w < 2 || h < 2 {
            return Err(Error::Usage(format!("the chart corners {:?} lie outside the {}x{} photo", reading.corners, photo.width, photo.height)));
        }
        let k = w.max(h).div_ceil(CHART_MAX_PX).max(1);
        let (fw, fh) = ((w / k).max(1), (h / k).max(1));
        let crop = photo.crop(cx0, cy0, fw * k, fh * k);
        let mut image = if k > 1 { crate::cv::resize_area(&crop, fw, fh)? } else { crop };
        for p in &mut image.pixels {
            for (v, g) in p.iter_mut().zip(reading.gains) {
                *v = if v.is_finite() { *v * g } else { 0.0 };
            }
        }
        let white = reading.patches.get(FIRST_NEUTRAL).map(|p| {
            let m = p.median;
            luminance([m[0] * reading.gains[0], m[1] * reading.gains[1], m[2] * reading.gains[2]])
        });
        let exposure = match white {
            Some(l) if l > 0.0 && l.is_finite() => 0.85 / l,
            _ => 1.0,
        };
        let hmg = crate::cv::perspective_transform(reference.patch_area_corners(), reading.corners)?;
        let inset = inset.clamp(0.0, 0.45);
        let to_fig = |u: f32, v: f32| {
            let [x, y] = crate::cv::project(&hmg, f64::from(u), f64::from(v));
            [((x - cx0 as f64) / k as f64) as f32, ((y - cy0 as f64) / k as f64) as f32]
        };
        let patches = (0..reference.patches.len())
            .map(|i| {
                let (px, py, side) = reference.patch_square(i);
                let (a, b) = (px + inset * side, px + (1.0 - inset) * side);
                let (c, d) = (py + inset * side, py + (1.0 - inset) * side);
                [to_fig(a, c), to_fig(b, c), to_fig(b, d), to_fig(a, d)]
            })
            .collect();
        Ok(Self { image, exposure, patches })
    }
}

/// Writes `report.html` (and `chart.png` when there is a `chart` figure) into the package
/// folder `dir`, which already holds material.json and preview.png.
pub fn write_package_report(dir: &Path, chart: Option<&ChartFigure>) -> Result<()> {
    let path = dir.join("material.json");
    let material = MaterialRecord::read(&path)?;
    if let Some(fig) = chart {
        crate::io::write_png_srgb(&dir.join(CHART_FILE), &fig.image, fig.exposure)?;
    }
    let has = |name: &str| dir.join(name).is_file();
    let page = html(&material, chart, &has, &path)?;
    super::write_text_atomically(&dir.join(REPORT_FILE), &page)
}

/// `x` when finite.
fn finite(x: f32) -> Option<f64> {
    Some(f64::from(x)).filter(|v| v.is_finite())
}

/// The three values when all are finite.
fn finite3(x: [f32; 3]) -> Option<[f64; 3]> {
    Some([finite(x[0])?, finite(x[1])?, finite(x[2])?])
}

/// The page for `m` (a material.json); `has` says which files the package holds.
fn html(m: &MaterialRecord, figure: Option<&ChartFigure>, has: &dyn Fn(&str) -> bool, path: &Path) -> Result<String> {
    let missing = |key: &str| Error::invalid(path, format!("{key} is not a finite number"));
    let capture = m.capture.as_str();
    let rho_d = finite3(m.brdf.diffuse_albedo).ok_or_else(|| missing("brdf.diffuse_albedo"))?;
    let rho_s = finite(m.brdf.specular_albedo).ok_or_else(|| missing("brdf.specular_albedo"))?;
    let rough = finite(m.brdf.roughness).ok_or_else(|| missing("brdf.roughness"))?;
    let model = m.brdf.model.as_str();
    let u = m.uncertainty.as_ref();
    let interval = |i: Option<&crate::estimate::uncertainty::Interval>| Some((finite(i?.low)?, finite(i?.high)?));
    let mut h = String::new();
    let _ = writeln!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{} - swatch material report</title><style>{STYLE}</style></head><body>\n\
         <p><a href=\"../index.html\">station</a></p><h1 data-key=\"capture\">{}</h1>\n<p class=\"muted\">{} &middot; {} {}</p>",
        esc(capture),
        esc(capture),
        esc(model),
        esc(&m.software.name),
        esc(&m.software.version),
    );

    // The estimate.
    h.push_str("<h2>Estimate</h2>\n<table><tr><th></th><th>value</th><th>90 % interval</th></tr>\n");
    let iv = |lo_hi: Option<(f64, f64)>, d: usize| lo_hi.map(|(a, b)| format!("{} .. {}", num(Some(a), d), num(Some(b), d))).unwrap_or_else(|| "n/a".into());
    let _ = writeln!(
        h,
        "<tr><th>rho_d (diffuse albedo, linear RGB)</th><td><span class=\"swatch\" style=\"background:{}\"></span> <span class=\"num\" data-key=\"diffuse_albedo\">{}, {}, {}</span></td><td class=\"num\">{}<br>{}<br>{}</td></tr>\n\
         <tr><th>rho_s (specular albedo, Schlick F0)</th><td class=\"num\" data-key=\"specular_albedo\">{}</td><td class=\"num\">{}</td></tr>\n\
         <tr><th>m (roughness, Beckmann RMS slope)</th><td class=\"num\" data-key=\"roughness\">{}</td><td class=\"num\">{}</td></tr></table>",
        srgb_hex(rho_d.map(|x| x as f32)),
        num(Some(rho_d[0]), 4),
        num(Some(rho_d[1]), 4),
        num(Some(rho_d[2]), 4),
        iv(interval(u.map(|u| &u.diffuse_albedo[0])), 3),
        iv(interval(u.map(|u| &u.diffuse_albedo[1])), 3),
        iv(interval(u.map(|u| &u.diffuse_albedo[2])), 3),
        num(Some(rho_s), 4),
        iv(interval(u.map(|u| &u.specular_albedo)), 4),
        num(Some(rough), 4),
        iv(interval(u.map(|u| &u.roughness)), 4),
    );

    // Photo beside the render.
    h.push_str("<h2>Photo and estimate</h2>\n");
    if has("preview.png") {
        h.push_str(
            "<figure><img src=\"preview.png\" alt=\"photo crop beside the estimate\" style=\"max-width:100%;min-width:512px\">\
             <figcaption>left: the exemplar crop as the estimator used it (white-balanced, denoised); right: a sphere rendered \
             with the estimate under the capture's probe; same exposure, sRGB.</figcaption></figure>\n",
        );
    }
    if has("mesostructure_preview.png") {
        h.push_str("<figure><img src=\"mesostructure_preview.png\" alt=\"mesostructure preview\" style=\"max-width:100%\"><figcaption>mesostructure preview</figcaption></figure>\n");
    }

    // Profile loss.
    h.push_str("<h2>Profile loss over roughness</h2>\n");
    let profile: Vec<[f64; 2]> = m.diagnostics.profile_loss.iter().filter_map(|&[r, l]| Some([finite(r)?, finite(l)?])).collect();
    match super::plot::profile_svg(&profile, Some(rough), interval(u.map(|u| &u.roughness))) {
        Some(svg) => {
            let _ = writeln!(
                h,
                "<figure>{svg}<figcaption>the estimator's loss at each roughness it evaluated, albedos refitted at each \
                 (<span data-key=\"profile_points\">{}</span> points); red: the estimate; blue band: its 90 % interval.</figcaption></figure>",
                profile.len()
            );
        }
        None => h.push_str("<p class=\"muted\">no profile recorded</p>\n"),
    }

    // Chart and white balance.
    h.push_str("<h2>Chart and white balance</h2>\n");
    let gains = finite3(m.white_balance.gains);
    let _ = write!(
        h,
        "<table><tr><th>source</th><td data-key=\"white_balance_source\">{}</td></tr><tr><th>gains R, G, B</th><td class=\"num\" data-key=\"gains\">{}</td></tr>",
        esc(m.white_balance.source.as_str()),
        gains.map(|g| format!("{}, {}, {}", num(Some(g[0]), 4), num(Some(g[1]), 4), num(Some(g[2]), 4))).unwrap_or_else(|| "n/a".into())
    );
    let chart = m.process.as_ref().and_then(|p| p.chart.as_ref());
    if let Some(c) = chart {
        let _ = write!(
            h,
            "<tr><th>neutral patches used</th><td class=\"num\">{}</td></tr><tr><th>neutral residual after the gains</th><td class=\"num\">{} %</td></tr>\
             <tr><th>fit error (rms log, all patches)</th><td class=\"num\">{}</td></tr>",
            num(Some(c.neutrals_used as f64), 0),
            num(finite(c.neutral_residual).map(|x| 100.0 * x), 2),
            num(finite(c.fit_error), 3)
        );
    }
    h.push_str("</table>\n");
    match (figure, chart) {
        (Some(fig), _) if has(CHART_FILE) => h.push_str(&chart_overlay(fig)),
        (_, Some(_)) => h.push_str("<p class=\"muted\">chart read; no chart.png in this package</p>\n"),
        (_, None) => h.push_str("<p class=\"warn\">no chart was read: no white balance (gains 1); see the warnings.</p>\n"),
    }
    if let Some(c) = chart {
        h.push_str(&patch_grid(c, gains.unwrap_or([1.0; 3])));
    }

    // Warnings.
    let warnings = m.warnings();
    let _ = writeln!(h, "<h2>Warnings (<span data-key=\"warnings\">{}</span>)</h2>", warnings.len());
    if warnings.is_empty() {
        h.push_str("<p class=\"muted\">none</p>\n");
    } else {
        h.push_str("<ul class=\"warn\">");
        for w in warnings {
            let _ = write!(h, "<li>{}</li>", esc(w));
        }
        h.push_str("</ul>\n");
    }

    // Timings.
    h.push_str("<h2>Timings</h2>\n");
    h.push_str(&timings_table(&m.timings_ms, "stage", "timings"));
    if let Some(p) = &m.process {
        h.push_str(&timings_table(&p.estimate_steps_ms, "estimate step", "estimate_steps"));
    }
    h.push_str("</body></html>\n");
    Ok(h)
}

/// chart.png with the sampled square of every patch outlined (an SVG over the image, in its
/// pixel coordinates).
fn chart_overlay(fig: &ChartFigure) -> String {
    let (w, h) = (fig.image.width, fig.image.height);
    let mut s = format!(
        "<figure><div style=\"position:relative;display:inline-block;width:{w}px;height:{h}px\">\
         <img src=\"{CHART_FILE}\" alt=\"the chart as photographed, white-balanced\" width=\"{w}\" height=\"{h}\" style=\"display:block\">\
         <svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" style=\"position:absolute;left:0;top:0\">"
    );
    for (i, q) in fig.patches.iter().enumerate() {
        let pts: Vec<String> = q.iter().map(|p| format!("{:.1},{:.1}", p[0], p[1])).collect();
        let _ = write!(s, "<polygon points=\"{}\" fill=\"none\" stroke=\"#ff00ff\" stroke-width=\"1.5\"><title>patch {}</title></polygon>", pts.join(" "), i + 1);
    }
    s.push_str(
        "</svg></div><figcaption>the chart as photographed, white-balanced; magenta: the squares each patch was read from \
         (linear HDR medians).</figcaption></figure>\n",
    );
    s
}

/// Each patch's reading (white-balanced, scaled so the neutral row matches the reference on
/// average) beside its reference colour: reference above, reading below, sRGB.
fn patch_grid(chart: &ChartReading, gains: [f64; 3]) -> String {
    let Ok(reference) = Reference::classic() else { return String::new() };
    let readings: Vec<Option<[f64; 3]>> =
        chart.patches.iter().map(|p| finite3(p.median).map(|m| [m[0] * gains[0], m[1] * gains[1], m[2] * gains[2]])).collect();
    if readings.len() != reference.patches.len() {
        return String::new();
    }
    let lum = |c: [f64; 3]| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
    // One overall scale: the neutral row's reference luminance over its reading's.
    let (mut num_, mut den) = (0.0, 0.0);
    for (p, r) in reference.patches.iter().zip(&readings).skip(FIRST_NEUTRAL) {
        if let Some(r) = r.filter(|r| lum(*r) > 0.0) {
            num_ += lum(p.linear().map(f64::from));
            den += lum(r);
        }
    }
    let scale = if den > 0.0 { num_ / den } else { 1.0 };
    let mut s = String::from(
        "<figure><table class=\"patches\" style=\"border-spacing:3px;border-collapse:separate\">",
    );
    for row in 0..4 {
        s.push_str("<tr>");
        for col in 0..6 {
            let i = row * 6 + col;
            let p = &reference.patches[i];
            let refc = srgb_hex(p.linear());
            let (readc, title) = match readings[i] {
                Some(r) => (
                    srgb_hex(r.map(|c| (c * scale) as f32)),
                    format!("{}: read {:.3}, {:.3}, {:.3} (scaled)", p.name, r[0] * scale, r[1] * scale, r[2] * scale),
                ),
                None => ("#000000".to_string(), format!("{}: no reading", p.name)),
            };
            let _ = write!(
                s,
                "<td style=\"padding:0\" title=\"{}\"><div style=\"width:44px;height:22px;background:{refc}\"></div><div style=\"width:44px;height:22px;background:{readc}\"></div></td>",
                esc(&title)
            );
        }
        s.push_str("</tr>");
    }
    let _ = writeln!(
        s,
        "</table><figcaption>each patch: the reference colour (top) above the reading after white balance (bottom), scaled by {} so that the \
         neutral row matches on average.</figcaption></figure>",
        num(Some(scale), 4)
    );
    s
}

/// A table of the milliseconds in `ms`, longest first.
fn timings_table(ms: &BTreeMap<String, f64>, what: &str, key: &str) -> String {
    let mut rows: Vec<(&String, f64)> = ms.iter().map(|(k, &v)| (k, v)).filter(|(_, v)| v.is_finite()).collect();
    rows.sort_by(|a, b| b.1.total_cmp(&a.1).then_with(|| a.0.cmp(b.0)));
    let mut s = format!("<table data-key=\"{key}\"><tr><th>{what}</th><th class=\"num\">time</th></tr>");
    for (k, ms) in rows {
        let _ = write!(s, "<tr><td>{}</td><td class=\"num\" data-ms=\"{ms:.1}\">{}</td></tr>", esc(k), super::duration_ms(ms));
    }
    s.push_str("</table>\n");
    s
}
