//! The import of Guo et al.'s published evaluator against PyTorch: `scripts/evaluator_reference.py` wrote a
//! tiny evaluator of the published key structure (`finest.tar` with three state dicts, Adam states and counters;
//! GloVe `our_vab_*` files; `meta/mean.npy`, `meta/std.npy`) and the embeddings its PyTorch modules give for the
//! captions and motions in `inputs/` (fixtures in `tests/fixtures/evaluator/` of the workspace). The
//! embeddings must agree to 1e-4, for the zip checkpoint and for the same checkpoint in the legacy format.

use std::path::PathBuf;

use burn::backend::NdArray;
use m2dm_core::dataset::texts::read_captions;
use m2dm_core::npy;
use m2dm_eval::evaluator::import::{PublishedFiles, load_published};
use m2dm_eval::evaluator::{Evaluator, EvaluatorError, EvaluatorSource};

type B = NdArray<f32>;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/evaluator").join(name)
}

fn assert_close(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let worst = got.iter().zip(want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    eprintln!("{what}: max |diff| vs PyTorch {worst:.2e}");
    assert!(worst <= 1e-4, "{what}: max abs difference {worst}");
}

fn check(evaluator: &Evaluator<B>) {
    let device = Default::default();
    let captions = read_captions(&fixture("inputs/captions.txt")).unwrap();
    let captions: Vec<_> = captions.iter().collect();
    // Batches of 2: each batch pads to its own longest item, which must not matter.
    let text = evaluator.embed_captions(&captions, 2, &device).unwrap();
    assert_close(&text, &npy::read_f32(&fixture("text_embeddings.npy")).unwrap().data, "text embeddings");
    let motions: Vec<Vec<f32>> =
        (0..5).map(|i| npy::read_f32(&fixture(&format!("inputs/motion_{i}.npy"))).unwrap().data).collect();
    let motions: Vec<&[f32]> = motions.iter().map(Vec::as_slice).collect();
    let want = npy::read_f32(&fixture("motion_embeddings.npy")).unwrap().data;
    assert_close(&evaluator.embed_motions(&motions, 5, &device).unwrap(), &want, "motion embeddings (one batch)");
    assert_close(&evaluator.embed_motions(&motions, 2, &device).unwrap(), &want, "motion embeddings (batches of 2)");
}

#[test]
fn the_published_layout_reproduces_pytorchs_embeddings() {
    let _turn = crate::backend_rng();
    let device = Default::default();
    let dir = fixture("published");
    let evaluator = Evaluator::<B>::load(&dir, None, &device).unwrap();
    assert!(
        matches!(&evaluator.source, EvaluatorSource::Published(p) if p.ends_with("text_mot_match/model/finest.tar"))
    );
    let c = &evaluator.config;
    assert_eq!(
        (c.dim_pose, c.dim_word, c.dim_text_hidden, c.dim_coemb_hidden, c.dim_motion_hidden),
        (263, 6, 8, 8, 10)
    );
    assert_eq!((c.dim_movement_enc_hidden, c.dim_movement_latent), (8, 7));
    assert_eq!(evaluator.vocabulary.len(), 13);
    check(&evaluator);
}

#[test]
fn the_legacy_pytorch_format_reads_the_same() {
    let _turn = crate::backend_rng();
    let device = Default::default();
    let mut files = PublishedFiles::find(&fixture("published")).unwrap();
    files.checkpoint = fixture("legacy/finest.tar");
    check(&load_published::<B>(&files, None, &device).unwrap());
}

#[test]
fn missing_glove_files_and_bad_checkpoints_are_clear_errors() {
    let _turn = crate::backend_rng();
    let device = Default::default();
    let tmp = std::env::temp_dir().join(format!("m2dm-eval-import-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    std::fs::copy(fixture("legacy/finest.tar"), tmp.join("finest.tar")).unwrap();
    let e = Evaluator::<B>::load(&tmp, None, &device).unwrap_err();
    assert!(matches!(e, EvaluatorError::Import { .. }), "{e}");
    assert!(e.to_string().contains("our_vab_data.npy"), "{e}");
    // A checkpoint that is no PyTorch file.
    let glove = fixture("published/glove");
    for f in ["our_vab_data.npy", "our_vab_idx.pkl"] {
        std::fs::copy(glove.join(f), tmp.join(f)).unwrap();
    }
    std::fs::write(tmp.join("finest.tar"), b"not a checkpoint").unwrap();
    let e = Evaluator::<B>::load(&tmp, None, &device).unwrap_err();
    assert!(e.to_string().contains("finest.tar"), "{e}");
    std::fs::remove_dir_all(&tmp).unwrap();
}
