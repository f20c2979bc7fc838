//! The metrics against the Python reference (`scripts/metrics_reference.py`, Guo et al.'s definitions in numpy
//! and scipy, float64 from the same float32 arrays): the fixtures in `tests/fixtures/metrics/` of the workspace.
//!
//! R-Precision must be equal, MM-Dist and the pair distances equal up to float rounding (1e-12 relative), FID
//! within 1e-4 relative of scipy's `sqrtm` route (it is within 1e-8) and 1e-10 (1e-8 for rank-deficient
//! covariances) of the same eigendecomposition route in numpy.

use std::path::PathBuf;

use m2dm_core::npy;
use m2dm_eval::{Embeddings, fid, matching_scores, mean_pair_distance, multimodality_of_pairs};
use serde_json::Value;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/metrics").join(name)
}

/// An `.npy` fixture: its values and its last dimension.
fn load(name: &str) -> (Vec<f32>, usize) {
    let a = npy::read_f32_finite(&fixture(name)).unwrap();
    let dim = *a.shape.last().unwrap();
    (a.data, dim)
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(fixture("expected.json")).unwrap()).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn indices(v: &Value) -> Vec<usize> {
    v.as_array().unwrap().iter().map(|i| i.as_u64().unwrap() as usize).collect()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn r_precision_and_mm_dist_equal_the_reference() {
    let want = expected();
    let (text, dim) = load("text.npy");
    let (motion, _) = load("motion.npy");
    let (text, motion) = (Embeddings::new(&text, dim).unwrap(), Embeddings::new(&motion, dim).unwrap());
    let batch = want["batch"].as_u64().unwrap() as usize;
    let s = matching_scores(&text, &motion, batch).unwrap();
    assert_eq!(s.batches * batch, want["scored_pairs"].as_u64().unwrap() as usize);
    let r: Vec<f64> = want["r_precision"].as_array().unwrap().iter().map(f).collect();
    assert_eq!(s.r_precision.to_vec(), r);
    let e = rel(s.mm_dist, f(&want["mm_dist"]));
    eprintln!("MM-Dist: {} vs {} (rel {e:.1e})", s.mm_dist, want["mm_dist"]);
    assert!(e < 1e-12, "{e}");
}

#[test]
fn fid_matches_scipy_and_the_eigendecomposition_route() {
    let want = expected();
    // Against the same eigendecomposition route in numpy: 1e-10, or 1e-8 where a covariance is exactly
    // rank-deficient (10 rows in 16 dimensions), whose zero eigenvalues come out as ±ε-sized noise and contribute
    // √ε-sized square roots, in any method.
    let cases = [
        ("gt", "motion.npy", "gt.npy", 1e-10),
        ("gt_near_singular", "motion.npy", "gt_near_singular.npy", 1e-10),
        ("gt_rank_deficient", "motion.npy", "gt_rank_deficient.npy", 1e-8),
        ("near_singular_vs_rank_deficient", "gt_near_singular.npy", "gt_rank_deficient.npy", 1e-8),
    ];
    for (name, first, second, eigh_tolerance) in cases {
        let w = &want["fid"][name];
        assert_eq!(w["fid_eps_fallback"], Value::Bool(false), "{name}: scipy used its eps offset");
        let (a, dim) = load(first);
        let (b, _) = load(second);
        let (a, b) = (Embeddings::new(&a, dim).unwrap(), Embeddings::new(&b, dim).unwrap());
        let ours = fid(&a, &b).unwrap();
        let swapped = fid(&b, &a).unwrap();
        let (scipy, eigh) = (f(&w["fid"]), f(&w["fid_eigh"]));
        eprintln!(
            "FID {name}: {ours} (swapped {swapped}); scipy {scipy} (rel {:.1e}), numpy eigh {eigh} (rel {:.1e})",
            rel(ours, scipy),
            rel(ours, eigh)
        );
        assert!(ours.is_finite() && swapped.is_finite());
        assert!(rel(ours, scipy) < 1e-4 && rel(swapped, f(&w["fid_swapped"])) < 1e-4, "{name}");
        assert!(rel(ours, eigh) < eigh_tolerance, "{name}");
        assert!(rel(swapped, ours) < 1e-7, "{name}: not symmetric");
    }
}

#[test]
fn pair_distances_on_the_reference_pairs_equal_the_reference() {
    let want = expected();
    for (key, file) in [("diversity", "motion.npy"), ("diversity_gt", "gt.npy")] {
        let w = &want[key];
        let (data, dim) = load(file);
        let e = Embeddings::new(&data, dim).unwrap();
        let ours = mean_pair_distance(&e, &indices(&w["first"]), &indices(&w["second"])).unwrap();
        let err = rel(ours, f(&w["value"]));
        eprintln!("{key}: {ours} vs {} (rel {err:.1e})", w["value"]);
        assert!(err < 1e-12, "{key}: {err}");
    }
    let w = &want["mmodality"];
    let mm = npy::read_f32_finite(&fixture("mm.npy")).unwrap();
    let (repeats, dim) = (mm.shape[1], mm.shape[2]);
    let e = Embeddings::new(&mm.data, dim).unwrap();
    let ours = multimodality_of_pairs(&e, repeats, &indices(&w["first"]), &indices(&w["second"])).unwrap();
    let err = rel(ours, f(&w["value"]));
    eprintln!("mmodality: {ours} vs {} (rel {err:.1e})", w["value"]);
    assert!(err < 1e-12, "{err}");
}
