//! The HDR merge stage: bracketed LDR exposures of one view in, linear radiance out. One
//! module per step, in the order the pipeline runs them:
//!
//! - [`brackets`]: read a folder of JPEG / PNG / 8- and 16-bit TIFF exposures and their
//!   exposure settings (EXIF or capture.toml `[exposures]`), normalised to one unit;
//! - [`align`]: translate hand-held brackets onto the middle one (OpenCV `AlignMTB`);
//! - [`response`]: the camera response curve (a Mitsunaga-Nayar polynomial fit, or OpenCV
//!   `CalibrateDebevec`), saved to and loaded from `calib/` as JSON or TOML;
//! - [`merge`]: the merge itself, OpenCV-compatible `debevec` or the default `robust` one.
//!
//! Units: merged radiance is in response units per unit of *relative exposure*
//! `t * ISO / 100 / N^2` (see [`brackets::Exposure::relative`]), so photos merged from
//! different shutter, aperture and ISO settings come out in the same units. Not owned here:
//! already merged `.exr` / `.hdr` inputs (`io`), white balance (the chart stage) and probe
//! unwrapping (`probe`).
//!
//! # Examples
//!
//! ```no_run
//! use std::collections::BTreeMap;
//! use std::path::Path;
//! use swatch::hdr::{align, brackets, merge, response};
//!
//! let mut set = brackets::read_brackets(Path::new("inbox/cap/exemplar"), &BTreeMap::new())?;
//! align::align(&mut set, &align::AlignSettings::default())?;
//! let response = response::Response::load(Path::new("calib/response.json"))?;
//! let merged = merge::merge(&set, Some(&response), &merge::MergeSettings::default())?;
//! println!("{} pixels clipped in every bracket", merged.clipped_pixels);
//! # Ok::<(), swatch::Error>(())
//! ```

pub mod align;
pub mod brackets;
pub mod exif;
pub mod merge;
pub mod response;

pub use brackets::{read_brackets, Bracket, BracketSet, Codes, Exposure};
pub use merge::{merge, MergeMode, MergeSettings, Merged, NoiseModel};
pub use response::{calibrate_response, Response};
