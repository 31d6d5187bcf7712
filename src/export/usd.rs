//! `material.usda`: an OpenUSD stage (text layer, +y up, metres) with the preview sphere as a
//! `Mesh` and a `Material` bound to it whose surface is a `UsdPreviewSurface` in the specular
//! workflow, which is swatch's model but for the lobe: `diffuseColor` = rho_d,
//! `specularColor` = F0 = rho_s (its spec: Schlick from that colour at normal incidence to
//! white at grazing), `roughness` = sqrt(alpha) of the GGX fit. With mesostructure the normal
//! map feeds `normal` through a `UsdUVTexture` (raw, scale 2, bias -1) and the specular
//! occlusion scales `specularColor` (a texture whose scale is rho_s), exactly as swatch
//! applies it (F0 only). USD texture coordinates start at the image's bottom-left, so the
//! mesh's `st` is glTF's `(u, 1 - v)` (same texels, same tangent frame).

use std::fmt::Write as _;
use std::path::Path;

use super::mesh::{SphereMesh, TEXTURE_REPEAT};
use super::ExportedMaterial;
use crate::error::{Error, Result};

/// File name of the USD export.
pub const USD_FILE: &str = "material.usda";

/// Root prim of the stage.
pub const ROOT_PRIM: &str = "preview";

fn join<T>(items: &[T], f: impl Fn(&T) -> String) -> String {
    items.iter().map(f).collect::<Vec<_>>().join(", ")
}

/// The `.usda` text of `mat` bound to `mesh`; `name` is a valid prim name ([`super::identifier`]).
pub fn document(mat: &ExportedMaterial, mesh: &SphereMesh, name: &str) -> String {
    let b = &mat.brdf;
    let mut s = String::new();
    let _ = writeln!(s, "#usda 1.0");
    let _ = writeln!(s, "(");
    let _ = writeln!(s, "    defaultPrim = \"{ROOT_PRIM}\"");
    let _ = writeln!(s, "    doc = \"swatch {}: material '{name}' on a preview sphere (values from material.json exports)\"", env!("CARGO_PKG_VERSION"));
    let _ = writeln!(s, "    metersPerUnit = 1\n    upAxis = \"Y\"\n)\n");
    let _ = writeln!(s, "def Xform \"{ROOT_PRIM}\" (\n    kind = \"component\"\n)\n{{");
    let _ = writeln!(s, "    def Mesh \"sphere\" (\n        prepend apiSchemas = [\"MaterialBindingAPI\"]\n    )\n    {{");
    let _ = writeln!(s, "        float3[] extent = [(-1, -1, -1), (1, 1, 1)]");
    let _ = writeln!(s, "        int[] faceVertexCounts = [{}]", join(&mesh.triangles, |_| "3".to_string()));
    let _ = writeln!(s, "        int[] faceVertexIndices = [{}]", join(&mesh.triangles, |t| format!("{}, {}, {}", t[0], t[1], t[2])));
    let _ = writeln!(s, "        rel material:binding = </{ROOT_PRIM}/materials/{name}>");
    let _ = writeln!(s, "        normal3f[] normals = [{}] (\n            interpolation = \"vertex\"\n        )", join(&mesh.normals, |p| format!("({}, {}, {})", p[0], p[1], p[2])));
    let _ = writeln!(s, "        point3f[] points = [{}]", join(&mesh.positions, |p| format!("({}, {}, {})", p[0], p[1], p[2])));
    let _ = writeln!(
        s,
        "        texCoord2f[] primvars:st = [{}] (\n            interpolation = \"vertex\"\n        )",
        join(&mesh.uv, |t| format!("({}, {})", t[0], TEXTURE_REPEAT[1] - t[1]))
    );
    let _ = writeln!(s, "        uniform token orientation = \"rightHanded\"\n        uniform token subdivisionScheme = \"none\"\n    }}\n");
    let mpath = format!("/{ROOT_PRIM}/materials/{name}");
    let _ = writeln!(s, "    def Scope \"materials\"\n    {{\n        def Material \"{name}\"\n        {{");
    let _ = writeln!(s, "            token outputs:surface.connect = <{mpath}/surface.outputs:surface>\n");
    let _ = writeln!(s, "            def Shader \"surface\"\n            {{");
    let _ = writeln!(s, "                uniform token info:id = \"UsdPreviewSurface\"");
    let _ = writeln!(s, "                color3f inputs:diffuseColor = ({}, {}, {})", b.diffuse_albedo[0], b.diffuse_albedo[1], b.diffuse_albedo[2]);
    let _ = writeln!(s, "                float inputs:ior = {}", mat.ior);
    let _ = writeln!(s, "                float inputs:metallic = 0");
    let _ = writeln!(s, "                float inputs:roughness = {}", mat.ggx.perceptual_roughness);
    let f0 = b.specular_albedo;
    if mat.maps.is_some() {
        let _ = writeln!(s, "                color3f inputs:specularColor.connect = <{mpath}/specular_occlusion.outputs:rgb>");
        let _ = writeln!(s, "                normal3f inputs:normal.connect = <{mpath}/normal_map.outputs:rgb>");
    } else {
        let _ = writeln!(s, "                color3f inputs:specularColor = ({f0}, {f0}, {f0})");
    }
    let _ = writeln!(s, "                int inputs:useSpecularWorkflow = 1");
    let _ = writeln!(s, "                token outputs:surface\n            }}");
    if let Some(maps) = &mat.maps {
        let _ = writeln!(
            s,
            "\n            def Shader \"st_reader\"\n            {{\n                uniform token info:id = \"UsdPrimvarReader_float2\"\n                string inputs:varname = \"st\"\n                float2 outputs:result\n            }}"
        );
        let texture = |prim: &str, file: &str, space: &str, scale: [f32; 4], bias: [f32; 4]| {
            format!(
                "\n            def Shader \"{prim}\"\n            {{\n                uniform token info:id = \"UsdUVTexture\"\n                float4 inputs:bias = ({}, {}, {}, {})\n                asset inputs:file = @{file}@\n                float4 inputs:scale = ({}, {}, {}, {})\n                token inputs:sourceColorSpace = \"{space}\"\n                float2 inputs:st.connect = <{mpath}/st_reader.outputs:result>\n                token inputs:wrapS = \"repeat\"\n                token inputs:wrapT = \"repeat\"\n                float3 outputs:rgb\n            }}",
                bias[0], bias[1], bias[2], bias[3], scale[0], scale[1], scale[2], scale[3]
            )
        };
        s.push_str(&texture("normal_map", &maps.normal_png, "raw", [2.0, 2.0, 2.0, 1.0], [-1.0, -1.0, -1.0, 0.0]));
        s.push('\n');
        s.push_str(&texture("specular_occlusion", &maps.specular_occlusion_png, "sRGB", [f0, f0, f0, 1.0], [0.0; 4]));
        s.push('\n');
    }
    let _ = writeln!(s, "        }}\n    }}\n}}");
    s
}

/// Writes `material.usda` into `dir`.
pub fn write(dir: &Path, mat: &ExportedMaterial, mesh: &SphereMesh, name: &str) -> Result<()> {
    let path = dir.join(USD_FILE);
    std::fs::write(&path, document(mat, mesh, name)).map_err(|e| Error::io(&path, "writing", e))
}
