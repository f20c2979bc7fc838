//! Motion files in and out, on joint positions and HumanML3D features, with no model and no backend: BVH import
//! of any skeleton and datasets from BVH folders ([`import`]), BVH export and animated GIF previews
//! ([`export`]), and the PNG plots of codebook usage and priorities ([`plot`]). One error type, [`Error`],
//! names the file, line, map or value at fault.

pub mod error;
pub mod export;
pub mod import;
pub mod plot;

pub use error::{Error, Result};
