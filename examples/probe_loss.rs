use swatch::estimate::robust::{fit, loss_at, PhotoCloud, SphereSamples};
use swatch::estimate::{EstimatorSettings, Method, Speed};
use swatch::render::Integrator;
fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap());
    let cap = swatch::devset::load(&dir).unwrap();
    let s = EstimatorSettings::preset(Method::Robust, Speed::Default);
    let integ = Integrator::new(&cap.probe);
    let prepared = swatch::estimate::prepare::prepare(&cap.photo, &cap.mask, &s.prefilter, &cap.dir).unwrap();
    let cloud = PhotoCloud::new(&prepared.pixels, prepared.raw_noise_sqrt, s.robust.max_photo_points);
    let sphere = swatch::render::AnalysisSphere::new(s.sphere_diameter);
    let cd = swatch::render::diffuse_basis(&integ, &sphere.normals);
    let t = cap.truth;
    {
        let smp = SphereSamples::render(&integ, &sphere, &cd, t.roughness, &s.robust);
        let th = glam::Vec4::new(t.diffuse_albedo[0], t.diffuse_albedo[1], t.diffuse_albedo[2], t.specular_albedo);
        let t0 = std::time::Instant::now();
        for _ in 0..100 { std::hint::black_box(loss_at(&cloud, &smp, th, &s.robust)); }
        println!("loss_at {:.3} ms, cloud {} points", t0.elapsed().as_secs_f64() * 10.0, cloud.len());
        let t0 = std::time::Instant::now();
        for _ in 0..5 { std::hint::black_box(SphereSamples::render(&integ, &sphere, &cd, t.roughness, &s.robust)); }
        println!("render {:.3} ms", t0.elapsed().as_secs_f64() * 200.0);
    }
    for m in [t.roughness * 0.6, t.roughness, t.roughness * 1.5] {
        let smp = SphereSamples::render(&integ, &sphere, &cd, m, &s.robust);
        println!("m {m:.4}");
        for sc in [0.8f32, 0.9, 1.0, 1.1, 1.2, 1.3] {
            let mut line = format!("  scale {sc:.1}:");
            for rs in [0.5f32, 0.75, 1.0, 1.5] {
                let th = glam::Vec4::new(t.diffuse_albedo[0] * sc, t.diffuse_albedo[1] * sc, t.diffuse_albedo[2] * sc, t.specular_albedo * rs);
                let l = loss_at(&cloud, &smp, th, &s.robust);
                let f = fit(&cloud, &smp, th, 1.0, &s.robust);
                line += &format!(" {:.3}->{:.3}({:.2},{:.3},i{})", l.0, f.loss, f.diffuse_albedo[0] / t.diffuse_albedo[0], f.specular_albedo, f.iterations);
            }
            println!("{line}");
        }
    }
}
#[allow(dead_code)]
fn timing() {}
