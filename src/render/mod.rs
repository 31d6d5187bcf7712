//! Rendering under a light probe: the probe prepared for integration (`envmap`), shading of one
//! normal (`integrator`), the orthographic analysis sphere (`sphere`) and test shapes (`shapes`).

pub mod envmap;
pub mod integrator;
pub mod shapes;
pub mod sphere;

pub use integrator::{Integrator, ShadingBasis};
pub use sphere::{diffuse_basis, specular_basis, AnalysisSphere, SpecularBasis};

/// Synthetic probes for the renderer's and the exports' tests.
#[cfg(test)]
pub(crate) mod test_probes {
    use crate::image::RgbImage;
    use crate::probe::{direction_of, uv_of, Probe};
    use glam::Vec3;

    /// A 256x128 probe (linear RGB): a sky brighter towards the zenith, a ground about half as
    /// bright, coloured wall bands with sharp edges near the horizon, and a square sun of
    /// `sun_px` texels a side and radiance `sun_rgb` centred in the unit direction `sun`.
    pub fn banded_sky(sun: Vec3, sun_px: usize, sun_rgb: [f32; 3]) -> Probe {
        let (w, h) = (256usize, 128usize);
        let mut img = RgbImage::new(w, h);
        for row in 0..h {
            for col in 0..w {
                let d = direction_of((col as f32 + 0.5) / w as f32, (row as f32 + 0.5) / h as f32, 0.0);
                let sky = if d.y > 0.0 { [0.6 + 0.4 * d.y, 0.7 + 0.3 * d.y, 1.0] } else { [0.35, 0.25, 0.15] };
                let wall = if (col / 12) % 4 == 0 && d.y.abs() < 0.4 { [0.8, 0.1, 0.4] } else { [0.0; 3] };
                *img.get_mut(col, row) = std::array::from_fn(|k| sky[k] + wall[k]);
            }
        }
        let (u, v) = uv_of(sun, 0.0);
        let (sc, sr) = ((u * w as f32) as usize, (v * h as f32) as usize);
        let half = sun_px / 2;
        for dr in 0..sun_px {
            for dc in 0..sun_px {
                *img.get_mut((sc + dc + w - half) % w, (sr + dr).clamp(half, h - 1 + half) - half) = sun_rgb;
            }
        }
        Probe::from_equirect(img, 0.0, std::path::Path::new("test")).expect("probe").0
    }
}
