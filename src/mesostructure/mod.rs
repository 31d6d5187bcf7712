//! Mesostructure (paper section 4): the geometry derived from a tangent-space normal map
//! (`derive`) that the exemplar library's occlusion maps and green-convention checks come from.

pub mod derive;

pub use derive::{
    curl_ratio, derive_occlusion, feature_scale_px, frankot_chellappa, horizon_occlusion,
    OcclusionParams, CURL_CUTOFF,
};
