//! `material.mtlx`: a MaterialX 1.39 document with an `open_pbr_surface` shader and a
//! `surfacematerial`. `base_color` = rho_d (weight 1, metalness 0, diffuse roughness 0: Lambert),
//! `specular_roughness` = sqrt(alpha) of the GGX fit, `specular_ior` the ior whose F0 is rho_s
//! and `specular_color` the rest of F0 beyond [`crate::material::MAX_IOR`] (1 below it).
//! OpenPBR's dielectric Fresnel is the exact one for that ior, not Schlick: equal at normal
//! incidence, a few percent apart towards grazing. With mesostructure: `geometry_normal` from
//! normal.png through `normalmap`, and the specular occlusion multiplying `specular_color`
//! (in OpenPBR that scales the whole dielectric Fresnel, F90 included, where swatch scales
//! F0 only). Textures repeat once per unit of the consumer's UV set.

use std::fmt::Write as _;
use std::path::Path;

use super::ExportedMaterial;
use crate::error::{Error, Result};

/// File name of the MaterialX export.
pub const MTLX_FILE: &str = "material.mtlx";

/// The document's text; `name` is a valid node name ([`super::identifier`]).
pub fn document(mat: &ExportedMaterial, name: &str) -> String {
    let b = &mat.brdf;
    let c = mat.specular_colour;
    let mut s = String::new();
    let _ = writeln!(s, "<?xml version=\"1.0\"?>");
    let _ = writeln!(s, "<!-- swatch {}: material '{name}' (values from material.json exports) -->", env!("CARGO_PKG_VERSION"));
    let _ = writeln!(s, "<materialx version=\"1.39\">");
    let _ = writeln!(s, "  <open_pbr_surface name=\"{name}_surface\" type=\"surfaceshader\">");
    let input = |s: &mut String, n: &str, t: &str, v: String| {
        let _ = writeln!(s, "    <input name=\"{n}\" type=\"{t}\" value=\"{v}\" />");
    };
    input(&mut s, "base_weight", "float", "1".into());
    input(&mut s, "base_color", "color3", format!("{}, {}, {}", b.diffuse_albedo[0], b.diffuse_albedo[1], b.diffuse_albedo[2]));
    input(&mut s, "base_metalness", "float", "0".into());
    input(&mut s, "base_diffuse_roughness", "float", "0".into());
    input(&mut s, "specular_weight", "float", "1".into());
    input(&mut s, "specular_roughness", "float", format!("{}", mat.ggx.perceptual_roughness));
    input(&mut s, "specular_ior", "float", format!("{}", mat.ior));
    if mat.maps.is_some() {
        let _ = writeln!(s, "    <input name=\"specular_color\" type=\"color3\" nodename=\"specular_colour\" />");
        let _ = writeln!(s, "    <input name=\"geometry_normal\" type=\"vector3\" nodename=\"normal_map\" />");
    } else {
        input(&mut s, "specular_color", "color3", format!("{c}, {c}, {c}"));
    }
    let _ = writeln!(s, "  </open_pbr_surface>");
    let _ = writeln!(s, "  <surfacematerial name=\"{name}\" type=\"material\">");
    let _ = writeln!(s, "    <input name=\"surfaceshader\" type=\"surfaceshader\" nodename=\"{name}_surface\" />");
    let _ = writeln!(s, "  </surfacematerial>");
    if let Some(maps) = &mat.maps {
        let image = |s: &mut String, node: &str, t: &str, file: &str, colorspace: &str| {
            let _ = writeln!(s, "  <image name=\"{node}\" type=\"{t}\">");
            let _ = writeln!(s, "    <input name=\"file\" type=\"filename\" value=\"{file}\"{colorspace} />");
            for axis in ["u", "v"] {
                let _ = writeln!(s, "    <input name=\"{axis}addressmode\" type=\"string\" value=\"periodic\" />");
            }
            let _ = writeln!(s, "  </image>");
        };
        image(&mut s, "normal_image", "vector3", &maps.normal_png, "");
        let _ = writeln!(s, "  <normalmap name=\"normal_map\" type=\"vector3\">");
        let _ = writeln!(s, "    <input name=\"in\" type=\"vector3\" nodename=\"normal_image\" />");
        let _ = writeln!(s, "  </normalmap>");
        image(&mut s, "specular_occlusion_image", "color3", &maps.specular_occlusion_png, " colorspace=\"srgb_texture\"");
        let _ = writeln!(s, "  <multiply name=\"specular_colour\" type=\"color3\">");
        let _ = writeln!(s, "    <input name=\"in1\" type=\"color3\" nodename=\"specular_occlusion_image\" />");
        let _ = writeln!(s, "    <input name=\"in2\" type=\"color3\" value=\"{c}, {c}, {c}\" />");
        let _ = writeln!(s, "  </multiply>");
    }
    let _ = writeln!(s, "</materialx>");
    s
}

/// Writes `material.mtlx` into `dir`.
pub fn write(dir: &Path, mat: &ExportedMaterial, name: &str) -> Result<()> {
    let path = dir.join(MTLX_FILE);
    std::fs::write(&path, document(mat, name)).map_err(|e| Error::io(&path, "writing", e))
}
