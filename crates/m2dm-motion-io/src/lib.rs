//! Motion files in and out, on joint positions and HumanML3D features, with no model and no backend: BVH import
//! of any skeleton and datasets from BVH folders ([`import`]), BVH export and animated GIF previews
//! ([`export`]), retargeting onto a user's skeleton ([`retarget`]), the PNG plots of codebook usage and priorities ([`plot`]), and motion from `.npy` arrays of either dataset
//! ([`arrays`]). One error type, [`Error`],
//! names the file, line, map or value at fault.

pub mod arrays;
pub mod error;
pub mod export;
pub mod import;
pub mod plot;
pub mod retarget;

pub use error::{Error, Result};
