//! `material.gltf` + `material.bin`: glTF 2.0, the preview sphere ([`SphereMesh`]) carrying the
//! material. Metallic-roughness with metallic 0, base colour = rho_d, roughness = sqrt(alpha) of
//! the GGX fit, and F0 = rho_s through `KHR_materials_ior` and `KHR_materials_specular`:
//! glTF's dielectric `F0 = ((ior - 1) / (ior + 1))^2 * specularColorFactor * specularFactor`
//! with `specularFactor` = 1 (so its F90 is 1, like swatch's Schlick) and the ior of
//! [`ior_for_f0`]. With mesostructure: `normalTexture` = normal.png (tangent space, green up,
//! as glTF requires) and the specular occlusion as `specularColorTexture` (which scales F0
//! only, as swatch's occlusion does; glTF's `occlusionTexture` is ambient occlusion of
//! indirect light and is not used).

use std::path::Path;

use gltf_json as json;
use json::validation::{Checked::Valid, USize64};

use super::mesh::SphereMesh;
use super::ExportedMaterial;
use crate::error::{Error, Result};

/// File names of the glTF export.
pub const GLTF_FILE: &str = "material.gltf";
/// Its binary buffer.
pub const BIN_FILE: &str = "material.bin";

/// One vertex or index array of the buffer: its bytes and how to read them.
struct Array<'a> {
    data: &'a [u8],
    count: usize,
    component: json::accessor::ComponentType,
    type_: json::accessor::Type,
    target: json::buffer::Target,
    /// Per-component minimum and maximum (glTF requires them for positions).
    bounds: Option<([f32; 3], [f32; 3])>,
}

/// `count` float vertices of `type_` in `data`.
fn vertex_array(data: &[u8], count: usize, type_: json::accessor::Type) -> Array<'_> {
    Array { data, count, component: json::accessor::ComponentType::F32, type_, target: json::buffer::Target::ArrayBuffer, bounds: None }
}

// The sphere's vertex indices fit the 16-bit index accessor.
const _: () = assert!((super::mesh::SEGMENTS + 1) * (super::mesh::RINGS + 1) <= u16::MAX as usize);

/// Pads `bin` to a multiple of 4 bytes (glTF's alignment for float data).
fn align4(bin: &mut Vec<u8>) {
    bin.resize(bin.len().next_multiple_of(4), 0);
}

/// Appends `a` (4-byte aligned) to `bin` as a buffer view and an accessor over it.
fn push_accessor(root: &mut json::Root, bin: &mut Vec<u8>, a: Array<'_>) -> json::Index<json::Accessor> {
    align4(bin);
    let offset = bin.len();
    bin.extend_from_slice(a.data);
    let view = root.push(json::buffer::View {
        buffer: json::Index::new(0),
        byte_length: USize64::from(a.data.len()),
        byte_offset: Some(USize64::from(offset)),
        byte_stride: None,
        name: None,
        target: Some(Valid(a.target)),
        extensions: None,
        extras: Default::default(),
    });
    root.push(json::Accessor {
        buffer_view: Some(view),
        byte_offset: None,
        count: USize64::from(a.count),
        component_type: Valid(json::accessor::GenericComponentType(a.component)),
        extensions: None,
        extras: Default::default(),
        type_: Valid(a.type_),
        min: a.bounds.map(|(lo, _)| serde_json::json!(lo)),
        max: a.bounds.map(|(_, hi)| serde_json::json!(hi)),
        name: None,
        normalized: false,
        sparse: None,
    })
}

fn f32_bytes<const N: usize>(v: &[[f32; N]]) -> Vec<u8> {
    v.iter().flat_map(|a| a.iter().flat_map(|x| x.to_le_bytes())).collect()
}

/// A texture over `uri` (repeat wrapping, trilinear filtering).
fn push_texture(root: &mut json::Root, uri: &str) -> json::Index<json::Texture> {
    let image = root.push(json::Image {
        buffer_view: None,
        mime_type: Some(json::image::MimeType("image/png".into())),
        name: Some(uri.into()),
        uri: Some(uri.into()),
        extensions: None,
        extras: Default::default(),
    });
    let sampler = root.push(json::texture::Sampler {
        mag_filter: Some(Valid(json::texture::MagFilter::Linear)),
        min_filter: Some(Valid(json::texture::MinFilter::LinearMipmapLinear)),
        name: None,
        wrap_s: Valid(json::texture::WrappingMode::Repeat),
        wrap_t: Valid(json::texture::WrappingMode::Repeat),
        extensions: None,
        extras: Default::default(),
    });
    root.push(json::Texture { name: None, sampler: Some(sampler), source: image, extensions: None, extras: Default::default() })
}

/// The glTF document and its binary buffer for `mat` on `mesh`.
pub fn document(mat: &ExportedMaterial, mesh: &SphereMesh, name: &str) -> (json::Root, Vec<u8>) {
    use json::accessor::{ComponentType as C, Type as T};
    use json::buffer::Target;
    let mut root = json::Root::default();
    let mut bin = Vec::new();
    let textured = mat.maps.is_some();
    let n = mesh.positions.len();
    let positions = f32_bytes(&mesh.positions);
    let pos = push_accessor(&mut root, &mut bin, Array { bounds: Some(([-1.0; 3], [1.0; 3])), ..vertex_array(&positions, n, T::Vec3) });
    let nrm = push_accessor(&mut root, &mut bin, vertex_array(&f32_bytes(&mesh.normals), n, T::Vec3));
    let mut attributes = std::collections::BTreeMap::new();
    attributes.insert(Valid(json::mesh::Semantic::Positions), pos);
    attributes.insert(Valid(json::mesh::Semantic::Normals), nrm);
    if textured {
        let uv = push_accessor(&mut root, &mut bin, vertex_array(&f32_bytes(&mesh.uv), n, T::Vec2));
        let tan = push_accessor(&mut root, &mut bin, vertex_array(&f32_bytes(&mesh.tangents), n, T::Vec4));
        attributes.insert(Valid(json::mesh::Semantic::TexCoords(0)), uv);
        attributes.insert(Valid(json::mesh::Semantic::Tangents), tan);
    }
    let index_bytes: Vec<u8> = mesh.triangles.iter().flatten().flat_map(|&i| (i as u16).to_le_bytes()).collect();
    let index_array = Array {
        data: &index_bytes,
        count: mesh.triangles.len() * 3,
        component: C::U16,
        type_: T::Scalar,
        target: Target::ElementArrayBuffer,
        bounds: None,
    };
    let indices = push_accessor(&mut root, &mut bin, index_array);
    align4(&mut bin);
    root.push(json::Buffer {
        byte_length: USize64::from(bin.len()),
        name: None,
        uri: Some(BIN_FILE.into()),
        extensions: None,
        extras: Default::default(),
    });

    let (normal_texture, specular_color_texture) = match &mat.maps {
        Some(maps) => {
            let normal = push_texture(&mut root, &maps.normal_png);
            let occlusion = push_texture(&mut root, &maps.specular_occlusion_png);
            (
                Some(json::material::NormalTexture { index: normal, scale: 1.0, tex_coord: 0, extensions: None, extras: Default::default() }),
                Some(json::texture::Info { index: occlusion, tex_coord: 0, extensions: None, extras: Default::default() }),
            )
        }
        None => (None, None),
    };
    let [r, g, b] = mat.brdf.diffuse_albedo;
    let material = root.push(json::Material {
        name: Some(name.into()),
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_factor: json::material::PbrBaseColorFactor([r, g, b, 1.0]),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(mat.ggx.perceptual_roughness.clamp(0.0, 1.0)),
            ..Default::default()
        },
        normal_texture,
        extensions: Some(json::extensions::material::Material {
            specular: Some(json::extensions::material::Specular {
                specular_factor: json::extensions::material::SpecularFactor(1.0),
                specular_texture: None,
                specular_color_factor: json::extensions::material::SpecularColorFactor([mat.specular_colour; 3]),
                specular_color_texture,
                extras: Default::default(),
            }),
            ior: Some(json::extensions::material::Ior {
                ior: json::extensions::material::IndexOfRefraction(mat.ior),
                extras: Default::default(),
            }),
        }),
        ..Default::default()
    });
    let mesh_index = root.push(json::Mesh {
        extensions: None,
        extras: Default::default(),
        name: Some("preview_sphere".into()),
        primitives: vec![json::mesh::Primitive {
            attributes,
            extensions: None,
            extras: Default::default(),
            indices: Some(indices),
            material: Some(material),
            mode: Valid(json::mesh::Mode::Triangles),
            targets: None,
        }],
        weights: None,
    });
    let node = root.push(json::Node { mesh: Some(mesh_index), name: Some("preview_sphere".into()), ..Default::default() });
    let scene = root.push(json::Scene { extensions: None, extras: Default::default(), name: Some(name.into()), nodes: vec![node] });
    root.scene = Some(scene);
    root.extensions_used = vec!["KHR_materials_specular".into(), "KHR_materials_ior".into()];
    root.asset = json::Asset {
        generator: Some(format!("swatch {}", env!("CARGO_PKG_VERSION"))),
        version: "2.0".into(),
        ..Default::default()
    };
    (root, bin)
}

/// Writes `material.gltf` and `material.bin` into `dir`.
pub fn write(dir: &Path, mat: &ExportedMaterial, mesh: &SphereMesh, name: &str) -> Result<()> {
    let (root, bin) = document(mat, mesh, name);
    let bin_path = dir.join(BIN_FILE);
    std::fs::write(&bin_path, &bin).map_err(|e| Error::io(&bin_path, "writing", e))?;
    let path = dir.join(GLTF_FILE);
    let text = json::serialize::to_string_pretty(&root).map_err(|e| Error::invalid(&path, format!("serialising: {e}")))?;
    std::fs::write(&path, text + "\n").map_err(|e| Error::io(&path, "writing", e))
}
