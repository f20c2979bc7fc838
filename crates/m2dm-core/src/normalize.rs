//! Per-dimension normalisation statistics (`Mean.npy`, `Std.npy`) in HumanML3D's convention.
//!
//! HumanML3D's `mean_variance` takes the mean per dimension, but replaces the standard deviation of
//! each feature group by the group's average, so that all dimensions of a group are scaled alike.
//! [`MeanStd::compute`] does the same.

use std::path::Path;

use crate::array::Features;
use crate::error::{Error, Result};
use crate::layout::MotionLayout;
use crate::npy;

/// Smallest standard deviation used when dividing; a constant dimension is not blown up.
pub const STD_FLOOR: f32 = 1e-8;

/// The smallest standard deviation a `Std.npy` may hold. Below it, normalising multiplies each deviation by more
/// than 10⁴, and training drowns in the dimension (HumanML3D's smallest is 0.0128). [`MeanStd::load`] and
/// `data check` refuse such a file.
pub const MIN_STD: f32 = 1e-4;

/// The first dimension of `std` that is negative or below [`MIN_STD`], with why, for messages.
pub fn bad_std(std: &[f32]) -> Option<String> {
    let i = std.iter().position(|s| *s < MIN_STD)?;
    let what = if std[i] < 0.0 { "negative" } else { "zero or near zero" };
    Some(format!(
        "standard deviation {} at dim {i} is {what} (at least {MIN_STD:e} is needed: a dimension that does not vary \
         cannot be normalised; recompute Std.npy, or set such entries to 1)",
        std[i]
    ))
}

/// Normalisation statistics for one layout.
#[derive(Clone, Debug, PartialEq)]
pub struct MeanStd {
    /// Per-dimension mean.
    pub mean: Vec<f32>,
    /// Per-dimension standard deviation (group-averaged).
    pub std: Vec<f32>,
}

impl MeanStd {
    /// Statistics over every frame of `clips`, with the group-averaged std of HumanML3D.
    pub fn compute<'a>(layout: &MotionLayout, clips: impl IntoIterator<Item = &'a Features>) -> Result<MeanStd> {
        let dim = layout.dim();
        let mut sum = vec![0.0f64; dim];
        let mut sum_sq = vec![0.0f64; dim];
        let mut n = 0usize;
        let clips: Vec<&Features> = clips.into_iter().collect();
        for clip in &clips {
            if clip.dim != dim {
                return Err(Error::Shape {
                    what: "clip".into(),
                    expected: format!("(T, {dim})"),
                    found: vec![clip.frames(), clip.dim],
                });
            }
            for t in 0..clip.frames() {
                for (d, v) in clip.row(t).iter().enumerate() {
                    sum[d] += *v as f64;
                }
            }
            n += clip.frames();
        }
        if n == 0 {
            return Err(Error::invalid("normalisation statistics", "no frames to compute them from"));
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n as f64).collect();
        // Second pass for a numerically sound variance.
        for clip in &clips {
            for t in 0..clip.frames() {
                for (d, v) in clip.row(t).iter().enumerate() {
                    let x = *v as f64 - mean[d];
                    sum_sq[d] += x * x;
                }
            }
        }
        let raw_std: Vec<f64> = sum_sq.iter().map(|s| (s / n as f64).sqrt()).collect();
        let mut std = vec![0.0f32; dim];
        for (_, range) in layout.groups() {
            let avg = raw_std[range.clone()].iter().sum::<f64>() / range.len() as f64;
            std[range].iter_mut().for_each(|s| *s = avg as f32);
        }
        Ok(MeanStd { mean: mean.into_iter().map(|m| m as f32).collect(), std })
    }

    /// Give every dimension whose standard deviation is below [`MIN_STD`] (it does not vary in the data, such as
    /// a foot contact that never changes) a standard deviation of 1, so that normalising only shifts it; returns
    /// those dimensions. HumanML3D's own statistics never need this; a small imported dataset may.
    pub fn unit_std_for_constant_dims(&mut self) -> Vec<usize> {
        let dims: Vec<usize> = (0..self.std.len()).filter(|&d| self.std[d].is_nan() || self.std[d] < MIN_STD).collect();
        dims.iter().for_each(|&d| self.std[d] = 1.0);
        dims
    }

    /// Read `Mean.npy` and `Std.npy` from a dataset directory.
    pub fn load(dir: &Path, layout: &MotionLayout) -> Result<MeanStd> {
        let mean = npy::read_vector(&dir.join("Mean.npy"), layout.dim())?;
        let std_path = dir.join("Std.npy");
        let std = npy::read_vector(&std_path, layout.dim())?;
        if let Some(problem) = bad_std(&std) {
            return Err(Error::invalid(std_path.display().to_string(), problem));
        }
        Ok(MeanStd { mean, std })
    }

    /// Write `Mean.npy` and `Std.npy` into `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        npy::write_f32(&dir.join("Mean.npy"), &[self.mean.len()], &self.mean)?;
        npy::write_f32(&dir.join("Std.npy"), &[self.std.len()], &self.std)
    }

    /// Feature width.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// `(x − mean) / std`, in place, for rows of `dim` values.
    pub fn normalize(&self, data: &mut [f32]) {
        for row in data.chunks_exact_mut(self.dim()) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s.max(STD_FLOOR);
            }
        }
    }

    /// `x · std + mean`, in place, the inverse of [`MeanStd::normalize`].
    pub fn denormalize(&self, data: &mut [f32]) {
        for row in data.chunks_exact_mut(self.dim()) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = *v * s.max(STD_FLOOR) + m;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn std_is_averaged_per_group_and_normalising_inverts() {
        let layout = MotionLayout::HUMANML3D;
        let dim = layout.dim();
        let a = Features::new(dim, (0..3 * dim).map(|i| (i % 17) as f32 * 0.1).collect()).unwrap();
        let b = Features::new(dim, (0..2 * dim).map(|i| (i % 5) as f32 - 1.0).collect()).unwrap();
        let s = MeanStd::compute(&layout, [&a, &b]).unwrap();
        for (_, r) in layout.groups() {
            assert!(s.std[r.clone()].iter().all(|v| *v == s.std[r.start]));
        }
        let mut x = a.data.clone();
        s.normalize(&mut x);
        s.denormalize(&mut x);
        for (u, v) in x.iter().zip(&a.data) {
            assert!((u - v).abs() < 1e-5);
        }
        assert!(MeanStd::compute(&layout, []).is_err());
    }
}
