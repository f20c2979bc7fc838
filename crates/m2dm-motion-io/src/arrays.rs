//! Motion from `.npy` arrays of either dataset, told apart by their shape: joint positions (T, 22, 3) of
//! HumanML3D or (T, 21, 3) of KIT-ML, and features (T, 263) or (T, 251), whose joints are recovered with
//! `recover_from_ric`.

use std::path::Path;

use m2dm_core::kinematics::recover_from_ric;
use m2dm_core::{DatasetKind, Features, Joints, MotionLayout, npy};

use crate::{Error, Result};

/// The joints of a `.npy` of joint positions, with the dataset their joint count belongs to.
///
/// # Errors
/// A file that does not read as finite float32, or an array that is not joints of either dataset.
pub fn read_joints_any(path: &Path) -> Result<(Joints, DatasetKind)> {
    let a = npy::read_f32_finite(path)?;
    let kind = [DatasetKind::HumanMl3d, DatasetKind::Kit]
        .into_iter()
        .find(|k| a.shape.len() == 3 && a.shape[1] == k.layout().joints && a.shape[2] == 3)
        .ok_or_else(|| {
            Error::invalid(
                path.display().to_string(),
                format!("shape {:?} is not joints (T, 22, 3) of HumanML3D or (T, 21, 3) of KIT-ML", a.shape),
            )
        })?;
    let joints = Joints::from_array(a, kind.layout().joints, &path.display().to_string())?;
    Ok((joints, kind))
}

/// The joints of a `.npy` of features, with the dataset their width belongs to.
///
/// # Errors
/// A file that does not read as finite float32, or an array that is not features of either dataset.
pub fn read_features_as_joints(path: &Path) -> Result<(Joints, DatasetKind)> {
    let a = npy::read_f32_finite(path)?;
    let layout = (a.shape.len() == 2).then(|| MotionLayout::from_dim(a.shape[1])).flatten().ok_or_else(|| {
        Error::invalid(
            path.display().to_string(),
            format!("shape {:?} is not features (T, 263) of HumanML3D or (T, 251) of KIT-ML", a.shape),
        )
    })?;
    let features = Features::from_array(a, layout.dim(), &path.display().to_string())?;
    Ok((recover_from_ric(&features, &layout)?, layout.kind))
}
