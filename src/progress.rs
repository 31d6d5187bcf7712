//! Progress bars where a person waits (a large inbox through `swatch watch --once`, a long
//! `swatch merge`, the long benchmarks): drawn on stderr only when stderr is a terminal, so a
//! log file or a pipe gets no progress output at all.

use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Whether progress is drawn: stderr is a terminal.
pub fn wanted() -> bool {
    std::io::stderr().is_terminal()
}

/// A bar of `len` steps labelled `what` on stderr; hidden (draws nothing, costs next to
/// nothing) when stderr is not a terminal.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    if !wanted() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    pb.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed_precise}, eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}

/// A `tracing` writer that prints each log line above `bar` (the bar is redrawn below it), so
/// the daemon's log lines and its progress bar do not overwrite each other on a terminal.
#[derive(Clone, Debug)]
pub struct AboveBar {
    bar: ProgressBar,
}

impl AboveBar {
    /// Log lines written above `bar`.
    pub fn new(bar: ProgressBar) -> Self {
        Self { bar }
    }
}

impl std::io::Write for AboveBar {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.bar.suspend(|| std::io::stderr().write_all(buf))?;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for AboveBar {
    type Writer = AboveBar;

    fn make_writer(&'a self) -> Self::Writer {
        self.clone()
    }
}
