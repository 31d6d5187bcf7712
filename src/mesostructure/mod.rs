//! Mesostructure (paper section 4): the exemplar library of tangent-space normal maps with
//! specular-occlusion maps (`exemplar`), the geometry derived from a normal map that the
//! library's occlusion maps and green-convention checks come from (`derive`), the source tile
//! rendered on a sphere (`source`, which also states the tangent-space convention), the
//! master-tile synthesis from the photograph (`synthesis`), the feature orientation it turns an
//! anisotropic exemplar to (`orientation`), the larger tileable texture
//! (`tiling`) and the package files (`output`).

pub mod derive;
pub mod exemplar;
pub mod joint;
pub mod orientation;
pub mod output;
pub mod source;
pub mod stats;
pub mod synthesis;
pub mod tiling;

pub use derive::{
    curl_ratio, derive_occlusion, feature_scale_px, frankot_chellappa, frankot_chellappa_mirrored, horizon_occlusion,
    horizon_occlusion_with, image_scale_px, Edges,
    OcclusionParams, CURL_CUTOFF,
};
pub use exemplar::{default_calib_dir, load, read_manifest, Green, Manifest, ManifestEntry, MesoExemplar};
pub use output::write_mesostructure;
pub use synthesis::{
    crop_master_tile, fitted_exemplar, synthesize, Mesostructure, Neighbourhood, Search, SynthesisQuality, SynthesisSettings,
    SynthesisTimings,
};
pub use tiling::TileableTexture;
