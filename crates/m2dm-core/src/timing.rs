//! Summaries of repeated timings, shared by the benchmarks of the model crates (`m2dm bench vq`,
//! `m2dm bench diffusion`), and the peak memory of the process they run in.

use serde::Serialize;

use crate::{Error, Result};

/// Summary of repeated timings, in seconds per iteration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Timing {
    /// Timed iterations (warm-up iterations excluded).
    pub iters: usize,
    /// Median seconds per iteration (the mean of the middle two for an even count).
    pub median_s: f64,
    /// Mean seconds per iteration.
    pub mean_s: f64,
    /// Fastest iteration, seconds.
    pub min_s: f64,
    /// Slowest iteration, seconds.
    pub max_s: f64,
    /// Iterations per second at the median, `1 / median_s`.
    pub per_second: f64,
}

impl Timing {
    /// Summarises per-iteration times in seconds.
    ///
    /// # Errors
    ///
    /// [`Error::Invalid`] for no times.
    pub fn from_seconds(seconds: &[f64]) -> Result<Self> {
        if seconds.is_empty() {
            return Err(Error::invalid("timing", "no timed iterations"));
        }
        let mut sorted = seconds.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n % 2 == 1 { sorted[n / 2] } else { 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]) };
        Ok(Self {
            iters: n,
            median_s: median,
            mean_s: sorted.iter().sum::<f64>() / n as f64,
            min_s: sorted[0],
            max_s: sorted[n - 1],
            per_second: 1.0 / median.max(f64::MIN_POSITIVE),
        })
    }

    /// This timing with every time divided by `n` (per item of a batch of `n`; `per_second` becomes items per
    /// second). `n = 0` is taken as 1.
    pub fn per_item(&self, n: usize) -> Self {
        let n = n.max(1) as f64;
        Self {
            iters: self.iters,
            median_s: self.median_s / n,
            mean_s: self.mean_s / n,
            min_s: self.min_s / n,
            max_s: self.max_s / n,
            per_second: self.per_second * n,
        }
    }
}

/// Resets the peak resident memory of this process to its current RSS (writing 5 to `/proc/self/clear_refs`,
/// Linux only), so that the next [`peak_rss_mib`] is the peak of what runs after; `false` when that failed.
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// Peak resident memory of this process so far, in MiB (`VmHWM` of `/proc/self/status`; Linux only).
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.trim_start_matches("VmHWM:").trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kib / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_summary_of_known_times() {
        let t = Timing::from_seconds(&[0.4, 0.1, 0.3, 0.2]).expect("times");
        assert_eq!(t.iters, 4);
        assert!((t.median_s - 0.25).abs() < 1e-12);
        assert!((t.mean_s - 0.25).abs() < 1e-12);
        assert_eq!((t.min_s, t.max_s), (0.1, 0.4));
        assert!((t.per_second - 4.0).abs() < 1e-9);
        assert_eq!(Timing::from_seconds(&[2.0, 1.0, 9.0]).expect("times").median_s, 2.0);
        assert!(matches!(Timing::from_seconds(&[]), Err(Error::Invalid { .. })));
    }

    #[test]
    fn per_item_divides_times_and_multiplies_the_rate() {
        let t = Timing::from_seconds(&[0.8, 0.4]).expect("times").per_item(4);
        assert_eq!(t.iters, 2);
        assert!((t.median_s - 0.15).abs() < 1e-12 && (t.min_s - 0.1).abs() < 1e-12 && (t.max_s - 0.2).abs() < 1e-12);
        assert!((t.per_second - 1.0 / 0.15).abs() < 1e-9);
    }
}
