//! Mesostructure (paper section 4): the exemplar library of tangent-space normal maps with
//! specular-occlusion maps (`exemplar`), and the geometry derived from a normal map that the
//! library's occlusion maps and green-convention checks come from (`derive`). Synthesis of a
//! master tile from a photograph will build on these.

pub mod derive;
pub mod exemplar;

pub use derive::{
    curl_ratio, derive_occlusion, feature_scale_px, frankot_chellappa, horizon_occlusion,
    OcclusionParams, CURL_CUTOFF,
};
pub use exemplar::{default_calib_dir, load, read_manifest, Green, Manifest, ManifestEntry, MesoExemplar};
