//! Pages an operator opens from the file share: `outbox/index.html` (the contact sheet of the
//! station, [`index`]), `report.html` in each package ([`package`]), and the same station
//! summary as text for `swatch status` ([`station`]). Static HTML and PNGs, relative links
//! only, no script; every value comes from `material.json`, `error.json` and the journal.

pub mod index;
pub mod package;
pub mod plot;
pub mod station;

use std::borrow::Cow;
use std::path::Path;

use crate::error::{Error, Result};

pub use package::{write_package_report, ChartFigure};
pub use station::{QueueState, StationSummary};

/// The preview PNG of a package is at least this wide (pixels).
pub const PREVIEW_MIN_WIDTH_PX: usize = 512;

/// `s` escaped for HTML text and double-quoted attribute values.
pub fn esc(s: &str) -> Cow<'_, str> {
    html_escape::encode_double_quoted_attribute(s)
}

/// `name` as one percent-encoded path segment of a relative URL (a capture folder name may
/// hold spaces, `#`, `?` or `%`).
pub fn href_segment(name: &str) -> String {
    use percent_encoding::{utf8_percent_encode, AsciiSet, NON_ALPHANUMERIC};
    const KEEP: &AsciiSet = &NON_ALPHANUMERIC.remove(b'-').remove(b'_').remove(b'.').remove(b'~');
    utf8_percent_encode(name, KEEP).to_string()
}

/// CSS colour of a linear-RGB albedo: sRGB-encoded (IEC 61966-2-1), clamped to [0, 1], as
/// `#rrggbb`.
pub fn srgb_hex(linear: [f32; 3]) -> String {
    let b = linear.map(|c| {
        let e = crate::io::srgb_encode(if c.is_finite() { c } else { 0.0 }).clamp(0.0, 1.0);
        (e * 255.0).round() as u8
    });
    format!("#{:02x}{:02x}{:02x}", b[0], b[1], b[2])
}

/// Writes `text` to `path` through a temporary sibling renamed over it (a reader never sees
/// half a page).
pub fn write_text_atomically(path: &Path, text: &str) -> Result<()> {
    use std::io::Write;
    crate::io::write_atomically(path, |out| out.write_all(text.as_bytes()).map_err(|e| Error::io(path, "writing", e)))
}

/// The style sheet both pages share (inlined: a page is one file plus its PNGs).
pub(crate) const STYLE: &str = "\
body{font-family:system-ui,sans-serif;margin:1.2em;background:#f6f6f4;color:#222}\
h1{font-size:1.4em;margin:.2em 0}h2{font-size:1.1em;margin:1.2em 0 .4em}\
table{border-collapse:collapse}td,th{padding:.2em .6em;text-align:left;vertical-align:top}\
th{font-weight:600;color:#555}.num{font-variant-numeric:tabular-nums;text-align:right}\
.swatch{display:inline-block;width:1.4em;height:1.4em;border:1px solid #888;vertical-align:middle}\
.warn{color:#8a5300}.fail{color:#a01010}.muted{color:#777}\
.queue span{display:inline-block;margin-right:1.2em;font-size:1.1em}\
.cards{display:flex;flex-wrap:wrap;gap:1em}\
.card{background:#fff;border:1px solid #ccc;border-radius:4px;padding:.6em;width:330px}\
.card.failed{border-color:#d88}.card.running{border-color:#88a}\
.card img{width:100%;height:auto;image-rendering:auto;background:#000}\
figure{margin:0 0 1em 0}figcaption{color:#555;font-size:.9em}\
ul{margin:.2em 0;padding-left:1.2em}";

/// Formats a finite value with `digits` decimals, or says it is missing.
pub(crate) fn num(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.digits$}"),
        _ => "n/a".into(),
    }
}

/// A duration in milliseconds for people: `850 ms`, `12.3 s`, `4 min 05 s`.
pub(crate) fn duration_ms(ms: f64) -> String {
    if !ms.is_finite() || ms < 0.0 {
        "n/a".into()
    } else if ms < 1000.0 {
        format!("{ms:.0} ms")
    } else if ms < 60_000.0 {
        format!("{:.1} s", ms / 1000.0)
    } else {
        let s = (ms / 1000.0).round() as u64;
        format!("{} min {:02} s", s / 60, s % 60)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_and_links_keep_user_text_inert() {
        assert_eq!(esc("<b a=\"x\">&'"), "&lt;b a=&quot;x&quot;&gt;&amp;'");
        assert_eq!(href_segment("a b#1?%.x"), "a%20b%231%3F%25.x");
        assert_eq!(href_segment("pl\u{e4}t"), "pl%C3%A4t");
    }

    #[test]
    fn swatch_colour_is_the_srgb_curve() {
        // 0.214 linear is about 0.5 encoded (128); 1 is 255; negative and NaN are black.
        assert_eq!(srgb_hex([1.0, 0.2140, 0.0]), "#ff7f00");
        assert_eq!(srgb_hex([-1.0, f32::NAN, 2.0]), "#0000ff");
    }

    #[test]
    fn durations_read_naturally() {
        assert_eq!(duration_ms(850.0), "850 ms");
        assert_eq!(duration_ms(12_345.0), "12.3 s");
        assert_eq!(duration_ms(245_000.0), "4 min 05 s");
        assert_eq!(duration_ms(f64::NAN), "n/a");
    }
}
