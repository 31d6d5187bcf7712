//! `outbox/index.html`: the station's contact sheet, newest capture first (preview thumbnail,
//! name, rho_d swatch, rho_s, m, warnings, time taken; failures with their message and what to
//! do) under the queue state. Static, relative links only, refreshes itself every 30 s.

use std::fmt::Write as _;
use std::path::Path;

use super::station::{Row, RowState, StationSummary};
use super::{esc, href_segment, num, srgb_hex, STYLE};
use crate::error::Result;

/// File name of the contact sheet in the outbox.
pub const INDEX_FILE: &str = "index.html";

/// The contact sheet of `summary` as one HTML page.
pub fn html(summary: &StationSummary) -> String {
    let mut h = String::new();
    let _ = writeln!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta http-equiv=\"refresh\" content=\"30\"><title>swatch station: {}</title><style>{STYLE}</style></head><body>",
        esc(&summary.outbox.display().to_string())
    );
    let _ = writeln!(h, "<h1>swatch station</h1>\n<p class=\"muted\">outbox {}</p>", esc(&summary.outbox.display().to_string()));
    let (waiting, running, daemon) = match &summary.queue {
        Some(q) if q.daemon_running => (q.waiting.to_string(), q.running.len(), format!("daemon pid {} on {}, state of {}", q.pid, esc(&q.host), esc(&q.time))),
        Some(q) => ("?".into(), count(summary, RowState::Running), format!("no daemon running (the last stopped at {})", esc(&q.time))),
        None => ("?".into(), count(summary, RowState::Running), "no daemon has written a queue state".into()),
    };
    let _ = writeln!(
        h,
        "<p class=\"queue\" id=\"queue\"><span>waiting <b data-key=\"waiting\">{waiting}</b></span>\
         <span>running <b data-key=\"running\">{running}</b></span><span>done <b data-key=\"done\">{}</b></span>\
         <span>failed <b data-key=\"failed\" class=\"{}\">{}</b></span><span class=\"muted\">{daemon}</span></p>",
        summary.done,
        if summary.failed > 0 { "fail" } else { "" },
        summary.failed
    );
    if let Some(q) = summary.queue.as_ref().filter(|q| q.daemon_running && q.arriving > 0) {
        let _ = writeln!(h, "<p class=\"muted\">{} capture folder(s) still arriving (not settled)</p>", q.arriving);
    }
    if summary.rows.is_empty() {
        h.push_str("<p>No capture processed yet.</p>\n");
    }
    h.push_str("<div class=\"cards\">\n");
    for r in &summary.rows {
        card(&mut h, r);
    }
    h.push_str("</div>\n");
    if summary.older > 0 {
        let _ = writeln!(
            h,
            "<p class=\"muted\" id=\"older\">and {} older capture(s), not shown here (the page keeps the newest {INDEX_MAX_ROWS}): \
             <code>swatch status {} --last N</code> lists them</p>",
            summary.older,
            esc(&summary.outbox.display().to_string())
        );
    }
    h.push_str("</body></html>\n");
    h
}

fn count(summary: &StationSummary, state: RowState) -> usize {
    summary.rows.iter().filter(|r| r.state == state).count()
}

fn card(h: &mut String, r: &Row) {
    let link = href_segment(&r.capture);
    let _ = writeln!(h, "<div class=\"card {}\" data-capture=\"{}\">", r.state.word(), esc(&r.capture));
    if r.has_preview {
        let img = format!("<img src=\"{link}/preview.png\" alt=\"photo crop beside the estimate, {}\">", esc(&r.capture));
        if r.has_report {
            let _ = writeln!(h, "<a href=\"{link}/report.html\">{img}</a>");
        } else {
            h.push_str(&img);
            h.push('\n');
        }
    }
    let title = if r.has_report { format!("<a href=\"{link}/report.html\">{}</a>", esc(&r.capture)) } else { esc(&r.capture).into_owned() };
    let _ = writeln!(
        h,
        "<h2 data-key=\"capture\">{title}</h2>\n<p><span class=\"{}\" data-key=\"state\">{}</span> <span class=\"muted\">{}</span>{}</p>",
        match r.state {
            RowState::Failed => "fail",
            _ => "",
        },
        r.state.word(),
        esc(&r.time),
        r.ms.map(|ms| format!(", took <span data-key=\"took\">{}</span>", super::duration_ms(ms))).unwrap_or_default()
    );
    match &r.material {
        Some(Ok(m)) => {
            let d = m.diffuse_albedo;
            let _ = writeln!(
                h,
                "<table><tr><th>rho_d</th><td><span class=\"swatch\" style=\"background:{}\"></span> \
                 <span class=\"num\" data-key=\"diffuse_albedo\">{}, {}, {}</span></td></tr>\
                 <tr><th>rho_s</th><td class=\"num\" data-key=\"specular_albedo\">{}</td></tr>\
                 <tr><th>m</th><td class=\"num\" data-key=\"roughness\">{}</td></tr></table>",
                srgb_hex(d),
                num(Some(d[0].into()), 4),
                num(Some(d[1].into()), 4),
                num(Some(d[2].into()), 4),
                num(Some(m.specular_albedo.into()), 4),
                num(Some(m.roughness.into()), 4)
            );
            if r.state == RowState::Running {
                h.push_str("<p class=\"muted\">values of the previous version; a new one is being processed</p>\n");
            }
            let _ = writeln!(h, "<p class=\"{}\">warnings: <span data-key=\"warnings\">{}</span></p>", if m.warnings.is_empty() { "muted" } else { "warn" }, m.warnings.len());
            if !m.warnings.is_empty() {
                h.push_str("<details><summary>show</summary><ul class=\"warn\">");
                for w in &m.warnings {
                    let _ = write!(h, "<li>{}</li>", esc(w));
                }
                h.push_str("</ul></details>\n");
            }
        }
        Some(Err(e)) => {
            let _ = writeln!(h, "<p class=\"fail\">{}</p>", esc(e));
        }
        None => {}
    }
    if let Some(f) = &r.failure {
        let _ = writeln!(
            h,
            "<p class=\"fail\">failed at <b data-key=\"stage\">{}</b>: <span data-key=\"message\">{}</span></p>\n\
             <p><b>What to do:</b> {}</p><p><a href=\"{link}/error.json\">error.json</a></p>",
            esc(&f.stage),
            esc(&f.message),
            esc(&f.advice)
        );
    }
    if r.state == RowState::Running && r.material.is_none() {
        h.push_str("<p class=\"muted\">being processed (or its daemon died: redone on restart)</p>\n");
    }
    h.push_str("</div>\n");
}

/// Rewrites `outbox/index.html` atomically from `summary`.
pub fn write(summary: &StationSummary) -> Result<()> {
    super::write_text_atomically(&summary.outbox.join(INDEX_FILE), &html(summary))
}

/// Captures the station index shows at most, the newest (a contact sheet of thousands would
/// not load in a browser, and each row reads its package's material.json).
pub const INDEX_MAX_ROWS: usize = 200;

/// Rewrites the outbox's index.html and queue.json for `queue` (the daemon's call after every
/// job). `journal` (kept by the caller between calls) reads only what was appended since the
/// last call, and only the newest [`INDEX_MAX_ROWS`] packages' material.json are read, so a
/// refresh costs the same with 10 or 10,000 captures journalled.
pub fn refresh(journal: &crate::watch::Journal, outbox: &Path, queue: super::QueueState) -> Result<()> {
    queue.write(outbox)?;
    write(&StationSummary::from_view(outbox, journal.view()?, Some(queue), Some(INDEX_MAX_ROWS))?)
}
