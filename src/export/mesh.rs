//! The preview sphere the exports carry: a UV sphere of radius 1 centred at the origin, +y up
//! (glTF's and the USD stage's up axis), with per-vertex unit normals, texture coordinates and
//! tangents for tangent-space normal maps.

use std::f32::consts::PI;

/// Segments around the sphere (longitude) and rings from pole to pole (latitude).
pub const SEGMENTS: usize = 64;
/// Rings from pole to pole.
pub const RINGS: usize = 32;

/// How many times the square mesostructure texture repeats around the sphere (u) and from pole
/// to pole (v): about the 1:1-pixel tiling of `mesostructure_preview.png` (256 px tiles over a
/// 173 px radius: 4.2 around, 2.1 pole to pole).
pub const TEXTURE_REPEAT: [f32; 2] = [4.0, 2.0];

/// A triangle mesh of the preview sphere.
#[derive(Clone, Debug, PartialEq)]
pub struct SphereMesh {
    /// Vertex positions (unit sphere).
    pub positions: Vec<[f32; 3]>,
    /// Unit normals (equal to the positions).
    pub normals: Vec<[f32; 3]>,
    /// Texture coordinates with the glTF origin (0, 0) at the image's top-left: u around the
    /// sphere, v from the top pole down, scaled by [`TEXTURE_REPEAT`].
    pub uv: Vec<[f32; 2]>,
    /// Unit tangents along increasing u, w = +1: `cross(normal, tangent)` points up the image
    /// (decreasing v), the OpenGL (green up) convention glTF's normal textures use.
    pub tangents: Vec<[f32; 4]>,
    /// Counter-clockwise triangles seen from outside; none degenerate at the poles.
    pub triangles: Vec<[u32; 3]>,
}

impl SphereMesh {
    /// The preview sphere, [`SEGMENTS`] x [`RINGS`], a seam of duplicated vertices at u = 0 / 1.
    pub fn new() -> Self {
        let (s, r) = (SEGMENTS, RINGS);
        let mut m = SphereMesh { positions: Vec::new(), normals: Vec::new(), uv: Vec::new(), tangents: Vec::new(), triangles: Vec::new() };
        for i in 0..=r {
            let v = i as f32 / r as f32;
            let theta = PI * v;
            for j in 0..=s {
                let u = j as f32 / s as f32;
                let phi = 2.0 * PI * u;
                let p = [theta.sin() * phi.sin(), theta.cos(), theta.sin() * phi.cos()];
                m.positions.push(p);
                m.normals.push(p);
                m.uv.push([u * TEXTURE_REPEAT[0], v * TEXTURE_REPEAT[1]]);
                m.tangents.push([phi.cos(), 0.0, -phi.sin(), 1.0]);
            }
        }
        let idx = |i: usize, j: usize| (i * (s + 1) + j) as u32;
        for i in 0..r {
            for j in 0..s {
                let (a, b, c, d) = (idx(i, j), idx(i + 1, j), idx(i, j + 1), idx(i + 1, j + 1));
                if i != 0 {
                    m.triangles.push([a, b, c]);
                }
                if i != r - 1 {
                    m.triangles.push([b, d, c]);
                }
            }
        }
        m
    }
}

impl Default for SphereMesh {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn triangles_face_outwards_and_tangents_follow_the_texture() {
        let m = SphereMesh::new();
        for t in &m.triangles {
            let [a, b, c] = t.map(|k| Vec3::from(m.positions[k as usize]));
            let n = (b - a).cross(c - a);
            assert!(n.length() > 1e-6, "degenerate triangle {t:?}");
            assert!(n.dot((a + b + c) / 3.0) > 0.0, "triangle {t:?} faces inwards");
        }
        // Tangent along +u, cross(n, t) towards -v (up the image), numerically.
        let s = SEGMENTS + 1;
        let k = 10 * s + 5;
        let (p, pu, pv) = (Vec3::from(m.positions[k]), Vec3::from(m.positions[k + 1]), Vec3::from(m.positions[k + s]));
        let t = Vec3::from_slice(&m.tangents[k][..3]);
        assert!(t.dot(pu - p) > 0.0);
        assert!(Vec3::from(m.normals[k]).cross(t).dot(pv - p) < 0.0);
        assert!((t.length() - 1.0).abs() < 1e-5 && t.dot(p).abs() < 1e-5);
    }
}
