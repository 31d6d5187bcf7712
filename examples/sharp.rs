use swatch::brdf::Brdf;
use swatch::estimate::{estimate, EstimatorSettings, Method, Speed};
use swatch::render::shapes::{render_shape_supersampled, Shape};
use swatch::render::Integrator;
use std::path::Path;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let probe_path = &args[1];
    let m: f32 = args[2].parse().unwrap();
    let shape = &args[3];
    let raw = swatch::io::read_radiance(Path::new(probe_path)).unwrap();
    let yaw = swatch::probe::yaw_placing_brightest_at(&raw, 150.0);
    let probe = swatch::probe::load_probe(Path::new(probe_path), swatch::probe::ProbeLayout::Equirect { yaw_deg: yaw }).unwrap().0;
    let integ = Integrator::new(&probe);
    let truth = Brdf { diffuse_albedo: [0.3, 0.2, 0.1], specular_albedo: 0.05, roughness: m };
    let (mut photo, mask) = render_shape_supersampled(&integ, &truth, &Shape::named(shape).unwrap(), 400, 3);
    swatch::synth::add_shot_noise(&mut photo, &mask, 1000.0, 5);
    for (d, halve) in [(44, true), (44, false), (88, true), (88, false), (140, false)] {
        let mut s = EstimatorSettings::preset(Method::Robust, Speed::Default);
        s.sphere_diameter = d;
        s.prefilter.halve = halve;
        let e = estimate(&photo, &mask, None, &integ, &s, Path::new("x")).unwrap();
        println!("d {d} halve {halve}: m {:.4} ({:+.0}%) rho_s {:.4} rho_d {:?} interval {:.4}..{:.4}", e.brdf.roughness, 100.0*(e.brdf.roughness/m-1.0), e.brdf.specular_albedo, e.brdf.diffuse_albedo, e.uncertainty.as_ref().unwrap().roughness.low, e.uncertainty.as_ref().unwrap().roughness.high);
    }
}
