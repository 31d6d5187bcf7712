//! The paper method (`--method paper`) end to end: settings that do not depend on `--speed`.

use std::path::Path;
use swatch::brdf::Brdf;
use swatch::estimate::{estimate, EstimatorSettings, Method, Speed};
use swatch::render::shapes::{render_shape_supersampled, Shape};
use swatch::render::Integrator;

/// `--method paper` takes its sphere, grid and every other choice from PaperParams: the fast
/// and accurate presets are the same settings (speed recorded as none) and give the same
/// estimate, bit for bit.
#[test]
fn the_paper_method_ignores_speed() {
    let (fast, accurate) = (EstimatorSettings::preset(Method::Paper, Speed::Fast), EstimatorSettings::preset(Method::Paper, Speed::Accurate));
    assert_eq!(fast, accurate);
    assert_eq!(fast.speed, None);
    assert_eq!((fast.sphere_diameter, fast.roughness_grid), (fast.paper.sphere_diameter, fast.paper.roughness_values));
    let json = serde_json::to_value(&fast).expect("settings serialise");
    assert!(json["speed"].is_null(), "{json}");
    assert_eq!(EstimatorSettings::preset(Method::Robust, Speed::Fast).speed, Some(Speed::Fast));

    let probe = crate::estimate::sample_probe();
    let integ = Integrator::new(&probe);
    let truth = Brdf { diffuse_albedo: [0.5, 0.1, 0.1], specular_albedo: 0.04, roughness: 0.05 };
    let (mut photo, mask) = render_shape_supersampled(&integ, &truth, &Shape::named("ellipsoid").expect("shape"), 160, 2);
    swatch::synth::add_shot_noise(&mut photo, &mask, 1000.0, 11);
    let run = |s: &EstimatorSettings| estimate(&photo, &mask, None, &integ, s, Path::new("synthetic")).expect("estimate");
    let (a, b) = (run(&fast), run(&accurate));
    eprintln!("paper, fast and accurate: {:?} / {:?}", a.brdf, b.brdf);
    assert_eq!(a.brdf, b.brdf);
    assert_eq!(a.profile_loss, b.profile_loss);
    assert_eq!(a.iterations, b.iterations);
}
