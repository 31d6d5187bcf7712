use swatch::brdf::Brdf;
use swatch::estimate::{estimate, EstimatorSettings, Method, Speed};
use swatch::render::shapes::{render_shape_supersampled, Shape};
use swatch::render::Integrator;
use std::path::Path;
fn main() {
    let p = Path::new("tests/data/sample_capture/probe.exr");
    let raw = swatch::io::read_radiance(p).unwrap();
    let yaw = swatch::probe::yaw_placing_brightest_at(&raw, 150.0);
    let probe = swatch::probe::load_probe(p, swatch::probe::ProbeLayout::Equirect { yaw_deg: yaw }).unwrap().0;
    let integ = Integrator::new(&probe);
    let truth = Brdf { diffuse_albedo: [0.5, 0.1, 0.1], specular_albedo: 0.04, roughness: 0.05 };
    let (mut photo, mask) = render_shape_supersampled(&integ, &truth, &Shape::named("ellipsoid").unwrap(), 320, 2);
    swatch::synth::add_shot_noise(&mut photo, &mask, 1000.0, 41);
    for k in [1.0f32, 0.9, 0.95, 1.05, 1.1] {
        let mut ph = photo.clone();
        ph.pixels.iter_mut().for_each(|c| *c = c.map(|x| x * k));
        let s = EstimatorSettings::preset(Method::Robust, Speed::Default);
        let e = estimate(&ph, &mask, None, &integ, &s, Path::new("x")).unwrap();
        let b = e.brdf;
        println!("k {k}: m {:.4} rho_s/k {:.4} rho_d/k {:.4} {:.4} {:.4}", b.roughness, b.specular_albedo / k, b.diffuse_albedo[0] / k, b.diffuse_albedo[1] / k, b.diffuse_albedo[2] / k);
        let mut f = e.fits.clone();
        f.sort_by(|a, b| a.roughness.total_cmp(&b.roughness));
        println!("   {}", f.iter().map(|f| format!("{:.4}:{:.4}/{:.3}", f.roughness, f.loss, f.specular_albedo / k)).collect::<Vec<_>>().join(" "));
    }
}
