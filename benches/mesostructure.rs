//! Mesostructure synthesis timings and quality: a 128x128 master tile (a flat front-facing
//! patch rendered with a shipped exemplar's normals under the bundled sample probe) matched
//! against a 256x256 source tile, at 15x15 and 3x3, by the default PatchMatch-style search; the
//! exact OpenCV `matchTemplate` search beside it on a smaller tile (it is too slow for 128x128);
//! and the larger 256x256 tileable texture. `cargo bench --bench mesostructure [-- FILTER]`;
//! with `MESO_OUT=DIR` each case's package files go to `DIR/<case number>/`.
//! Wall-clock on this machine, one run each after the probe is prepared.

use std::path::Path;
use std::time::Instant;

use swatch::brdf::Brdf;
use swatch::image::RgbImage;
use swatch::mesostructure::source::render_flat;
use swatch::mesostructure::{default_calib_dir, load, synthesize, MesoExemplar, Neighbourhood, Search, SynthesisSettings};
use swatch::probe::{load_probe, ProbeLayout};
use swatch::render::Integrator;

/// The exemplar's texels `[x0, x0 + w) x [y0, y0 + h)` rendered as a flat front-facing patch.
fn photo(integ: &Integrator, brdf: &Brdf, ex: &MesoExemplar, x0: i64, y0: i64, w: usize, h: usize) -> RgbImage {
    let (n, o) = ex.window(x0, y0, w, h);
    render_flat(integ, brdf, w, h, &n, &o).expect("render")
}

fn main() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture/probe.exr");
    let (raw, _) = load_probe(&path, ProbeLayout::Equirect { yaw_deg: 0.0 }).expect("probe");
    let yaw = swatch::probe::yaw_placing_brightest_at(&raw.image, 165.0);
    let (probe, _) = load_probe(&path, ProbeLayout::Equirect { yaw_deg: yaw }).expect("probe");
    let integ = Integrator::new(&probe);
    let brdf = Brdf { diffuse_albedo: [0.30, 0.12, 0.08], specular_albedo: 0.05, roughness: 0.08 };
    let filter = std::env::args().nth(1).filter(|a| !a.starts_with('-'));
    println!("{:<44} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8} {:>7}", "case", "source s", "match s", "large s", "match", "rerend", "flat", "scale");
    let cases: Vec<(&str, &str, Neighbourhood, Search, usize)> = vec![
        ("leather_pebble 128 px, 15x15, patchmatch", "leather_pebble", Neighbourhood::Px15, Search::PatchMatch, 128),
        ("leather_pebble 128 px, 3x3, patchmatch", "leather_pebble", Neighbourhood::Px3, Search::PatchMatch, 128),
        ("fine_grain 128 px, 3x3, patchmatch", "fine_grain", Neighbourhood::Px3, Search::PatchMatch, 128),
        ("leather_pebble 32 px, 15x15, patchmatch", "leather_pebble", Neighbourhood::Px15, Search::PatchMatch, 32),
        ("leather_pebble 32 px, 15x15, exhaustive", "leather_pebble", Neighbourhood::Px15, Search::Exhaustive, 32),
        ("leather_pebble 32 px, 3x3, patchmatch", "leather_pebble", Neighbourhood::Px3, Search::PatchMatch, 32),
        ("leather_pebble 32 px, 3x3, exhaustive", "leather_pebble", Neighbourhood::Px3, Search::Exhaustive, 32),
    ];
    let out = std::env::var_os("MESO_OUT").map(std::path::PathBuf::from);
    for (case, (label, name, nb, search, size)) in cases.into_iter().enumerate() {
        if filter.as_deref().is_some_and(|f| !label.contains(f)) {
            continue;
        }
        let ex = load(&default_calib_dir(), name).expect("exemplar");
        let tile = photo(&integ, &brdf, &ex, 400, 300, size, size);
        let settings = SynthesisSettings { neighbourhood: nb, search, source_size: 256, ..SynthesisSettings::default() };
        let t = Instant::now();
        let m = synthesize(&tile, &brdf, &integ, &ex, &settings).expect("synthesis");
        let total = t.elapsed().as_secs_f64();
        let q = &m.quality;
        let tm = &m.timings;
        println!(
            "{label:<44} {:>9.2} {:>9.2} {:>9.2} {:>8.3} {:>8.3} {:>8.3} {:>7.2}   (total {total:.2} s, {} px/s matching)",
            tm.source_ms / 1e3,
            tm.matching_ms / 1e3,
            tm.large_ms / 1e3,
            q.match_error,
            q.rerender_error,
            q.flat_baseline_error,
            q.scale_ratio,
            ((size * size) as f64 / (tm.matching_ms / 1e3)).round()
        );
        for w in &m.warnings {
            println!("  warning: {w}");
        }
        if let Some(dir) = &out {
            let dir = dir.join(case.to_string());
            std::fs::create_dir_all(&dir).expect("output folder");
            swatch::mesostructure::write_mesostructure(&dir, &m, &brdf, &integ).expect("package files");
            swatch::io::write_png_srgb(&dir.join("master_tile.png"), &tile, 0.5).expect("master tile");
        }
    }
    println!("columns: stage times (source tile render, master-tile matching, 256x256 tileable texture), \
              match = relative matching error, rerend = re-render relative RMS (log space), flat = the same for a flat surface, \
              scale = photo/source texture-scale ratio");
}
