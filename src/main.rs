//! The `swatch` binary: parse, run, print the error chain, exit 1 on failure.

use clap::Parser;

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let cli = swatch::cli::Cli::parse();
    if let Err(e) = swatch::cli::run(cli) {
        let mut msg = format!("error: {e}");
        let mut src = std::error::Error::source(&e);
        while let Some(s) = src {
            let s_text = s.to_string();
            if !msg.contains(&s_text) {
                msg.push_str(&format!(": {s_text}"));
            }
            src = s.source();
        }
        eprintln!("{msg}");
        std::process::exit(1);
    }
}
