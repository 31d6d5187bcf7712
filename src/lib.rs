//! swatch: an on-site material capture station. One HDR photo of an object of unknown shape
//! and an HDR light probe in, a Cook-Torrance BRDF (and later mesostructure) out, following
//! Lin, Peers and Ghosh, "On-Site Example-Based Material Appearance Acquisition" (EGSR 2019).
//!
//! Modules in data-flow order: images and files (`image`, `io`, `cv`), the HDR merge of
//! bracketed exposures (`hdr`), the colour chart and white balance (`chart`), the capture
//! description (`capture`), the light probe
//! (`probe`), the reflectance model (`brdf`), rendering under the probe (`render`),
//! mesostructure exemplars (`mesostructure`), the estimator (`estimate`), the material
//! package (`package`), the whole capture-to-package pipeline (`process`), the station daemon (`watch`),
//! the operator's pages (`report`), progress bars (`progress`) and the command line (`cli`).

#![deny(unsafe_code)]
#![warn(missing_docs, missing_debug_implementations)]

pub mod error;
pub mod image;
pub mod io;
pub mod cv;
pub mod hdr;
pub mod chart;
pub mod capture;
pub mod probe;
pub mod brdf;
pub mod render;
pub mod mesostructure;
pub mod synth;
pub mod estimate;
pub mod devset;
pub mod material;
pub mod export;
pub mod package;
pub mod process;
pub mod owner;
pub mod watch;
pub mod report;
pub mod progress;
pub mod slurm;
pub mod cli;

pub use error::{Error, Result};

/// Helpers shared by the unit tests of several modules.
#[cfg(test)]
pub(crate) mod test_support {
    use std::path::PathBuf;

    /// An empty folder `swatch-MODULE-NAME-PID` in the system's temporary folder (emptied when
    /// an earlier run of the same process id left it behind).
    pub fn scratch_dir(module: &str, name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("swatch-{module}-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }
}
