//! The command line: `swatch process`, `swatch estimate`, `swatch render`, `swatch merge`,
//! `swatch watch` and `swatch status`. Parses, resolves
//! inputs, calls the stages and prints one summary line; no algorithm lives here.

use crate::capture::{merged_files, CaptureSpec, ProbeKind, Roi};
use crate::error::{Error, Result};
use crate::estimate::{self, EstimatorSettings, Frontal, Method, Speed};
use crate::hdr::{self, align::AlignSettings, MergeMode, MergeSettings, Response};
use crate::export::{self, ExportedMaterial};
use crate::io;
use crate::material::{Material, MaterialRecord, WhiteBalance};
use crate::package;
use crate::probe::{load_probe, ProbeLayout};
use crate::process::{self, ProcessSettings};
use crate::render::shapes::{render_shape, Shape};
use crate::render::Integrator;
use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};

/// swatch: shape-agnostic material capture from one HDR photo and a light probe.
#[derive(Debug, Parser)]
#[command(name = "swatch", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Turn a capture folder (brackets or merged HDR files, capture.toml) into a material
    /// package in OUTBOX/<capture-name>/, or OUTBOX/<capture-name>/error.json.
    Process(ProcessArgs),
    /// Estimate a BRDF from a merged HDR photo, its mask and a probe.
    Estimate(EstimateArgs),
    /// Render a material under a probe on a test shape.
    Render(RenderArgs),
    /// Merge a folder of bracketed exposures into one linear HDR image.
    Merge(MergeArgs),
    /// Run the station daemon: every complete capture dropped into the inbox becomes a
    /// package (or error.json) in the outbox, exactly once.
    Watch(WatchArgs),
    /// Summarise an outbox's journal: counts per state, captures claimed but not finished,
    /// the last entries; then the Slurm state of its queued and running captures.
    Status(StatusArgs),
    /// Submit the inbox's complete captures that are neither done nor queued to Slurm as one
    /// array job (one task per capture version); prints the job id.
    Submit(SubmitArgs),
    /// One array task of a `swatch submit` job (run by Slurm, not by hand).
    #[command(hide = true)]
    SlurmTask(SlurmTaskArgs),
    /// One job of `swatch watch` in its own process (run by the daemon, not by hand).
    #[command(hide = true)]
    Job(crate::watch::child::JobArgs),
}

/// `swatch submit`.
#[derive(Debug, Args)]
pub struct SubmitArgs {
    /// Configuration (inbox, outbox, speed, response, the `[slurm]` table), inbox, outbox (on
    /// storage every node sees) and settle time.
    #[command(flatten)]
    pub station: StationArgs,
    /// Slurm partition (default: the configuration's, else the cluster's default).
    #[arg(long)]
    pub partition: Option<String>,
    /// Tasks of the array running at once (`--array=...%N`).
    #[arg(long)]
    pub max_parallel: Option<u32>,
    /// A capture version submitted this many times without finishing is not submitted again.
    #[arg(long, default_value_t = crate::slurm::executor::MAX_SUBMISSIONS)]
    pub max_submissions: usize,
    /// Options passed to sbatch as they are, after `--` (`-- --time=00:30:00 --mem=4G`).
    #[arg(last = true)]
    pub sbatch_args: Vec<String>,
}

/// `swatch slurm-task`.
#[derive(Debug, Args)]
pub struct SlurmTaskArgs {
    /// The batch manifest (OUTBOX/.slurm/batch-*.json).
    #[arg(long)]
    pub manifest: PathBuf,
}

/// `swatch watch`.
#[derive(Debug, Args)]
pub struct WatchArgs {
    /// Configuration, inbox, outbox and settle time.
    #[command(flatten)]
    pub station: StationArgs,
    /// Process what is complete now, wait for it to finish and exit; the exit status is 1
    /// when a capture of this run failed.
    #[arg(long)]
    pub once: bool,
    /// Captures processed at once (default: the number of cores).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Rescan the inbox at least this often, file events or not.
    #[arg(long)]
    pub poll_interval_ms: Option<u64>,
    /// Seconds running jobs get to finish on SIGINT/SIGTERM.
    #[arg(long)]
    pub grace_s: Option<u64>,
    /// Where captures run: worker threads here (default) or Slurm array jobs.
    #[arg(long, value_enum)]
    pub executor: Option<crate::watch::config::Executor>,
}

/// The station flags `swatch watch` and `swatch submit` share.
#[derive(Debug, Args)]
pub struct StationArgs {
    /// Station configuration (default: config/station.toml when it exists).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Inbox folder (overrides the configuration).
    #[arg(long)]
    pub inbox: Option<PathBuf>,
    /// Outbox folder (overrides the configuration).
    #[arg(long)]
    pub outbox: Option<PathBuf>,
    /// Settle time: a capture is complete when no file changed for this long.
    #[arg(long)]
    pub settle_ms: Option<u64>,
}

/// `swatch status`.
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// The outbox whose journal.jsonl is summarised.
    pub outbox: PathBuf,
    /// How many of the last journal entries to list.
    #[arg(long, default_value_t = 10)]
    pub last: usize,
}

/// `swatch estimate`.
#[derive(Debug, Args)]
pub struct EstimateArgs {
    /// A capture folder holding exemplar.exr|.hdr, mask.png, probe.exr|.hdr and capture.toml.
    pub capture: Option<PathBuf>,
    /// HDR photo of the exemplar (.exr or .hdr).
    #[arg(long, conflicts_with = "capture")]
    pub photo: Option<PathBuf>,
    /// Region-of-interest mask (white = exemplar).
    #[arg(long, conflicts_with = "capture")]
    pub mask: Option<PathBuf>,
    /// Equirectangular HDR light probe.
    #[arg(long, conflicts_with = "capture")]
    pub probe: Option<PathBuf>,
    /// Probe yaw in degrees (conventions.md).
    #[arg(long, default_value_t = 0.0, conflicts_with = "capture")]
    pub yaw: f32,
    /// Window of front-facing pixels X,Y,W,H for the diffuse initialisation.
    #[arg(long, value_parser = parse_rect)]
    pub frontal: Option<[u32; 4]>,
    /// Output folder (default: ./out/<capture name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Estimator.
    #[arg(long, value_enum, default_value_t = Method::Robust)]
    pub method: Method,
    /// Speed setting.
    #[arg(long, value_enum, default_value_t = Speed::Default)]
    pub speed: Speed,
}

/// `swatch process`.
#[derive(Debug, Args)]
pub struct ProcessArgs {
    /// The capture folder (specs/capture-format.md).
    pub capture: PathBuf,
    /// Output folder; the package goes to OUTBOX/<capture-name>/.
    #[arg(long, default_value = "outbox")]
    pub out: PathBuf,
    /// Camera response curve (.json or .toml, e.g. from calib/) reused across captures;
    /// without it one is recovered from the exemplar brackets.
    #[arg(long)]
    pub response: Option<PathBuf>,
    /// Merge mode.
    #[arg(long, value_enum, default_value_t = MergeMode::Robust)]
    pub merge_mode: MergeMode,
    /// Do not align the brackets (tripod shots).
    #[arg(long)]
    pub no_align: bool,
    /// Estimator.
    #[arg(long, value_enum, default_value_t = Method::Robust)]
    pub method: Method,
    /// Speed setting.
    #[arg(long, value_enum, default_value_t = Speed::Default)]
    pub speed: Speed,
}

/// `swatch render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// material.json whose `brdf` is rendered.
    #[arg(long)]
    pub material: PathBuf,
    /// Equirectangular HDR light probe.
    #[arg(long)]
    pub probe: PathBuf,
    /// Probe yaw in degrees.
    #[arg(long, default_value_t = 0.0)]
    pub yaw: f32,
    /// sphere, ellipsoid or box.
    #[arg(long, default_value = "sphere")]
    pub shape: String,
    /// Image size in pixels (square).
    #[arg(long, default_value_t = 256)]
    pub size: usize,
    /// Output EXR.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the shape's mask here.
    #[arg(long)]
    pub mask: Option<PathBuf>,
}

/// `swatch merge`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// Folder of bracketed JPEG, PNG or TIFF exposures of one view.
    pub brackets: PathBuf,
    /// Output OpenEXR (linear radiance per unit of relative exposure t*ISO/100/N^2).
    #[arg(long)]
    pub out: PathBuf,
    /// Merge mode.
    #[arg(long, value_enum, default_value_t = MergeMode::Robust)]
    pub mode: MergeMode,
    /// Camera response curve (.json or .toml, e.g. from calib/); without it, 8-bit brackets
    /// get one recovered from themselves (OpenCV CalibrateDebevec).
    #[arg(long)]
    pub response: Option<PathBuf>,
    /// Also save the response recovered from these brackets here (.json or .toml).
    #[arg(long, conflicts_with = "response")]
    pub save_response: Option<PathBuf>,
    /// capture.toml whose [exposures] gives the times of files without EXIF (default: the
    /// capture.toml beside the bracket folder, when there is one).
    #[arg(long)]
    pub capture_toml: Option<PathBuf>,
    /// Do not align the brackets (tripod shots).
    #[arg(long)]
    pub no_align: bool,
}

fn parse_rect(s: &str) -> std::result::Result<[u32; 4], String> {
    let v: Vec<u32> = s
        .split(',')
        .map(|p| p.trim().parse::<u32>().map_err(|e| format!("{p:?}: {e}")))
        .collect::<std::result::Result<_, _>>()?;
    <[u32; 4]>::try_from(v).map_err(|_| "expected X,Y,W,H".to_string())
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Process(a) => run_process(a),
        Command::Estimate(a) => run_estimate(a),
        Command::Render(a) => run_render(a),
        Command::Merge(a) => run_merge(a),
        Command::Watch(a) => run_watch(a),
        Command::Status(a) => run_status(a),
        Command::Submit(a) => run_submit(a),
        Command::SlurmTask(a) => run_slurm_task(a),
        Command::Job(a) => run_job_child(a),
    }
}

/// The resolved inputs of one estimate.
struct Inputs {
    name: String,
    photo: PathBuf,
    roi: Roi,
    probe: PathBuf,
    layout: ProbeLayout,
    frontal: Option<[u32; 4]>,
}

fn resolve(a: &EstimateArgs) -> Result<Inputs> {
    if let Some(dir) = &a.capture {
        let toml = dir.join("capture.toml");
        let spec = CaptureSpec::load(&toml)?;
        let files = merged_files(dir, &spec)?;
        let layout = match spec.probe.kind {
            ProbeKind::Equirect => ProbeLayout::Equirect { yaw_deg: spec.probe.yaw_deg },
            ProbeKind::Mirrorball => ProbeLayout::MirrorBall {
                circle: spec.probe.circle.unwrap_or([0.0; 3]),
                reflectance: spec.probe.ball_reflectance,
            },
        };
        let name = dir
            .canonicalize()
            .ok()
            .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
            .unwrap_or_else(|| "capture".into());
        return Ok(Inputs {
            name,
            photo: files.exemplar,
            roi: files.roi,
            probe: files.probe,
            layout,
            frontal: a.frontal.or(spec.exemplar.frontal),
        });
    }
    let need = |p: &Option<PathBuf>, flag: &str| {
        p.clone().ok_or_else(|| Error::Usage(format!("give a capture folder, or --photo, --mask and --probe (missing {flag})")))
    };
    let photo = need(&a.photo, "--photo")?;
    let name = photo.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "capture".into());
    Ok(Inputs {
        name,
        photo,
        roi: Roi::Mask(need(&a.mask, "--mask")?),
        probe: need(&a.probe, "--probe")?,
        layout: ProbeLayout::Equirect { yaw_deg: a.yaw },
        frontal: a.frontal,
    })
}

fn run_estimate(a: EstimateArgs) -> Result<()> {
    let inputs = resolve(&a)?;
    let out = a.out.clone().unwrap_or_else(|| Path::new("out").join(&inputs.name));
    let t0 = std::time::Instant::now();
    let photo = io::read_radiance(&inputs.photo)?;
    let mask = inputs.roi.to_mask(photo.width, photo.height, &inputs.photo)?;
    let (probe, probe_warnings) = load_probe(&inputs.probe, inputs.layout)?;
    let read_ms = t0.elapsed().as_secs_f64() * 1e3;
    let integrator = Integrator::new(&probe);
    let settings = EstimatorSettings::preset(a.method, a.speed);
    let frontal = inputs.frontal.map(|[x, y, w, h]| Frontal { x: x as usize, y: y as usize, w: w as usize, h: h as usize });
    let mut est = estimate::estimate(&photo, &mask, frontal, &integrator, &settings, &inputs.photo)?;
    est.timings_ms.insert("read".into(), read_ms);
    let t = std::time::Instant::now();
    let size = package::preview_size(&mask, package::PREVIEW_MAX_PX);
    let (sphere, sphere_mask) = render_shape(&integrator, &est.brdf, &Shape::Sphere { radius: 1.0 }, size);
    est.timings_ms.insert("preview".into(), t.elapsed().as_secs_f64() * 1e3);
    let material = Material::from_estimate(&est);
    let mut exports = ExportedMaterial::new(&material);
    exports.measure_on_sphere(&probe, &sphere, &sphere_mask);
    let mut json = MaterialRecord::from_material(&inputs.name, &material, &est, &settings, WhiteBalance::none(), &probe_warnings)?;
    json.exports = Some(exports.clone());
    package::write_package(&out, |dir| {
        package::write_json(dir, "material.json", &json)?;
        package::write_renders(dir, &sphere, &photo, &mask)?;
        export::write_all(dir, &exports, &inputs.name)?;
        crate::report::write_package_report(dir, None)
    })?;
    let b = &est.brdf;
    let nw = json.diagnostics.warnings.len();
    println!(
        "{}: diffuse_albedo [{:.4}, {:.4}, {:.4}] specular_albedo {:.4} roughness {:.4}{} ({:?}, {} ms, {} warning{}) -> {}",
        inputs.name,
        b.diffuse_albedo[0],
        b.diffuse_albedo[1],
        b.diffuse_albedo[2],
        b.specular_albedo,
        b.roughness,
        est.uncertainty.as_ref().map(|u| format!(" ({u})")).unwrap_or_default(),
        a.method,
        est.timings_ms.get("total").copied().unwrap_or(0.0).round(),
        nw,
        if nw == 1 { "" } else { "s" },
        out.display()
    );
    for w in &json.diagnostics.warnings {
        eprintln!("warning: {w}");
    }
    Ok(())
}


fn run_process(a: ProcessArgs) -> Result<()> {
    let settings = ProcessSettings {
        estimator: EstimatorSettings::preset(a.method, a.speed),
        merge: MergeSettings::mode(a.merge_mode),
        align: !a.no_align,
        response: a.response,
        ..ProcessSettings::default()
    };
    let dest = a.out.join(process::capture_name(&a.capture));
    match process::process_capture(&a.capture, &dest, &settings) {
        Ok(r) => {
            let b = &r.brdf;
            println!(
                "{}: diffuse_albedo [{:.4}, {:.4}, {:.4}] specular_albedo {:.4} roughness {:.4}{} (white balance {} [{:.3}, {:.3}, {:.3}], {} ms, {} warning{}) -> {}",
                r.name,
                b.diffuse_albedo[0],
                b.diffuse_albedo[1],
                b.diffuse_albedo[2],
                b.specular_albedo,
                b.roughness,
                r.uncertainty.as_ref().map(|u| format!(" ({u})")).unwrap_or_default(),
                r.white_balance.source,
                r.white_balance.gains[0],
                r.white_balance.gains[1],
                r.white_balance.gains[2],
                r.timings_ms.get("total").copied().unwrap_or(0.0).round(),
                r.warnings.len(),
                if r.warnings.len() == 1 { "" } else { "s" },
                r.package.display()
            );
            for w in &r.warnings {
                eprintln!("warning: {w}");
            }
            Ok(())
        }
        Err(f) => Err(Error::Usage(format!("{} failed at {} (details in {}): {}", process::capture_name(&a.capture), f.stage, dest.join("error.json").display(), f.error))),
    }
}

fn run_render(a: RenderArgs) -> Result<()> {
    let material = Material::read(&a.material)?;
    let shape = Shape::named(&a.shape)
        .ok_or_else(|| Error::Usage(format!("unknown shape {:?}: use sphere, ellipsoid or box", a.shape)))?;
    if a.size == 0 || a.size > 8192 {
        return Err(Error::Usage(format!("--size must be in 1..=8192, got {}", a.size)));
    }
    let (probe, warnings) = load_probe(&a.probe, ProbeLayout::Equirect { yaw_deg: a.yaw })?;
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    let integrator = Integrator::with_lobe(&probe, material.lobe);
    let (img, mask) = render_shape(&integrator, &material.brdf, &shape, a.size);
    io::write_exr(&a.out, &img)?;
    if let Some(m) = &a.mask {
        io::write_mask_png(m, &mask)?;
    }
    println!("rendered {} {}x{} ({}) -> {}", a.shape, a.size, a.size, material.lobe.model_name(), a.out.display());
    Ok(())
}

fn run_merge(a: MergeArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    let beside = a.brackets.parent().map(|p| p.join("capture.toml")).filter(|p| p.is_file());
    let exposures = match a.capture_toml.clone().or(beside) {
        Some(toml) => CaptureSpec::load(&toml)?.exposures,
        None => Default::default(),
    };
    // Five stages on a terminal: reading, aligning, the response, merging, writing.
    let progress = crate::progress::bar(5, "merge");
    progress.set_message(format!("reading the brackets in {}", a.brackets.display()));
    let mut set = hdr::read_brackets(&a.brackets, &exposures)?;
    let t_read = t0.elapsed();
    progress.inc(1);
    progress.set_message(if a.no_align { "not aligning (--no-align)" } else { "aligning" });
    if set.depth() == hdr::brackets::BitDepth::Sixteen && (a.response.is_some() || a.save_response.is_some()) {
        return Err(Error::Usage(
            "16-bit brackets are taken as linear and have no response curve: drop --response / --save-response".into(),
        ));
    }
    let offsets = if a.no_align { Vec::new() } else { hdr::align::align(&mut set, &AlignSettings::default())? };
    let t_align = t0.elapsed();
    progress.inc(1);
    progress.set_message("camera response");
    let response = match (&a.response, set.depth()) {
        (Some(p), _) => Some(Response::load(p)?),
        (None, hdr::brackets::BitDepth::Eight) => {
            let r = hdr::calibrate_response(&set)?;
            if let Some(p) = &a.save_response {
                r.save(p)?;
            }
            Some(r)
        }
        (None, hdr::brackets::BitDepth::Sixteen) => None,
    };
    let t_response = t0.elapsed();
    progress.inc(1);
    progress.set_message("merging");
    let merged = hdr::merge(&set, response.as_ref(), &MergeSettings::mode(a.mode))?;
    let t_merge = t0.elapsed();
    progress.inc(1);
    progress.set_message(format!("writing {}", a.out.display()));
    io::write_exr(&a.out, &merged.image)?;
    let t_write = t0.elapsed();
    progress.finish_and_clear();
    let moved = offsets.iter().filter(|&&o| o != (0, 0)).count();
    let ms = |d: std::time::Duration| d.as_millis();
    println!(
        "merged {} brackets {}x{} ({:?}, {} aligned with an offset, {} pixels clipped in every bracket) in {} ms \
         (read {}, align {}, response {}, merge {}, write {}) -> {}",
        set.brackets().len(),
        set.width(),
        set.height(),
        a.mode,
        moved,
        merged.clipped_pixels,
        ms(t_write),
        ms(t_read),
        ms(t_align - t_read),
        ms(t_response - t_align),
        ms(t_merge - t_response),
        ms(t_write - t_merge),
        a.out.display()
    );
    for w in &merged.warnings {
        eprintln!("warning: {w}");
    }
    Ok(())
}

fn run_watch(a: WatchArgs) -> Result<()> {
    use crate::watch::{Overrides, StationConfig};
    let overrides = Overrides {
        inbox: a.station.inbox,
        outbox: a.station.outbox,
        workers: a.workers,
        settle_ms: a.station.settle_ms,
        poll_interval_ms: a.poll_interval_ms,
        grace_s: a.grace_s,
        executor: a.executor,
    };
    let cfg = StationConfig::load(a.station.config.as_deref(), &overrides)?;
    let stop = stop_flag()?;
    // With --once on a terminal, a bar counts the jobs and the log lines print above it.
    let progress = if a.once { crate::progress::bar(0, "captures") } else { indicatif::ProgressBar::hidden() };
    let dispatch = operator_log_above(&progress);
    let summary = tracing::dispatcher::with_default(&dispatch, || crate::watch::daemon::run_with_progress(&cfg, a.once, stop, &progress))?;
    let mut problems = Vec::new();
    if a.once && summary.failed > 0 {
        problems.push(format!(
            "{} of {} captures failed (see error.json in their outbox folders)",
            summary.failed,
            summary.failed + summary.done
        ));
    }
    if !summary.unwritten.is_empty() {
        problems.push(format!("the outbox could not be written for {}: {}", summary.unwritten.len(), summary.unwritten.join("; ")));
    }
    if a.once && !summary.refused.is_empty() {
        problems.push(format!("not processed for their names: {}", summary.refused.join("; ")));
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(Error::Usage(problems.join("; ")))
    }
}

/// `swatch job`: its log lines plain on stderr for the daemon to read back (level first, no
/// time: the daemon stamps them), its report on stdout.
fn run_job_child(a: crate::watch::child::JobArgs) -> Result<()> {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let dispatch = tracing::Dispatch::new(
        tracing_subscriber::fmt().with_env_filter(filter).with_ansi(false).without_time().with_target(false).with_writer(std::io::stderr).finish(),
    );
    let code = tracing::dispatcher::with_default(&dispatch, || crate::watch::child::child_main(&a));
    if code != 0 {
        std::process::exit(code);
    }
    Ok(())
}

/// A flag set by SIGINT or SIGTERM.
fn stop_flag() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).map_err(|e| Error::Usage(format!("installing the signal handler: {e}")))?;
    }
    Ok(stop)
}

/// Operator log lines on stderr at info level unless RUST_LOG says otherwise.
fn operator_log() -> tracing::Dispatch {
    operator_log_above(&indicatif::ProgressBar::hidden())
}

/// [`operator_log`], the lines printed above `progress` while it is drawn.
fn operator_log_above(progress: &indicatif::ProgressBar) -> tracing::Dispatch {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing::Dispatch::new(
        tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_ansi(crate::progress::wanted())
            .with_writer(crate::progress::AboveBar::new(progress.clone()))
            .finish(),
    )
}

fn run_status(a: StatusArgs) -> Result<()> {
    let journal = crate::watch::Journal::new(&a.outbox);
    if !journal.exists() {
        return Err(Error::invalid(journal.path(), "no journal here: is this the outbox of a `swatch watch` station?"));
    }
    let entries = journal.read()?;
    // The station's summary (queue, one row per capture: what outbox/index.html shows), then
    // the journal's.
    print!("{}", crate::report::StationSummary::from_entries(&a.outbox, &entries, None)?.text(a.last));
    print!("{}", crate::watch::journal::summary(&entries, a.last));
    // The Slurm part, apart from the journal summary above.
    if a.outbox.join(crate::slurm::manifest::SLURM_DIR).is_dir() {
        print!("{}", crate::slurm::status::slurm_status(&a.outbox, &entries));
    }
    Ok(())
}

fn run_submit(a: SubmitArgs) -> Result<()> {
    use crate::watch::{Overrides, StationConfig};
    let s = a.station;
    let overrides = Overrides { inbox: s.inbox, outbox: s.outbox, settle_ms: s.settle_ms, ..Overrides::default() };
    let mut cfg = StationConfig::load(s.config.as_deref(), &overrides)?;
    if a.partition.is_some() {
        cfg.slurm.partition = a.partition;
    }
    if a.max_parallel.is_some() {
        cfg.slurm.max_parallel = a.max_parallel;
    }
    if a.max_parallel == Some(0) {
        return Err(Error::Usage("--max-parallel must be at least 1".into()));
    }
    cfg.slurm.sbatch_args.extend(a.sbatch_args);
    let mut settings = crate::slurm::executor::batch_settings(&cfg)?;
    settings.max_submissions = a.max_submissions;
    let dispatch = operator_log();
    let s = tracing::dispatcher::with_default(&dispatch, || {
        crate::slurm::submit::submit(&cfg.inbox, std::time::Duration::from_millis(cfg.settle_ms), &settings)
    })?;
    for j in &s.jobs {
        println!("{j}");
    }
    eprintln!(
        "submitted {} capture versions{}; {} already done or failed, {} queued or running, {} not complete yet{}",
        s.submitted,
        if s.jobs.is_empty() { String::new() } else { format!(" as job {}", s.jobs.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")) },
        s.finished,
        s.queued,
        s.not_complete,
        if s.given_up.is_empty() { String::new() } else { format!(", given up on {} ({})", s.given_up.len(), s.given_up.join(", ")) }
    );
    Ok(())
}

fn run_slurm_task(a: SlurmTaskArgs) -> Result<()> {
    let stop = stop_flag()?;
    let dispatch = operator_log();
    let code = tracing::dispatcher::with_default(&dispatch, || crate::slurm::task::run(&a.manifest, stop)).unwrap_or_else(|e| {
        eprintln!("error: {e}");
        2 // the task could not work: not the capture's fault
    });
    if code != 0 {
        std::process::exit(code);
    }
    Ok(())
}
