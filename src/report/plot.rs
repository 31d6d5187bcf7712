//! The profile loss over roughness as an inline SVG: x = roughness m on a log axis, y = the
//! estimator's loss (its own units, linear axis); the estimate and its 90 % interval marked.

use std::fmt::Write as _;

/// Plot area, SVG user units (= CSS px at 100 %).
const WIDTH: f64 = 600.0;
const HEIGHT: f64 = 300.0;
const LEFT: f64 = 64.0;
const RIGHT: f64 = 16.0;
const TOP: f64 = 14.0;
const BOTTOM: f64 = 44.0;

/// Maps data to SVG coordinates: log10(m) to x, loss to y (upwards).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Axes {
    /// Roughness range shown.
    pub m: (f64, f64),
    /// Loss range shown.
    pub loss: (f64, f64),
}

impl Axes {
    /// Axes covering `points` (`[m, loss]`, m > 0) and `extra_m`, the loss range padded by 6 %.
    pub fn covering(points: &[[f64; 2]], extra_m: &[f64]) -> Option<Self> {
        let ms = points.iter().map(|p| p[0]).chain(extra_m.iter().copied()).filter(|m| m.is_finite() && *m > 0.0);
        let (m0, m1) = ms.fold((f64::INFINITY, 0.0f64), |(a, b), m| (a.min(m), b.max(m)));
        let ls = points.iter().map(|p| p[1]).filter(|l| l.is_finite());
        let (l0, l1) = ls.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), l| (a.min(l), b.max(l)));
        if !(m0.is_finite() && l0.is_finite()) {
            return None;
        }
        let (m0, m1) = if m1 > m0 * 1.0001 { (m0 / 1.1, m1 * 1.1) } else { (m0 / 2.0, m0 * 2.0) };
        let pad = if l1 > l0 { 0.06 * (l1 - l0) } else { 0.5 * l0.abs().max(1.0) };
        Some(Self { m: (m0, m1), loss: (l0 - pad, l1 + pad) })
    }

    /// SVG x of roughness `m`.
    pub fn x(&self, m: f64) -> f64 {
        let t = (m.ln() - self.m.0.ln()) / (self.m.1.ln() - self.m.0.ln());
        LEFT + t * (WIDTH - LEFT - RIGHT)
    }

    /// SVG y of `loss`.
    pub fn y(&self, loss: f64) -> f64 {
        let t = (loss - self.loss.0) / (self.loss.1 - self.loss.0);
        HEIGHT - BOTTOM - t * (HEIGHT - TOP - BOTTOM)
    }
}

/// Evenly spaced "nice" ticks (1, 2 or 5 times a power of ten) inside `[lo, hi]`, about `n`.
pub fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) || !lo.is_finite() || !hi.is_finite() {
        return Vec::new();
    }
    let raw = (hi - lo) / n.max(1) as f64;
    let p = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].into_iter().map(|k| k * p).find(|s| *s >= raw).unwrap_or(10.0 * p);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// Roughness ticks of a log axis inside `[lo, hi]`: 1, 2 and 5 times powers of ten.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut p = 10f64.powf(lo.log10().floor());
    while p <= hi {
        for k in [1.0, 2.0, 5.0] {
            let v = k * p;
            if v >= lo && v <= hi {
                out.push(v);
            }
        }
        p *= 10.0;
    }
    out
}

fn label(v: f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0');
    s.trim_end_matches('.').to_string()
}

/// The SVG of the profile `points` (`[m, loss]`), the estimate `m` and its interval.
/// `None` when there is nothing to plot.
pub fn profile_svg(points: &[[f64; 2]], estimate_m: Option<f64>, interval: Option<(f64, f64)>) -> Option<String> {
    let mut extra: Vec<f64> = estimate_m.into_iter().collect();
    if let Some((a, b)) = interval {
        extra.extend([a, b]);
    }
    let ax = Axes::covering(points, &extra)?;
    let mut pts: Vec<[f64; 2]> = points.iter().copied().filter(|p| p[0] > 0.0 && p[0].is_finite() && p[1].is_finite()).collect();
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]));
    let mut s = String::new();
    let _ = write!(
        s,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" id=\"profile\" width=\"{WIDTH}\" height=\"{HEIGHT}\" viewBox=\"0 0 {WIDTH} {HEIGHT}\" \
         font-family=\"sans-serif\" font-size=\"11\" role=\"img\" aria-label=\"profile loss over roughness\">\
         <rect x=\"0\" y=\"0\" width=\"{WIDTH}\" height=\"{HEIGHT}\" fill=\"#fff\"/>"
    );
    let (x0, x1, y0, y1) = (LEFT, WIDTH - RIGHT, TOP, HEIGHT - BOTTOM);
    if let Some((a, b)) = interval.filter(|(a, b)| a.is_finite() && b.is_finite() && b > a && *a > 0.0) {
        let _ = write!(
            s,
            "<rect x=\"{:.1}\" y=\"{y0:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#dde8f6\"><title>90 % interval of m: {} to {}</title></rect>",
            ax.x(a),
            ax.x(b) - ax.x(a),
            y1 - y0,
            label(a),
            label(b)
        );
    }
    for t in log_ticks(ax.m.0, ax.m.1) {
        let x = ax.x(t);
        let _ = write!(
            s,
            "<line x1=\"{x:.1}\" y1=\"{y0:.1}\" x2=\"{x:.1}\" y2=\"{y1:.1}\" stroke=\"#eee\"/><text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            y1 + 15.0,
            label(t)
        );
    }
    for t in nice_ticks(ax.loss.0, ax.loss.1, 5) {
        let y = ax.y(t);
        let _ = write!(
            s,
            "<line x1=\"{x0:.1}\" y1=\"{y:.1}\" x2=\"{x1:.1}\" y2=\"{y:.1}\" stroke=\"#eee\"/><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
            x0 - 5.0,
            y + 4.0,
            label(t)
        );
    }
    let _ = write!(
        s,
        "<rect x=\"{x0:.1}\" y=\"{y0:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"#888\"/>\
         <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">roughness m (Beckmann RMS slope, log axis)</text>\
         <text transform=\"translate(14 {:.1}) rotate(-90)\" text-anchor=\"middle\">loss</text>",
        x1 - x0,
        y1 - y0,
        (x0 + x1) / 2.0,
        HEIGHT - 6.0,
        (y0 + y1) / 2.0
    );
    let line: Vec<String> = pts.iter().map(|p| format!("{:.1},{:.1}", ax.x(p[0]), ax.y(p[1]))).collect();
    let _ = write!(s, "<polyline points=\"{}\" fill=\"none\" stroke=\"#36c\" stroke-width=\"1.5\"/>", line.join(" "));
    for p in &pts {
        let _ = write!(
            s,
            "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\" fill=\"#36c\"><title>m {} loss {}</title></circle>",
            ax.x(p[0]),
            ax.y(p[1]),
            label(p[0]),
            label(p[1])
        );
    }
    if let Some(m) = estimate_m.filter(|m| m.is_finite() && *m > 0.0) {
        let x = ax.x(m);
        let _ = write!(
            s,
            "<line x1=\"{x:.1}\" y1=\"{y0:.1}\" x2=\"{x:.1}\" y2=\"{y1:.1}\" stroke=\"#c33\" stroke-width=\"1.5\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" fill=\"#c33\">estimate m {}</text>",
            x + 4.0,
            y0 + 12.0,
            label(m)
        );
    }
    s.push_str("</svg>");
    Some(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_map_log_roughness_and_linear_loss() {
        let ax = Axes { m: (0.01, 0.1), loss: (0.0, 2.0) };
        // A decade spans the plot width; sqrt(10) x the low end is halfway (closed form).
        assert!((ax.x(0.01) - LEFT).abs() < 1e-9);
        assert!((ax.x(0.1) - (WIDTH - RIGHT)).abs() < 1e-9);
        assert!((ax.x(0.01 * 10f64.sqrt()) - (LEFT + WIDTH - RIGHT) / 2.0).abs() < 1e-9);
        assert!((ax.y(0.0) - (HEIGHT - BOTTOM)).abs() < 1e-9);
        assert!((ax.y(1.0) - (TOP + HEIGHT - BOTTOM) / 2.0).abs() < 1e-9);
    }

    #[test]
    fn ticks_are_nice_and_inside() {
        let t = nice_ticks(3.3, 4.1, 5);
        assert_eq!(t.len(), 4);
        for (a, b) in t.iter().zip([3.4, 3.6, 3.8, 4.0]) {
            assert!((a - b).abs() < 1e-12, "{t:?}");
        }
        assert!(nice_ticks(1.0, 1.0, 5).is_empty());
        let l = log_ticks(0.004, 0.33);
        assert_eq!(l.len(), 6, "{l:?}");
        assert!((l[0] - 0.005).abs() < 1e-12 && (l[5] - 0.2).abs() < 1e-12);
    }

    #[test]
    fn svg_marks_every_point_and_the_estimate() {
        let pts = [[0.005, 3.9], [0.02, 3.5], [0.06, 3.3], [0.3, 3.8]];
        let s = profile_svg(&pts, Some(0.058), Some((0.011, 0.137))).unwrap();
        assert_eq!(s.matches("<circle").count(), 4);
        assert!(s.contains("estimate m 0.058") && s.contains("90 % interval of m: 0.011 to 0.137"), "{s}");
        assert!(!s.contains("NaN") && !s.contains("inf"));
        assert!(profile_svg(&[], None, None).is_none());
        // One point (no highlight, a diffuse-only fit) still plots.
        assert!(profile_svg(&[[0.05, 1.0]], Some(0.05), None).unwrap().contains("<circle"));
    }
}
