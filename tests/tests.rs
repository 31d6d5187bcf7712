//! One integration test binary (one link step with OpenCV): a module per area.

mod util;

mod chart;
mod cli;
mod cv;
mod estimate;
mod export;
mod exif;
mod fuzz;
mod hdr;
mod install;
mod io;
mod lobe;
mod paper;
mod probe;
mod process;
mod render;
mod report;
mod slurm;
mod mesostructure;
mod watch;
