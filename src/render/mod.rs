//! Rendering under a light probe: the probe prepared for integration (`envmap`), shading of one
//! normal (`integrator`), the orthographic analysis sphere (`sphere`) and test shapes (`shapes`).

pub mod envmap;
pub mod integrator;
pub mod shapes;
pub mod sphere;

pub use integrator::{Integrator, ShadingBasis};
pub use sphere::{diffuse_basis, specular_basis, AnalysisSphere, SpecularBasis};
